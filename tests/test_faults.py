"""Faults: robots that die, robots that freeze, a world that goes quiet.

- The most central robot after deployment is SIGKILLed with `--fail K@T0`; the world notices
  through zenoh liveliness, marks it dead and the run goes on (figures printed for
  docs/reliability.md).
- A robot whose process dies on its own (SIGKILLed by the test, no `--fail`) is handled the
  same way.
- A frozen agent (SIGSTOP) never deadlocks lockstep: bounded wait, zero velocity, counted late;
  after SIGCONT it carries on.
- An agent whose observations stop commands a stop within about `stale_after_s` and carries on
  when they return (real zenoh sessions against a small fake world).
"""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from importlib import resources
from pathlib import Path
from typing import Any

import networkx as nx
import psutil
import pytest
import zenoh

from agent.drivers.sim import SimDriver
from agent.runner import RunnerStats
from agent.runner import run as run_agent
from common import keys
from common import scenario as scen
from common.messages import Claim, Command, Observation, WireError, WorldState, decode, encode
from common.zenoh_config import ZenohSettings, free_tcp_port
from relayswarm.inproc import build_episode, run_inproc
from tests.conftest import CLI, read_result, relayswarm, wait_for
from worldserver import metrics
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
        self.session = zenoh.open(ZenohSettings(mode="client", connect=(endpoint,)).to_config())
        self.latest: WorldState | None = None
        self._sub = self.session.declare_subscriber(keys.world_state(run_id), self._on)

    def _on(self, sample: Any) -> None:
        try:
            self.latest = decode(sample.payload.to_bytes(), WorldState)
        except WireError:
            pass

    def t(self) -> float:
        return -1.0 if self.latest is None else self.latest.t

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
    assert 0 <= f["detected_after_s"] <= 15
    assert result["sim_time_s"] == pytest.approx(T_END)  # the run went on to the end
    assert result["ticks"] == round(T_END / result["dt_s"])
    final = {row["id"]: row for row in result["robots_final"]}
    assert final[k]["alive"] is False and final[k]["behaviour_set"] == "dead"
    assert all(final[i]["alive"] for i in final if i != k)
    # K's process is gone: SIGKILLed by the world (the launcher saw it exit with -9)
    assert f"robot {k}'s process exited (status -9)" in r.stderr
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
    assert t_kill <= f["t"] <= t_kill + 15  # noticed within 15 simulated seconds
    assert 0 <= f["detected_after_s"] <= 15
    final = {row["id"]: row for row in result["robots_final"]}
    assert final[k]["alive"] is False
    assert sum(row["alive"] for row in result["robots_final"]) == 4
    assert result["sim_time_s"] == pytest.approx(120.0)
    print(f"\nCRASH robot {k} SIGKILLed at t>={t_kill:.1f} s, recorded dead at t={f['t']} s")


# ------------------------------------------------------------------ lockstep never deadlocks


def scenario_file(tmp_path: Path, **top: float) -> Path:
    """office.toml with top-level overrides (added before its first table)."""
    text = resources.files("relayswarm.scenarios").joinpath("office.toml").read_text()
    head, sep, rest = text.partition("\n[")
    extra = "".join(f"{k} = {v}\n" for k, v in top.items())
    path = tmp_path / "office_fast_timeout.toml"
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
        self._queryable = self.session.declare_queryable(keys.world_claim(run_id), self._claim)
        self._cmds = self.session.declare_subscriber(keys.cmd(run_id, 1), self._on_cmd)
        self._pub = self.session.declare_publisher(keys.sensors(run_id, 1))
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _claim(self, query: Any) -> None:
        claim = Claim(1, self.sc.seed, self.sc.dt_s, self.sc.controller.model_dump(mode="json"))
        query.reply(keys.world_claim(self.run_id), encode(claim))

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
