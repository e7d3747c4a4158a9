"""Secure mode: mutual TLS and zenoh access control, over a real router process on loopback.

Every test talks to `python -m relayswarm.secure` (the launcher's router) through real zenoh
sessions. "Never arrives" is shown without sleeps: after the forbidden attempts the same
sender (or a causally later one) sends a legitimate marker on the same link, and zenoh keeps
one link's messages in order, so once the marker is in, anything that was going to leak has.
The control test runs the same attack with mutual TLS but no ACL and sees it succeed, so the
blocking is the ACL's doing. The router logs every ACL decision (RUST_LOG=trace here), and its
own count of denied messages must equal the attempts.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import stat
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import psutil
import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID

from agent.driver import Assignment
from agent.drivers.sim import SimDriver
from common import keys
from common import scenario as scen
from common.zenoh_config import ZenohSettings, free_tcp_port
from relayswarm import certs, secure
from relayswarm.inproc import build_episode
from tests.conftest import CLI, read_result, relayswarm, wait_for
from worldserver.maps import load_map
from worldserver.server import WorldServer

pytestmark = pytest.mark.security

RUN = "sec"
ROBOTS = 4
N = 20  # forbidden attempts of each kind
TRACE = {"RUST_LOG": "warn,zenoh::net::routing::interceptor::access_control=trace"}


# ---------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The run's certificates, plus an intruder (right CA, unknown CN) and a rogue CA."""
    good = tmp_path_factory.mktemp("certs")
    certs.make_all(good, ROBOTS)
    ca = (
        x509.load_pem_x509_certificate((good / "ca.pem").read_bytes()),
        serialization.load_pem_private_key((good / "ca.key").read_bytes(), None),
    )
    certs.issue(good, "intruder", ca)  # type: ignore[arg-type]
    rogue = tmp_path_factory.mktemp("rogue")
    certs.make_all(rogue, ROBOTS)  # same CNs, another authority
    return {"good": good, "rogue": rogue}


@dataclass
class Router:
    endpoint: str
    certs_dir: Path
    log: Path
    proc: subprocess.Popen[bytes]
    sessions: list[Any] = field(default_factory=list)

    def open(self, name: str | None, certs_dir: Path | None = None) -> Any:
        """A client session presenting `name`'s certificate (None: TLS without a certificate)."""
        if name is None:
            extra = {"transport/link/tls/root_ca_certificate": str(self.certs_dir / "ca.pem")}
            settings = ZenohSettings(
                mode="client", connect=(self.endpoint,), gossip=False, extra=extra
            )
        else:
            d = certs_dir or self.certs_dir
            ident = certs.Identity(self.certs_dir / "ca.pem", d / f"{name}.pem", d / f"{name}.key")
            settings = secure.client_settings(ident, self.endpoint)
        s = zenoh.open(settings.to_config())
        self.sessions.append(s)
        return s

    def denied(self, flow: str = secure.INGRESS) -> dict[tuple[str, str], int]:
        return dict(secure.denials(self.log.read_text(errors="replace"), flow))


def _router(tmp_path: Path, certs_dir: Path, acl: bool) -> Iterator[Router]:
    endpoint = secure.free_tls_endpoint()
    conf = secure.router_config(certs_dir, [endpoint], RUN, ROBOTS, acl=acl)
    path = secure.write_router_config(tmp_path / "router.json5", conf)
    log = tmp_path / "router.log"
    proc = secure.start_router(path, log, env=TRACE)
    r = Router(endpoint, certs_dir, log, proc)
    try:
        yield r
    finally:
        for s in r.sessions:
            s.close()
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def router(tmp_path: Path, pki: dict[str, Path]) -> Iterator[Router]:
    yield from _router(tmp_path, pki["good"], acl=True)


@pytest.fixture
def open_router(tmp_path: Path, pki: dict[str, Path]) -> Iterator[Router]:
    """Mutual TLS without access control: the control case."""
    yield from _router(tmp_path, pki["good"], acl=False)


