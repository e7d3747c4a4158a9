"""In-process run speed: the default office scenario for a fixed number of ticks, by part.

    python bench/inproc.py [--json F] [--ticks T] [--robots N] [--scenario S] [--bearing B]
                           [--radio PRESET] [--pf-kernel numpy|numba]

The loop is :func:`relayswarm.inproc.run_inproc`'s, with a CPU timer (``time.thread_time``)
around each part of a tick: the world (observations, step, the episode's metrics, each also
on its own), the robots' steps (``Controller.step``, all of them), and the codec (with
``--codec``: encoding and decoding every observation and command, as the in-process
transport did before issue 16). ``--radio`` picks a channel preset, as ``run --radio``;
``--pf-kernel numba`` the compiled particle filter (its kernels load before the timing).
Prints ticks per second (wall) and CPU ms per tick of each part, and writes them with
``--json F``. The first ``--warmup`` ticks are run but not timed. Run it on an idle machine,
or say that it was not.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from _common import ROOT  # noqa: F401  (puts this source tree first on the path)

from agent.controller import Controller
from common import scenario as scen
from common.messages import Command, Observation, decode, encode
from relayswarm.inproc import build_episode
from worldserver.maps import load_map


def run(
    scenario: str,
    robots: int | None,
    bearing: str | None,
    ticks: int,
    warmup: int,
    codec: bool = False,
    radio: str | None = None,
    pf_kernel: str = "numpy",
) -> dict:
    """Time ``ticks`` ticks after ``warmup`` untimed ones; CPU ms per tick by part."""
    overrides: dict[str, object] = {"max_time_s": 1e9}
    if pf_kernel != "numpy":  # (the key is new: the bench still runs on older trees)
        overrides["controller.pf_kernel"] = pf_kernel
    if robots is not None:
        overrides["robots"] = robots
    if bearing is not None:
        overrides["controller.bearing"] = bearing
    sc = scen.load(scenario).with_overrides(**overrides)
    if radio is not None:
        sc = scen.with_radio(sc, radio)
    episode = build_episode(sc, load_map(sc.map), [])
    world = episode.world
    controllers = {rid: Controller(sc.controller, rid, sc.seed, sc.dt_s) for rid in world.robot_ids}
    cpu = time.thread_time
    parts = {"world": 0.0, "robots": 0.0, "codec": 0.0}
    world_parts = {"observations": 0.0, "step": 0.0, "metrics": 0.0}
    start = wall = 0.0
    for tick in range(warmup + ticks):
        if tick == warmup:
            parts = dict.fromkeys(parts, 0.0)
            world_parts = dict.fromkeys(world_parts, 0.0)
            wall = time.perf_counter()
            start = cpu()
        t0 = cpu()
        observations = world.observations()
        t1 = cpu()
        parts["world"] += t1 - t0
        world_parts["observations"] += t1 - t0
        commands: dict[int, Command] = {}
        for rid, obs in observations.items():
            ctl = controllers[rid]
            a = cpu()
            seen = decode(encode(obs), Observation) if codec else obs
            b = cpu()
            cmd = ctl.step(seen)
            c = cpu()
            commands[rid] = decode(encode(cmd), Command) if codec else cmd
            d = cpu()
            episode.behaviour_sets[rid] = ctl.behaviour_set
            parts["codec"] += (b - a) + (d - c)
            parts["robots"] += c - b
        t2 = cpu()
        world.step(commands)
        t3 = cpu()
        episode.after_step()
        t4 = cpu()
        parts["world"] += t4 - t2
        world_parts["step"] += t3 - t2
        world_parts["metrics"] += t4 - t3
    wall = time.perf_counter() - wall
    total = cpu() - start
    per_tick = {k: 1e3 * v / ticks for k, v in parts.items()}
    per_tick["other"] = 1e3 * total / ticks - sum(per_tick.values())
    return {
        "scenario": scenario,
        "robots": len(controllers),
        "bearing": sc.controller.bearing,
        "radio": getattr(sc.radio, "preset", "kind"),  # (older trees: no presets)
        "pf_kernel": pf_kernel,
        "ticks": ticks,
        "codec": codec,
        "ticks_per_s": round(ticks / wall, 1),
        "cpu_ms_per_tick": round(1e3 * total / ticks, 3),
        **{f"{k}_ms_per_tick": round(v, 3) for k, v in per_tick.items()},
        **{f"world_{k}_ms_per_tick": round(1e3 * v / ticks, 3) for k, v in world_parts.items()},
        "robot_step_us": round(1e3 * per_tick["robots"] / len(controllers), 1),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--scenario", default="office")
    ap.add_argument("--robots", type=int)
    ap.add_argument("--bearing", choices=("pf", "oracle"))
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--codec", action="store_true", help="the msgpack round trip, as before")
    ap.add_argument("--radio", help="a radio preset (e.g. measured-office), as run --radio")
    ap.add_argument("--pf-kernel", choices=("numpy", "numba"), default="numpy")
    args = ap.parse_args()
    fig = run(
        args.scenario,
        args.robots,
        args.bearing,
        args.ticks,
        args.warmup,
        args.codec,
        args.radio,
        args.pf_kernel,
    )
    print(
        f"in-process {fig['scenario']}, {fig['robots']} robots, {fig['bearing']} "
        f"({fig['pf_kernel']}), {fig['radio']}, "
        f"{fig['ticks']} ticks (load {fig['load_average_1min']})"
    )
    print(f"{'ticks/s':<28}{fig['ticks_per_s']:>10.1f}")
    print(f"{'CPU ms / tick':<28}{fig['cpu_ms_per_tick']:>10.3f}")
    for part in ("world", "robots", "codec", "other"):
        print(f"{'  ' + part:<28}{fig[part + '_ms_per_tick']:>10.3f}")
        if part == "world":
            for sub in ("observations", "step", "metrics"):
                print(f"{'    ' + sub:<28}{fig['world_' + sub + '_ms_per_tick']:>10.3f}")
    print(f"{'robot step us (each)':<28}{fig['robot_step_us']:>10.1f}")
    if args.json is not None:
        args.json.write_text(json.dumps(fig, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
