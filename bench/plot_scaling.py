"""World-step time against N at a fixed robot density, office and open space, with N log N.

    python bench/plot_scaling.py [--out docs/figures/perf_world_step_scaling.png] [--json F]

One world step is ``observations()`` + ``step()`` (as bench/world_step.py times it), median
over the ticks after a warm-up, for N = 20, 100, 500, 1000. Density is held fixed so the
figure shows how the cost grows with N, not with crowding:

- open: robots uniform in a disc of radius 25 sqrt(N) m (about 16 neighbours each within the
  100 m range, as in bench/world_step.py);
- office: N / 20 copies of the office floor (100 x 30 m, 30 walls each) side by side in a
  near-square block, 20 robots per copy spread along the corridors (the built-in spawn room
  holds only 36): walls and robots both grow with N.

The dashed reference is c N log N through each scenario's N = 100 point: a cost that stays
at or below it from there on grows no faster than N log N.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import shapely
from _common import ROOT
from shapely.geometry import Point, box
from world_step import time_world

from common import scenario as scen
from worldserver.maps import MapModel, Solid, load_map
from worldserver.world import World

SIZES = (20, 100, 500, 1000)
ROBOTS_PER_FLOOR = 20
FLOOR_W, FLOOR_H = 100.0, 30.0
CORRIDOR = (13.0, 13.5, 99.0, 16.5)  # where bench/world_step.py spreads office robots


def office_floors(world_map: MapModel, floors: int) -> MapModel:
    """``floors`` copies of the office, rows of copies stacked north, as one building."""
    rows = max(1, round(math.sqrt(floors * FLOOR_W / FLOOR_H)))
    cols = math.ceil(floors / rows)
    offsets = [(FLOOR_W * (k % cols), FLOOR_H * (k // cols)) for k in range(floors)]
    solids = tuple(
        Solid(shapely.transform(s.footprint, lambda xy, o=o: xy + o), s.kind, s.attenuation_db, i)
        for i, (o, s) in enumerate((o, s) for o in offsets for s in world_map.solids)
    )
    boundary = shapely.union_all([box(x, y, x + FLOOR_W, y + FLOOR_H) for x, y in offsets])
    spawn = shapely.union_all([box(*np.add(CORRIDOR, (x, y, x, y))) for x, y in offsets])
    return replace(
        world_map, name=f"office x{floors}", boundary=boundary, solids=solids, spawn=spawn
    )


def make_world(kind: str, n: int, seed: int = 1) -> World:
    sc = scen.load(kind).with_overrides(robots=n, seed=seed)
    world_map = load_map(sc.map)
    if kind == "open":
        return World(sc, replace(world_map, spawn=Point(0, 0).buffer(25.0 * math.sqrt(n))))
    return World(sc, office_floors(world_map, max(1, n // ROBOTS_PER_FLOOR)))


def step_ms(kind: str, n: int, ticks: int) -> np.ndarray:
    return time_world(make_world(kind, n), ticks) * 1e3


def plot(medians: dict[str, dict[int, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ns = np.array(SIZES, dtype=float)
    dense = np.geomspace(ns[0], ns[-1], 100)
    for (kind, series), colour in zip(medians.items(), ("tab:blue", "tab:orange"), strict=True):
        ys = np.array([series[n] for n in SIZES])
        ax.plot(ns, ys, "o-", color=colour, label=f"{kind} (fixed density)")
        c = series[100] / (100 * math.log(100))
        label = f"{kind}: N log N through N = 100"
        ax.plot(dense, c * dense * np.log(dense), "--", color=colour, lw=1, alpha=0.7, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("robots N")
    ax.set_ylabel("world step, median ms (observations + step)")
    ax.set_title("World-step cost against N (one core, bench/plot_scaling.py)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs/figures/perf_world_step_scaling.png")
    ap.add_argument("--ticks", type=int, default=100, help="timed ticks for N <= 100")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    medians: dict[str, dict[int, float]] = {"office": {}, "open": {}}
    print(f"{'case':<22}{'median ms':>12}{'p90 ms':>10}{'ms / (N log N) x 1e3':>24}")
    for kind in medians:
        for n in SIZES:
            t = step_ms(kind, n, args.ticks if n <= 100 else max(20, args.ticks // 4))
            med = float(np.median(t))
            medians[kind][n] = med
            norm = 1e3 * med / (n * math.log(n))
            case = f"{kind}, {n} robots"
            print(f"{case:<22}{med:>12.2f}{np.percentile(t, 90):>10.2f}{norm:>24.3f}")
    plot(medians, args.out)
    print(f"wrote {args.out}")
    if args.json is not None:
        figures = {f"{k}_{n}_ms": round(v, 3) for k, s in medians.items() for n, v in s.items()}
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