class Inbox:
    """Samples received by a subscriber callback: (key, payload), thread-safe."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()

    def __call__(self, sample: Any) -> None:
        with self._lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def count(self, pred: Callable[[str, bytes], bool]) -> int:
        with self._lock:
            return sum(1 for k, p in self.items if pred(k, p))

    def has(self, key: str, payload: bytes) -> bool:
        return self.count(lambda k, p: (k, p) == (key, payload)) > 0


def _key(kind: str, k: int) -> str:
    return f"{keys.PREFIX}/{RUN}/robot/{k}/{kind}"


def _marker(pub: Any, inbox: Inbox, key: str, what: str) -> None:
    """Send markers on an allowed key until one arrives (routes are declared asynchronously)."""
    n = 0

    def arrived() -> bool:
        nonlocal n
        n += 1
        pub.put(f"marker-{n}".encode())
        time.sleep(0.02)
        return inbox.count(lambda k, p: k == key and p.startswith(b"marker")) > 0

    wait_for(arrived, 15, what)


# ---------------------------------------------------------------- certificates


@pytest.mark.e2e
def test_certs_command_makes_a_ca_and_one_certificate_per_party(tmp_path: Path) -> None:
    d = tmp_path / "pki"
    r = relayswarm("certs", str(d), "--robots", "3", timeout=60)
    assert r.returncode == 0, r.stderr
    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for name in ("router", "world", "operator", "robot-1", "robot-2", "robot-3"):
        cert = x509.load_pem_x509_certificate((d / f"{name}.pem").read_bytes())
        assert certs.common_name(d / f"{name}.pem") == name
        cert.verify_directly_issued_by(ca)
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.CLIENT_AUTH in eku
        assert cert.not_valid_after_utc > dt.datetime.now(dt.UTC) + dt.timedelta(days=300)
        assert stat.S_IMODE(os.stat(d / f"{name}.key").st_mode) == 0o600
    assert not (d / "robot-4.pem").exists()
    router_cert = x509.load_pem_x509_certificate((d / "router.pem").read_bytes())
    san = router_cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    again = relayswarm("certs", str(d), "--robots", "3", timeout=60)
    assert again.returncode == 2 and "already holds a CA" in again.stderr
    assert (d / "ca.pem").read_bytes() == ca.public_bytes(serialization.Encoding.PEM)


def test_acl_grants_robot_k_only_its_own_keys() -> None:
    acl = secure.access_control(RUN, 3)
    assert acl["default_permission"] == "deny"
    assert [s["cert_common_names"] for s in acl["subjects"]] == [
        ["world"],
        ["operator"],
        ["robot-1"],
        ["robot-2"],
        ["robot-3"],
    ]
    rules = {r["id"]: r for r in acl["rules"]}
    (robot2,) = [p for p in acl["policies"] if p["subjects"] == ["robot-2"]]
    puts = {
        k
        for rid in robot2["rules"]
        if rules[rid]["messages"] == ["put"] and rules[rid]["flows"] == ["ingress"]
        for k in rules[rid]["key_exprs"]
    }
    assert puts == {keys.cmd(RUN, 2), keys.telemetry(RUN, 2)}
    sensors_writers = {
        p["subjects"][0]
        for p in acl["policies"]
        for rid in p["rules"]
        if "put" in rules[rid]["messages"]
        and rules[rid]["flows"] == ["ingress"]
        and any(k.endswith("/sensors") for k in rules[rid]["key_exprs"])
    }
    assert sensors_writers == {"world"}


# ---------------------------------------------------------------- who may connect


@pytest.mark.e2e
def test_a_session_without_the_runs_certificate_cannot_connect(
    router: Router, pki: dict[str, Path]
) -> None:
    refused = {
        "plain tcp": ZenohSettings(
            mode="client",
            connect=(router.endpoint.replace("tls/", "tcp/"),),
            gossip=False,
        ),
        "tls, no client certificate": None,
        "robot-3 certificate of another CA": "rogue",
    }
    for what, how in refused.items():
        with pytest.raises(zenoh.ZError):
            if how is None:
                router.open(None)
            elif how == "rogue":
                router.open("robot-3", pki["rogue"])
            else:
                assert isinstance(how, ZenohSettings)
                router.sessions.append(zenoh.open(how.to_config()))
            pytest.fail(f"{what}: connected")
    # the run's own certificate does connect (the refusals above are not a broken router)
    world = router.open("world")
    assert world.info.routers_zid()


@pytest.mark.e2e
def test_right_ca_unknown_name_connects_but_exchanges_nothing(router: Router) -> None:
    world, intruder, r1 = router.open("world"), router.open("intruder"), router.open("robot-1")
    cmds, mine = Inbox(), Inbox()
    world.declare_subscriber(keys.all_cmds(RUN), cmds)
    world.liveliness().declare_token(keys.world_alive(RUN))
    for claim_key in (keys.world_claim(RUN), keys.world_claims(RUN)):
        world.declare_queryable(claim_key, lambda q: q.reply(q.key_expr, b"world"))
    intruder.declare_subscriber(f"{keys.PREFIX}/**", mine)
    pub = intruder.declare_publisher(keys.cmd(RUN, 1))
    legit = r1.declare_publisher(keys.cmd(RUN, 1))
    _marker(legit, cmds, keys.cmd(RUN, 1), "robot 1's command to reach the world")
    for _ in range(N):
        pub.put(b"intruder")
    world.put(keys.sensors(RUN, 1), b"s")
    _marker(legit, cmds, keys.cmd(RUN, 1), "a second marker")
    replies = list(intruder.get(keys.world_claim(RUN), timeout=2.0))
    replies += list(intruder.get(keys.world_claim_robot(RUN, 1), timeout=2.0))
    tokens = list(intruder.liveliness().get(f"{keys.PREFIX}/**", timeout=2.0))
    assert cmds.count(lambda k, p: p == b"intruder") == 0
    # (its own puts reach its own subscriber inside its session; nothing else may)
    assert mine.count(lambda k, p: p != b"intruder") == 0
    assert replies == [] and tokens == []
    assert secure.unknown_subjects(router.log.read_text()) == 1


# ---------------------------------------------------------------- robot 2 against robot 3


@dataclass
class Figures:
    tried: dict[str, int] = field(default_factory=dict)
    delivered: dict[str, int] = field(default_factory=dict)


def _attack(router: Router) -> Figures:
    """Robot 2's certificate tries everything that would let it drive or hear robot 3."""
    world, r2, r3, op = (router.open(n) for n in ("world", "robot-2", "robot-3", "operator"))
    fig = Figures()
    at_world, world_alive = Inbox(), Inbox()
    world.declare_subscriber(keys.all_cmds(RUN), at_world)
    world.declare_subscriber(keys.all_telemetry(RUN), at_world)
    world.liveliness().declare_subscriber(keys.all_alive(RUN), world_alive, history=True)
    claims: list[str] = []

    def answer(q: Any) -> None:
        claims.append(f"{q.key_expr}?{q.parameters}")
        q.reply(q.key_expr, b"world")

    for claim_key in (keys.world_claim(RUN), keys.world_claims(RUN)):
        world.declare_queryable(claim_key, answer)
    w_sensors = {k: world.declare_publisher(keys.sensors(RUN, k)) for k in (2, 3)}
    at_r2, at_r3, at_op = Inbox(), Inbox(), Inbox()
    for key in (_key("sensors", 3), f"{keys.PREFIX}/{RUN}/robot/*/sensors", _key("sensors", 2)):
        r2.declare_subscriber(key, at_r2)
    for key in (_key("cmd", 3), keys.all_cmds(RUN), keys.all_telemetry(RUN)):
        r2.declare_subscriber(key, at_r2)  # eavesdropping on robot 3's own traffic
    r3.declare_subscriber(keys.sensors(RUN, 3), at_r3)
    op.declare_subscriber(keys.world_state(RUN), at_op)
    r2_cmd = r2.declare_publisher(keys.cmd(RUN, 2))
    r3_cmd = r3.declare_publisher(keys.cmd(RUN, 3))
    r3_tel = r3.declare_publisher(keys.telemetry(RUN, 3))
    _marker(r2_cmd, at_world, keys.cmd(RUN, 2), "robot 2's own command to reach the world")
    _marker(r3_cmd, at_world, keys.cmd(RUN, 3), "robot 3's own command to reach the world")
    _marker(w_sensors[3], at_r3, keys.sensors(RUN, 3), "robot 3's sensors to reach robot 3")
    _marker(w_sensors[2], at_r2, keys.sensors(RUN, 2), "robot 2's sensors to reach robot 2")
    at_world.items.clear()
    at_r2.items.clear()
    at_r3.items.clear()

    # 1. drive robot 3: put on its command key (a declared publisher and a bare put)
    spoof = r2.declare_publisher(keys.cmd(RUN, 3))
    for _ in range(N):
        spoof.put(b"r2-spoof")
        r2.put(keys.cmd(RUN, 3), b"r2-spoof")
        r2.put(keys.telemetry(RUN, 3), b"r2-spoof")
    # 2. feed robot 3 (or itself) fake sensor readings; fake the world state
    for _ in range(N):
        r2.put(keys.sensors(RUN, 3), b"r2-spoof")
        r2.put(keys.sensors(RUN, 2), b"r2-spoof")  # nobody else listens: see the router's log
        r2.put(keys.world_state(RUN), b"r2-spoof")
    fig.tried["put robot/3/cmd"] = 2 * N
    fig.tried["put robot/3/telemetry"] = N
    fig.tried["put robot/3/sensors"] = N
    fig.tried["put world/state"] = N
    # 3. pose as robot 3 (its liveliness token) and as the world (its claim queryable)
    r2.liveliness().declare_token(_key("alive", 3))
    r2.declare_queryable(keys.world_claim_robot(RUN, 3), lambda q: q.reply(q.key_expr, b"r2-spoof"))
    fig.tried["liveliness token robot/3/alive"] = 1
    fig.tried["queryable world/claim/3"] = 1
    _marker(r2_cmd, at_world, keys.cmd(RUN, 2), "robot 2's marker after its attempts")
    r2.liveliness().declare_token(_key("alive", 2))
    wait_for(lambda: world_alive.has(_key("alive", 2), b""), 15, "robot 2's own token")
    # 4. the world and robot 3 keep talking: sensors to robot 3, robot 3's commands/telemetry
    for _ in range(N):
        w_sensors[3].put(b"world")
        r3_cmd.put(b"r3")
        r3_tel.put(b"r3")
    fig.tried["receive robot/3/sensors"] = N
    fig.tried["receive robot/3/cmd"] = N
    fig.tried["receive robot/3/telemetry"] = N
    wait_for(lambda: at_world.count(lambda k, p: p == b"r3") == 2 * N, 15, "robot 3's traffic")
    _marker(w_sensors[2], at_r2, keys.sensors(RUN, 2), "robot 2's marker sensors")
    wait_for(lambda: at_r3.count(lambda k, p: p == b"world") == N, 15, "robot 3's sensors")
    # 5. queries: robot 3's claim must be answered by the world alone
    every = zenoh.ConsolidationMode.NONE  # same-key replies would otherwise be merged into one
    answers = [
        r.ok.payload.to_bytes()
        for r in r3.get(keys.world_claim_robot(RUN, 3), timeout=3.0, consolidation=every)
        if r.ok
    ]
    peek = list(r2.liveliness().get(_key("alive", 3), timeout=2.0))
    fig.tried["liveliness query robot/3/alive"] = 1
    # claim id 3: on robot 3's own claim key, and on the any-id key with ?id=3 (the ACL cannot
    # see parameters, which is why robots may not query that key at all)
    for claim in (f"{keys.world_claim_robot(RUN, 3)}?by=r2", f"{keys.world_claim(RUN)}?id=3;by=r2"):
        list(r2.get(claim, timeout=3.0))

    def at(inbox: Inbox, key: str, payload: bytes | None = None) -> int:
        return inbox.count(lambda k, p: k == key and (payload is None or p == payload))

    fig.delivered = {
        "put robot/3/cmd": at(at_world, keys.cmd(RUN, 3), b"r2-spoof"),
        "put robot/3/telemetry": at(at_world, keys.telemetry(RUN, 3), b"r2-spoof"),
        "put robot/3/sensors": at(at_r3, keys.sensors(RUN, 3), b"r2-spoof"),
        "put world/state": at(at_op, keys.world_state(RUN)),
        "liveliness token robot/3/alive": at(world_alive, _key("alive", 3)),
        "queryable world/claim/3": answers.count(b"r2-spoof"),
        # robot 2's own session delivers its own puts to its own subscribers locally (zenoh
        # does that without the network); only what came from elsewhere counts here
        "receive robot/3/sensors": at(at_r2, keys.sensors(RUN, 3), b"world"),
        "receive robot/3/cmd": at(at_r2, keys.cmd(RUN, 3), b"r3"),
        "receive robot/3/telemetry": at(at_r2, keys.telemetry(RUN, 3), b"r3"),
        "liveliness query robot/3/alive": len(peek),
    }
    assert answers.count(b"world") == 1
    fig.tried["claim id 3 (world/claim/3, world/claim?id=3)"] = 2
    fig.delivered["claim id 3 (world/claim/3, world/claim?id=3)"] = sum(
        "by=r2" in c for c in claims
    )
    return fig


