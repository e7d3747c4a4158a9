"""Where the time goes: py-spy profiles of a real zenoh run (world + one agent), and the world step.

    python bench/profile_run.py run [--robots 20] [--seconds 20] [--agent K] [-- RUN ARGS...]
    python bench/profile_run.py run --robots 100 --lockstep-scenario   # the bunched crowd
    python bench/profile_run.py world-step [--robots 100] [--scenario office]

``run`` starts ``relayswarm run`` over zenoh (default: the office, 20 robots), waits until
every robot process is up and the world has started ticking (its log's "running from" line),
then samples the world process and robot
K's agent process with ``py-spy record --gil`` for ``--seconds`` (only the thread holding
the GIL: the Python work; zenoh's own threads and time spent waiting do not count), stops
the run and prints, for each, the functions with the most samples (self, and inclusive
within the main loop), plus the run's ticks per second. ``world-step`` profiles
bench/world_step.py's timed loop (observations + step) for one case the same way.

Needs py-spy (``pip install -e '.[dev]'``) and the right to ptrace child processes
(root, or ``kernel.yama.ptrace_scope`` = 0). The raw samples go to ``--out`` (collapsed
stacks, one per line, for flamegraph tools).
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
from lockstep import ROOT, cap_for, scenario_args, tree_env

_FRAME = re.compile(r" \((?:.*/)?([^/]+/[^/]+\.py):\d+\)")


def summarise(raw: Path, within: str, top: int) -> tuple[int, list[tuple[float, str]], list]:
    """(samples, top self %, top inclusive %) over the stacks that pass through ``within``."""
    own: collections.Counter[str] = collections.Counter()
    incl: collections.Counter[str] = collections.Counter()
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if within not in stack:
            continue
        n = int(count)
        total += n
        frames = [_FRAME.sub(r" (\1)", f) for f in stack.split(";")]
        frames = frames[next(i for i, f in enumerate(frames) if within in f) :]
        own[frames[-1]] += n
        for f in set(frames[1:]):
            incl[f] += n
    pct = 100.0 / max(total, 1)
    return (
        total,
        [(n * pct, f) for f, n in own.most_common(top)],
        [(n * pct, f) for f, n in incl.most_common(top)],
    )


def print_profile(title: str, raw: Path, within: str, top: int) -> None:
    total, own, incl = summarise(raw, within, top)
    print(f"\n{title}: {total} samples under {within!r}")
    print("  self %   function")
    for p, f in own:
        print(f"  {p:6.1f}   {f}")
    print("  incl %   function (callees included)")
    for p, f in incl:
        print(f"  {p:6.1f}   {f}")


def _spy(pid: int, seconds: float, raw: Path) -> subprocess.Popen[bytes]:
    cmd = ["py-spy", "record", "--pid", str(pid), "--gil", "--format", "raw", "--rate", "100"]
    cmd += ["--duration", str(int(seconds)), "--output", str(raw), "--nonblocking"]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _role(proc: psutil.Process) -> tuple[str, int | None]:
    try:
        cmd = proc.cmdline()
    except psutil.Error:
        return "?", None
    if "world" in cmd:
        return "world", None
    if "agent" in cmd and "--robot-id" in cmd:
        return "agent", int(cmd[cmd.index("--robot-id") + 1])
    return "?", None


def profile_run(args: argparse.Namespace, out: Path) -> None:
    run_dir = out / "run"
    cmd = [sys.executable, "-m", "relayswarm", "run", "--robots", str(args.robots)]
    if args.lockstep_scenario:  # bench/lockstep.py's scenario for this N (and its cap)
        _, scenario = scenario_args(args.robots, out, cap_for(args.robots, "auto"))
        cmd += scenario
    cmd += ["--max-time", "100000", "--out", str(run_dir), *args.run_args]
    launcher = subprocess.Popen(
        cmd,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=(out / "launcher.log").open("wb"),
        env=tree_env(),
        cwd=ROOT,
    )
    try:
        deadline = time.monotonic() + 300
        world = agent = None
        while (
            world is None or agent is None or len(list(run_dir.glob("logs/agent-*"))) < args.robots
        ):
            if time.monotonic() > deadline or launcher.poll() is not None:
                raise SystemExit(f"the run did not come up (see {out}/launcher.log)")
            for proc in psutil.Process(launcher.pid).children(recursive=True):
                role, rid = _role(proc)
                world = proc.pid if role == "world" else world
                agent = proc.pid if role == "agent" and rid == args.agent else agent
            time.sleep(0.5)
        world_log = run_dir / "logs" / "world.log"
        while "running from" not in world_log.read_text(errors="replace"):  # its tick-0 line
            if time.monotonic() > deadline or launcher.poll() is not None:
                raise SystemExit(f"the run did not reach tick 0 (see {world_log})")
            time.sleep(0.5)
        time.sleep(args.warmup)  # past tick 0 and the first ticks
        targets = {"world": world, "agent": agent}
        spies = [_spy(pid, args.seconds, out / f"{name}.txt") for name, pid in targets.items()]
        for spy in spies:
            _, err = spy.communicate(timeout=args.seconds + 120)
            if spy.returncode != 0:
                raise SystemExit(f"py-spy failed: {err.decode(errors='replace')[-500:]}")
    finally:
        if launcher.poll() is None:  # SIGTERM, not SIGINT: a background shell ignores SIGINT
            launcher.send_signal(signal.SIGTERM)  # the launcher stops everything, the world
            try:  # still writes result.json
                launcher.wait(timeout=120)
            except subprocess.TimeoutExpired:
                launcher.kill()  # its children follow (parent-death signal)
                launcher.wait()
    result = json.loads((run_dir / "result.json").read_text())
    print(
        f"run: {args.robots} robots, {result['ticks']} ticks in {result['wall_time_s']:.1f} s "
        f"({result['ticks'] / result['wall_time_s']:.1f} ticks/s), start-up {result['startup_s']} s"
    )
    print_profile("world process", out / "world.txt", "WorldServer.run", args.top)
    agent_title = f"agent process (robot {args.agent})"
    print_profile(agent_title, out / "agent.txt", "run (agent/runner.py", args.top)


def profile_world_step(args: argparse.Namespace, out: Path) -> None:
    raw = out / "world_step.txt"
    bench = [sys.executable, str(ROOT / "bench" / "world_step.py"), "--ticks", str(args.ticks)]
    bench += ["--cases", f"{args.scenario}:{args.robots}"]
    cmd = ["py-spy", "record", "--gil", "--format", "raw", "--rate", "100", "--output", str(raw)]
    subprocess.run([*cmd, "--", *bench], check=True, env=tree_env(), cwd=ROOT)
    title = f"world step, {args.scenario}, {args.robots} robots"
    print_profile(title, raw, "bench.<locals>.one (world_step.py", args.top)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["run", "world-step"])
    ap.add_argument("--robots", type=int, default=None, help="default: 20 (run), 100 (world-step)")
    ap.add_argument("--seconds", type=float, default=20.0, help="run: seconds sampled")
    ap.add_argument("--warmup", type=float, default=3.0, help="run: seconds after tick 0")
    ap.add_argument("--agent", type=int, default=1, help="run: the robot whose process is sampled")
    ap.add_argument(
        "--lockstep-scenario",
        action="store_true",
        help="run: bench/lockstep.py's scenario for N (open-wide above 36, K = 12 from 50)",
    )
    ap.add_argument("--scenario", default="office", help="world-step: office or open")
    ap.add_argument("--ticks", type=int, default=500, help="world-step: timed ticks")
    ap.add_argument("--top", type=int, default=15)
    ap.add_argument("--out", type=Path, default=None, help="where the raw samples go")
    ap.add_argument("run_args", nargs="*", help="run: more `relayswarm run` options, after --")
    args = ap.parse_args()
    if shutil.which("py-spy") is None:
        raise SystemExit("py-spy is not installed: pip install -e '.[dev]' (or pip install py-spy)")
    args.robots = args.robots or (20 if args.what == "run" else 100)
    out = args.out or Path(tempfile.mkdtemp(prefix="profile_"))
    out.mkdir(parents=True, exist_ok=True)
    (profile_run if args.what == "run" else profile_world_step)(args, out)
    print(f"\nraw samples in {out}")


if __name__ == "__main__":
    main()
