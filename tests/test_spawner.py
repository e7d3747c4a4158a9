"""The pre-loaded agent spawner keeps every guarantee of one fresh process per agent.

- each forked agent is its own OS process and a child of the launcher (adopted), shows the
  agent's command line, and opens its zenoh session only after the fork (the spawner holds no
  socket);
- one agent SIGKILLed by pid is reported with status -9 while the others run on; stopping the
  group stops everyone; an agent's own exit status comes through; the spawner is gone once
  the agents are up, and a spawner that died is a clear error, not a hang;
- a SIGKILLed launcher leaves no agent (nor world, nor spawner) behind; Ctrl-C stops them all;
- ``RELAYSWARM_SPAWNER=0`` still runs one fresh interpreter per agent, with the same result.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import psutil
import pytest
import zenoh

from common.zenoh_config import ZenohSettings, free_tcp_port
from relayswarm.processes import Child, ProcessGroup
from relayswarm.spawner import SpawnerFailed
from tests.conftest import CLI, interruptible, read_result, relayswarm, wait_for


def _gone(proc: psutil.Process) -> bool:
    """Exited (or a zombie); a pid reused by someone else since does not count as ours."""
    try:
        return not proc.is_running() or proc.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _alive(procs: list[psutil.Process]) -> list[str]:
    out = []
    for p in procs:
        if not _gone(p):
            try:
                out.append(f"{p.pid} {' '.join(p.cmdline()[2:4])}")
            except psutil.Error:
                pass
    return out


def _tcp(pid: int) -> list[Any]:
    try:
        return psutil.Process(pid).net_connections(kind="tcp")
    except psutil.NoSuchProcess:
        return []


@pytest.fixture
def endpoint() -> Iterator[str]:
    """A zenoh peer listening on a free port: agents connect and wait there for a claim."""
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = zenoh.open(ZenohSettings(mode="peer", listen=(ep,)).to_config())
    try:
        yield ep
    finally:
        session.close()


@pytest.fixture
def group(tmp_path: Path) -> Iterator[ProcessGroup]:
    g = ProcessGroup(tmp_path / "logs")
    g.start_spawner()
    try:
        yield g
    finally:
        g.stop_all(grace_s=5.0)


def _waiting_agent(rid: int, ep: str) -> tuple[int, list[str]]:
    """An agent that connects and keeps asking a world that never answers for its id."""
    args = ["agent", "--run-id", "t", "--connect", ep, "--robot-id", str(rid)]
    return rid, [*args, "--claim-timeout", "600"]


@pytest.mark.e2e
def test_forked_agents_are_their_own_killable_processes(group: ProcessGroup, endpoint: str) -> None:
    assert group.spawner is not None
    spawner_pid = group.spawner.proc.pid
    kids = group.spawn_agents([_waiting_agent(k, endpoint) for k in (1, 2, 3)])
    pids = [c.pid for c in kids]
    family = [psutil.Process(p) for p in [*pids, spawner_pid]]
    assert len({*pids, spawner_pid, os.getpid()}) == 5
    for rid, child in zip((1, 2, 3), kids, strict=True):
        proc = psutil.Process(child.pid)
        assert proc.ppid() == os.getpid()  # ours, as a Popen child would be
        cmd = wait_for(
            lambda p=proc: (c := p.cmdline()) and "--robot-id" in c and c, 30, "the agent's title"
        )
        assert cmd[cmd.index("--robot-id") + 1] == str(rid) and "agent" in cmd
    port = int(endpoint.rsplit(":", 1)[1])
    wait_for(
        lambda: all(any(c.raddr and c.raddr.port == port for c in _tcp(p)) for p in pids),
        60,
        "every agent's own zenoh session",
    )
    assert _tcp(spawner_pid) == []  # sessions are opened after the fork, never in the spawner

    os.kill(kids[1].pid, signal.SIGKILL)  # as --fail does: one robot, by its pid
    assert wait_for(lambda: kids[1].proc.poll() is not None, 30, "robot 2's exit status")
    assert kids[1].proc.returncode == -signal.SIGKILL
    assert kids[0].proc.poll() is None and kids[2].proc.poll() is None

    spawner = group.spawner.proc
    group.close_spawner()  # the launcher's way: the agents do not need it once started
    assert spawner.returncode == 0 and kids[0].proc.poll() is None

    group.stop_all(grace_s=10.0)
    assert all(c.proc.returncode is not None for c in kids)
    assert _alive(family) == []


@pytest.mark.e2e
def test_an_agents_exit_status_and_log_come_through(group: ProcessGroup) -> None:
    child: Child = group.spawn("agent", 1, ["agent", "--zenoh-mode", "bogus"])
    wait_for(lambda: child.proc.poll() is not None, 60, "the agent to exit")
    assert child.proc.returncode == 2
    assert "--zenoh-mode" in child.log.read_text()


@pytest.mark.e2e
def test_a_dead_spawner_is_a_clear_error(group: ProcessGroup) -> None:
    assert group.spawner is not None
    group.spawner.proc.kill()
    group.spawner.proc.wait(timeout=30)
    with pytest.raises(SpawnerFailed, match="spawner"):
        group.spawn_agents([(1, ["agent", "--zenoh-mode", "bogus"])])
    assert group.children == []


def _family(launcher: subprocess.Popen[bytes]) -> list[psutil.Process]:
    try:
        return psutil.Process(launcher.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def _role(p: psutil.Process) -> str:
    try:
        cmd = p.cmdline()
    except psutil.Error:
        return "?"
    if "relayswarm.spawner" in cmd:
        return "spawner"
    return "agent" if "agent" in cmd else "world" if "world" in cmd else "?"


@pytest.mark.e2e
@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGINT])
def test_nothing_outlives_the_launcher(
    tmp_path: Path, reaper: list[subprocess.Popen[bytes]], how: signal.Signals
) -> None:
    launcher = subprocess.Popen(
        [*CLI, "run", "--robots", "3", "--max-time", "100000", "--out", str(tmp_path / "r")],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: SIGINT to it is a terminal's Ctrl-C
        preexec_fn=interruptible,
    )
    reaper.append(launcher)

    def everyone() -> list[psutil.Process] | None:
        """The world and 3 agents, once every one is the launcher's direct child (as without
        the spawner); while an agent is still being adopted its intermediate is in between."""
        procs = _family(launcher)
        roles = [_role(p) for p in procs]
        if roles.count("agent") != 3 or "world" not in roles:
            return None
        try:
            children = {p.pid for p in psutil.Process(launcher.pid).children()}
            direct = all(p.ppid() == launcher.pid for p in procs if _role(p) == "agent")
        except psutil.Error:
            return None
        return procs if direct and {p.pid for p in procs} == children else None

    procs = wait_for(everyone, 90, "the world and 3 agents, all the launcher's own children")
    agents = [p for p in procs if _role(p) == "agent"]
    wait_for(  # it forked them, has done its work and left
        lambda: "spawner" not in [_role(p) for p in _family(launcher)], 30, "the spawner to leave"
    )
    wait_for(lambda: all(_tcp(a.pid) for a in agents), 60, "the agents' zenoh sessions")
    if how == signal.SIGKILL:
        launcher.send_signal(signal.SIGKILL)
    else:
        os.killpg(launcher.pid, signal.SIGINT)
        assert launcher.wait(timeout=60) == 130
    try:
        wait_for(lambda: not _alive(procs), 30, "every child process to exit")
    except AssertionError as err:
        raise AssertionError(f"{err}; still running: {_alive(procs)}") from None


@pytest.mark.e2e
def test_without_the_spawner_each_agent_is_a_fresh_interpreter(tmp_path: Path) -> None:
    out = tmp_path / "run"
    env = os.environ | {"RELAYSWARM_SPAWNER": "0"}
    r = subprocess.run(
        [*CLI, "run", "--robots", "2", "--max-time", "10", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert not (out / "logs" / "spawner.log").exists()
    procs = read_result(out)["processes"]
    assert sorted(p["role"] for p in procs) == ["agent", "agent", "world"]
    # and the default run, with the spawner, gives the same robots for the same seed
    out2 = tmp_path / "spawned"
    r2 = relayswarm("run", "--robots", "2", "--max-time", "10", "--out", str(out2))
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert (out2 / "logs" / "spawner.log").exists()
    assert read_result(out2)["robots_final"] == read_result(out)["robots_final"]
