"""Lockstep runs end to end: start-up, ticks per wall second and memory (PSS) against N.

For each robot count N this runs ``python -m relayswarm run --scenario office --robots N``
as a subprocess (N > 36: the open map with a widened spawn, see `scenario_args`), once
over zenoh (one OS process per robot) and once with ``--transport inproc`` (one process),
samples the PSS and the CPU times of the launcher and all its
descendants with psutil while it runs, then reads ``result.json``. "agents CPU ms/tick" is the
CPU the N agent processes use together per tick while the world ticks (all their threads);
"world CPU ms/tick" the world process's (with inproc: the one process doing everything).

For N >= 50 the agents attend to their K = 12 strongest neighbours only
(``controller.bearing_max_neighbours``, 3 x the open scenario's c = 4; off by default in the
scenarios): the robots are still bunched at the spawn in these short runs, so without the cap
every agent estimates ~N - 1 bearings a tick. ``--cap none`` turns it off, ``--cap K`` sets it
for every N. ``--no-spawner`` starts each agent as a fresh interpreter (RELAYSWARM_SPAWNER=0),
as before the pre-loaded spawner. The runs use the source tree this file is in (PYTHONPATH),
so a fresh clone needs no ``pip install -e``. ``--poll-idle`` keeps idle CPUs polling instead of
halting for the whole bench (root; see `_common.cpus_poll_when_idle`).

    python bench/lockstep.py                       # N = 20 50 100, 60 simulated seconds
    python bench/lockstep.py --robots 20 --json /tmp/lockstep.json
    python bench/lockstep.py --robots 100 --cap none --no-spawner   # the old configuration
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import IO

import psutil
from _common import cpus_poll_when_idle

MIB = 1024 * 1024
OFFICE_SPAWN_FITS = 36  # the office map's 16 m^2 spawn holds 36 robots 0.6 m apart
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # for common.scenario, installed or not (a fresh clone)
    sys.path.insert(0, str(ROOT))
OPEN_MAP = ROOT / "relayswarm" / "maps" / "open.geojson"
SCENARIOS = ROOT / "relayswarm" / "scenarios"
CAP_FROM_N = 50  # N at and above which the default run caps the attended neighbours
DEFAULT_CAP = 12


def tree_env(spawner: bool = True) -> dict[str, str]:
    """The environment for a `relayswarm` subprocess: this source tree first on the path."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return os.environ | {"PYTHONPATH": path, "RELAYSWARM_SPAWNER": "1" if spawner else "0"}


def launch(cmd: list[str], log: IO[bytes], spawner: bool) -> subprocess.Popen[bytes]:
    """Start a `relayswarm` command from this tree, its output to `log`."""
    return subprocess.Popen(
        cmd,
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        env=tree_env(spawner),
        cwd=ROOT,
    )


def scenario_args(
    robots: int, out: Path, cap: int | None = None, bearing: str | None = None
) -> tuple[str, list[str]]:
    """The office for N that fit its spawn; above that the open map with a widened spawn.

    The widened map is a temporary copy of the built-in open map whose spawn radius grows
    with sqrt(N) (1 m spacing); nothing in the tree is changed. ``cap``: a temporary copy of
    the scenario with ``controller.bearing_max_neighbours = cap``; ``bearing`` overrides the
    scenario's bearing mode.
    """
    name = "office" if robots <= OFFICE_SPAWN_FITS else "open"
    label = "office" if name == "office" else "open-wide"
    args = ["--scenario", name]
    if cap is not None:
        from common.scenario import load

        path = out / f"{name}_cap{cap}.toml"
        # [controller] is the last table of both built-in scenarios: the key lands in it
        text = (SCENARIOS / f"{name}.toml").read_text()
        path.write_text(text.rstrip("\n") + f"\nbearing_max_neighbours = {cap}\n")
        assert load(str(path)).controller.bearing_max_neighbours == cap
        args = ["--scenario", str(path)]
        label += f" K={cap}"
    if bearing is not None:
        args += ["--bearing", bearing]
        label += f" {bearing}"
    if name == "office":
        return label, args
    geo = json.loads(OPEN_MAP.read_text())
    for feature in geo["features"]:
        if feature["properties"].get("kind") == "spawn":
            feature["properties"]["radius"] = max(3.5, 0.8 * robots**0.5 + 1.5)
    path = out / "open_wide.geojson"
    path.write_text(json.dumps(geo))
    return label, [*args, "--map", str(path)]


def cap_for(robots: int, cap: str) -> int | None:
    """``--cap`` as a number for this N: "auto" = DEFAULT_CAP from CAP_FROM_N robots on."""
    if cap == "auto":
        return DEFAULT_CAP if robots >= CAP_FROM_N else None
    return None if cap == "none" else int(cap)


