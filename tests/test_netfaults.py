"""A bad network between the world's host and the agents' host (issue 5).

Two network-namespace hosts on a private bridge (tests/netns.py): `world` runs
`relayswarm world --listen` on its eth0 address, `agents` runs four `relayswarm agent`
processes, each a real OS process with its own zenoh session. The link between them is made
bad without `tc netem` (this kernel has none):

- **loss**: iptables `statistic` drops 10 % of the TCP packets arriving on eth0, at both
  ends (so each direction loses 10 %; INPUT, not OUTPUT, because a packet dropped on the
  sender's own OUTPUT is an error the kernel knows about, not a loss on the wire);
- **delay**: the agents reach the world through tests/netem_proxy.py on the agents host's
  loopback, which holds every chunk 50 +- 20 ms each way without reordering;
- **partition**: every packet arriving on eth0, at both ends, dropped for 3 s, then restored
  (on an otherwise clean link).

A watcher process on the world host (its loopback is never impaired) follows the world-state
stream, so a partition starts at a known simulated time and the test sees whether, and how
long, the world stalled. Each test prints its figures (`pytest -rP` shows them); they are in
docs/reliability.md, "Bad network". The lockstep runs use the scenario's default timeouts
(`lockstep_timeout_s` 5 s, `stale_after_s` 1 s) and must equal the in-process run exactly; the
two ways a stale stop once made them differ are pinned by the unit tests at the end.
"""

from __future__ import annotations

import itertools
import math
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from agent import runner
from agent.driver import Assignment
from common import keys
from common import scenario as scen
from common.messages import Command, Observation, Telemetry, encode
from common.zenoh_config import ZenohSettings, free_tcp_port
from relayswarm.inproc import build_episode
from tests.conftest import kill_tree, read_result, wait_for
from tests.netns import Hosts, Procs, iptables, make_hosts, require_root
from worldserver.maps import load_map
from worldserver.server import WorldServer

ROOT = Path(__file__).resolve().parents[1]
CLIENT_CONF = ROOT / "deploy" / "zenoh-client.json5"
PROXY = ROOT / "tests" / "netem_proxy.py"

ROBOTS, SEED = 4, 5
LOSS = 0.1  # per packet, each direction
DELAY_MS, JITTER_MS = 50.0, 20.0  # each direction, per chunk
PARTITION_S = 3.0
REALTIME_FACTOR = 5.0  # sim seconds per wall second: 60 s of simulated deployment in 12 s
LOCKSTEP_MAX_T = 15.0  # 75 ticks at dt = 0.2 s
# Over the delayed link a command acts 1-20 ticks after its reading (mostly 2-3), and with that
# jitter the four robots leave the entry room later than in process: at t = 40 s a fifth of
# runs were still at their start coverage (gains 0.985-1.245 in 10 runs through the proxy
# alone; 1.001 and 1.000 in CI and on an idle machine with the loss too), while 12 in-process
# seeds gained 1.17-1.30. By t = 60 s those proxy runs gained 1.14-1.37. Replayed in process
# (tests/test_command_jitter.py), the commands' measured lags, fixed or jittered, deploy as in
# process, so what slows this link's start is not traced (docs/reliability.md).
REALTIME_MAX_T = 60.0  # 300 ticks
# The partition holds the bases still from t = 10 to about 25 s, so that run ends at 60 s: the
# in-process run of this seed dips to 0.99 of its start coverage at t = 20 s and levels off at
# 1.21-1.23 from t = 40 s. Ended at 40 s, the swarm was still on that climb, and on a loaded
# machine 2 of 11 runs ended near its start (gains 0.95 in CI, 1.01 under 5 busy loops).
PARTITION_MAX_T = 60.0  # 300 ticks

