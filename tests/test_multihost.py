"""Multi-host runs: agents that claim their own ids, and a real run across network namespaces.

The claim tests use real zenoh sessions in one process (a router, the world server as its
client, agents as clients: the compose topology on loopback). The `multihost` test builds
four hosts as network namespaces on a private bridge, and runs a router, the world server and
two pairs of agents on them with only the endpoints a compose run uses (`tcp/router:7447`).
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from agent.drivers.sim import ClaimError, SimDriver
from common import keys
from common import scenario as scen
from common.messages import Claim, encode
from common.zenoh_config import ZenohSettings, free_tcp_port
from relayswarm.inproc import build_episode
from tests.conftest import read_result, wait_for
from tests.netns import Hosts, Procs, make_hosts
from worldserver.maps import load_map
from worldserver.server import WorldServer, _Robot

ROOT = Path(__file__).resolve().parents[1]
CLIENT_CONF = ROOT / "deploy" / "zenoh-client.json5"

# ------------------------------------------------------------------ claims over real sessions


@dataclass
class Swarm:
    """A router, a world server (its client) serving claims in a thread, and agent drivers."""

    endpoint: str
    run_id: str = "claims"
    robots: int = 3
    server: WorldServer | None = None
    drivers: list[SimDriver] = field(default_factory=list)

    def start(self) -> None:
        self._router = zenoh.open(ZenohSettings(mode="router", listen=(self.endpoint,)).to_config())
        sc = scen.load("office").with_overrides(robots=self.robots, max_time_s=1.0, seed=3)
        settings = ZenohSettings(mode="client", connect=(self.endpoint,))
        self.server = WorldServer(build_episode(sc, load_map(sc.map), []), self.run_id, settings)
        self.server.open()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:  # the world's own loop before tick 0: claims, then presence
        assert self.server is not None
        while not self._stop.is_set():
            self.server._serve_claims()
            self.server._drain(0.02, None)

    def agent(self, name: str | None, robot_id: int | None = None) -> SimDriver:
        settings = ZenohSettings(mode="client", connect=(self.endpoint,), gossip=False)
        driver = SimDriver(settings, self.run_id, robot_id, claim_timeout_s=20.0)
        driver.name = name
        self.drivers.append(driver)
        driver.open()
        return driver

    def present(self) -> set[int]:
        assert self.server is not None
        return self.server.present()

    def stop(self) -> None:
        for d in self.drivers:
            d.close()
        self._stop.set()
        self._thread.join(10)
        if self.server is not None:
            self.server.close()
        self._router.close()


def test_a_claim_the_world_answers_too_late_is_asked_again() -> None:
    """A query nobody answered in time gets zenoh's own "Timeout" error reply: not a refusal.

    A stand-in world on a real session holds the first claim query unanswered (as a world busy
    starting up does) and answers the second: the agent must ask again and get its id.
    """
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    world = zenoh.open(ZenohSettings(mode="peer", listen=(endpoint,)).to_config())
    held: list[zenoh.Query] = []
    sc = scen.load("office")
    reply = encode(Claim(2, sc.seed, sc.dt_s, sc.controller.model_dump(mode="json")))

    def serve(query: zenoh.Query) -> None:
        if not held:
            held.append(query)  # kept alive, never answered: the agent's get times out
        else:
            query.reply(query.key_expr, reply)

    queryable = world.declare_queryable(keys.world_claim_robot("late", 2), serve)
    driver = SimDriver(
        ZenohSettings(mode="client", connect=(endpoint,)), "late", 2, claim_timeout_s=20.0
    )
    try:
        driver.open()
        assert driver.assignment is not None and driver.assignment.robot_id == 2
        assert len(held) == 1  # the first query was the one left to time out
    finally:
        driver.close()
        queryable.undeclare()
        world.close()


@pytest.fixture
def swarm() -> Iterator[Swarm]:
    s = Swarm(f"tcp/127.0.0.1:{free_tcp_port()}")
    s.start()
    yield s
    s.stop()


def _rid(driver: SimDriver) -> int:
    assert driver.assignment is not None
    return driver.assignment.robot_id


def test_a_restarted_agent_gets_its_old_id_back(swarm: Swarm) -> None:
    alpha, beta = swarm.agent("alpha"), swarm.agent("beta")
    assert (_rid(alpha), _rid(beta)) == (1, 2)
    wait_for(lambda: swarm.present() == {1, 2}, 10, "both tokens")
    alpha.close()  # alpha's process goes away ...
    wait_for(lambda: swarm.present() == {2}, 10, "alpha's token to go")
    gamma = swarm.agent("gamma")  # ... a newcomer takes a fresh id, not alpha's old one ...
    assert _rid(gamma) == 3
    again = swarm.agent("alpha")  # ... and alpha, restarted, gets 1 back
    assert _rid(again) == 1
    wait_for(lambda: swarm.present() == {1, 2, 3}, 10, "three tokens")
    with pytest.raises(ClaimError, match="every robot id of this run is taken"):
        swarm.agent("delta")
    with pytest.raises(ClaimError, match="already claimed"):
        swarm.agent("beta", robot_id=2)  # a duplicate of a live robot is refused


def test_agents_sharing_a_host_name_get_distinct_ids(swarm: Swarm) -> None:
    """Several agents on one machine share its host name: a name never steals a live id."""
    results: list[int] = []
    errors: list[BaseException] = []

    def claim() -> None:
        try:
            results.append(_rid(swarm.agent(None)))  # default name: this host's
        except BaseException as err:
            errors.append(err)

    threads = [threading.Thread(target=claim) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert not errors and sorted(results) == [1, 2, 3]


def test_assign_rules_without_zenoh() -> None:
    """Held ids, the same claim retried, and a token that came and went."""
    sc = scen.load("office").with_overrides(robots=3, seed=1)
    server = WorldServer(build_episode(sc, load_map(sc.map), []), "unit", ZenohSettings())
    now = time.monotonic()
    server.robots[1] = _Robot(now, pid=42, name="h", nonce="n1")  # claimed, no token yet
    assert server._assign(None, "h", "n1") == 1  # the same claim again: its reply was late
    assert server._assign(None, "h", "n2") == 2  # a sibling on host h: 1 is held
    with pytest.raises(ValueError, match="already claimed"):
        server._assign(1, "x", "n3")
    server.robots[1].seen = True  # its token appeared ...
    server.robots[1].present = False  # ... and went: the process died right after joining
    assert server._assign(None, "h", "n4") == 1  # free at once, and h's
    assert server._assign(None, "other", "n5") == 2  # others prefer ids nobody held
    server.robots[1].claimed_at = now - 2 * WorldServer.CLAIM_HOLD_S
    server.robots[1].seen = False  # a claim whose agent never showed up is freed in time
    assert server._assign(None, "h", "n6") == 1


# ------------------------------------------------------------------ network namespaces

HOSTS = ("router", "world", "agents-a", "agents-b")


@pytest.fixture
def hosts(request: pytest.FixtureRequest) -> Hosts:
    """Four namespace hosts on one bridge (tests/netns.py), removed after the test."""
    return make_hosts(request, HOSTS)


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    logs = tmp_path / "logs"
    logs.mkdir()
    p = Procs(logs)
    yield p
    p.kill_all()


RUN = ("--robots", "4", "--max-time", "20", "--seed", "5")


@pytest.mark.multihost
@pytest.mark.timeout(180)
@pytest.mark.e2e
def test_world_router_and_agents_on_four_hosts_match_a_single_host_run(
    hosts: Hosts, procs: Procs, tmp_path: Path
) -> None:
    # The single-host reference runs meanwhile, in this process's own namespace.
    ref_out = tmp_path / "ref"
    ref = procs.start(
        None, "reference", "run", "--transport", "inproc", *RUN, "--out", str(ref_out)
    )
    ep = hosts.endpoint("router")
    listen = f"tcp/{hosts.addr['router']}:7447"
    router = procs.start(hosts.ns["router"], "router", "router", "--listen", listen)
    wait_for(
        lambda: "listening on" in procs.log("router") or router.poll() is not None,
        30,
        "the router to listen",
    )
    assert router.poll() is None, procs.log("router")
    out = tmp_path / "mh"
    client = ("--connect", ep, "--zenoh-config", str(CLIENT_CONF))
    world = procs.start(
        hosts.ns["world"],
        "world",
        "world",
        *client,
        *RUN,
        "--run-id",
        "mh",
        "--wait-timeout",
        "60",
        "--out",
        str(out),
    )
    agents = [
        procs.start(hosts.ns[host], f"agent-{host}-{k}", "agent", *client, "--run-id", "mh")
        for host in ("agents-a", "agents-b")
        for k in range(2)
    ]
    try:
        world.wait(timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail("the world server did not finish:\n" + procs.all_logs())
    assert world.returncode == 0, procs.all_logs()
    for a in agents:  # nobody fell over: each ended with the run, told by the world
        assert a.wait(timeout=30) == 0, procs.all_logs()

    result = read_result(out)
    assert result["transport"] == "zenoh" and result["ticks"] == round(20 / result["dt_s"])
    by_pid = {p["pid"]: p["robot_id"] for p in result["processes"] if p["role"] == "agent"}
    assert set(by_pid) == {a.pid for a in agents}, "every robot is one of our agent processes"
    assert sorted(by_pid.values()) == [1, 2, 3, 4], "each agent claimed its own id"
    assert result["late_commands"] == 0

    assert ref.wait(timeout=120) == 0, procs.log("reference")
    reference = read_result(ref_out)
    assert sorted(result["robots_final"], key=lambda r: r["id"]) == sorted(
        reference["robots_final"], key=lambda r: r["id"]
    )
    assert result["coverage_m2"] == reference["coverage_m2"]

    for host in ("agents-a", "agents-b"):
        for k in range(2):
            assert "ended this robot at t=20.0 s: finished" in procs.log(f"agent-{host}-{k}")


@pytest.mark.e2e
def test_the_namespace_test_is_skipped_with_its_reason_when_not_root() -> None:
    """Without root the netns test reports a skip and why, never a silent pass."""
    code = (
        "import os, sys, pytest; os.geteuid = lambda: 1000; "
        "sys.exit(pytest.main(['-q', '-rs', '-m', 'multihost', '-p', 'no:cacheprovider', "
        "'tests/test_multihost.py']))"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert "1 skipped" in r.stdout and "needs root" in r.stdout, r.stdout[-2000:]