def _tree(root: psutil.Process) -> list[psutil.Process]:
    """The root process and every live descendant."""
    try:
        return [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def _pss(proc: psutil.Process) -> int | None:
    """Proportional set size in bytes, or None if the process is gone or unreadable."""
    try:
        return proc.memory_full_info().pss
    except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
        return None


def _kill_tree(root: psutil.Process) -> None:
    """SIGKILL the root and its descendants, by pid."""
    procs = _tree(root)
    for proc in reversed(procs):
        try:
            proc.kill()
        except psutil.NoSuchProcess:
            pass
    psutil.wait_procs(procs, timeout=10)


def run_once(
    transport: str,
    robots: int,
    max_time: float,
    timeout: float,
    cap: int | None = None,
    bearing: str | None = None,
    spawner: bool = True,
) -> dict:
    """One run; returns its figures (or an ``error`` entry) and the sampled memory."""
    out = Path(tempfile.mkdtemp(prefix=f"lockstep_{transport}_{robots}_"))
    scenario, scen_args = scenario_args(robots, out, cap, bearing)
    cmd = [
        sys.executable,
        "-m",
        "relayswarm",
        "run",
        *scen_args,
        "--robots",
        str(robots),
        "--max-time",
        str(max_time),
        "--transport",
        transport,
        "--out",
        str(out),
    ]
    log = (out / "launcher.log").open("wb")
    t0 = time.perf_counter()
    popen = launch(cmd, log, spawner)
    root = psutil.Process(popen.pid)
    peak_total = 0
    per_pid: dict[int, list[int]] = {}
    cpu: dict[int, list[tuple[float, float]]] = {}  # pid -> [(seconds since launch, CPU s)]
    error = None
    try:
        while popen.poll() is None:
            if time.perf_counter() - t0 > timeout:
                error = f"timeout after {timeout:.0f} s"
                break
            total = 0
            for proc in _tree(root):
                pss = _pss(proc)
                try:
                    times = proc.cpu_times()
                except psutil.Error:
                    continue
                cpu.setdefault(proc.pid, []).append(
                    (time.perf_counter() - t0, times.user + times.system)
                )
                if pss is not None:
                    total += pss
                    per_pid.setdefault(proc.pid, []).append(pss)
            peak_total = max(peak_total, total)
            time.sleep(0.5)
    except BaseException:
        _kill_tree(root)
        raise
    finally:
        log.close()
    if error is not None:
        _kill_tree(root)
    elif popen.returncode != 0:
        error = f"exit status {popen.returncode} (see {out / 'launcher.log'})"
    elapsed = time.perf_counter() - t0
    fig: dict = {
        "transport": transport,
        "robots": robots,
        "scenario": scenario,
        "elapsed_s": elapsed,
    }
    result_path = out / "result.json"
    if error is None and not result_path.exists():
        error = f"no result.json in {out}"
    if error is not None:
        fig["error"] = error
        return fig
    res = json.loads(result_path.read_text())
    procs = res.get("processes") or []
    agent_pids = {p["pid"] for p in procs if p.get("role") == "agent"}
    agent_medians = [statistics.median(v) for pid, v in per_pid.items() if pid in agent_pids]
    ticking = (res["startup_s"], res["startup_s"] + res["wall_time_s"])
    world_pids = {p["pid"] for p in procs if p.get("role") == "world"} or {popen.pid}
    fig.update(
        agent_cpu_ms_per_tick=_cpu_ms_per_tick(cpu, agent_pids, ticking, res),
        world_cpu_ms_per_tick=_cpu_ms_per_tick(cpu, world_pids, ticking, res),
    )
    fig.update(
        ticks=res["ticks"],
        wall_time_s=res["wall_time_s"],
        startup_s=res["startup_s"],
        ticks_per_s=res["ticks"] / res["wall_time_s"],
        processes=len({p["pid"] for p in procs}),
        sampled_pids=len(per_pid),
        pss_mib=peak_total / MIB,
        agent_pss_mib=statistics.median(agent_medians) / MIB if agent_medians else None,
    )
    return fig


def _cpu_ms_per_tick(
    cpu: dict[int, list[tuple[float, float]]],
    pids: set[int],
    ticking: tuple[float, float],
    res: dict,
) -> float | None:
    """CPU ms per tick of these processes together, from their samples while the world ticked.

    Each process's CPU rate (cores) is taken between its first and last sample inside the
    ticking window (its start-up and exit left out), and the rates are summed, then divided by
    the ticks per second. None for a run too short to have two samples inside the window.
    """
    if not pids:
        return None
    lo, hi = ticking[0] + 0.3, ticking[1] - 0.3
    cores = 0.0
    for pid in pids:
        inside = [(t, c) for t, c in cpu.get(pid, []) if lo <= t <= hi]
        if len(inside) < 2 or inside[-1][0] - inside[0][0] < 0.5:
            return None
        cores += (inside[-1][1] - inside[0][1]) / (inside[-1][0] - inside[0][0])
    return 1e3 * cores / (res["ticks"] / res["wall_time_s"])


def _cell(value: object, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[20, 50, 100])
    parser.add_argument("--max-time", type=float, default=60.0, help="simulated seconds")
    parser.add_argument("--timeout", type=float, default=900.0, help="wall seconds per run")
    parser.add_argument("--transports", nargs="+", default=["zenoh", "inproc"])
    parser.add_argument(
        "--cap",
        default="auto",
        help=f"bearing_max_neighbours: auto (K = {DEFAULT_CAP} from N = {CAP_FROM_N}), none, K",
    )
    parser.add_argument("--bearing", choices=["pf", "oracle"], default=None)
    parser.add_argument("--no-spawner", action="store_true", help="a fresh interpreter per agent")
    parser.add_argument("--poll-idle", action="store_true", help="idle CPUs poll, not halt (root)")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    with cpus_poll_when_idle() if args.poll_idle else contextlib.nullcontext():
        rows, figures = run_all(args)
    report(args, rows, figures)


def run_all(args: argparse.Namespace) -> tuple[list[dict], dict[str, float | str | None]]:
    """Every (N, transport) run of the command line, and the figures for --json."""
    rows = []
    figures: dict[str, float | str | None] = {}
    for robots in args.robots:
        for transport in args.transports:
            print(f"running {transport} N={robots} ...", flush=True)
            fig = run_once(
                transport,
                robots,
                args.max_time,
                args.timeout,
                cap_for(robots, args.cap),
                args.bearing,
                not args.no_spawner,
            )
            rows.append(fig)
            key = f"{transport}_{robots}"
            if "error" in fig:
                print(f"  FAILED: {fig['error']}", flush=True)
                figures[f"{key}_error"] = fig["error"]
                continue
            figures[f"{key}_ticks_per_s"] = round(fig["ticks_per_s"], 2)
            figures[f"{key}_startup_s"] = round(fig["startup_s"], 2)
            figures[f"{key}_pss_mib"] = round(fig["pss_mib"], 1)
            figures[f"{key}_scenario"] = fig["scenario"]
            figures[f"{key}_processes"] = fig["processes"]
            figures[f"{key}_sampled_pids"] = fig["sampled_pids"]
            if fig["agent_pss_mib"] is not None:
                figures[f"{key}_agent_pss_mib"] = round(fig["agent_pss_mib"], 1)
            for part in ("agent", "world"):
                if (ms := fig[f"{part}_cpu_ms_per_tick"]) is not None:
                    figures[f"{key}_{part}_cpu_ms_per_tick"] = round(ms, 2)
        z, i = (
            figures.get(f"zenoh_{robots}_ticks_per_s"),
            figures.get(f"inproc_{robots}_ticks_per_s"),
        )
        if isinstance(z, float) and isinstance(i, float) and z > 0:
            figures[f"inproc_over_zenoh_{robots}"] = round(i / z, 2)
    return rows, figures


def report(
    args: argparse.Namespace, rows: list[dict], figures: dict[str, float | str | None]
) -> None:
    """The table (and the JSON)."""
    spawner = "off (a fresh interpreter per agent)" if args.no_spawner else "on"
    idle = "; idle CPUs poll" if args.poll_idle else ""
    print(
        f"lockstep runs, {args.max_time:g} simulated s (dt = 0.2 s); agent spawner {spawner}{idle}"
    )
    head = (
        f"{'transport':<10}{'scenario':<20}{'N':>5}{'ticks':>7}{'ticks/s':>10}{'start-up s':>12}"
        f"{'procs':>7}{'pids':>6}{'peak PSS MiB':>14}{'agent PSS MiB':>15}"
        f"{'agents CPU ms/tick':>20}{'world CPU ms/tick':>19}"
    )
    print(head)
    for fig in rows:
        if "error" in fig:
            print(
                f"{fig['transport']:<10}{fig['scenario']:<20}{fig['robots']:>5}"
                f"  FAILED: {fig['error']}"
            )
            continue
        print(
            f"{fig['transport']:<10}{fig['scenario']:<20}{fig['robots']:>5}{fig['ticks']:>7}"
            f"{fig['ticks_per_s']:>10.1f}{fig['startup_s']:>12.2f}{fig['processes']:>7}"
            f"{fig['sampled_pids']:>6}{fig['pss_mib']:>14.1f}"
            f"{_cell(fig['agent_pss_mib'], '.1f'):>15}"
            f"{_cell(fig['agent_cpu_ms_per_tick'], '.2f'):>20}"
            f"{_cell(fig['world_cpu_ms_per_tick'], '.2f'):>19}"
        )
    for robots in args.robots:
        ratio = figures.get(f"inproc_over_zenoh_{robots}")
        if ratio is not None:
            print(f"inproc / zenoh ticks per s, N={robots}: {ratio:.2f}")
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