# Follows `relayswarm/<run>/world/state` from the world's own host: one line per state,
# "<monotonic wall s> <tick> <sim t> x1 y1 x2 y2 ..." (CLOCK_MONOTONIC is shared by every
# process, so the test can line these up with its own partition window).
WATCHER = """
import sys, time, zenoh
from common import keys
from common.messages import WorldState, decode
from common.zenoh_config import ZenohSettings
from pathlib import Path
conf = ZenohSettings(mode="client", connect=(sys.argv[1],), config_file=Path(sys.argv[3]))
with zenoh.open(conf.to_config()) as session:
    sub = session.declare_subscriber(keys.world_state(sys.argv[2]))
    print("watching", flush=True)
    while True:
        state = decode(sub.recv().payload.to_bytes(), WorldState)
        xy = " ".join(f"{r.x:.4f} {r.y:.4f}" for r in sorted(state.robots, key=lambda r: r.id))
        print(f"{time.monotonic():.3f} {state.tick} {state.t:.3f} {xy}", flush=True)
        if state.finished:
            break
"""

State = tuple[float, int, float, tuple[float, ...]]  # wall, tick, sim t, (x1, y1, x2, y2, ...)


# ------------------------------------------------------------------ the two hosts


@dataclass
class Outcome:
    """One run's result.json and what the test saw around it."""

    result: dict[str, Any]
    agents: list[dict[str, int]]  # each agent's closing "agent done" counts
    states: list[State]  # the watcher's lines
    proxy: str = ""  # the proxy's closing stats line, when there was one
    retransmits: dict[str, int] = field(default_factory=dict)  # ns -> TCP segments resent

    @property
    def tick_rate(self) -> float:
        return self.result["ticks"] / self.result["wall_time_s"]

    def longest_stall_s(self) -> float:
        """The longest wall-clock gap between two world states (one per simulated second)."""
        walls = [w for w, *_ in self.states]
        return max((b - a for a, b in itertools.pairwise(walls)), default=0.0)

    def state_at(self, wall: float) -> State:
        """The world as last seen at a wall-clock instant."""
        return [s for s in self.states if s[0] <= wall][-1]

    def moved_m(self, start: float, end: float) -> float:
        """Metres the robots moved, summed, between two wall-clock instants (straight lines)."""
        a, b = self.state_at(start)[3], self.state_at(end)[3]
        return sum(math.dist(a[i : i + 2], b[i : i + 2]) for i in range(0, len(a), 2))


