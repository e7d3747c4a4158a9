"""The scenario options of `run`, `world` and `experiment`, declared once.

Each field of :class:`RunOptions` is one command-line option: its type, flag, default and help
(the typer annotation) and, for a plain override, the scenario key it sets (:class:`Sets`).
:func:`scenario_options` gives a typer command those options and hands it a ``RunOptions``;
:meth:`RunOptions.as_args` turns them back into arguments for a child process;
relayswarm.runconfig.resolve is the one path from them to a validated run. A new scenario
option is one new field here. Only typer below it: the CLI imports this at start-up.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from enum import Enum, StrEnum
from functools import cache
from typing import Annotated, Any, get_args, get_type_hints

import typer


class Bearing(StrEnum):
    pf = "pf"
    oracle = "oracle"


class Mode(StrEnum):
    lockstep = "lockstep"
    realtime = "realtime"


class ClosestRule(StrEnum):
    closest_then_filter = "closest-then-filter"
    filter_then_closest = "filter-then-closest"


class Exploration(StrEnum):
    paper = "paper"
    tether = "tether"
    anchored = "anchored"


@dataclass(frozen=True)
class Sets:
    """Annotation metadata: this option overrides the scenario key ``path`` (dotted)."""

    path: str


SCENARIOS_HELP = "open, office, corridor, twocorridor, lshape, or a scenario .toml file"
RADIO_HELP = (
    "the channel preset: kind (the scenario's own, default), measured-office, "
    "itu-office (relayswarm/radios/NAME.toml)"
)


@dataclass(frozen=True)
class RunOptions:
    """What a run is: the scenario, the overrides of its keys, the failures, the map extras."""

    scenario: Annotated[str, typer.Option(help=SCENARIOS_HELP)] = "office"
    map: Annotated[
        str | None,
        typer.Option(
            "--map", help="a built-in map name or a GeoJSON file (overrides the scenario's)"
        ),
        Sets("map"),
    ] = None
    robots: Annotated[
        int | None,
        typer.Option(min=1, max=5000, help="number of robotic routers"),
        Sets("robots"),
    ] = None
    c: Annotated[
        int | None,
        typer.Option("--c", min=1, max=100, help="closest neighbours in the force sums"),
        Sets("controller.c"),
    ] = None
    bs2: Annotated[
        bool | None,
        typer.Option("--bs2/--no-bs2", help="enable behaviour set 2 (wall-following)"),
        Sets("controller.bs2"),
    ] = None
    bearing: Annotated[
        Bearing | None,
        typer.Option(help="pf (particle filter) or oracle (sim-only truth + noise)"),
        Sets("controller.bearing"),
    ] = None
    seed: Annotated[int | None, typer.Option(min=0, max=2**32 - 1), Sets("seed")] = None
    max_time: Annotated[
        float | None,
        typer.Option("--max-time", min=0.001, help="simulated seconds"),
        Sets("max_time_s"),
    ] = None
    mode: Annotated[
        Mode | None,
        typer.Option(help="lockstep (deterministic) or realtime"),
        Sets("mode"),
    ] = None
    closest_rule: Annotated[
        ClosestRule | None,
        typer.Option("--closest-rule", help="reading of 'the c closest neighbours that comply'"),
        Sets("controller.closest_rule"),
    ] = None
    exploration: Annotated[
        Exploration | None,
        typer.Option(
            help="BS2 as in the paper, or tether: keep the links held (agent/tether.py), or "
            "anchored: keep a link to a lower id (agent/anchoring.py)"
        ),
        Sets("controller.exploration"),
    ] = None
    fail: Annotated[
        tuple[str, ...],
        typer.Option("--fail", help="K@T: SIGKILL robot K's process at sim time T"),
    ] = ()
    radio: Annotated[str | None, typer.Option("--radio", help=RADIO_HELP)] = None
    base: Annotated[
        str | None, typer.Option("--base", help="a map_server map's ground station X,Y (metres)")
    ] = None
    spawn: Annotated[
        str | None, typer.Option("--spawn", help="a map_server map's spawn disc X,Y,R (metres)")
    ] = None

    @classmethod
    def from_cli(cls, values: Mapping[str, Any]) -> RunOptions:
        """From typer's values: enums to their strings, a repeated option to a tuple."""
        plain = {k: v.value if isinstance(v, Enum) else v for k, v in values.items()}
        plain["fail"] = tuple(plain.get("fail") or ())
        return cls(**plain)

    def given(self) -> list[str]:
        """The flags of the options set (not left at None or empty)."""
        return [_flag(f.name) for f in fields(self) if getattr(self, f.name) not in (None, ())]

    def as_args(self) -> list[str]:
        """The same options as command-line arguments, to hand to a child process."""
        args: list[str] = []
        for f in fields(self):
            value, flag = getattr(self, f.name), _flag(f.name)
            if isinstance(value, bool):
                on, _, off = _decl(f.name).partition("/")
                args.append(on if value else off)
            elif isinstance(value, tuple):
                for v in value:
                    args += [flag, str(v)]
            elif value is not None:
                args += [flag, str(value)]
        return args

    def overrides(self) -> dict[str, Any]:
        """The scenario keys these options set (dotted, as Scenario.with_overrides takes)."""
        return {path: getattr(self, name) for name, path in override_keys().items()}


