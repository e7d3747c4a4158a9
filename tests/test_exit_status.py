"""One exit-status contract on both transports (DESIGN section 3), and environments that cannot
hurt a command (issue 17).

- Bad input exits 2 with one line naming it, found before any process starts where it can be:
  the robots not fitting the spawn area, an unusable `--out`, a bad map; the same on
  `--transport zenoh` and `--transport inproc` (and `relayswarm world` for `--out`).
- An internal failure exits 1: a disk that takes no more (RLIMIT_FSIZE, so result.json or
  final.png cannot be written), on both transports.
- `RELAYSWARM_PARENT_PID` that does not name the process's parent (inherited by accident) is
  ignored: it used to make any command SIGTERM itself with no message.
  `RELAYSWARM_LAUNCHED_AT` counts only in a process that parent started, and only when sane:
  malformed or inherited it used to crash the world or give a wrong `startup_s`.
- `relayswarm world` without `--out` writes each run to a new folder under ./runs/ (it used to
  overwrite runs/world).
- `--fail` never signals a pid from the wire: a claim's pid (here another live process of
  ours) is only recorded; the world kills the robot in the world and tells its agent.
"""

from __future__ import annotations

import json
import os
import queue
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from common import keys
from common.messages import Control, decode
from common.scenario import load as load_scenario
from common.zenoh_config import ZenohSettings, free_tcp_port
from relayswarm.inproc import build_episode
from tests.conftest import CLI, read_result, relayswarm, wait_for
from worldserver.episode import FailSpec
from worldserver.maps import load_map
from worldserver.server import WorldServer, _Robot

TRANSPORTS = ["zenoh", "inproc"]
pytestmark = pytest.mark.e2e  # every test here starts relayswarm (or a bystander) as a process


def _one_error_line(r: subprocess.CompletedProcess[str], code: int = 2) -> str:
    assert r.returncode == code, r.stderr[-3000:]
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_robots_that_do_not_fit_exit_2_before_any_process_starts(
    tmp_path: Path, transport: str
) -> None:
    out = tmp_path / "out"
    r = relayswarm(
        "run", "--transport", transport, "--scenario", "open", "--robots", "50",
        "--max-time", "1", "--out", str(out),
    )  # fmt: skip
    line = _one_error_line(r)
    assert line.startswith("error: cannot place 50 robots in the spawn area of map 'open'")
    assert not out.exists()  # nothing started, nothing written


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_an_unusable_out_exits_2_with_one_line(tmp_path: Path, transport: str) -> None:
    a_file = tmp_path / "a-file"
    a_file.write_text("not a folder")
    for out in (a_file, a_file / "below"):
        r = relayswarm(
            "run", "--transport", transport, "--robots", "3", "--max-time", "1",
            "--out", str(out),
        )  # fmt: skip
        line = _one_error_line(r)
        assert line.startswith(f"error: --out '{out}'"), line
    assert a_file.read_text() == "not a folder"


def test_world_with_an_unusable_out_exits_2_before_opening_a_session(tmp_path: Path) -> None:
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    port = free_tcp_port()
    r = relayswarm(
        "world", "--listen", f"tcp/127.0.0.1:{port}", "--robots", "2", "--out", str(a_file)
    )
    assert _one_error_line(r).startswith(f"error: --out '{a_file}'")


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_a_bad_map_exits_2_on_both_transports(tmp_path: Path, transport: str) -> None:
    spawn = {
        "type": "Feature",
        "properties": {"kind": "spawn", "radius": 2.0},
        "geometry": {"type": "Point", "coordinates": [0, 0]},
    }
    path = tmp_path / "m.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [spawn]}))
    r = relayswarm(
        "run", "--transport", transport, "--map", str(path), "--out", str(tmp_path / "o")
    )
    assert "base" in _one_error_line(r)
    assert not (tmp_path / "o").exists()


