"""The cost of watching a run: ticks/s of the default run (office, 20 robots, zenoh) plain,
with ``--record``, with ``--live`` (a Foxglove WebSocket client subscribed to every channel,
reading everything) and with both. Target: at most 10 % fewer ticks/s than plain.

Conditions are interleaved (plain, record, live, both, plain, ...) so that a change of load
on a shared machine hits them alike; the load average is printed next to each run. On a
loaded machine ticks/s swings by tens of per cent from run to run, so the bench also reports
the CPU milliseconds per tick of the whole run (launcher, world, agents: every process
``relayswarm run`` started and reaped, from ``RUSAGE_CHILDREN``): what watching adds to that
is its cost whatever the load (on a saturated machine, throughput drops by that share). The
launcher's own CPU seconds (sampled with psutil until it exits; the recorder and the live
server run in it) are reported on their own too: with neither option the launcher only
follows progress, so its extra CPU is what watching costs. The live client is this process's
thread and is not counted (a real viewer runs elsewhere). It also
checks that every condition ends with the same ``robots_final`` (viewing only reads) and
reports the recording's size, scaled to the full 6,000 s run.

    python bench/viewing.py                         # 1,500 simulated s, 2 rounds
    python bench/viewing.py --max-time 6000 --rounds 1 --json /tmp/viewing.json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from lockstep import launch

from common.zenoh_config import free_tcp_port

CONDITIONS = ("plain", "record", "live", "record+live")
PROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


class LiveClient(threading.Thread):
    """Subscribes to every advertised channel and reads all it is sent, until stopped."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port, self.messages, self.bytes = port, 0, 0
        self.stop = threading.Event()

    def run(self) -> None:
        from websockets.sync.client import connect

        ws = None
        while ws is None and not self.stop.is_set():
            try:
                ws = connect(f"ws://127.0.0.1:{self.port}", subprotocols=PROTOCOLS)
            except OSError:
                time.sleep(0.2)
        if ws is None:
            return
        sub = 0
        with ws:
            while not self.stop.is_set():
                try:
                    frame = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                except Exception:  # the run ended: its server went away
                    return
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg.get("op") == "advertise":
                        subs = []
                        for ch in msg["channels"]:
                            sub += 1
                            subs.append({"id": sub, "channelId": ch["id"]})
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    self.messages += 1
                    self.bytes += len(frame)


def _follow_cpu(proc: subprocess.Popen[bytes], every_s: float = 0.25) -> float:
    """The process's own CPU seconds (all its threads), last sampled before it exits."""
    import psutil

    last = 0.0
    try:
        p = psutil.Process(proc.pid)
        while proc.poll() is None:
            t = p.cpu_times()
            last = t.user + t.system
            time.sleep(every_s)
    except psutil.NoSuchProcess:
        pass
    return last


def run_once(condition: str, max_time: float, out: Path) -> dict[str, object]:
    cmd = [sys.executable, "-m", "relayswarm", "run", "--max-time", str(max_time)]
    cmd += ["--out", str(out)]
    client = None
    if "record" in condition:
        cmd += ["--record"]
    if "live" in condition:
        port = free_tcp_port()
        cmd += ["--live", "--live-port", str(port)]
        client = LiveClient(port)
        client.start()
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with (out.parent / f"{out.name}.log").open("wb") as log:
        proc = launch(cmd, log, spawner=True)
        launcher_cpu = _follow_cpu(proc)
        code = proc.wait()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if client is not None:
        client.stop.set()
        client.join(timeout=5)
    if code != 0:
        raise SystemExit(f"{condition}: relayswarm run exited {code}; see {out}.log")
    result = json.loads((out / "result.json").read_text())
    rec = out / "run.mcap"
    return {
        "condition": condition,
        "ticks_per_s": result["ticks"] / result["wall_time_s"],
        "cpu_ms_per_tick": 1e3 * cpu_s / result["ticks"],
        "cpu_s": cpu_s,
        "launcher_cpu_s": launcher_cpu,
        "wall_time_s": result["wall_time_s"],
        "load_before": round(load, 2),
        "load_after": round(os.getloadavg()[0], 2),
        "mcap_mb": rec.stat().st_size / 1e6 if rec.exists() else None,
        "live_messages": client.messages if client is not None else None,
        "robots_final": result["robots_final"],
        "sim_time_s": result["sim_time_s"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-time", type=float, default=1500.0, help="simulated seconds per run")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds of all conditions")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    base = Path(tempfile.mkdtemp(prefix="bench_viewing_"))
    runs = []
    for k in range(args.rounds):
        for condition in CONDITIONS:
            r = run_once(condition, args.max_time, base / f"{condition}-{k}")
            runs.append(r)
            print(
                f"round {k} {condition:<12} {r['ticks_per_s']:7.1f} ticks/s  "
                f"{r['cpu_ms_per_tick']:6.2f} CPU ms/tick  launcher {r['launcher_cpu_s']:5.1f} s  "
                f"load {r['load_before']:.2f} -> {r['load_after']:.2f}"
                + (f"  mcap {r['mcap_mb']:.1f} MB" if r["mcap_mb"] else "")
                + (f"  live msgs {r['live_messages']}" if r["live_messages"] is not None else ""),
                flush=True,
            )

    def median(condition: str, key: str) -> float:
        return statistics.median(r[key] for r in runs if r["condition"] == condition)

    plain, plain_cpu = median("plain", "ticks_per_s"), median("plain", "cpu_ms_per_tick")
    print(f"\nthe default run for {args.max_time:g} simulated s, {args.rounds} round(s)")
    print(
        f"{'condition':<14}{'ticks/s':>10}{'vs plain':>10}{'CPU ms/tick':>13}{'vs plain':>10}"
        f"{'launcher CPU':>14}{'of run CPU':>12}{'load':>8}"
    )
    figures: dict[str, object] = {"max_time_s": args.max_time, "rounds": args.rounds}
    for condition in CONDITIONS:
        med, cpu = median(condition, "ticks_per_s"), median(condition, "cpu_ms_per_tick")
        load = statistics.mean(r["load_before"] for r in runs if r["condition"] == condition)
        launcher = median(condition, "launcher_cpu_s")
        extra = launcher - median("plain", "launcher_cpu_s")
        share = 100 * extra / median(condition, "cpu_s")
        print(
            f"{condition:<14}{med:>10.1f}{100 * (med / plain - 1):>+9.1f}%{cpu:>13.2f}"
            f"{100 * (cpu / plain_cpu - 1):>+9.1f}%{launcher:>12.1f} s{share:>+11.1f}%{load:>8.2f}"
        )
        figures[f"{condition}_launcher_cpu_s"] = round(launcher, 2)
        figures[f"{condition}_extra_cpu_share"] = round(share / 100, 4)
        figures[f"{condition}_ticks_per_s"] = round(med, 2)
        figures[f"{condition}_cpu_ms_per_tick"] = round(cpu, 3)
    sizes = [r["mcap_mb"] for r in runs if r["mcap_mb"]]
    if sizes:
        per_6000 = max(sizes) * 6000.0 / runs[0]["sim_time_s"]
        print(f"recording: {max(sizes):.1f} MB, about {per_6000:.0f} MB for 6,000 s")
        figures["mcap_mb"] = round(max(sizes), 2)
    same = all(r["robots_final"] == runs[0]["robots_final"] for r in runs)
    print(f"same robots_final in every run: {same}")
    figures["same_robots_final"] = same
    figures["runs"] = [{k: v for k, v in r.items() if k != "robots_final"} for r in runs]
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
