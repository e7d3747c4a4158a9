"""What a planner with the map could cover: routers placed one by one, each linked to one before.

Why: issue 13 asks for 85 % connected disc coverage on the generated floors and 93 % on the
office, and the swarm's rules see only RSSI, odometry and proximity. This tool asks the same
question of someone who has the floor plan and the world's own mean channel: place N routers,
one at a time, each where it adds the most uncovered disc area, subject to the anchored mode's
invariant (its mean RSSI to some node already placed, the ground station included, is at
least ``--link``). A greedy placement is not the optimum, so its coverage is a figure that
*can* be reached with that link rule, not a bound on what can: if it falls short of a target,
the target asks for links weaker than the rule keeps, or for a cleverer plan than greedy.

The metric is the suite's: the union of range discs (``RadioConfig.mean_range_m``) clipped to
the building's boundary, as a share of its area, on a 1 m grid (``--metric signal``: the cells
where the mean channel from a router reaches the receiver's sensitivity, as the suite's signal
coverage). Routers stand on free cells at least 0.2 m (the robot's radius) from every solid, in
the part of the free space a robot can drive to from the spawn; the ground station's coverage
counts, as it does in a run.

    python tools/planned_placement.py --map office [--link sa|floor|DBM] [--robots 20]
    python tools/planned_placement.py --generated 101-120 --json out.json [--png DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from scipy.signal import fftconvolve

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as `python tools/planned_placement.py` from a clone
    sys.path.insert(0, str(ROOT))

from agent.anchoring import link_floor_dbm  # noqa: E402
from common import scenario as scen  # noqa: E402
from common.scenario import Scenario, ScenarioError  # noqa: E402
from worldserver import mapgen  # noqa: E402
from worldserver.maperror import MapError  # noqa: E402
from worldserver.maps import MapModel, load_map  # noqa: E402
from worldserver.metrics import grid_points  # noqa: E402
from worldserver.radio import Channel  # noqa: E402
from worldserver.world import World  # noqa: E402


@dataclass(frozen=True)
class Placement:
    """The routers placed, in order, and the covered share after each one."""

    positions: np.ndarray  # (N, 2)
    parents: list[int]  # for each router, the node it links to (0: the ground station)
    link_dbm: list[float]  # that link's mean RSSI
    coverage: list[float]  # covered share of the boundary after routers 0..k

    @property
    def used(self) -> int:
        """Routers placed before the coverage stopped growing (the rest add nothing)."""
        final = self.coverage[-1] if self.coverage else 0.0
        return next((k + 1 for k, c in enumerate(self.coverage) if c >= final), 0)


def reachable_space(world_map: MapModel, clearance_m: float) -> shapely.Geometry:
    """Where a robot of radius ``clearance_m`` can drive from the spawn: the part of the free
    space (the boundary less the solids grown by the radius) that the spawn opens onto.

    A room with no door wide enough is free space no robot reaches; the planner must not stand
    a router in it.
    """
    solids = shapely.union_all([s.footprint for s in world_map.solids])
    space = shapely.difference(world_map.boundary, shapely.buffer(solids, clearance_m))
    parts = shapely.get_parts(space)
    overlap = shapely.area(shapely.intersection(parts, world_map.spawn))
    if not parts.size or overlap.max() <= 0.0:
        raise ValueError(f"map {world_map.name!r}: the spawn opens onto no free space")
    return parts[int(np.argmax(overlap))]


def place(
    world_map: MapModel,
    channel: Channel,
    robots: int,
    link_dbm: float,
    range_m: float,
    metric: str = "disc",
    clearance_m: float = 0.2,
    step_m: float = 1.0,
) -> Placement:
    """Greedy connected placement: each router where it adds the most uncovered area.

    ``metric``: ``disc`` (the range disc, walls ignored) or ``signal`` (the cells where the mean
    channel from the router reaches the receiver's sensitivity, as the signal-coverage metric).
    """
    boundary = world_map.boundary
    if boundary is None:
        raise ValueError(f"map {world_map.name!r} has no boundary: coverage has no denominator")
    x, y, inside = grid_points(boundary, np.zeros((0, 2)), 0.0, step_m)
    gx, gy = np.meshgrid(x, y)
    free = inside & shapely.contains_xy(reachable_space(world_map, clearance_m), gx, gy)
    cand = np.flatnonzero(free.ravel())
    cand_xy = np.column_stack([gx.ravel()[cand], gy.ravel()[cand]])
    cells = np.flatnonzero(inside.ravel())
    cells_xy = np.column_stack([gx.ravel()[cells], gy.ravel()[cells]])

    if metric == "disc":
        radius = math.ceil(range_m / step_m)
        ky, kx = np.mgrid[-radius : radius + 1, -radius : radius + 1] * step_m
        kernel = (np.hypot(kx, ky) <= range_m).astype(float)

        def reach(p: np.ndarray) -> np.ndarray:
            return np.hypot(*(cells_xy - p).T) <= range_m

        def gains(uncovered: np.ndarray) -> np.ndarray:
            grid = np.zeros(inside.size)
            grid[cells] = uncovered
            conv = fftconvolve(grid.reshape(inside.shape), kernel, mode="same")
            return conv.ravel()[cand]
    elif metric == "signal":
        heard = channel.mean_from(cand_xy, cells_xy) >= channel.sensitivity_dbm  # (C, M)

        def reach(p: np.ndarray) -> np.ndarray:
            return channel.mean_from(p[None, :], cells_xy)[0] >= channel.sensitivity_dbm

        def gains(uncovered: np.ndarray) -> np.ndarray:
            return heard @ uncovered.astype(float)
    else:
        raise ValueError(f"metric {metric!r}: use disc or signal")

    best_link = np.full(len(cand), -np.inf)  # each candidate's strongest mean RSSI to a node
    parent = np.zeros(len(cand), dtype=int)
    covered = np.zeros(len(cells), dtype=bool)
    nodes, parents, links, coverage = [], [], [], []

    def add(p: np.ndarray, k: int) -> None:
        covered[reach(p)] = True
        rssi = channel.mean_from(p[None, :], cand_xy)[0]
        better = rssi > best_link
        best_link[better], parent[better] = rssi[better], k

    add(np.asarray(world_map.base, dtype=float), 0)
    for k in range(1, robots + 1):
        ok = best_link >= link_dbm
        if not ok.any():
            break  # nowhere left that links to the network
        gain = gains(~covered)
        pick = int(np.flatnonzero(ok)[np.argmax(gain[ok])])
        p = cand_xy[pick]
        parents.append(int(parent[pick]))
        links.append(float(best_link[pick]))
        nodes.append(p)
        add(p, k)
        coverage.append(float(covered.sum()) / len(cells))
    return Placement(np.array(nodes).reshape(-1, 2), parents, links, coverage)


def _seeds(text: str) -> list[int]:
    """``101-120`` or ``7``: the generated floors' seeds."""
    lo, _, hi = text.partition("-")
    try:
        seeds = list(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        seeds = []
    if not seeds or seeds[0] < 0:
        raise SystemExit(f"--generated {text!r}: give a seed or a range of seeds, e.g. 101-120")
    return seeds


def _link_level(spec: str, scenario: Scenario) -> float:
    """``sa`` (S_a, BS1's spacing), ``floor`` (the anchored link floor + its 1 dB minimum
    margin), or a level in dBm."""
    c = scenario.controller
    if spec == "sa":
        return c.thresholds_dbm()[0]
    if spec == "floor":
        return link_floor_dbm(c) + c.anchor_margin_min_db
    try:
        return float(spec)
    except ValueError:
        raise SystemExit(f"--link {spec!r}: use sa, floor or a level in dBm") from None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--map", help="a built-in map name or a GeoJSON path")
    where.add_argument("--generated", help="generated floors, e.g. 101-120 (style by seed)")
    ap.add_argument("--scenario", default="office", help="radio and thresholds (default office)")
    ap.add_argument("--radio", default=None, help="a radio preset (e.g. measured-office)")
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--metric", choices=("disc", "signal"), default="disc")
    ap.add_argument("--seed", type=int, default=1, help="the scenario seed (the static field)")
    ap.add_argument("--link", action="append", default=None, help="sa, floor or dBm; repeat")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--png", type=Path, default=None, help="a directory for one map per floor")
    args = ap.parse_args()
    if args.robots < 1:
        raise SystemExit(f"--robots {args.robots}: at least 1")
    try:
        base = scen.load(args.scenario).model_copy(update={"seed": args.seed})
        if args.radio:
            base = scen.with_radio(base, args.radio)
    except ScenarioError as e:
        raise SystemExit(f"planned_placement: {e}") from None
    links = args.link or ["floor", "sa"]
    floors: list[tuple[str, str]] = []
    tmp = Path(tempfile.mkdtemp(prefix="placement-"))
    if args.map:
        floors.append((args.map, args.map))
    else:
        for seed in _seeds(args.generated):
            path = tmp / f"gen-{seed}.geojson"
            style = mapgen.STYLES[seed % len(mapgen.STYLES)]
            path.write_text(mapgen.generate_text(seed, style))
            floors.append((f"{seed} ({style})", str(path)))
    levels = {spec: _link_level(spec, base) for spec in links}
    print(
        f"{args.metric} coverage, {args.robots} routers, disc radius "
        f"{base.radio.mean_range_m:g} m, sensitivity {base.radio.sensitivity_dbm:.1f} dBm; "
        "links at least " + ", ".join(f"{s} = {v:.1f} dBm" for s, v in levels.items())
    )
    print(f"{'floor':22} {'area m2':>8} " + " ".join(f"{s:>10}" for s in links))
    rows = []
    for label, ref in floors:
        try:
            world_map = load_map(ref)
        except MapError as e:
            raise SystemExit(f"planned_placement: --map {ref!r}: {e}") from None
        if world_map.boundary is None:
            raise SystemExit(f"planned_placement: --map {ref!r} has no boundary to cover")
        channel = World(base.model_copy(update={"map": ref}), world_map).channel
        row: dict[str, object] = {"name": label, "area_m2": world_map.area_m2}
        for spec, level in levels.items():
            plan = place(
                world_map, channel, args.robots, level, base.radio.mean_range_m, args.metric
            )
            row[spec] = plan.coverage[-1] if plan.coverage else 0.0
            row[f"{spec}_routers_used"] = plan.used
            if args.png is not None:
                disc = base.radio.mean_range_m if args.metric == "disc" else None
                _draw(world_map, plan, disc, args.png / f"{label.split()[0]}_{spec}.png")
        rows.append(row)
        print(
            f"{label:22} {world_map.area_m2 or 0:8.0f} "
            + " ".join(f"{100 * float(row[s]):9.1f}%" for s in links),
            flush=True,
        )
    if len(rows) > 1:
        print(
            f"{'mean':22} {'':8} "
            + " ".join(f"{100 * np.mean([float(r[s]) for r in rows]):9.1f}%" for s in links)
        )
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {"robots": args.robots, "metric": args.metric, "links_dbm": levels, "floors": rows},
                indent=1,
            )
            + "\n"
        )


def _draw(world_map: MapModel, plan: Placement, range_m: float | None, path: Path) -> None:
    """The run's own final-map picture (relayswarm/plot.py) of the placed routers and links."""
    from relayswarm.plot import plot_final

    path.parent.mkdir(parents=True, exist_ok=True)
    nodes = np.vstack([np.asarray(world_map.base, dtype=float)[None, :], plan.positions])
    links = np.zeros((len(nodes), len(nodes)), dtype=bool)
    for k, parent in enumerate(plan.parents, start=1):
        links[k, parent] = links[parent, k] = True
    share = 100 * plan.coverage[-1] if plan.coverage else 0.0
    title = (
        f"{world_map.name}: {len(plan.positions)} routers placed greedily, {share:.1f} % covered"
    )
    alive = np.ones(len(nodes), dtype=bool)
    # signal coverage (range_m None): discs of radius 0, that is none drawn
    plot_final(path, world_map, nodes, alive, links, range_m or 0.0, {}, title)


if __name__ == "__main__":
    main()
