"""Faults: robots that die, robots that freeze, a world that goes quiet or dies.

- The most central robot after deployment fails with `--fail K@T0`: the world marks it dead at
  T0, tells its agent to exit (status 3) and the launcher kills its own child too; the run goes
  on (figures printed for docs/reliability.md).
- A robot whose process dies on its own (SIGKILLed by the test, no `--fail`) is handled the
  same way; an agent started again for it (same id, or same name) takes it back and it moves
  on from where it stopped; a `--fail` robot stays dead.
- A frozen agent (SIGSTOP) never deadlocks lockstep: bounded wait, zero velocity, counted late;
  after SIGCONT it carries on.
- An agent whose observations stop commands a stop within about `stale_after_s` and carries on
  when they return (real zenoh sessions against a small fake world).
- A world SIGKILLed mid-run (realtime) is started again from its checkpoint; the same agent
  processes notice, stop, claim their ids again and drive on.
"""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import networkx as nx
import psutil
import pytest
import zenoh

from agent.controller import Controller
from agent.drivers.sim import RECONNECT, SimDriver
from agent.runner import RunnerStats
from agent.runner import run as run_agent
from common import keys
from common import scenario as scen
from common.messages import (
    Claim,
    Command,
    Observation,
    RobotState,
    WireError,
    WorldState,
    decode,
    encode,
)
from common.zenoh_config import ZenohSettings, free_tcp_port
from relayswarm.inproc import build_episode, run_inproc
from tests.conftest import CLI, kill_tree, read_result, relayswarm, wait_for
from worldserver import metrics
from worldserver.episode import Episode, FailSpec
from worldserver.loop import run_ticks
from worldserver.maps import load_map
from worldserver.world import World

# ------------------------------------------------------------------ helpers


def most_central_robot(robots: int, seed: int, t0: float) -> int:
    """The robot with the highest betweenness centrality at sim time t0, in the same lockstep
    run (`--transport inproc`, same code path, so the choice is reproducible for a seed)."""
    sc = scen.load("office").with_overrides(robots=robots, seed=seed, max_time_s=t0)
    ep = build_episode(sc, load_map(sc.map), [])
    run_inproc(ep)
    g = metrics.link_graph(ep.world.link_matrix(), ep.world.alive)
    bc = nx.betweenness_centrality(g)
    return max((n for n in g if n != 0), key=lambda n: (bc[n], -n))


def connectivity_figures(series: list[list[float]], t0: float) -> dict[str, Any]:
    """Connected-to-base fraction just before / just after t0 and at the end; recovery time."""
    before = [s for s in series if s[0] <= t0 + 1e-9][-1]
    after = [s for s in series if s[0] > t0 + 1e-9]
    target = min(before[2], 1.0)
    recovered = next((s for s in after if s[2] >= target - 1e-9), None)
    return {
        "before": before[2],
        "just_after": after[0][2],
        "end": series[-1][2],
        "recovered_at": None if recovered is None else recovered[0],
        "recovery_s": None if recovered is None else round(recovered[0] - t0, 3),
        "min_after": min(s[2] for s in after),
    }


def _children(pid: int) -> list[psutil.Process]:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def _cmdline(p: psutil.Process) -> list[str]:
    try:
        return p.cmdline()
    except (psutil.NoSuchProcess, psutil.ZombieProcess, psutil.AccessDenied):
        return []


def find_agent(launcher_pid: int, robot_id: int) -> psutil.Process | None:
    for p in _children(launcher_pid):
        cmd = _cmdline(p)
        if "agent" in cmd and "--robot-id" in cmd:
            i = cmd.index("--robot-id")
            if i + 1 < len(cmd) and cmd[i + 1] == str(robot_id):
                return p
    return None


def find_world_endpoint(launcher_pid: int) -> str | None:
    for p in _children(launcher_pid):
        cmd = _cmdline(p)
        if "world" in cmd and "--listen" in cmd:
            return cmd[cmd.index("--listen") + 1]
    return None


class StateWatch:
    """A zenoh client of the run's world: the latest world state, for sim time mid-run."""

    def __init__(self, endpoint: str, run_id: str) -> None:
        # re-dial as the agents do, so that it follows a restarted world too
        settings = ZenohSettings(
            mode="client", connect=(endpoint,), extra={"connect/retry": RECONNECT}
        )
        self.session = zenoh.open(settings.to_config())
        self.latest: WorldState | None = None
        self._sub = self.session.declare_subscriber(keys.world_state(run_id), self._on)

    def _on(self, sample: Any) -> None:
        try:
            self.latest = decode(sample.payload.to_bytes(), WorldState)
        except WireError:
            pass

    def t(self) -> float:
        return -1.0 if self.latest is None else self.latest.t

    def robot(self, rid: int) -> RobotState | None:
        state = self.latest
        return None if state is None else next((r for r in state.robots if r.id == rid), None)

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def start_run(tmp_path: Path, reaper: list, *args: str) -> subprocess.Popen[bytes]:
    out_log = (tmp_path / "launcher.out").open("wb")
    err_log = (tmp_path / "launcher.err").open("wb")
    p = subprocess.Popen(
        [*CLI, "run", *args], stdin=subprocess.DEVNULL, stdout=out_log, stderr=err_log
    )
    reaper.append(p)
    return p


