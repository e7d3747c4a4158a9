"""The scenario options of `run`, `world` and `experiment`, declared once.

Each field of :class:`RunOptions` is one command-line option, made by :func:`opt`: its type,
default, flag, help and limits (a typer Option) and, for a plain override, the dotted scenario
key it sets.
:func:`scenario_options` gives a typer command those options and hands it a ``RunOptions``;
:meth:`RunOptions.as_args` turns them back into arguments for a child process;
relayswarm.runconfig.resolve is the one path from them to a validated run. A new scenario
option is one new field here. Only typer below it: the CLI imports this at start-up.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from enum import Enum, StrEnum
from functools import cache
from typing import Annotated, Any, get_type_hints

import typer


def _choices(name: str, *values: str) -> type[StrEnum]:
    """A typer choice: an enum whose values are the option's words ('closest-then-filter')."""
    return StrEnum(name, {v.replace("-", "_"): v for v in values})  # type: ignore[return-value]


Bearing = _choices("Bearing", "pf", "oracle")
Mode = _choices("Mode", "lockstep", "realtime")
ClosestRule = _choices("ClosestRule", "closest-then-filter", "filter-then-closest")
Exploration = _choices("Exploration", "paper", "tether", "anchored")
PfKernel = _choices("PfKernel", "numpy", "numba")


SCENARIOS_HELP = "open, office, corridor, twocorridor, lshape, or a scenario .toml file"
RADIO_HELP = (
    "the channel preset: kind (the scenario's own, default), measured-office, "
    "itu-office (relayswarm/radios/NAME.toml)"
)
EXPLORATION_HELP = (
    "BS2 as in the paper, or tether: keep the links held (agent/tether.py), or "
    "anchored: keep a link to a lower id (agent/anchoring.py)"
)


def opt(
    default: Any, help_text: str | None, *decls: str, sets: str | None = None, **limits: Any
) -> Any:
    """A RunOptions field: its default, its typer Option (declaration, help, limits) and the
    dotted scenario key it overrides, if it is a plain override."""
    option = typer.Option(*decls, help=help_text, **limits)
    return field(default=default, metadata={"option": option, "sets": sets})


@dataclass(frozen=True)
class RunOptions:
    """What a run is: the scenario, the overrides of its keys, the failures, the map extras."""

    scenario: str = opt("office", SCENARIOS_HELP)
    map: str | None = opt(
        None, "a built-in map name or a GeoJSON file (overrides the scenario's)", sets="map"
    )
    robots: int | None = opt(None, "number of robotic routers", sets="robots", min=1, max=5000)
    c: int | None = opt(
        None, "closest neighbours in the force sums", "--c", sets="controller.c", min=1, max=100
    )
    bs2: bool | None = opt(
        None, "enable behaviour set 2 (wall-following)", "--bs2/--no-bs2", sets="controller.bs2"
    )
    bearing: Bearing | None = opt(
        None, "pf (particle filter) or oracle (sim-only truth + noise)", sets="controller.bearing"
    )
    seed: int | None = opt(None, None, sets="seed", min=0, max=2**32 - 1)
    max_time: float | None = opt(None, "simulated seconds", sets="max_time_s", min=0.001)
    mode: Mode | None = opt(None, "lockstep (deterministic) or realtime", sets="mode")
    closest_rule: ClosestRule | None = opt(
        None, "reading of 'the c closest neighbours that comply'", sets="controller.closest_rule"
    )
    exploration: Exploration | None = opt(None, EXPLORATION_HELP, sets="controller.exploration")
    pf_kernel: PfKernel | None = opt(
        None,
        "the particle filter's arithmetic: numpy (the reference) or numba (compiled, about "
        "2.5x faster, other rounding; pip install '.[numba]')",
        sets="controller.pf_kernel",
    )
    fail: tuple[str, ...] = opt((), "K@T: SIGKILL robot K's process at sim time T")
    radio: str | None = opt(None, RADIO_HELP)
    base: str | None = opt(None, "a map_server map's ground station X,Y (metres)")
    spawn: str | None = opt(None, "a map_server map's spawn disc X,Y,R (metres)")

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


def _field(name: str) -> Any:
    return next(f for f in fields(RunOptions) if f.name == name)


def option(name: str) -> Any:
    """The typer annotation of one RunOptions field (a command that takes only that option)."""
    if name == "fail":  # typer reads a repeated option as a list
        return Annotated[list[str] | None, _field(name).metadata["option"]]
    return Annotated[get_type_hints(RunOptions)[name], _field(name).metadata["option"]]


@cache
def _decl(name: str) -> str:
    """The option's declaration: '--max-time', '--bs2/--no-bs2' (from the field's name if
    not given; in an Option built for Annotated typer keeps the first one as its default)."""
    option = _field(name).metadata["option"]
    decls = [d for d in (option.default, *(option.param_decls or ())) if isinstance(d, str)]
    return decls[0] if decls else f"--{name.replace('_', '-')}"


def _flag(name: str) -> str:
    return _decl(name).partition("/")[0]


@cache
def override_keys() -> dict[str, str]:
    """Field name -> the dotted scenario key it overrides, for the options that are one."""
    return {f.name: f.metadata["sets"] for f in fields(RunOptions) if f.metadata["sets"]}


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
                default = None if f.name == "fail" else f.default
                annotation, default = replaced.get(f.name, (option(f.name), default))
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