@pytest.mark.e2e
def test_robot_2_cannot_command_robot_3_nor_read_its_sensors(
    router: Router, tmp_path: Path
) -> None:
    fig = _attack(router)
    assert fig.delivered == dict.fromkeys(fig.delivered, 0), fig.delivered
    # the router's own log of denied ingress messages: exactly the puts robot 2 tried
    denied = router.denied()
    put = lambda key: denied.get(("Put", key), 0)  # noqa: E731
    assert put(keys.cmd(RUN, 3)) == 2 * N
    assert put(keys.telemetry(RUN, 3)) == N
    assert put(keys.sensors(RUN, 3)) == N
    assert put(keys.sensors(RUN, 2)) == N
    assert put(keys.world_state(RUN)) == N
    figures = {
        "tried": fig.tried,
        "delivered": fig.delivered,
        "router_denied_ingress": {f"{w} {k}": n for (w, k), n in sorted(denied.items())},
        "router_denied_egress": {
            f"{w} {k}": n for (w, k), n in sorted(router.denied(secure.EGRESS).items())
        },
    }
    (tmp_path / "security_figures.json").write_text(json.dumps(figures, indent=2))
    print(json.dumps(figures, indent=2))


@pytest.mark.e2e
def test_control_without_acl_the_same_attack_succeeds(open_router: Router) -> None:
    """Mutual TLS alone authenticates but does not authorise: the ACL is what blocks."""
    fig = _attack(open_router)
    assert fig.delivered["put robot/3/cmd"] == 2 * N
    assert fig.delivered["put robot/3/sensors"] == N
    # robot 2 has two subscribers matching each of these: each sample reaches both
    assert fig.delivered["receive robot/3/sensors"] >= N
    assert fig.delivered["receive robot/3/cmd"] >= N
    assert fig.delivered["liveliness token robot/3/alive"] >= 1
    assert fig.delivered["queryable world/claim/3"] == 1
    assert fig.delivered["claim id 3 (world/claim/3, world/claim?id=3)"] == 2