@dataclass
class Net:
    """The `world` and `agents` hosts, the processes on them, and the impairments."""

    hosts: Hosts
    procs: Procs
    tmp: Path
    runs: int = 0

    def ns(self, role: str) -> str:
        return self.hosts.ns[role]

    # ---------------------------------------------------------- impairments

    def add_loss(self, probability: float) -> None:
        """Count, then drop `probability` of, TCP packets arriving on eth0, at both ends."""
        for role in ("world", "agents"):
            iptables(self.ns(role), "-A", "INPUT", "-i", "eth0", "-p", "tcp")  # a counter
            iptables(
                self.ns(role),
                *("-A", "INPUT", "-i", "eth0", "-p", "tcp", "-m", "statistic"),
                *("--mode", "random", "--probability", str(probability), "-j", "DROP"),
            )

    def loss_counters(self) -> dict[str, tuple[int, int]]:
        """role -> (TCP packets that arrived on eth0, of which dropped), from the two rules."""
        out = {}
        for role in ("world", "agents"):
            table = iptables(self.ns(role), "-L", "INPUT", "-v", "-n", "-x")
            pkts = [int(line.split()[0]) for line in table.splitlines()[2:] if line.strip()]
            out[role] = (pkts[0], pkts[1]) if len(pkts) >= 2 else (0, 0)
        return out

    def clear_rules(self) -> None:
        """Remove every rule this test set (each host's INPUT chain is ours alone)."""
        for role in ("world", "agents"):
            iptables(self.ns(role), "-F", "INPUT")

    def partition(self, seconds: float) -> tuple[float, float]:
        """Drop everything between the hosts for `seconds` (a timed window); restore it always."""
        rule = ("INPUT", "-i", "eth0", "-j", "DROP")
        inserted: list[str] = []
        try:
            start = time.monotonic()
            for role in ("world", "agents"):
                iptables(self.ns(role), "-I", *rule[:1], "1", *rule[1:])
                inserted.append(role)
            time.sleep(seconds)  # the partition window itself, not a wait for a condition
        finally:
            for role in inserted:
                iptables(self.ns(role), "-D", *rule)
            end = time.monotonic()
        return start, end

    def retransmits(self) -> dict[str, int]:
        """TCP RetransSegs of each host (its own network namespace's counters)."""
        out = {}
        for role in ("world", "agents"):
            snmp = subprocess.run(
                ["ip", "netns", "exec", self.ns(role), "cat", "/proc/net/snmp"],
                capture_output=True,
                text=True,
                timeout=20,
            ).stdout
            tcp = [line.split() for line in snmp.splitlines() if line.startswith("Tcp:")]
            out[role] = int(tcp[1][tcp[0].index("RetransSegs")]) if len(tcp) == 2 else -1
        return out

    # ---------------------------------------------------------- one run

    def run(
        self,
        *world_args: str,
        delayed: bool = False,
        partition_at: float | None = None,
        timeout_s: float = 90.0,
    ) -> tuple[Outcome, tuple[float, float] | None]:
        """World on `world`, 4 agents on `agents` (through the delay proxy if `delayed`).

        With `partition_at`, the link is cut for PARTITION_S once the world reaches that
        simulated time. Returns the outcome and the partition's wall-clock window.
        """
        self.runs += 1
        label, port = f"nf{self.runs}", 7447 + self.runs
        world_ep = f"tcp/{self.hosts.addr['world']}:{port}"
        out = self.tmp / label
        before = self.retransmits()
        world = self.procs.start(
            self.ns("world"),
            f"{label}-world",
            *("world", "--listen", world_ep, "--run-id", label, "--out", str(out)),
            *("--robots", str(ROBOTS), "--seed", str(SEED), "--wait-timeout", "60"),
            *world_args,
        )
        wait_for(
            lambda: "waiting for" in self.procs.log(f"{label}-world") or world.poll() is not None,
            30,
            "the world to listen",
        )
        assert world.poll() is None, self.procs.all_logs()
        watcher = self.procs.start_argv(
            self.ns("world"),
            f"{label}-watch",
            [sys.executable, "-c", WATCHER, world_ep, label, str(CLIENT_CONF)],
        )
        wait_for(lambda: "watching" in self.procs.log(f"{label}-watch"), 30, "the watcher")
        agent_ep = world_ep
        proxy = None
        if delayed:
            proxy = self.procs.start_argv(
                self.ns("agents"),
                f"{label}-proxy",
                [
                    *(sys.executable, str(PROXY), "--listen", f"127.0.0.1:{port}"),
                    *("--upstream", f"{self.hosts.addr['world']}:{port}", "--seed", "1"),
                    *("--delay-ms", str(DELAY_MS), "--jitter-ms", str(JITTER_MS)),
                ],
            )
            wait_for(lambda: "listening on" in self.procs.log(f"{label}-proxy"), 30, "the proxy")
            agent_ep = f"tcp/127.0.0.1:{port}"
        agents = [
            self.procs.start(
                self.ns("agents"),
                f"{label}-agent-{k}",
                *("agent", "--connect", agent_ep, "--zenoh-config", str(CLIENT_CONF)),
                *("--run-id", label),
            )
            for k in range(1, ROBOTS + 1)
        ]
        window = None
        if partition_at is not None:

            def reached() -> bool:
                seen = _states(self.procs.log(f"{label}-watch"))
                return bool(seen) and seen[-1][2] >= partition_at

            wait_for(reached, 60, f"the world to reach t = {partition_at} s")
            window = self.partition(PARTITION_S)
        try:
            world.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail("the world server did not finish:\n" + self.procs.all_logs())
        assert world.returncode == 0, self.procs.all_logs()
        outcome = Outcome(read_result(out), [], [], retransmits=self.retransmits())
        outcome.retransmits = {r: n - before[r] for r, n in outcome.retransmits.items()}
        for k, a in enumerate(agents, start=1):  # they end with the run and say what they did
            assert a.wait(timeout=30) == 0, self.procs.all_logs()
            outcome.agents.append(_agent_counts(self.procs.log(f"{label}-agent-{k}")))
        try:  # it ends on the world's last state; what it saw before is all we need
            watcher.wait(timeout=10)
        except subprocess.TimeoutExpired:
            kill_tree(watcher)
        outcome.states = _states(self.procs.log(f"{label}-watch"))
        if proxy is not None:
            proxy.terminate()
            proxy.wait(timeout=10)
            outcome.proxy = self.procs.log(f"{label}-proxy").strip().splitlines()[-1]
        return outcome, window


