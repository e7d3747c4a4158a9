"""Controller step time with k neighbours, pf and oracle bearings (DESIGN section 8).

    python bench/agent_step.py [--json F] [--repeats N] [--gap-ms G] [--bearings B ...]

Writes at least {"pf_20_neighbours_us", "oracle_20_neighbours_us"} (medians, microseconds).
The observations are those of a robot driving and turning among k neighbours at 5-15 m.
The "K = 12" rows cap the attended neighbours (``controller.bearing_max_neighbours``, as
bench/lockstep.py does for N >= 50): 99 neighbours is a robot in a bunched crowd of 100.
``pf-numba`` is the particle filter with ``controller.pf_kernel = "numba"`` (keys
``pf_numba_*``; its kernels are loaded, or compiled, before the timing starts).
``anchored-pf-numba`` and ``anchored-inward`` are the anchored line of docs/results.md (session
21's keys, ANCHORED below) with the numba filter and with ``anchor_inward_bearings`` (no filter);
``anchored-line`` is session 27's whole line (LINE below: inward bearings, no filter);
the benchmark robot's id is above every neighbour's, so all of them are its lower ids.

``--gap-ms G`` sleeps G ms before each timed step, as a robot's process waits between ticks
(a 20-robot lockstep run ticks every 12-15 ms): the step then starts with cold caches, which on
this 2-core VM costs it 2-3 x the back-to-back figure (docs/performance.md, "In situ").
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from _common import report

from agent.controller import Controller
from common import scenario as scen
from common.messages import Observation

NEIGHBOURS = (1, 5, 20, 50, 99)
CAPPED = ((99, 12),)  # (neighbours, K)
BEARINGS = ("pf", "oracle", "pf-numba", "anchored-pf-numba", "anchored-inward", "anchored-line")
ANCHORED = {  # session 21's line (docs/results.md)
    "controller.exploration": "anchored",
    "controller.anchor_disperse_from_lower": True,
    "controller.anchor_aggregate_to_lower": True,
    "controller.c": 2,
    "controller.anchor_retreat_speed": 0.5,
    "controller.rest_hysteresis_db": 2.0,
    "controller.anchor_follow_newest": True,
}
LINE = {  # session 27's line: inward bearings, the detour, the way out for leaves, cliff edges
    "controller.anchor_inward_bearings": True,
    "controller.anchor_detour_s": 30.0,
    "controller.anchor_way_out_s": 30.0,
    "controller.anchor_way_out_leaves_only": True,
    "controller.anchor_cliff_s": 1200.0,
}


def observations(k: int, n: int, seed: int = 0) -> list[Observation]:
    rng = np.random.default_rng(seed)
    sc = scen.load("office")
    radio = sc.radio.nominal()
    dist = rng.uniform(5.0, 15.0, k)
    bearing = rng.uniform(-math.pi, math.pi, k)
    out = []
    for tick in range(n):
        rssi = {j: float(radio.rssi(dist[j]) + rng.normal(0, 2.0)) for j in range(k)}
        truth = {j: float(bearing[j]) for j in range(k)}
        prox = tuple(float(v) for v in rng.uniform(0.5, 2.0, 16))
        odom = (0.05 + 0.005 * rng.normal(), 0.0, 0.02 * rng.normal())
        out.append(Observation(tick, 0.1 * tick, odom, prox, 2.0, False, rssi, truth))
    return out


def bench(
    bearing: str, k: int, repeats: int, cap: int | None = None, gap_s: float = 0.0
) -> np.ndarray:
    estimator = bearing.removeprefix("anchored-")
    overrides: dict[str, object] = {
        "controller.bearing": "oracle" if estimator == "oracle" else "pf",
        "controller.bearing_max_neighbours": cap,
        "controller.pf_kernel": "numba" if estimator.endswith("numba") else "numpy",
    }
    if estimator != bearing:
        overrides |= ANCHORED
        overrides["controller.anchor_inward_bearings"] = estimator == "inward"
    if estimator == "line":
        overrides |= LINE
    sc = scen.load("office").with_overrides(**overrides)
    ctl = Controller(sc.controller, 999, 1, sc.dt_s)
    obs = observations(k, repeats + 50)
    it = iter(obs)
    from _common import time_calls

    return time_calls(lambda: ctl.step(next(it)), repeats, warmup=50, gap_s=gap_s)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--repeats", type=int, default=2000)
    ap.add_argument("--gap-ms", type=float, default=0.0, help="idle before each step (cold)")
    ap.add_argument(
        "--bearings", nargs="+", choices=BEARINGS, default=["pf", "oracle"], help="the estimators"
    )
    args = ap.parse_args()
    rows, figures = [], {"gap_ms": args.gap_ms}
    for bearing in args.bearings:
        cases = [(k, None) for k in NEIGHBOURS] + list(CAPPED)
        for k, cap in cases:
            t = bench(bearing, k, args.repeats, cap, args.gap_ms / 1e3) * 1e6
            med, p90 = float(np.median(t)), float(np.percentile(t, 90))
            suffix = "" if cap is None else f", K = {cap}"
            key = bearing.replace("-", "_") + f"_{k}_neighbours"
            key += "" if cap is None else f"_k{cap}"
            rows.append((f"{bearing}, {k} neighbours{suffix}", med, p90))
            figures[f"{key}_us"] = round(med, 2)
            figures[f"{key}_p90_us"] = round(p90, 2)
    title = "agent step (Controller.step), one robot"
    if args.gap_ms:
        title += f", {args.gap_ms:g} ms idle before each step"
    report(title, rows, "us", figures, args.json)


if __name__ == "__main__":
    main()
