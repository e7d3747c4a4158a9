"""From command-line options to a validated (Scenario, MapModel, failures): one place, one error.

The options are declared in relayswarm/options.py; this is the one resolve path that `run`,
`world` and `experiment` share.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from common import scenario as scen
from common.scenario import Scenario, ScenarioError
from relayswarm.errors import UsageError
from relayswarm.options import RunOptions
from worldserver.episode import FailSpec, parse_fail
from worldserver.maps import MapError, MapModel, load_map, load_rosmap


def scenario_of(opts: RunOptions, extra: Mapping[str, Any] | None = None) -> Scenario:
    """The scenario, its ``--radio`` preset, then ``extra`` and the options on top of both.

    The preset goes first: it replaces the radio table and the controller thresholds, so a key
    given for either (a ``--set``) would otherwise be lost. Raises ScenarioError.
    """
    given = {k: v for k, v in opts.overrides().items() if v is not None}
    sc = scen.load(opts.scenario)
    if opts.radio is not None:
        sc = scen.with_radio(sc, opts.radio)
    return sc.with_overrides(**{**(extra or {}), **given})


def resolve(
    opts: RunOptions, extra: Mapping[str, Any] | None = None
) -> tuple[Scenario, MapModel, list[FailSpec]]:
    """Options (+ ``extra`` dotted scenario overrides, an experiment's) -> a validated run."""
    try:
        sc = scenario_of(opts, extra)
        if opts.base is not None or opts.spawn is not None:
            world_map = load_rosmap(sc.map, opts.base, opts.spawn)
        else:
            world_map = load_map(sc.map)
        failures = [parse_fail(f, sc.robots) for f in opts.fail]
    except (ScenarioError, MapError, ValueError) as err:
        raise UsageError(str(err)) from None
    return sc, world_map, failures


__all__ = ["FailSpec", "RunOptions", "UsageError", "parse_fail", "resolve", "scenario_of"]