def _states(log: str) -> list[State]:
    rows = [line.split() for line in log.splitlines()]
    return [
        (float(r[0]), int(r[1]), float(r[2]), tuple(map(float, r[3:])))
        for r in rows
        if len(r) >= 3 and r[0] != "watching"
    ]


def _agent_counts(log: str) -> dict[str, int]:
    m = re.search(r"agent done: (\d+) steps, (\d+) repeats, (\d+) stale stops", log)
    assert m, log[-1500:]
    return {"steps": int(m[1]), "repeats": int(m[2]), "stale_stops": int(m[3])}


@pytest.fixture
def net(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Net]:
    """Two hosts; after the test (pass or fail) every process killed, then the hosts removed.

    The hosts' finalizer (namespaces, and with them every veth, the bridge and the iptables
    rules) was registered first, so it runs after the processes are gone.
    """
    require_root(("iptables", "iptables"))
    hosts = make_hosts(request, ("world", "agents"), tag="nf")
    try:  # the kernel may lack the statistic match (xt_statistic) even where iptables runs
        probe = ("INPUT", "-i", "eth0", "-p", "tcp", "-m", "statistic", "--mode", "random")
        iptables(hosts.ns["world"], "-A", *probe, "--probability", "0.1", "-j", "DROP")
        iptables(hosts.ns["world"], "-F", "INPUT")
    except RuntimeError as err:
        pytest.skip(f"iptables cannot drop packets at random here: {err}")
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = Procs(logs)
    n = Net(hosts, procs, tmp_path)
    try:
        yield n
    finally:
        procs.kill_all()
        n.clear_rules()


def _inproc(net: Net, label: str, *args: str) -> subprocess.Popen[bytes]:
    """The single-process reference of the same seed, in this process's own namespace."""
    return net.procs.start(
        None,
        label,
        *("run", "--transport", "inproc", "--robots", str(ROBOTS), "--seed", str(SEED)),
        *("--out", str(net.tmp / label)),
        *args,
    )


def _same_run(net: Net, result: dict[str, Any], ref: subprocess.Popen[bytes], label: str) -> None:
    """Lockstep's promise: the same robots_final and coverage as the in-process run."""
    assert ref.wait(timeout=60) == 0, net.procs.log(label)
    reference = read_result(net.tmp / label)
    assert result["ticks"] == reference["ticks"]
    assert sorted(result["robots_final"], key=lambda r: r["id"]) == sorted(
        reference["robots_final"], key=lambda r: r["id"]
    )
    assert result["coverage_m2"] == reference["coverage_m2"]


def _scenario(tmp: Path, name: str, top: str = "", controller: str = "", robot: str = "") -> Path:
    """The built-in office scenario with extra top-level, [robot] and [controller] lines."""
    office = (ROOT / "relayswarm" / "scenarios" / "office.toml").read_text()
    assert "\n[controller]\n" in office and "\n[robot]\n" in office
    text = top + office.replace("\n[controller]\n", f"\n[controller]\n{controller}", 1)
    text = text.replace("\n[robot]\n", f"\n[robot]\n{robot}", 1)
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