def _full_disk() -> None:
    """preexec_fn: files may grow to 16 KiB (final.png is larger), and writing past it fails
    with EFBIG instead of killing the process (SIGXFSZ ignored, inherited by its children)."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (16 * 1024, 16 * 1024))


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_an_internal_failure_exits_1(tmp_path: Path, transport: str) -> None:
    out = tmp_path / "out"
    r = subprocess.run(
        [*CLI, "run", "--transport", transport, "--robots", "3", "--max-time", "2",
         "--out", str(out)],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
        preexec_fn=_full_disk,
    )  # fmt: skip
    assert r.returncode == 1, r.stderr[-3000:]
    if transport == "inproc":
        assert r.stderr.strip().splitlines()[-1].startswith("internal error: OSError: ")
        assert "File too large" in r.stderr
    else:  # the world hit it; the launcher names the world and quotes its log
        assert "error: the world server exited with status 1" in r.stderr
        assert "File too large" in r.stderr


@pytest.mark.parametrize("value", ["1", "not-a-pid", "0"])
def test_an_inherited_parent_pid_stops_no_command(tmp_path: Path, value: str) -> None:
    """Pid 1 (not our parent), garbage, 0: each used to SIGTERM the command at once."""
    out = tmp_path / "out"
    r = subprocess.run(
        [*CLI, "run", "--robots", "3", "--max-time", "2", "--out", str(out)],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
        env=os.environ | {"RELAYSWARM_PARENT_PID": value},
    )  # fmt: skip
    assert r.returncode == 0, (r.returncode, r.stderr[-3000:])
    assert read_result(out)["ticks"] > 0


@pytest.mark.parametrize("value", ["yesterday", "nan", "1e300", "0"])
def test_an_inherited_or_malformed_launch_time_breaks_no_world(
    tmp_path: Path, reaper: list, value: str
) -> None:
    """`relayswarm world` started by hand with RELAYSWARM_LAUNCHED_AT in its environment:
    the world runs, and startup_s is its own (seconds, not a day or a crash)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = os.environ | {"RELAYSWARM_LAUNCHED_AT": value, "RELAYSWARM_PARENT_PID": str(os.getpid())}
    out = tmp_path / "w"
    log = tmp_path / "world.log"
    with log.open("wb") as fh:
        world = subprocess.Popen(
            [*CLI, "world", "--listen", endpoint, "--run-id", "env", "--robots", "1",
             "--max-time", "2", "--out", str(out)],
            stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT, env=env,
        )  # fmt: skip
    reaper.append(world)
    wait_for(lambda: "waiting for" in log.read_text() or world.poll() is not None, 120, "listen")
    agent = subprocess.Popen(
        [*CLI, "agent", "--connect", endpoint, "--run-id", "env"],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
    )  # fmt: skip
    reaper.append(agent)
    assert world.wait(timeout=120) == 0, log.read_text()[-3000:]
    assert agent.wait(timeout=30) == 0  # it ended with the run
    startup = read_result(out)["startup_s"]
    assert 0 <= startup < 120, startup


def test_each_world_run_gets_its_own_output_folder(tmp_path: Path, reaper: list) -> None:
    for n in range(2):
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        log = tmp_path / f"world-{n}.log"
        with log.open("wb") as fh:
            world = subprocess.Popen(
                [*CLI, "world", "--listen", endpoint, "--run-id", f"fresh{n}", "--robots", "1",
                 "--max-time", "1"],
                cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
            )  # fmt: skip
        reaper.append(world)

        def listening(log: Path = log, world: subprocess.Popen[bytes] = world) -> bool:
            return "waiting for" in log.read_text() or world.poll() is not None

        wait_for(listening, 120, "the world to listen")
        agent = subprocess.Popen(
            [*CLI, "agent", "--connect", endpoint, "--run-id", f"fresh{n}"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        reaper.append(agent)
        assert world.wait(timeout=120) == 0, log.read_text()[-3000:]
        assert agent.wait(timeout=30) == 0
    results = sorted((tmp_path / "runs").glob("*/result.json"))
    assert len(results) == 2, results
    assert all("world-" in r.parent.name for r in results)


def test_fail_never_signals_a_pid_from_the_wire(tmp_path: Path) -> None:
    """A claim said robot 2 is pid P (a live process of ours, here; on another host, anyone):
    `--fail 2@0` kills robot 2 in the world and tells its agent, and P lives on."""
    bystander = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    port = free_tcp_port()
    sc = load_scenario("office").with_overrides(robots=2, seed=1)
    episode = build_episode(sc, load_map(sc.map), [FailSpec(2, 0.0)])
    server = WorldServer(episode, "wire", ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)))
    got: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    server.open()
    listener = zenoh.open(
        ZenohSettings(mode="client", connect=(f"tcp/127.0.0.1:{port}",)).to_config()
    )
    try:
        sub = listener.declare_subscriber(
            keys.control("wire", 2), lambda s: got.put(s.payload.to_bytes())
        )
        wait_for(lambda: server._control_pubs[2].matching_status.matching, 10, "the subscriber")
        server.robots[2] = _Robot(0.0, pid=bystander.pid, present=True, seen=True, host="elsewhere")
        server.robots[1] = _Robot(0.0, pid=0, present=True, seen=True, host="elsewhere")
        server._fail_due()
        control = decode(got.get(timeout=10), Control)
        assert control == Control(2, "failed", 0.0)
        assert not episode.world.alive[2] and episode.world.alive[1]
        assert [f["robot_id"] for f in episode.died] == [2] and episode.died[0]["cause"] == "fail"
        assert bystander.poll() is None  # nobody signalled the pid the claim named
        procs = {p["robot_id"]: p for p in server.processes()}
        assert procs[2]["pid"] == bystander.pid and procs[2]["host"] == "elsewhere"
        sub.undeclare()
    finally:
        listener.close()
        server.close()
        bystander.kill()
        bystander.wait()