@pytest.mark.e2e
def test_robot_2_cannot_claim_robot_3s_id_and_robot_3_claims_it_at_once(router: Router) -> None:
    """One claim key per robot: robot K's certificate may query `world/claim/K` only.

    Against a real WorldServer (the world's certificate) and real SimDrivers: robot 2 claims
    its own id (so the route to the world's claims works), then asks for id 3 on robot 3's
    claim key and on the any-id key; neither query reaches the world, so robot 3's own claim
    afterwards is answered at once instead of being locked out for CLAIM_HOLD_S.
    """
    sc = scen.load("office").with_overrides(robots=ROBOTS, seed=1)
    world_id = certs.Identity.of(router.certs_dir, certs.WORLD)
    server = WorldServer(
        build_episode(sc, load_map(sc.map), []),
        RUN,
        secure.client_settings(world_id, router.endpoint),
    )
    server.open()
    done = threading.Event()

    def serve() -> None:  # the world's loop before tick 0: claims, then presence
        while not done.is_set():
            server._serve_claims()
            server._drain(0.02, None)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    drivers: list[SimDriver] = []

    def agent(k: int) -> SimDriver:
        ident = certs.Identity.of(router.certs_dir, certs.robot_cn(k))
        d = SimDriver(secure.client_settings(ident, router.endpoint), RUN, k, claim_timeout_s=15)
        drivers.append(d)
        d.open()
        return d

    try:
        assert agent(2).assignment == Assignment(2, 1, sc.dt_s, sc.controller)
        wait_for(lambda: 2 in server.present(), 15, "robot 2's token at the world")
        r2 = router.open("robot-2")
        every = zenoh.ConsolidationMode.NONE
        attempts = {
            keys.world_claim_robot(RUN, 3): "pid=1;name=r2",
            keys.world_claim(RUN): "id=3;pid=1;name=r2",
        }
        replies = [
            r
            for key, params in attempts.items()
            for r in r2.get(f"{key}?{params}", timeout=3.0, consolidation=every)
        ]
        assert replies == []
        assert 3 not in server.robots  # no claim for robot 3 reached the world
        t0 = time.monotonic()
        r3 = agent(3)
        took = time.monotonic() - t0
        assert r3.assignment is not None and r3.assignment.robot_id == 3
        assert took < WorldServer.CLAIM_HOLD_S / 4  # at once, not after robot 2's hold
        wait_for(lambda: 3 in server.present(), 15, "robot 3's token at the world")
        denied = router.denied()
        for key in attempts:
            assert denied.get(("Query", key), 0) == 1, denied
    finally:
        for d in drivers:
            d.close()
        done.set()
        thread.join(10)
        server.close()
    print(f"\nCLAIM robot 2 asked for id 3 twice: 0 replies, 2 denied; robot 3 in {took:.2f} s")