def _realtime(tmp: Path) -> Path:
    """Realtime, REALTIME_FACTOR x faster than the wall clock."""
    return _scenario(tmp, "realtime", f'mode = "realtime"\nrealtime_factor = {REALTIME_FACTOR}\n')


def _realtime_through_stalls(tmp: Path) -> Path:
    """Realtime, and bases that drive on through the lossy link's TCP stalls.

    With the default `robot.command_timeout_s` (1 s) a base stops when a stall holds its
    commands that long. On this link that happens often enough that a 40 s run gained 0.91-1.31
    in coverage (five runs) against 1.10-1.35 without it. This test is about the link, so its
    bases wait 30 s. The base's own stop is tested by the partition test below and by
    test_in_realtime_a_frozen_agents_robot_stops_by_itself.
    """
    return _scenario(
        tmp,
        "realtime_stalls",
        f'mode = "realtime"\nrealtime_factor = {REALTIME_FACTOR}\n',
        robot="command_timeout_s = 30.0\n",
    )


def _start_poses() -> dict[int, tuple[float, float]]:
    sc = scen.load("office").with_overrides(robots=ROBOTS, seed=SEED)
    world = build_episode(sc, load_map(sc.map), []).world
    return {r.id: (r.x, r.y) for r in world.robot_states()}


def _assert_deployed(result: dict[str, Any]) -> float:
    """Coverage clearly above the start and the robots moved; return the coverage gain.

    The in-process run of this seed gains 21-22 % by t = 40-60 s; realtime runs over the lossy,
    delayed link gained 14-37 % by t = 60 s (see REALTIME_MAX_T): 5 % is the bar.
    """
    gain = result["coverage_m2"] / result["initial_coverage_m2"]
    assert gain > 1.05, (result["coverage_series"][-5:], result["distance_travelled_m"])
    start = _start_poses()
    moved = {r["id"]: math.dist((r["x"], r["y"]), start[r["id"]]) for r in result["robots_final"]}
    # the swarm spread out (one robot may stay by the base as the first link: robot 3 of this
    # seed ends 3.4 m from its start in process, 0.6 m in one realtime run)
    assert sum(moved.values()) > 2.5 * ROBOTS, moved
    assert result["distance_travelled_m"] > 4 * ROBOTS
    return gain


def _figures(name: str, **figures: object) -> None:
    print(f"netfaults {name}: " + ", ".join(f"{k}={v}" for k, v in figures.items()))


# ------------------------------------------------------------------ the tests


@pytest.mark.multihost
@pytest.mark.timeout(120)
@pytest.mark.e2e
def test_realtime_over_a_lossy_delayed_link_still_deploys(net: Net) -> None:
    net.add_loss(LOSS)
    outcome, _ = net.run(
        *("--scenario", str(_realtime_through_stalls(net.tmp)), "--max-time", str(REALTIME_MAX_T)),
        delayed=True,
    )
    r = outcome.result
    assert r["mode"] == "realtime" and r["ticks"] == round(REALTIME_MAX_T / r["dt_s"])
    assert (net.tmp / "nf1" / "result.json").is_file()
    gain = _assert_deployed(r)
    # realtime keeps its pace on a bad link: the world never waits for the network
    assert r["wall_time_s"] < 1.5 * REALTIME_MAX_T / REALTIME_FACTOR
    assert outcome.longest_stall_s() < PARTITION_S / 2
    drops = net.loss_counters()
    assert all(dropped > 0 for _, dropped in drops.values()), drops  # the loss was real
    assert "delay_ms_mean=" in outcome.proxy
    _figures(
        "realtime lossy+delayed",
        ticks=r["ticks"],
        wall_time_s=r["wall_time_s"],
        tick_rate=round(outcome.tick_rate, 1),
        initial_coverage_m2=r["initial_coverage_m2"],
        coverage_m2=r["coverage_m2"],
        gain=round(gain, 3),
        distance_m=r["distance_travelled_m"],
        late=r["late_commands"],
        agents=outcome.agents,
        drops=drops,
        retransmits=outcome.retransmits,
        proxy=outcome.proxy,
    )


