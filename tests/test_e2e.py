"""End to end: the real CLI, a real world-server process and one real OS process per robot."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import psutil
import pytest

from tests.conftest import (
    CLI,
    interruptible,
    read_result,
    relayswarm,
    run_on_both_transports,
    wait_for,
)

pytestmark = pytest.mark.e2e

RESULT_KEYS = {
    "scenario",
    "map",
    "robots",
    "c",
    "bs2",
    "bearing",
    "seed",
    "transport",
    "ticks",
    "sim_time_s",
    "startup_s",
    "wall_time_s",
    "initial_coverage_m2",
    "coverage_m2",
    "connected_coverage_m2",
    "coverage_fraction",
    "min_degree",
    "mean_degree",
    "connected_to_base_fraction",
    "biconnected",
    "deploy_time_s",
    "distance_travelled_m",
    "robots_final",
    "processes",
    "rejected_messages",
    "failures",
}


def test_six_robots_as_seven_processes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = relayswarm("run", "--robots", "6", "--max-time", "60", "--out", str(out), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    result = read_result(out)
    assert result.keys() >= RESULT_KEYS
    procs = result["processes"]
    assert len({p["pid"] for p in procs}) == 7
    assert sorted(p["robot_id"] for p in procs if p["role"] == "agent") == [1, 2, 3, 4, 5, 6]
    assert [p["role"] for p in procs].count("world") == 1
    assert result["transport"] == "zenoh"
    assert result["ticks"] == round(60 / result["dt_s"])
    assert result["sim_time_s"] == pytest.approx(60.0)
    assert len(result["robots_final"]) == 6
    assert result["coverage_m2"] > result["initial_coverage_m2"] * 0.99
    png = (out / "final.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert "coverage" in r.stdout
    for p in procs:  # nobody outlives the run
        assert (
            not psutil.pid_exists(p["pid"])
            or psutil.Process(p["pid"]).status() == psutil.STATUS_ZOMBIE
        )


def test_lockstep_same_seed_same_result_over_zenoh_and_inproc(tmp_path: Path) -> None:
    common = ["--robots", "5", "--max-time", "40", "--seed", "7"]
    finals = {}
    for transport in ("zenoh", "inproc"):
        out = tmp_path / transport
        r = relayswarm("run", *common, "--transport", transport, "--out", str(out), timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
        result = read_result(out)
        finals[transport] = result["robots_final"]
        assert result["ticks"] == round(40 / result["dt_s"])
    assert finals["zenoh"] == finals["inproc"]
    moved = [r for r in finals["inproc"] if abs(r["x"]) + abs(r["y"]) > 0]
    assert moved  # a real run, not an empty one


def _children(pid: int) -> list[psutil.Process]:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGKILL])
def test_no_orphans_when_the_launcher_is_stopped(
    tmp_path: Path, reaper: list, how: signal.Signals
) -> None:
    out = tmp_path / "run"
    launcher = subprocess.Popen(
        [*CLI, "run", "--robots", "4", "--max-time", "100000", "--out", str(out)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        preexec_fn=interruptible,
    )
    reaper.append(launcher)
    kids = wait_for(
        lambda: (k := _children(launcher.pid)) and len(k) >= 5 and k, 60, "world + 4 agents"
    )
    wait_for(
        lambda: (
            (out / "logs" / "world.log").exists()
            and "waiting" in (out / "logs" / "world.log").read_text()
        ),
        30,
        "the world to come up",
    )
    time.sleep(0.5)  # let the run get under way; the assertions below wait on conditions
    launcher.send_signal(how)
    code = launcher.wait(timeout=30)
    assert code == (130 if how == signal.SIGINT else -9)

    def survivors() -> list[str]:
        out = []
        for k in kids:
            try:
                if k.is_running() and k.status() != psutil.STATUS_ZOMBIE:
                    out.append(" ".join(k.cmdline()[2:6]))
            except psutil.NoSuchProcess:
                pass
        return out

    try:
        wait_for(lambda: not survivors(), 30, "every child process to exit")
    except AssertionError as err:
        raise AssertionError(f"{err}; still running: {survivors()}") from None


def test_realtime_mode_paces_itself_and_robots_act(tmp_path: Path) -> None:
    out = tmp_path / "rt"
    r = relayswarm(
        "run", "--mode", "realtime", "--robots", "3", "--max-time", "4", "--out", str(out)
    )
    assert r.returncode == 0, r.stderr[-3000:]
    result = read_result(out)
    assert result["mode"] == "realtime" and result["sim_time_s"] == pytest.approx(4.0)
    # a realtime world never runs ahead of the wall clock (realtime_factor 1)
    assert result["wall_time_s"] >= 0.9 * result["sim_time_s"]
    assert result["distance_travelled_m"] > 0.1  # the robots acted on their latest readings


def test_anchored_mode_on_a_generated_floor_same_over_zenoh_and_inproc(tmp_path: Path) -> None:
    """The anchored controller (issue 13) as 6 agent processes over zenoh equals inproc, with the
    most central router killed on the way (`--fail central@T`)."""
    floor = tmp_path / "floor.geojson"
    gen = relayswarm("maps", "generate", "--seed", "9", "--style", "rubble", "--out", str(floor))
    assert gen.returncode == 0, gen.stderr
    common = ["--robots", "6", "--max-time", "60", "--seed", "3", "--map", str(floor)]
    common += ["--exploration", "anchored", "--fail", "central@30"]
    results = run_on_both_transports(tmp_path, *common)
    assert results["zenoh"]["robots_final"] == results["inproc"]["robots_final"]
    for key in ("connected_time_fraction", "disconnected_router_seconds", "articulation_routers"):
        assert results["zenoh"][key] == results["inproc"][key], key
    [failure] = results["inproc"]["failures"]
    assert (
        failure["t"] == 30.0 and results["zenoh"]["failures"][0]["robot_id"] == failure["robot_id"]
    )
    assert results["inproc"]["exploration"] == "anchored"
