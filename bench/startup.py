"""Start-up (launch to tick 0, ``result.json``'s ``startup_s``) against N, with and without
the pre-loaded agent spawner.

Each run is ``relayswarm run`` over zenoh for 2 ticks (``--max-time 0.4``) with the same
scenarios as bench/lockstep.py (the office up to 36 robots, the widened open map above);
``--no-spawner`` is ``RELAYSWARM_SPAWNER=0``: every agent a fresh interpreter, as before.
Besides start-up it prints the CPU seconds the agent processes used up to the end of the run
(2 ticks on top of start-up), summed from psutil samples of each pid's last seen cpu_times.

    python bench/startup.py                          # N = 20 50 100, spawner on and off, 3 each
    python bench/startup.py --robots 100 --repeats 1 --json /tmp/startup.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import psutil
from lockstep import launch, scenario_args


def run_once(robots: int, spawner: bool, timeout: float) -> dict[str, float]:
    """One 2-tick run: its start-up and the agents' CPU seconds."""
    out = Path(tempfile.mkdtemp(prefix=f"startup_{robots}_"))
    _, scen = scenario_args(robots, out)
    cmd = [sys.executable, "-m", "relayswarm", "run", *scen, "--robots", str(robots)]
    cmd += ["--max-time", "0.4", "--out", str(out / "run")]
    log = (out / "launcher.log").open("wb")
    popen = launch(cmd, log, spawner)
    root = psutil.Process(popen.pid)
    cpu: dict[int, float] = {}
    t0 = time.monotonic()
    try:
        while popen.poll() is None:
            if time.monotonic() - t0 > timeout:
                raise RuntimeError(f"N={robots}: no result within {timeout:.0f} s ({out})")
            try:
                family = root.children(recursive=True)
            except psutil.NoSuchProcess:
                break
            for proc in family:
                try:
                    times = proc.cpu_times()
                    cpu[proc.pid] = times.user + times.system
                except psutil.Error:
                    pass
            time.sleep(0.25)
    finally:
        if popen.poll() is None:
            for proc in [root, *root.children(recursive=True)]:
                try:
                    proc.kill()
                except psutil.NoSuchProcess:
                    pass
        popen.wait()
        log.close()
    if popen.returncode != 0:
        raise RuntimeError(f"N={robots}: exit status {popen.returncode} (see {out}/launcher.log)")
    result = json.loads((out / "run" / "result.json").read_text())
    agents = {p["pid"] for p in result["processes"] if p["role"] == "agent"}
    return {
        "startup_s": float(result["startup_s"]),
        "agent_cpu_s": sum(v for pid, v in cpu.items() if pid in agents),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[20, 50, 100])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--timeout", type=float, default=600.0, help="wall seconds per run")
    parser.add_argument("--only", choices=["spawner", "no-spawner"], default=None)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    modes = [m for m in ("no-spawner", "spawner") if args.only in (None, m)]
    rows: list[tuple[int, str, list[float], list[float], int]] = []
    figures: dict[str, float] = {}
    for robots in args.robots:
        for mode in modes:
            runs, failed = [], 0
            for k in range(args.repeats):
                print(f"N={robots} {mode} run {k + 1}/{args.repeats} ...", flush=True)
                try:
                    runs.append(run_once(robots, mode == "spawner", args.timeout))
                except RuntimeError as err:  # counted and shown, the other runs go on
                    print(f"  FAILED: {err}", flush=True)
                    failed += 1
            startup = [r["startup_s"] for r in runs]
            cpu = [r["agent_cpu_s"] for r in runs]
            rows.append((robots, mode, startup, cpu, failed))
            key = f"{mode.replace('-', '_')}_{robots}"
            if runs:
                figures[f"{key}_startup_s"] = round(statistics.median(startup), 2)
                figures[f"{key}_agent_cpu_s"] = round(statistics.median(cpu), 2)
            figures[f"{key}_failed_runs"] = failed
    print(f"start-up to tick 0 (median of {args.repeats}; load average {os.getloadavg()[0]:.1f})")
    head = f"{'N':>5}  {'agents':<12}{'start-up s':>12}{'min':>8}{'max':>8}{'agent CPU s':>13}"
    print(head + f"{'failed':>8}")
    for robots, mode, startup, cpu, failed in rows:
        if not startup:
            print(f"{robots:>5}  {mode:<12}{'-':>12}{'-':>8}{'-':>8}{'-':>13}{failed:>8}")
            continue
        print(
            f"{robots:>5}  {mode:<12}{statistics.median(startup):>12.2f}{min(startup):>8.2f}"
            f"{max(startup):>8.2f}{statistics.median(cpu):>13.2f}{failed:>8}"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