@pytest.mark.multihost
@pytest.mark.timeout(120)
@pytest.mark.e2e
def test_lockstep_over_a_lossy_delayed_link_equals_inproc(net: Net) -> None:
    run_args = ("--scenario", "office", "--max-time", str(LOCKSTEP_MAX_T))
    ref = _inproc(net, "ref", *run_args)
    clean, _ = net.run(*run_args)
    # late commands first: a tick stepped without a robot's answer is why a run would differ
    assert clean.result["late_commands"] == 0, clean.result["late_commands"]
    _same_run(net, clean.result, ref, "ref")
    net.add_loss(LOSS)
    bad, _ = net.run(*run_args, delayed=True)
    assert bad.result["late_commands"] == 0, bad.result["late_commands"]
    _same_run(net, bad.result, ref, "ref")
    drops = net.loss_counters()
    assert all(dropped > 0 for _, dropped in drops.values()), drops
    _figures(
        "lockstep clean vs lossy+delayed",
        ticks=bad.result["ticks"],
        clean_wall_s=clean.result["wall_time_s"],
        clean_tick_rate=round(clean.tick_rate, 1),
        bad_wall_s=bad.result["wall_time_s"],
        bad_tick_rate=round(bad.tick_rate, 1),
        coverage_m2=bad.result["coverage_m2"],
        late=bad.result["late_commands"],
        repeats=[a["repeats"] for a in bad.agents],
        longest_stall_s=round(bad.longest_stall_s(), 3),
        drops=drops,
        retransmits=bad.retransmits,
        proxy=bad.proxy,
    )


@pytest.mark.multihost
@pytest.mark.timeout(120)
@pytest.mark.e2e
def test_realtime_survives_a_short_partition(net: Net) -> None:
    outcome, window = net.run(
        *("--scenario", str(_realtime(net.tmp)), "--max-time", str(PARTITION_MAX_T)),
        partition_at=10.0,
    )
    assert window is not None
    r = outcome.result
    assert r["ticks"] == round(PARTITION_MAX_T / r["dt_s"]) and r["failures"] == []
    gain = _assert_deployed(r)
    # the world kept ticking through the partition (its own host was never cut off)
    advanced = outcome.state_at(window[1])[2] - outcome.state_at(window[0])[2]
    assert advanced > 0.5 * PARTITION_S * REALTIME_FACTOR, outcome.states
    assert outcome.longest_stall_s() < PARTITION_S / 2
    # cut off from their agents, the bases stop by themselves after robot.command_timeout_s
    # (1 s of wall clock): nobody drives on at its last speed
    still = outcome.moved_m(window[0] + 1.5, window[1])
    assert still == 0.0
    _figures(
        "realtime partition",
        partition_s=round(window[1] - window[0], 2),
        partition_from_t=outcome.state_at(window[0])[2],
        sim_s_during_partition=round(advanced, 1),
        longest_stall_s=round(outcome.longest_stall_s(), 3),
        moved_during_partition_m=round(outcome.moved_m(*window), 2),
        moved_after_the_base_timeout_m=still,
        wall_time_s=r["wall_time_s"],
        initial_coverage_m2=r["initial_coverage_m2"],
        coverage_m2=r["coverage_m2"],
        gain=round(gain, 3),
        late=r["late_commands"],
        agents=outcome.agents,
        retransmits=outcome.retransmits,
    )


