"""Trace one in-process run: every robot's state every few simulated seconds, as JSON lines.

Why: result.json says how a run ended, not how it got there; docs/results.md's analyses of
where cut-off time and coverage go (sessions 7 and 8) read these traces. Each line is one
sample: ``{"t": ..., "robots": [{"id", "x", "y", "reach", "set", "behaviour", "retreat",
"anchors", "patience", "acquiescence"}, ...]}``, where ``reach`` is the world's verdict (a path
of links to the base) and the rest is the robot's own state (``retreat`` and ``anchors`` in the
anchored mode only). Prints the net distance moved towards or away from the base by state.

    python tools/trace_run.py --scenario S.toml --seed 2 --out trace.jsonl [--every 10]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as `python tools/trace_run.py` from a clone, installed or not
    sys.path.insert(0, str(ROOT))

from agent.controller import Controller  # noqa: E402
from relayswarm.inproc import build_episode, run_inproc  # noqa: E402
from relayswarm.options import RunOptions  # noqa: E402
from relayswarm.runconfig import resolve  # noqa: E402
from worldserver import metrics  # noqa: E402
from worldserver.episode import Episode  # noqa: E402


def robot_state(rid: int, ctl: Controller, x: float, y: float, reach: bool) -> dict[str, Any]:
    mode = ctl.exploration  # the tether or the anchoring, whichever the mode runs
    retreat = getattr(mode, "homing", None)
    return {
        "id": rid,
        "x": round(x, 2),
        "y": round(y, 2),
        "reach": reach,
        "set": ctl.behaviour_set,
        "behaviour": ctl.behaviour,
        "retreat": None if retreat is None else retreat.value,
        "anchors": list(getattr(mode, "anchors", ())),
        "patience": round(ctl.patience, 1),
        "acquiescence": round(ctl.acquiescence, 1),
    }


def net_moves(samples: list[dict[str, Any]], base: tuple[float, float]) -> dict[str, list[float]]:
    """Metres moved away from / towards the base between samples, by the state at the start."""
    moved: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0])
    previous: dict[int, dict[str, Any]] = {}
    for sample in samples:
        for r in sample["robots"]:
            p = previous.get(r["id"])
            previous[r["id"]] = r
            if p is None or p["behaviour"] == "wait":
                continue
            d0 = math.hypot(p["x"] - base[0], p["y"] - base[1])
            d1 = math.hypot(r["x"] - base[0], r["y"] - base[1])
            state = "retreating" if p["retreat"] is not None else p["set"]
            moved[state][0 if d1 > d0 else 1] += abs(d1 - d0)
    return moved


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-time", type=float, default=None)
    ap.add_argument("--every", type=float, default=10.0, help="simulated seconds between samples")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    episode = build_episode(
        *resolve(RunOptions(scenario=args.scenario, seed=args.seed, max_time=args.max_time))
    )
    every = max(1, round(args.every / episode.world.dt))
    samples: list[dict[str, Any]] = []
    with args.out.open("w") as out:

        def observe(ep: Episode, controllers: Mapping[int, Controller]) -> None:
            w = ep.world
            if w.tick % every:
                return
            reach = metrics.reach_from_base(w.link_matrix(), w.alive)
            robots = [
                robot_state(
                    rid,
                    ctl,
                    float(w.positions[rid][0]),
                    float(w.positions[rid][1]),
                    bool(reach[rid]),
                )
                for rid, ctl in controllers.items()
            ]
            sample = {"t": round(w.t, 1), "robots": robots}
            samples.append(sample)
            out.write(json.dumps(sample) + "\n")
            out.flush()

        run_inproc(episode, observer=observe)
    base = tuple(float(v) for v in episode.world.positions[0])
    for state, (away, towards) in sorted(net_moves(samples, base).items()):
        net = away - towards
        print(f"{state:11s} away {away:7.0f} m  towards {towards:7.0f} m  net {net:+7.0f} m")


if __name__ == "__main__":
    main()