@cache
def _hints() -> dict[str, Any]:
    return get_type_hints(RunOptions, include_extras=True)


def _meta(name: str) -> tuple[Any, ...]:
    return get_args(_hints()[name])[1:]


def _decl(name: str) -> str:
    """The option's declaration as typer reads it: '--max-time', '--bs2/--no-bs2'."""
    option = next(m for m in _meta(name) if isinstance(m, typer.models.OptionInfo))
    # in Annotated, typer keeps the first declaration where a default would go
    decls = [d for d in (option.default, *(option.param_decls or ())) if isinstance(d, str)]
    return decls[0] if decls else f"--{name.replace('_', '-')}"


def _flag(name: str) -> str:
    return _decl(name).partition("/")[0]


@cache
def override_keys() -> dict[str, str]:
    """Field name -> the dotted scenario key it overrides, for the options that are one."""
    return {
        f.name: m.path for f in fields(RunOptions) for m in _meta(f.name) if isinstance(m, Sets)
    }


def scenario_options(**replaced: tuple[Any, Any]) -> Callable[[Callable[..., Any]], Any]:
    """Give a typer command every RunOptions field as an option, in place of its ``opts``.

    ``replaced``: name -> (annotation, default) where one command reads an option differently
    (`world` leaves --scenario unset so that --resume can tell it was not given).
    """

    def decorate(func: Callable[..., Any]) -> Callable[..., Any]:
        names = [f.name for f in fields(RunOptions)]
        own = inspect.signature(func, eval_str=True).parameters
        params: list[inspect.Parameter] = []
        for p in own.values():
            if p.name != "opts":
                params.append(p.replace(kind=inspect.Parameter.KEYWORD_ONLY))
                continue
            for f in fields(RunOptions):
                annotation, default = replaced.get(f.name, (_hints()[f.name], f.default))
                if f.name == "fail":  # typer reads a repeated option as a list
                    annotation = Annotated[(list[str] | None, *_meta("fail"))]
                    default = None
                kind = inspect.Parameter.KEYWORD_ONLY
                params.append(
                    inspect.Parameter(f.name, kind, default=default, annotation=annotation)
                )

        def command(**kw: Any) -> Any:
            opts = RunOptions.from_cli({n: kw.pop(n) for n in names})
            return func(opts=opts, **kw)

        command.__name__, command.__doc__ = func.__name__, func.__doc__
        command.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
        return command

    return decorate


def option(name: str) -> Any:
    """The annotation of one RunOptions field, for a command that takes only that option."""
    return _hints()[name]