@pytest.mark.multihost
@pytest.mark.timeout(120)
@pytest.mark.e2e
def test_lockstep_survives_a_short_partition_and_still_equals_inproc(net: Net) -> None:
    # 300 ticks, cut at tick 10: on a clean link the rest takes ~1 s, far longer than it takes
    # to see tick 10 and cut the link (75 ticks cut at t = 5 s finished first under load)
    run_args = ("--scenario", "office", "--max-time", str(4 * LOCKSTEP_MAX_T))
    ref = _inproc(net, "ref", *run_args)
    outcome, window = net.run(*run_args, partition_at=2.0)
    assert window is not None
    r = outcome.result
    _same_run(net, r, ref, "ref")
    assert r["late_commands"] == 0 and r["failures"] == []
    stall = outcome.longest_stall_s()
    assert stall >= 0.8 * PARTITION_S  # the world waited for its robots ...
    frozen = outcome.moved_m(window[0] + 0.5, window[1])  # (in-flight commands land first)
    assert frozen == 0.0  # ... without moving anyone ...
    assert stall < r["wall_time_s"]  # ... and then went on
    _figures(
        "lockstep partition",
        partition_s=round(window[1] - window[0], 2),
        partition_from_t=outcome.state_at(window[0])[2],
        longest_stall_s=round(stall, 2),
        recovered_after_s=round(stall - (window[1] - window[0]), 2),
        wall_time_s=r["wall_time_s"],
        tick_rate=round(outcome.tick_rate, 1),
        late=r["late_commands"],
        repeats=[a["repeats"] for a in outcome.agents],
        stale_stops=[a["stale_stops"] for a in outcome.agents],
        retransmits=outcome.retransmits,
    )


# ------------------------------------------------------------------ without namespaces


def _echo_server() -> tuple[socket.socket, int]:
    """A loopback echo server on a free port, one connection, in a daemon thread."""
    srv = socket.create_server(("127.0.0.1", 0))
    srv.settimeout(30)

    def serve() -> None:
        with srv, srv.accept()[0] as conn:
            while data := conn.recv(65536):
                conn.sendall(data)

    threading.Thread(target=serve, daemon=True).start()
    return srv, srv.getsockname()[1]