def watch_run(launcher: subprocess.Popen[bytes], run_id: str) -> StateWatch:
    endpoint = wait_for(lambda: find_world_endpoint(launcher.pid), 60, "the world process")

    def connect() -> StateWatch | None:
        try:
            return StateWatch(endpoint, run_id)
        except zenoh.ZError:  # the world is not listening yet
            return None

    watch = wait_for(connect, 60, "the world to listen", every=0.2)
    wait_for(lambda: watch.t() >= 0, 120, "the first world state (tick 0 under way)")
    return watch


# ------------------------------------------------------------------ a robot dies

ROBOTS, SEED, T0, T_END = 8, 4, 400.0, 800.0


@pytest.mark.e2e
def test_the_most_central_robot_is_killed_and_the_run_goes_on(tmp_path: Path) -> None:
    k = most_central_robot(ROBOTS, SEED, T0)
    out = tmp_path / "fail"
    common = ["--robots", str(ROBOTS), "--max-time", str(T_END), "--seed", str(SEED)]
    r = relayswarm("run", *common, "--fail", f"{k}@{T0:g}", "--out", str(out), timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    result = read_result(out)
    assert len(result["failures"]) == 1
    f = result["failures"][0]
    assert f["robot_id"] == k and f["t"] == pytest.approx(T0)
    assert f["cause"] == "fail" and f["rejoined_at_s"] is None
    # it answered tick T0 - dt; the world failed it before stepping on from T0
    assert f["last_answered_s"] == pytest.approx(T0 - result["dt_s"])
    assert f["detected_after_s"] == pytest.approx(result["dt_s"])
    assert result["sim_time_s"] == pytest.approx(T_END)  # the run went on to the end
    assert result["ticks"] == round(T_END / result["dt_s"])
    final = {row["id"]: row for row in result["robots_final"]}
    assert final[k]["alive"] is False and final[k]["behaviour_set"] == "dead"
    assert all(final[i]["alive"] for i in final if i != k)
    # K's process is gone: told by the world (status 3), or SIGKILLed by the launcher (-9)
    assert re.search(rf"robot {k}'s process exited \(status (3|-9)\)", r.stderr), r.stderr[-3000:]
    pid = next(p["pid"] for p in result["processes"] if p["robot_id"] == k)
    assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    # the same failure in the in-process transport gives the same run: the kill is handled
    # at the same tick, in the same order, over zenoh
    ref = tmp_path / "inproc"
    r2 = relayswarm(
        "run", *common, "--fail", f"{k}@{T0:g}", "--transport", "inproc", "--out", str(ref)
    )
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert read_result(ref)["robots_final"] == result["robots_final"]
    fig = connectivity_figures(result["coverage_series"], T0)
    cover = {s[0]: s[1] for s in result["coverage_series"]}
    print(
        f"\nFAULT robots={ROBOTS} seed={SEED} killed robot {k} (most central) at t={T0:g} s: "
        f"detected_after_s={f['detected_after_s']}; connected to base before={fig['before']}, "
        f"just after={fig['just_after']}, min after={fig['min_after']}, end={fig['end']}; "
        f"recovered at t={fig['recovered_at']} ({fig['recovery_s']} s after); coverage "
        f"{cover[T0]:.0f} -> {cover[T0 + 1]:.0f} -> {result['coverage_m2']:.0f} m²"
    )
    assert fig["just_after"] <= fig["before"]  # losing a router never adds one to the network


@pytest.mark.e2e
def test_a_robot_that_dies_on_its_own_is_recorded_as_a_failure(
    tmp_path: Path, reaper: list
) -> None:
    k, run_id = 3, "crash"
    out = tmp_path / "crash"
    launcher = start_run(
        tmp_path, reaper, "--robots", "5", "--max-time", "120", "--seed", "2",
        "--run-id", run_id, "--out", str(out),
    )  # fmt: skip
    watch = watch_run(launcher, run_id)
    try:
        wait_for(lambda: watch.t() >= 30, 120, "sim time 30 s")
        agent = find_agent(launcher.pid, k)
        assert agent is not None
        t_kill = watch.t()  # the world is at least this far (states lag a little)
        agent.send_signal(signal.SIGKILL)
        assert launcher.wait(timeout=300) == 0, (tmp_path / "launcher.err").read_text()[-3000:]
    finally:
        watch.close()
    result = read_result(out)
    assert [f["robot_id"] for f in result["failures"]] == [k]
    f = result["failures"][0]
    # noticed within 15 simulated seconds; result.json rounds t, the state stream does not
    assert t_kill - 1e-6 <= f["t"] <= t_kill + 15
    assert f["cause"] == "crash" and f["detected_at_s"] == f["t"]
    # the world notices within the tick it is collecting: at most one tick after its last answer
    assert 0 <= f["detected_after_s"] <= result["dt_s"] + 1e-9
    final = {row["id"]: row for row in result["robots_final"]}
    assert final[k]["alive"] is False
    assert sum(row["alive"] for row in result["robots_final"]) == 4
    assert result["sim_time_s"] == pytest.approx(120.0)
    print(
        f"\nCRASH robot {k} SIGKILLed at t>={t_kill:.1f} s, recorded dead at t={f['t']} s, "
        f"last answered t={f['last_answered_s']} s: detected_after_s={f['detected_after_s']}"
    )


def start_agent(
    tmp_path: Path, reaper: list, name: str, endpoint: str, run_id: str, *args: str
) -> subprocess.Popen[bytes]:
    """`relayswarm agent` as our own OS process (not the launcher's), its output in a log."""
    log = (tmp_path / f"{name}.log").open("wb")
    p = subprocess.Popen(
        [*CLI, "agent", "--run-id", run_id, "--connect", endpoint, *args],
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    reaper.append(p)
    return p


def _crash_and_wait_dead(launcher_pid: int, watch: StateWatch, rid: int) -> RobotState:
    agent = find_agent(launcher_pid, rid)
    assert agent is not None
    agent.send_signal(signal.SIGKILL)
    wait_for(lambda: (r := watch.robot(rid)) is not None and not r.alive, 60, f"{rid} dead")
    dead = watch.robot(rid)
    assert dead is not None
    return dead


def _back_and_moving(watch: StateWatch, rid: int, dead: RobotState) -> float:
    """Wait until the robot is alive again and has moved from where it died; wall seconds."""
    t0 = time.monotonic()
    wait_for(lambda: (r := watch.robot(rid)) is not None and r.alive, 90, f"robot {rid} back")
    back = time.monotonic() - t0

    def moved() -> bool:
        r = watch.robot(rid)
        return r is not None and r.alive and math.hypot(r.x - dead.x, r.y - dead.y) > 0.05

    wait_for(moved, 90, f"robot {rid} to move on from where it stopped")
    return back


@pytest.mark.e2e
def test_an_agent_restarted_after_a_crash_rejoins_and_a_failed_robot_stays_dead(
    tmp_path: Path, reaper: list
) -> None:
    run_id = "rejoin"
    out = tmp_path / "rejoin"
    # long enough in simulated time for two agent restarts at any tick rate of this machine
    launcher = start_run(
        tmp_path, reaper, "--robots", "4", "--max-time", "1500", "--seed", "2",
        "--fail", "2@10", "--run-id", run_id, "--out", str(out),
    )  # fmt: skip
    watch = watch_run(launcher, run_id)
    endpoint = find_world_endpoint(launcher.pid)
    assert endpoint is not None
    try:
        wait_for(lambda: watch.t() >= 20, 120, "sim time 20 s (robot 2 killed at 10 s)")
        # robot 3's process crashes; a new agent claims id 3 explicitly
        dead3 = _crash_and_wait_dead(launcher.pid, watch, 3)
        new3 = start_agent(tmp_path, reaper, "agent-3-again", endpoint, run_id, "--robot-id", "3")
        back3 = _back_and_moving(watch, 3, dead3)
        # robot 4's crashes; a new agent with the same name (this host's) and no id takes it
        dead4 = _crash_and_wait_dead(launcher.pid, watch, 4)
        new4 = start_agent(tmp_path, reaper, "agent-4-again", endpoint, run_id)
        back4 = _back_and_moving(watch, 4, dead4)
        # the --fail robot stays dead: its agent, started again, is refused and exits
        again2 = relayswarm(
            "agent", "--run-id", run_id, "--connect", endpoint, "--robot-id", "2", timeout=120
        )
        assert again2.returncode == 1
        assert "robot 2 was killed by --fail in this run" in again2.stderr
        assert launcher.wait(timeout=900) == 0, (tmp_path / "launcher.err").read_text()[-3000:]
        # they drove to the end, and ended with the run
        assert new3.wait(timeout=30) == 0 and new4.wait(timeout=30) == 0
    finally:
        watch.close()
    result = read_result(out)
    fails = {f["robot_id"]: f for f in result["failures"]}
    assert sorted(fails) == [2, 3, 4] and len(result["failures"]) == 3
    assert fails[2]["cause"] == "fail" and fails[2]["rejoined_at_s"] is None
    for rid, dead in ((3, dead3), (4, dead4)):
        f = fails[rid]
        assert f["cause"] == "crash"
        assert dead.alive is False and f["t"] <= f["rejoined_at_s"] <= result["sim_time_s"]
    final = {row["id"]: row for row in result["robots_final"]}
    assert [final[i]["alive"] for i in (1, 2, 3, 4)] == [True, False, True, True]
    # the new processes drive them: the world took their claims (its log names the pids)
    world_log = (out / "logs" / "world.log").read_text()
    assert f"robot 3 claimed by pid {new3.pid}" in world_log
    assert f"robot 4 claimed by pid {new4.pid}" in world_log
    assert result["sim_time_s"] == pytest.approx(1500.0)
    print(
        f"\nREJOIN robot 3 (by id): dead t={fails[3]['t']} s, rejoined t="
        f"{fails[3]['rejoined_at_s']} s, {back3:.2f} s wall from starting its agent to alive; "
        f"robot 4 (by name): dead t={fails[4]['t']} s, rejoined t={fails[4]['rejoined_at_s']} s,"
        f" {back4:.2f} s wall; robot 2 (--fail) refused"
    )


# ------------------------------------------------------------------ lockstep never deadlocks


def scenario_file(tmp_path: Path, name: str = "office_fast_timeout", **top: float | str) -> Path:
    """office.toml with top-level overrides (added before its first table)."""
    text = resources.files("relayswarm.scenarios").joinpath("office.toml").read_text()
    head, sep, rest = text.partition("\n[")
    extra = "".join(f"{k} = {v}\n" for k, v in top.items())
    path = tmp_path / f"{name}.toml"
    path.write_text(f"{head}\n{extra}{sep}{rest}")
    return path


@pytest.mark.e2e
def test_a_frozen_robot_gets_a_bounded_wait_and_continues(tmp_path: Path, reaper: list) -> None:
    k, run_id = 2, "frozen"
    out = tmp_path / "frozen"
    sc_path = scenario_file(tmp_path, lockstep_timeout_s=0.5)
    assert scen.load(str(sc_path)).lockstep_timeout_s == 0.5
    launcher = start_run(
        tmp_path, reaper, "--scenario", str(sc_path), "--robots", "4", "--max-time", "120",
        "--seed", "3", "--run-id", run_id, "--out", str(out),
    )  # fmt: skip
    watch = watch_run(launcher, run_id)
    agent = None
    try:
        wait_for(lambda: watch.t() >= 20, 120, "sim time 20 s")
        agent = find_agent(launcher.pid, k)
        assert agent is not None
        agent.send_signal(signal.SIGSTOP)  # frozen: its liveliness token stays
        t_stop = watch.t()
        # the world keeps ticking without it: >= 2 simulated seconds = 10 ticks of bounded
        # waits (0.5 s each), well inside zenoh's 10 s lease (a longer freeze would be a death)
        wait_for(lambda: watch.t() >= t_stop + 2.0, 60, "the world to tick on without robot 2")
        t_cont = watch.t()
        agent.send_signal(signal.SIGCONT)
        assert launcher.wait(timeout=300) == 0, (tmp_path / "launcher.err").read_text()[-3000:]
    finally:
        if agent is not None and agent.is_running():
            agent.send_signal(signal.SIGCONT)
        watch.close()
    result = read_result(out)
    assert result["failures"] == []  # frozen is not dead
    # world states come once per simulated second, so t_stop may lag the freeze by up to 1 s
    frozen_ticks = round((t_cont - t_stop - 1.0) / result["dt_s"])
    assert result["late_commands"] >= frozen_ticks >= 5
    assert result["late_commands"] < result["ticks"] // 2  # it answered again after SIGCONT
    final = {row["id"]: row for row in result["robots_final"]}
    assert final[k]["alive"] is True
    assert result["sim_time_s"] == pytest.approx(120.0)
    # its process lived until the launcher stopped it at the end (never reported as exited)
    err = (tmp_path / "launcher.err").read_text()
    assert f"robot {k}'s process exited" not in err
    print(
        f"\nFROZEN robot {k} SIGSTOPped t={t_stop:.0f}-{t_cont:.0f} s (>= {frozen_ticks} "
        f"ticks): late_commands={result['late_commands']} of {result['ticks']} ticks, "
        f"wall {result['wall_time_s']} s"
    )


@pytest.mark.e2e
def test_in_realtime_a_frozen_agents_robot_stops_by_itself(tmp_path: Path, reaper: list) -> None:
    """A base that hears no command for robot.command_timeout_s stops (realtime).

    The agent's own stale stop cannot help here: the agent is the one that went quiet.
    """
    k, run_id, factor = 2, "rtfrozen", 5.0
    out = tmp_path / run_id
    sc_path = scenario_file(tmp_path, "office_rt", mode='"realtime"', realtime_factor=factor)
    sc = scen.load(str(sc_path))
    assert sc.mode == "realtime" and sc.robot.command_timeout_s == 1.0
    launcher = start_run(
        tmp_path, reaper, "--scenario", str(sc_path), "--robots", "4", "--max-time", "1000",
        "--seed", "3", "--run-id", run_id, "--out", str(out),
    )  # fmt: skip
    watch = watch_run(launcher, run_id)  # 1000 sim s = 200 s wall at most: the test ends it sooner
    agent = None

    def after(wall_s: float) -> float:
        """Sim time once wall_s more seconds of the run have passed (states every 1 sim s)."""
        t0 = watch.t()
        return wait_for(lambda: (t := watch.t()) >= t0 + wall_s * factor and t, 60, "sim time")

    def position() -> tuple[float, float, float]:
        r = watch.robot(k)
        assert r is not None
        return (r.x, r.y, r.theta)

    def driving() -> bool:
        """Robot k moved between the last two world states, so it had a non-zero command."""
        before, t0 = position(), watch.t()
        wait_for(lambda: watch.t() > t0, 30, "the next world state")
        return position() != before

    try:
        wait_for(lambda: watch.t() >= 5, 120, "sim time 5 s")
        agent = wait_for(lambda: find_agent(launcher.pid, k), 30, f"robot {k}'s agent")
        wait_for(driving, 120, f"robot {k} driving")
        agent.send_signal(signal.SIGSTOP)
        after(sc.robot.command_timeout_s + 0.5)  # the timeout, a tick, and the state's period
        stopped = position()
        after(1.0)
        assert position() == stopped  # a whole wall second later, not a millimetre further
        agent.send_signal(signal.SIGCONT)
        wait_for(driving, 120, f"robot {k} driving again")
    finally:
        if agent is not None and agent.is_running():
            agent.send_signal(signal.SIGCONT)
        watch.close()
        launcher.send_signal(signal.SIGTERM)  # the launcher stops every child, as on Ctrl-C
    assert launcher.wait(timeout=60) == 130


# ------------------------------------------------------------------ the robot's own safety


class FakeWorld:
    """A zenoh peer that answers claims for robot 1 and feeds it a real World's observations."""

    def __init__(self, endpoint: str, run_id: str, stale_after_s: float) -> None:
        sc = scen.load("office").with_overrides(
            robots=1, seed=5, **{"controller.stale_after_s": stale_after_s}
        )
        self.sc = sc
        self.world = World(sc, load_map(sc.map))
        self.run_id = run_id
        self.endpoint = endpoint
        self.session = zenoh.open(ZenohSettings(listen=(endpoint,)).to_config())
        self.commands: list[tuple[float, Command]] = []
        self._lock = threading.Lock()
        self.publishing = threading.Event()
        self.publishing.set()
        self.idle = threading.Event()
        self._stop = threading.Event()
        self._queryable = self.session.declare_queryable(
            keys.world_claim_robot(run_id, 1), self._claim
        )
        self._cmds = self.session.declare_subscriber(keys.cmd(run_id, 1), self._on_cmd)
        self._pub = self.session.declare_publisher(keys.sensors(run_id, 1))
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _claim(self, query: Any) -> None:
        claim = Claim(1, self.sc.seed, self.sc.dt_s, self.sc.controller.model_dump(mode="json"))
        query.reply(query.key_expr, encode(claim))

    def _on_cmd(self, sample: Any) -> None:
        with self._lock:
            self.commands.append((time.monotonic(), decode(sample.payload.to_bytes(), Command)))

    def cmds(self) -> list[tuple[float, Command]]:
        with self._lock:
            return list(self.commands)

    def answered(self, tick: int) -> Command | None:
        return next((c for _, c in reversed(self.cmds()) if c.tick == tick), None)

    def _loop(self) -> None:
        """Lockstep with robot 1: observation k out, command k back (re-sent if lost)."""
        while not self._stop.is_set():
            if not self.publishing.is_set():
                self.idle.set()
                self._stop.wait(0.02)
                continue
            self.idle.clear()
            tick = self.world.tick
            obs: Observation = self.world.observations()[1]
            self._pub.put(encode(obs))
            self.last_obs_wall = time.monotonic()
            deadline = time.monotonic() + 2.0
            while (cmd := self.answered(tick)) is None and time.monotonic() < deadline:
                self._stop.wait(0.002)
            if cmd is not None:
                self.world.step({1: cmd})

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(10)
        self._cmds.undeclare()
        self._queryable.undeclare()
        self.session.close()


@pytest.fixture
def fake_world() -> Iterator[FakeWorld]:
    w = FakeWorld(f"tcp/127.0.0.1:{free_tcp_port()}", "safety", stale_after_s=0.5)
    yield w
    w.close()


def test_an_agent_without_observations_stops_and_then_carries_on(fake_world: FakeWorld) -> None:
    stale = fake_world.sc.controller.stale_after_s
    settings = ZenohSettings(mode="client", connect=(fake_world.endpoint,), gossip=False)
    driver = SimDriver(settings, "safety", 1, claim_timeout_s=20)
    stop = threading.Event()
    stats: list[RunnerStats] = []
    agent = threading.Thread(target=lambda: stats.append(run_agent(driver, stop)), daemon=True)
    fake_world.start()
    agent.start()
    try:
        wait_for(lambda: fake_world.world.tick >= 20, 30, "20 lockstep ticks")
        fake_world.publishing.clear()  # the world goes quiet
        wait_for(lambda: fake_world.idle.is_set(), 10, "the fake world to stop publishing")
        last_tick = fake_world.world.tick - 1  # the last observation the agent got and answered

        def stale_stop() -> tuple[float, Command] | None:
            # a second command for the last tick, zero velocity: the runner's stop
            for_last = [(t, c) for t, c in fake_world.cmds() if c.tick == last_tick]
            return next(
                ((t, c) for t, c in for_last[1:] if c.linear == 0.0 and c.angular == 0.0), None
            )

        stop_cmd = wait_for(stale_stop, stale + 10, "a zero-velocity command from the agent")
        stopped_after = stop_cmd[0] - fake_world.last_obs_wall
        assert stopped_after >= stale * 0.9  # not before the timeout ...
        fake_world.publishing.set()  # ... readings return
        wait_for(lambda: fake_world.world.tick >= last_tick + 20, 30, "20 more ticks")
    finally:
        stop.set()
        agent.join(10)
    assert stats and stats[0].stale_stops >= 1
    assert stats[0].steps >= last_tick + 20
    print(
        f"\nSTALE stale_after_s={stale}: zero-velocity command {stopped_after:.2f} s after the "
        f"last observation; {stats[0].stale_stops} stale stop(s), {stats[0].steps} steps"
    )


_HOLDS_THE_LOCK = """
import sys, threading, time
from relayswarm.lifecycle import install_signal_handlers
stop = threading.Event()
install_signal_handlers(stop)
with stop._cond:  # what Event.set() and wait() hold for a moment: here for a whole second
    print("holding", flush=True)
    time.sleep(1.0)
stop.wait(30)
print("stopped" if stop.is_set() else "not stopped", flush=True)
"""


@pytest.mark.e2e
def test_a_signal_that_lands_while_the_stop_events_lock_is_held_still_stops() -> None:
    """The handler must not take the Event's lock: a world hung so, SIGTERMed twice in a row.

    Python runs a signal handler between two bytecodes of the main thread, which here holds the
    Event's (non-reentrant) lock; a handler calling ``stop.set()`` would wait for it forever.
    """
    child = subprocess.Popen(
        [sys.executable, "-c", _HOLDS_THE_LOCK],
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "holding"
        child.send_signal(signal.SIGTERM)
        child.send_signal(signal.SIGINT)
        out, _ = child.communicate(timeout=20)
        assert out.strip() == "stopped" and child.returncode == 0
    finally:
        kill_tree(child)


# ------------------------------------------------------------------ deaths, rejoins, checkpoints


def _office_episode(robots: int, seed: int, max_time: float, fails: list[FailSpec]) -> Episode:
    sc = scen.load("office").with_overrides(robots=robots, seed=seed, max_time_s=max_time)
    return build_episode(sc, load_map(sc.map), fails)


def test_deaths_record_the_last_answer_and_only_crashed_robots_rejoin() -> None:
    ep = _office_episode(3, 1, 60.0, [])
    for _ in range(50):  # t = 10 s
        ep.world.step({})
    ep.robot_died(1, scheduled_t=10.0, last_answered_t=9.8)  # --fail 1@10
    ep.robot_died(2, last_answered_t=7.0)  # a crash noticed 3 s after its last answer
    assert ep.died == [
        {"robot_id": 1, "t": 10.0, "detected_after_s": 0.2, "cause": "fail",
         "last_answered_s": 9.8, "detected_at_s": 10.0, "rejoined_at_s": None},
        {"robot_id": 2, "t": 10.0, "detected_after_s": 3.0, "cause": "crash",
         "last_answered_s": 7.0, "detected_at_s": 10.0, "rejoined_at_s": None},
    ]  # fmt: skip
    assert not ep.can_rejoin(1) and ep.can_rejoin(2) and not ep.can_rejoin(3)
    with pytest.raises(ValueError, match="--fail"):
        ep.robot_rejoined(1)
    where = ep.world.positions[2].copy()
    ep.world.step({})
    ep.robot_rejoined(2)
    assert ep.world.alive[2] and (ep.world.positions[2] == where).all()  # where it stopped
    assert ep.died[1]["rejoined_at_s"] == 10.2 and not ep.can_rejoin(2)
    ep.robot_died(2)  # a second crash is a second entry
    assert [d["robot_id"] for d in ep.died] == [1, 2, 2] and ep.can_rejoin(2)
    ep.robot_died(2, scheduled_t=10.4)  # its --fail came while it was down: no rejoin now
    assert len(ep.died) == 3 and not ep.can_rejoin(2)


def test_reconnection_is_timed_from_after_the_death() -> None:
    """Router 1 is the only link of router 2: killed at 10 s, router 2 is cut off for good.

    The sample of second 10 was taken before the kill (fully connected); it must not count.
    """
    sc = scen.load("open").with_overrides(robots=3, seed=1, max_time_s=30.0)
    ep = build_episode(sc, load_map(sc.map), [FailSpec(1, 10.0)])
    base = ep.world.positions[0]
    for k, dx in ((1, 70.0), (2, 140.0), (3, 10.0)):  # the open scenario's range: 100 m
        ep.world.place(k, (float(base[0]) + dx, float(base[1])))

    def failures_due() -> None:
        for f in ep.due_failures():
            ep.robot_died(f.robot_id, f.t)

    run_ticks(ep, lambda observations: {}, failures_due)  # nobody moves
    (death,) = ep.result()["failures"]
    assert death["robot_id"] == 1 and death["t"] == 10.0
    assert death["reconnected_after_s"] is None  # router 2 never is again
    # and a death that cuts nobody off is repaired at once
    ep = build_episode(sc, load_map(sc.map), [FailSpec(3, 10.0)])
    for k, dx in ((1, 70.0), (2, 140.0), (3, 10.0)):
        ep.world.place(k, (float(base[0]) + dx, float(base[1])))
    run_ticks(ep, lambda observations: {}, failures_due)
    assert ep.result()["failures"][0]["reconnected_after_s"] == 0.0


def _step_inproc(ep: Episode, controllers: dict[int, Controller], t_end: float) -> None:
    """The product's tick loop as run_inproc drives it, with the controllers kept outside
    (they survive a checkpoint), until t_end."""

    def failures_due() -> None:
        for f in ep.due_failures():
            controllers.pop(f.robot_id, None)
            ep.robot_died(f.robot_id, f.t)

    def exchange(observations: Mapping[int, Observation]) -> dict[int, Command]:
        return {
            rid: controllers[rid].step(decode(encode(obs), Observation))
            for rid, obs in observations.items()
        }

    run_ticks(ep, exchange, failures_due, stop_requested=lambda: ep.world.t >= t_end - 1e-9)


def test_a_checkpointed_episode_continues_exactly() -> None:
    """snapshot -> JSON -> a new episode -> restore: the same run as one never interrupted."""
    fails = [FailSpec(2, 30.0)]

    def controllers(ep: Episode) -> dict[int, Controller]:
        sc = ep.scenario
        return {r: Controller(sc.controller, r, sc.seed, sc.dt_s) for r in ep.world.robot_ids}

    whole = _office_episode(4, 6, 40.0, fails)
    _step_inproc(whole, controllers(whole), 40.0)
    first = _office_episode(4, 6, 40.0, fails)
    ctl = controllers(first)
    _step_inproc(first, ctl, 20.0)
    saved = json.loads(json.dumps(first.snapshot()))
    second = _office_episode(4, 6, 40.0, [])  # the pending --fail comes from the checkpoint
    second.restore(saved)
    _step_inproc(second, ctl, 40.0)
    a, b = whole.result(), second.result()
    assert b.pop("resumed") == [{"tick": 100, "t": 20.0}] and a.pop("resumed") == []
    assert a == b
    assert [f["robot_id"] for f in b["failures"]] == [2]


# ------------------------------------------------------------------ the world restarts


def _log_has(path: Path, text: str) -> bool:
    return path.exists() and text in path.read_text(errors="replace")


@pytest.mark.e2e
def test_a_killed_world_resumes_from_its_checkpoint_and_the_same_agents_drive_on(
    tmp_path: Path, reaper: list
) -> None:
    run_id, robots, t_end = "restart", 3, 40.0
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "world"
    sc_path = scenario_file(tmp_path, "office_rt2", realtime_factor=2.0)
    world_log = tmp_path / "world-1.log"

    def start_world(log: Path, *args: str) -> subprocess.Popen[bytes]:
        p = subprocess.Popen(
            [*CLI, "world", *args, "--listen", endpoint, "--wait-timeout", "60"],
            stdin=subprocess.DEVNULL,
            stdout=log.open("wb"),
            stderr=subprocess.STDOUT,
        )
        reaper.append(p)
        return p

    world = start_world(
        world_log, "--scenario", str(sc_path), "--mode", "realtime", "--robots", str(robots),
        "--seed", "3", "--max-time", str(t_end), "--run-id", run_id, "--out", str(out),
        "--checkpoint-every", "2",
    )  # fmt: skip
    wait_for(lambda: _log_has(world_log, "waiting for"), 60, "the first world to listen")
    agents = {
        k: start_agent(tmp_path, reaper, f"agent-{k}", endpoint, run_id, "--robot-id", str(k))
        for k in range(1, robots + 1)
    }
    watch = StateWatch(endpoint, run_id)
    try:
        wait_for(lambda: watch.t() >= 10, 120, "sim time 10 s in the first world")
        kill_tree(world)  # SIGKILL: no goodbye, no result.json
        killed_at, t_killed = time.monotonic(), watch.t()
        watch.latest = None  # from now on, only the new world's states
        checkpoint = json.loads((out / "checkpoint.json").read_text())
        ck_world = checkpoint["state"]["episode"]["world"]
        t_ck = ck_world["tick"] * checkpoint["scenario"]["dt_s"]
        # every 2 simulated s but at most once a wall second: at 2x real time <= 4 s old
        assert t_killed - 4.5 <= t_ck <= t_killed + 1.0
        assert not (out / "result.json").exists()
        noticed = {}
        for k in agents:
            log = tmp_path / f"agent-{k}.log"
            wait_for(lambda log=log: _log_has(log, "the world went away"), 30, f"agent {k}")
            noticed[k] = time.monotonic() - killed_at
        assert all(a.poll() is None for a in agents.values())
        world2_log = tmp_path / "world-2.log"
        restarted_at = time.monotonic()
        world2 = start_world(world2_log, "--resume", str(out))
        wait_for(lambda: watch.t() > t_ck, 120, "the resumed world to tick")
        resumed_after = time.monotonic() - restarted_at
        for k in agents:
            log = tmp_path / f"agent-{k}.log"
            wait_for(lambda log=log: _log_has(log, "claimed again"), 30, f"agent {k}'s claim")
        reclaimed_after = time.monotonic() - restarted_at
        assert world2.wait(timeout=300) == 0, world2_log.read_text()[-3000:]
    finally:
        watch.close()
    for a in agents.values():  # never restarted: the same processes end with the run
        assert a.wait(timeout=30) == 0
    result = read_result(out)
    assert result["resumed"] == [{"tick": ck_world["tick"], "t": pytest.approx(t_ck)}]
    assert result["sim_time_s"] == pytest.approx(t_end) and result["failures"] == []
    pids = {p["robot_id"]: p["pid"] for p in result["processes"] if p["role"] == "agent"}
    assert pids == {k: a.pid for k, a in agents.items()}  # the same processes claimed again
    final = {row["id"]: row for row in result["robots_final"]}
    moved = {
        k: math.hypot(final[k]["x"] - ck_world["positions"][k][0],
                      final[k]["y"] - ck_world["positions"][k][1])
        for k in agents
    }  # fmt: skip
    assert all(final[k]["alive"] for k in agents)
    assert sum(d > 0.05 for d in moved.values()) >= 2, moved  # they drove in the new world
    assert not (out / "checkpoint.json").exists()  # finished: nothing left to resume
    for k in agents:
        done = (tmp_path / f"agent-{k}.log").read_text()
        # the world went once (killed) and came back; the finished one ended them first
        assert "1 world losses, 1 claims again" in done
        assert "ended this robot at" in done and ": finished" in done
        # (a stale stop during the outage needs it to outlast stale_after_s, 1 s: a fast
        # restart need not; the stop itself is tested by
        # test_an_agent_without_observations_stops_and_then_carries_on)
    print(
        f"\nRESTART world SIGKILLed at t={t_killed:.1f} s, checkpoint t={t_ck:.1f} s; agents "
        f"noticed after {max(noticed.values()):.2f} s; new world ticking {resumed_after:.2f} s "
        f"after its start, all ids claimed again after {reclaimed_after:.2f} s; moved since "
        f"the checkpoint {', '.join(f'{d:.2f}' for d in moved.values())} m"
    )
