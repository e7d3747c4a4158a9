"""Integration over real zenoh sessions on explicit loopback endpoints (no multicast)."""

from __future__ import annotations

import ast
import threading
from collections.abc import Iterator
from pathlib import Path

import msgpack
import pytest
import zenoh

from agent.drivers.sim import SimDriver
from agent.runner import run as run_agent
from common import keys
from common import scenario as scen
from common.messages import Command, Observation, encode
from common.zenoh_config import ZenohSettings, free_tcp_port
from relayswarm.inproc import build_episode
from tests.conftest import wait_for
from worldserver.maps import load_map
from worldserver.server import WorldServer


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_tcp_port()}"


def _server(endpoint: str, robots: int, max_time: float, run_id: str) -> WorldServer:
    sc = scen.load("office").with_overrides(robots=robots, max_time_s=max_time, seed=3)
    ep = build_episode(sc, load_map(sc.map), [])
    server = WorldServer(ep, run_id, ZenohSettings(listen=(endpoint,)))
    server.open()
    return server


class Agents:
    """Agent runners in threads, each with its own real zenoh session; stopped after the test."""

    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []

    def start(self, run_id: str, robot_id: int | None) -> None:
        driver = SimDriver(
            ZenohSettings(mode="client", connect=(self.endpoint,), gossip=False), run_id, robot_id
        )
        t = threading.Thread(target=run_agent, args=(driver, self.stop), daemon=True)
        t.start()
        self.threads.append(t)


@pytest.fixture
def agents(endpoint: str) -> Iterator[Agents]:
    a = Agents(endpoint)
    yield a
    a.stop.set()
    for t in a.threads:
        t.join(timeout=10)


def test_lockstep_over_zenoh_with_claims_and_garbage(endpoint: str, agents: Agents) -> None:
    run_id = "itest"
    server = _server(endpoint, robots=3, max_time=5.0, run_id=run_id)
    try:
        agents.start(run_id, 2)
        agents.start(run_id, None)  # claims a free id
        agents.start(run_id, None)
        server.wait_for_robots(3, timeout_s=30)
        assert server.present() == {1, 2, 3}
        with zenoh.open(ZenohSettings(mode="client", connect=(endpoint,)).to_config()) as stranger:
            stranger.put(keys.cmd(run_id, 1), b"\x00garbage")
            stranger.put(
                keys.cmd(run_id, 1), encode(Command(2, 0, 9.0, 0.0))
            )  # spoofs robot 2 on 1's key
            stranger.put(f"relayswarm/{run_id}/robot/abc/cmd", b"x")
            stranger.put(keys.cmd(run_id, 3), msgpack.packb({"v": 99}))
            wait_for(lambda: server._inbox.qsize() >= 3, 10, "the garbage to arrive")
            server.run()
        ep = server.episode
        assert ep.world.tick == round(5.0 / ep.scenario.dt_s)
        assert ep.rejected_messages >= 4
        assert ep.late_commands == 0
        assert set(ep.behaviour_sets) == {1, 2, 3}
    finally:
        server.close()


def test_a_robot_hears_only_its_own_sensor_key(endpoint: str) -> None:
    run_id = "iso"
    server = _server(endpoint, robots=2, max_time=1.0, run_id=run_id)
    driver = SimDriver(ZenohSettings(mode="client", connect=(endpoint,), gossip=False), run_id, 1)
    try:
        thread = threading.Thread(target=server.wait_for_robots, args=(1, 30), daemon=True)
        thread.start()
        driver.open()
        thread.join(30)
        obs = Observation(1, 0.1, (0.0, 0.0, 0.0), (), 2.0, False, {})
        with zenoh.open(ZenohSettings(mode="client", connect=(endpoint,)).to_config()) as other:
            other.put(keys.sensors(run_id, 2), encode(obs))  # robot 2's reading
            other.put(keys.cmd(run_id, 2), encode(Command(2, 0, 0.1, 0.0)))
            other.put(keys.telemetry(run_id, 2), b"x")
            other.put(keys.sensors(run_id, 1), encode(obs))  # robot 1's own, as a marker
            got = driver.read(5.0)
            assert got == obs
            assert driver.read(0.5) is None  # nothing else reached robot 1
    finally:
        driver.close()
        server.close()


def test_agent_code_subscribes_to_its_sensor_key_only() -> None:
    """Every subscription of the agent's world-facing code is on keys.sensors(...) of its robot.

    Hardware drivers (agent/drivers/ros2.py) subscribe to their own robot's ROS topics; the
    simulator driver and the agent core may only ever subscribe to this robot's sensor key (and
    its control key).
    """
    files = [p for p in Path("agent").rglob("*.py") if p.parent.name != "drivers"]
    files.append(Path("agent/drivers/sim.py"))
    calls = []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.Call)
                and getattr(node.func, "attr", "") == "declare_subscriber"
            ):
                calls.append((path, ast.unparse(node.args[0]) if node.args else ""))
    # its own control key (the world's last word to this robot only: failed, or the run's end)
    # and the world's liveliness token (its presence, nothing about any robot): see sim.py
    own = ("keys.sensors(", "keys.control(", "keys.world_alive(")
    assert calls and all(arg.startswith(own) for _, arg in calls), calls