@pytest.mark.timeout(60)
@pytest.mark.e2e
def test_the_delay_proxy_delays_each_way_and_never_reorders(tmp_path: Path) -> None:
    """The proxy the bad-link tests rely on: 30-70 ms each way, the stream intact and in order."""
    _, echo_port = _echo_server()
    port = free_tcp_port()
    procs = Procs(tmp_path)
    n, size = 60, 32
    messages = [f"{k:0{size - 1}d}\n".encode() for k in range(n)]
    try:
        procs.start_argv(
            None,
            "proxy",
            [
                *(sys.executable, str(PROXY), "--listen", f"127.0.0.1:{port}"),
                *("--upstream", f"127.0.0.1:{echo_port}", "--seed", "3"),
            ],
        )
        wait_for(lambda: "listening on" in procs.log("proxy"), 30, "the proxy to listen")
        with socket.create_connection(("127.0.0.1", port), timeout=20) as c:
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            echoed = bytearray()
            arrived: list[float] = []  # when each whole message came back

            def read_back() -> None:
                while len(echoed) < n * size and (data := c.recv(65536)):
                    echoed.extend(data)
                    arrived.extend([time.monotonic()] * (len(echoed) // size - len(arrived)))

            reader = threading.Thread(target=read_back, daemon=True)
            reader.start()
            sent = []
            for m in messages:  # paced writes: separate chunks, free to overtake if they could
                sent.append(time.monotonic())
                c.sendall(m)
                time.sleep(0.003)
            reader.join(20)
        assert bytes(echoed) == b"".join(messages)
        rtt = [g - s for s, g in zip(sent, arrived, strict=True)]
        assert min(rtt) >= 0.059, rtt  # two ways, at least 30 ms each
        assert 0.07 <= sum(rtt) / n <= 0.5, rtt  # 100 ms on average; slack for a busy machine
    finally:
        procs.kill_all()


class _OneReadingDriver:
    """A driver that delivers one observation, then silence: the world on the far side of a
    partition. It records what the runner writes and stops it after the stale stop."""

    def __init__(self, assignment: Assignment, obs: Observation, stop: threading.Event) -> None:
        self.assignment, self.obs, self.stop = assignment, obs, stop
        self.written: list[Command] = []
        self.reads = 0
        self.rejected = 0

    def open(self) -> Assignment:
        return self.assignment

    def read(self, timeout: float) -> Observation | None:
        self.reads += 1
        if self.reads == 1:
            return self.obs
        if self.reads > 2000:  # a bound, so a runner that never goes stale still ends
            self.stop.set()
        time.sleep(timeout)
        return None

    def write(self, command: Command) -> None:
        self.written.append(command)
        if len(self.written) >= 2:
            self.stop.set()

    def publish(self, telemetry: Telemetry) -> None:
        pass

    def close(self) -> None:
        pass


def test_a_stale_stop_does_not_replace_the_command_for_the_same_tick() -> None:
    """What the lockstep runs above saw with the default stale_after_s (1 s), made exact.

    Robot 1 answers tick 0, then hears nothing (the link is down, the world still waits
    for robot 2): its runner commands a stop. Both commands reach the world, in order,
    once the link is back, while the world is still collecting tick 0.
    """
    sc = scen.load("office").with_overrides(
        robots=2, seed=SEED, **{"controller.stale_after_s": 0.05}
    )
    episode = build_episode(sc, load_map(sc.map), [])
    server = WorldServer(episode, "unit", ZenohSettings())
    stop = threading.Event()
    driver = _OneReadingDriver(
        Assignment(1, sc.seed, sc.dt_s, sc.controller), episode.world.observations()[1], stop
    )
    runner.run(driver, stop, poll_s=0.01)
    real, stale = driver.written[:2]
    assert real.tick == 0 and (real.linear, real.angular) != (0.0, 0.0)
    assert (stale.tick, stale.linear, stale.angular) == (0, 0.0, 0.0)  # the stale stop
    for cmd in driver.written:
        server._handle(("cmd", keys.cmd("unit", 1), encode(cmd)), 0)
    assert server._commands[1] == real, "the stale stop replaced tick 0's real command"


class _LateFirstReadingDriver(_OneReadingDriver):
    """Silence longer than stale_after_s before the first observation (the world waiting for
    other robots, or tick 0 held up by a lossy link), then that observation, then silence."""

    def __init__(self, *args: Any, quiet_reads: int) -> None:
        super().__init__(*args)
        self.quiet_reads = quiet_reads

    def read(self, timeout: float) -> Observation | None:
        self.reads += 1
        if self.reads == self.quiet_reads:
            return self.obs
        if self.reads > 2000:
            self.stop.set()
        time.sleep(timeout)
        return None


def test_a_stale_stop_before_the_first_reading_is_never_an_answer_for_tick_0() -> None:
    """The other way the default stale_after_s made a lossy lockstep run differ.

    An agent that hears nothing for stale_after_s before tick 0 (the world still waiting for
    other robots) used to send Command(tick 0, stop): a link that held it back delivered it
    while the world collected tick 0, before the robot's real answer, and the world (first
    command per tick) took the stop. Now a robot that has answered nothing sends no stop.
    """
    sc = scen.load("office").with_overrides(
        robots=2, seed=SEED, **{"controller.stale_after_s": 0.05}
    )
    episode = build_episode(sc, load_map(sc.map), [])
    server = WorldServer(episode, "unit", ZenohSettings())
    stop = threading.Event()
    driver = _LateFirstReadingDriver(
        Assignment(1, sc.seed, sc.dt_s, sc.controller),
        episode.world.observations()[1],
        stop,
        quiet_reads=30,  # 30 polls of 10 ms: six times stale_after_s before the reading
    )
    stats = runner.run(driver, stop, poll_s=0.01)
    real, stale = driver.written[:2]
    assert real.tick == 0 and (real.linear, real.angular) != (0.0, 0.0), driver.written
    assert (stale.tick, stale.linear, stale.angular) == (0, 0.0, 0.0)  # after the answer
    assert stats.stale_stops == 1
    for cmd in driver.written:
        server._handle(("cmd", keys.cmd("unit", 1), encode(cmd)), 0)
    assert server._commands[1] == real
