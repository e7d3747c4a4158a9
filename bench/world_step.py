"""World step time: observations() + step() for N robots, office and open space (DESIGN section 8).

    python bench/world_step.py [--json F] [--ticks T] [--cases KIND[@RADIO]:N ...]

Writes at least {"office_20_ms", "open_1000_ms"} (medians, milliseconds). Open space keeps a
fixed density (robots uniform in a disc of radius 25 * sqrt(N) m: about 15 neighbours each
within the 100 m range), so the figures show how cost grows with N. ``@measured-office`` runs
a case with that radio preset (the static shadowing field on; keys ``office_measured_20_ms``,
``open_measured_1000_ms``): every robot drives every tick, so every pair's field is
recomputed every tick, the worst case (settled robots cost nothing).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from _common import report, time_calls

from common import scenario as scen
from common.messages import Command
from worldserver.maps import MapModel, load_map
from worldserver.world import World

CASES = (
    ("office", 20),
    ("office", 100),
    ("open", 20),
    ("open", 100),
    ("open", 500),
    ("open", 1000),
    ("office@measured-office", 20),
    ("open@measured-office", 1000),
)


def make_world(kind: str, n: int, seed: int = 1) -> World:
    kind, _, radio = kind.partition("@")
    sc = scen.load(kind).with_overrides(robots=n, seed=seed)
    if radio:
        sc = scen.with_radio(sc, radio)
    world_map = load_map(sc.map)
    if kind == "open" and n > 20:  # spread them out at a fixed density instead of the spawn cluster
        return World(sc, _spread_map(world_map, 25.0 * math.sqrt(n)))
    if kind == "office" and n > 20:
        sc = sc.with_overrides(**{"robot.spawn_spacing_m": 0.45})
        return World(sc, _office_wide_spawn(world_map))
    return World(sc, world_map)


def _spread_map(world_map: MapModel, radius: float) -> MapModel:
    from dataclasses import replace

    from shapely.geometry import Point

    return replace(world_map, spawn=Point(0, 0).buffer(radius))


def _office_wide_spawn(world_map: MapModel) -> MapModel:
    from dataclasses import replace

    from shapely.geometry import box

    return replace(world_map, spawn=box(13.0, 13.5, 99.0, 16.5))  # the whole corridor


def bench(kind: str, n: int, ticks: int) -> np.ndarray:
    return time_world(make_world(kind, n), ticks)


def time_world(world: World, ticks: int) -> np.ndarray:
    """Seconds of each of `ticks` observations() + step(), every robot driving at full speed."""
    rng = np.random.default_rng(0)
    v = world.scenario.robot.max_speed_mps

    def one() -> None:
        obs = world.observations()
        world.step({rid: Command(rid, world.tick, v, float(rng.normal())) for rid in obs})

    return time_calls(one, ticks, warmup=10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--ticks", type=int, default=200)
    ap.add_argument("--cases", nargs="+", default=None, help="e.g. office:100 open:1000")
    args = ap.parse_args()
    cases = CASES
    if args.cases:
        cases = tuple((k, int(n)) for k, _, n in (c.partition(":") for c in args.cases))
    rows, figures = [], {}
    for kind, n in cases:
        ticks = args.ticks if n <= 100 else max(20, args.ticks // 5)
        t = bench(kind, n, ticks) * 1e3
        med, p90 = float(np.median(t)), float(np.percentile(t, 90))
        rows.append((f"{kind}, {n} robots", med, p90))
        name = kind.replace("@", "_").replace("measured-office", "measured")
        figures[f"{name}_{n}_ms"] = round(med, 3)
        figures[f"{name}_{n}_p90_ms"] = round(p90, 3)
    report("world step (observations + step)", rows, "ms", figures, args.json)


if __name__ == "__main__":
    main()