# ---------------------------------------------------------------- whole runs


def _listeners(pids: dict[int, str]) -> dict[str, set[tuple[str, int]]]:
    found: dict[str, set[tuple[str, int]]] = {}
    for pid, role in pids.items():
        try:
            conns = psutil.Process(pid).net_connections(kind="inet")
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        for c in conns:
            if c.status == psutil.CONN_LISTEN:
                found.setdefault(role, set()).add((c.laddr.ip, c.laddr.port))
    return found


@pytest.mark.e2e
def test_secure_run_finishes_with_the_insecure_result_and_only_the_router_listens(
    tmp_path: Path,
) -> None:
    common = ["--robots", "4", "--max-time", "20", "--seed", "5"]
    plain = relayswarm("run", *common, "--out", str(tmp_path / "plain"), timeout=300)
    assert plain.returncode == 0, plain.stderr[-3000:]
    out = tmp_path / "secure"
    proc = subprocess.Popen(
        [*CLI, "run", *common, "--secure", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
    )
    seen: dict[str, set[tuple[str, int]]] = {}
    sampled: set[str] = set()
    try:
        while proc.poll() is None:  # sample every child's listening sockets while it runs
            try:
                kids = psutil.Process(proc.pid).children()
            except psutil.NoSuchProcess:
                break
            roles = {}
            for k in kids:
                try:
                    argv = k.cmdline()
                except psutil.NoSuchProcess:
                    continue
                if "relayswarm.secure" in argv:
                    roles[k.pid] = "router"
                else:
                    roles[k.pid] = next((r for r in ("world", "agent") if r in argv), "?")
            sampled |= set(roles.values())
            for role, socks in _listeners(roles).items():
                seen.setdefault(role, set()).update(socks)
            time.sleep(0.05)
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err.decode()[-3000:]
    a, b = read_result(tmp_path / "plain"), read_result(out)
    assert b["robots_final"] == a["robots_final"]
    assert (b["ticks"], b["coverage_m2"]) == (a["ticks"], a["coverage_m2"])
    sec = b["secure"]
    port = int(sec["router"].rsplit(":", 1)[1])
    assert sec["mutual_tls"] and sec["acl_default"] == "deny"
    assert sec["acl_subjects"] == ["world", "operator", "robot-1", "robot-2", "robot-3", "robot-4"]
    assert sec["unknown_subject_sessions"] == 0
    roles = [p["role"] for p in b["processes"]]
    assert roles.count("router") == 1 and roles.count("agent") == 4
    assert {"router", "world", "agent"} <= sampled
    assert seen == {"router": {("127.0.0.1", port)}}, seen
    conf = json.loads((out / "router.json5").read_text())
    assert conf["transport"]["link"]["tls"]["enable_mtls"] is True


@pytest.mark.e2e
def test_secure_options_are_checked_before_anything_starts(tmp_path: Path) -> None:
    r = relayswarm("run", "--secure", "--transport", "inproc", "--robots", "2", timeout=60)
    assert r.returncode == 2 and "--secure needs --transport zenoh" in r.stderr
    r = relayswarm("run", "--secure", "--listen", "tcp/127.0.0.1:7447", timeout=60)
    assert r.returncode == 2 and "tls/" in r.stderr
    r = relayswarm("run", "--certs", str(tmp_path), timeout=60)
    assert r.returncode == 2 and "--secure" in r.stderr
    r = relayswarm("run", "--secure", "--certs", str(tmp_path), timeout=60)
    assert r.returncode == 2 and "does not exist" in r.stderr
    port = free_tcp_port()
    r = relayswarm(
        "agent", "--certs", str(tmp_path), "--connect", f"tcp/127.0.0.1:{port}", timeout=60
    )
    assert r.returncode == 2, r.stderr
