"""From command-line options to a validated (Scenario, MapModel): one place, one kind of error."""

from __future__ import annotations

from dataclasses import dataclass

from common import scenario as scen
from common.scenario import Scenario, ScenarioError
from worldserver.episode import FailSpec, parse_fail
from worldserver.maps import MapError, MapModel, load_map, load_rosmap


class UsageError(ValueError):
    """A bad option, scenario or map: the CLI prints it on one line and exits 2."""


@dataclass(frozen=True)
class RunOptions:
    scenario: str = "office"
    map: str | None = None
    robots: int | None = None
    c: int | None = None
    bs2: bool | None = None
    bearing: str | None = None
    seed: int | None = None
    max_time: float | None = None
    mode: str | None = None
    closest_rule: str | None = None
    exploration: str | None = None
    fail: tuple[str, ...] = ()
    radio: str | None = None
    base: str | None = None  # a map_server map's ground station, "X,Y"
    spawn: str | None = None  # and its spawn disc, "X,Y,R"

    def as_args(self) -> list[str]:
        """The same options as command-line arguments, to hand to a child process."""
        args = ["--scenario", self.scenario]
        for flag, value in (
            ("--map", self.map),
            ("--robots", self.robots),
            ("--c", self.c),
            ("--bearing", self.bearing),
            ("--seed", self.seed),
            ("--max-time", self.max_time),
            ("--mode", self.mode),
            ("--closest-rule", self.closest_rule),
            ("--exploration", self.exploration),
            ("--radio", self.radio),
            ("--base", self.base),
            ("--spawn", self.spawn),
        ):
            if value is not None:
                args += [flag, str(value)]
        if self.bs2 is not None:
            args.append("--bs2" if self.bs2 else "--no-bs2")
        for f in self.fail:
            args += ["--fail", f]
        return args


def resolve(opts: RunOptions) -> tuple[Scenario, MapModel, list[FailSpec]]:
    try:
        base = scen.load(opts.scenario)
        sc = base.with_overrides(
            **{
                "map": opts.map,
                "robots": opts.robots,
                "seed": opts.seed,
                "max_time_s": opts.max_time,
                "mode": opts.mode,
                "controller.c": opts.c,
                "controller.bs2": opts.bs2,
                "controller.bearing": opts.bearing,
                "controller.closest_rule": opts.closest_rule,
                "controller.exploration": opts.exploration,
            }
        )
        if opts.radio is not None:
            sc = scen.with_radio(sc, opts.radio)
        if opts.base is not None or opts.spawn is not None:
            world_map = load_rosmap(sc.map, opts.base, opts.spawn)
        else:
            world_map = load_map(sc.map)
        failures = [parse_fail(f, sc.robots) for f in opts.fail]
    except (ScenarioError, MapError, ValueError) as err:
        raise UsageError(str(err)) from None
    return sc, world_map, failures
