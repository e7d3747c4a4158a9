"""Secure mode: one zenoh router with mutual TLS and access control between every party.

Why a router: zenoh enforces access control where messages are routed, and a listening peer
bypasses it, so in secure mode nobody listens but the router; the world, the agents and the
launcher's observer are clients that dial `tls/<host>:<port>` with their own certificate
(`relayswarm.certs`). The router requires a client certificate signed by the run's CA (mTLS)
and matches each session by the certificate's common name:

- `robot-K` may put only `robot/K/cmd` and `robot/K/telemetry`, subscribe only to
  `robot/K/sensors` (and receives nothing else: egress puts are filtered too), declare only its
  own liveliness token `robot/K/alive`, query only its own claim key `world/claim/K` (not the
  any-id `world/claim`: zenoh's ACL cannot see a query's `?id=` parameter), and watch the
  world's liveliness token;
- `world` alone may put sensor readings and the world state, serve claims, subscribe to every
  robot's commands and telemetry and watch the robots' liveliness tokens;
- `operator` may only watch: the world state, telemetry and liveliness;
- anything else is denied (`default_permission: "deny"`), for every subject and for a
  certificate of the right CA whose CN is none of these.

Zenoh matches a rule when the rule's key expression *includes* the message's key (a
declaration on `robot/*/cmd` is not matched by a rule on `robot/3/cmd`), so the wildcard
declarations of the world and the operator are granted as such. Declarations carry no data:
a robot may *see* that the world subscribes to `robot/*/cmd` (a client publisher needs that to
send at all), never receive another robot's samples.

The router process is `relayswarm.router.serve` behind `python -m relayswarm.secure CONF`,
which first turns on zenoh's log (RUST_LOG), so the router's access-control decisions can be
audited; `denials()` counts the denied messages in such a log.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common import keys
from common.zenoh_config import ZenohSettings, free_tcp_port
from relayswarm import certs
from relayswarm.errors import RunFailed

INGRESS = "ingress"
EGRESS = "egress"
ROUTER_UP = "listening on"  # relayswarm.router.serve prints this once its endpoints accept links
# Zenoh's log filter for the router: connections that match no ACL subject at info level.
# Set RUST_LOG=zenoh::net::routing::interceptor::access_control=trace to log every decision.
ROUTER_LOG = "warn,zenoh::net::routing::interceptor::access_control=info"


@dataclass(frozen=True)
class Grant:
    """One allow rule: these messages, in this direction (seen from the router), on these keys."""

    flow: str
    messages: tuple[str, ...]
    key_exprs: tuple[str, ...]


def robot_grants(run: str, k: int) -> list[Grant]:
    """Exactly what robot K's agent needs, and nothing about any other robot."""
    return [
        Grant(INGRESS, ("put",), (keys.cmd(run, k), keys.telemetry(run, k))),
        Grant(INGRESS, ("declare_subscriber",), (keys.sensors(run, k), keys.control(run, k))),
        Grant(EGRESS, ("put",), (keys.sensors(run, k), keys.control(run, k))),
        Grant(INGRESS, ("liveliness_token",), (keys.alive(run, k),)),
        # its own claim key only: the any-id key would let it ask for (and hold) another's id
        Grant(INGRESS, ("query",), (keys.world_claim_robot(run, k),)),
        Grant(EGRESS, ("reply",), (keys.world_claim_robot(run, k),)),
        # the world's presence, to claim its id again when a restarted world comes back
        Grant(
            INGRESS,
            ("declare_liveliness_subscriber", "liveliness_query"),
            (keys.world_alive(run),),
        ),
        Grant(EGRESS, ("liveliness_token",), (keys.world_alive(run),)),
        # Declarations of the world's and operator's subscribers/queryable (no data): a client
        # only sends a put or a query once it knows someone matches it.
        Grant(EGRESS, ("declare_subscriber",), (keys.all_cmds(run), keys.all_telemetry(run))),
        Grant(EGRESS, ("declare_queryable",), (keys.world_claims(run),)),
    ]


def world_grants(run: str) -> list[Grant]:
    """The simulator: the only source of sensor readings, the sink of every command."""
    robot_keys = (keys.all_cmds(run), keys.all_telemetry(run))
    world_out = (keys.all_sensors(run), keys.all_control(run))  # to each robot its own
    return [
        Grant(INGRESS, ("put",), (*world_out, keys.world_state(run))),
        Grant(INGRESS, ("declare_subscriber",), robot_keys),
        Grant(EGRESS, ("put",), robot_keys),
        Grant(
            INGRESS, ("declare_liveliness_subscriber", "liveliness_query"), (keys.all_alive(run),)
        ),
        Grant(EGRESS, ("liveliness_token",), (keys.all_alive(run),)),
        Grant(INGRESS, ("liveliness_token",), (keys.world_alive(run),)),
        Grant(
            INGRESS,
            ("declare_queryable", "reply"),
            (keys.world_claim(run), keys.world_claims(run)),
        ),
        Grant(EGRESS, ("query",), (keys.world_claim(run), keys.world_claims(run))),
        Grant(EGRESS, ("declare_subscriber",), (*world_out, keys.world_state(run))),
    ]


def operator_grants(run: str) -> list[Grant]:
    """Read-only: progress, telemetry and who is alive; no command, no sensor reading."""
    watched = (keys.world_state(run), keys.all_telemetry(run))
    return [
        Grant(INGRESS, ("declare_subscriber",), watched),
        Grant(EGRESS, ("put",), watched),
        Grant(
            INGRESS, ("declare_liveliness_subscriber", "liveliness_query"), (keys.everything(run),)
        ),
        Grant(EGRESS, ("liveliness_token",), (keys.world_alive(run), keys.all_alive(run))),
    ]


def access_control(run: str, robots: int) -> dict[str, Any]:
    """The router's `access_control` section for a run with robots 1..N (zenoh 1.10 schema)."""
    keys.check_run_id(run)
    parties: list[tuple[str, list[Grant]]] = [
        (certs.WORLD, world_grants(run)),
        (certs.OPERATOR, operator_grants(run)),
        *((certs.robot_cn(k), robot_grants(run, k)) for k in range(1, robots + 1)),
    ]
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for cn, grants in parties:
        ids = [f"{cn}/{i}" for i in range(len(grants))]
        rules += [
            {
                "id": rid,
                "permission": "allow",
                "flows": [g.flow],
                "messages": list(g.messages),
                "key_exprs": list(g.key_exprs),
            }
            for rid, g in zip(ids, grants, strict=True)
        ]
        subjects.append({"id": cn, "cert_common_names": [cn]})
        policies.append({"id": cn, "rules": ids, "subjects": [cn]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    certs_dir: Path, listen: Sequence[str], run: str, robots: int, acl: bool = True
) -> dict[str, Any]:
    """A whole router configuration: TLS links only, client certificates required, the ACL.

    `acl=False` keeps mutual TLS but lets every authenticated session do anything: the
    control case that shows the tests would notice a missing ACL.
    """
    ident = certs.Identity.of(certs_dir, certs.ROUTER)
    if not listen:
        raise ValueError("a secure router needs at least one tls/ endpoint to listen on")
    for e in listen:
        if not e.startswith("tls/"):
            raise ValueError(f"a secure router listens on tls/ endpoints only, not {e!r}")
    conf: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],  # no tcp/udp/ws listener can be opened by mistake
                "tls": {
                    "root_ca_certificate": str(ident.ca),
                    "listen_certificate": str(ident.cert),
                    "listen_private_key": str(ident.key),
                    "enable_mtls": True,
                    "close_link_on_expiration": True,
                },
            }
        },
        "adminspace": {"permissions": {"read": False, "write": False}},
        "plugins_loading": {"enabled": False},
    }
    if acl:
        conf["access_control"] = access_control(run, robots)
    return conf


def write_router_config(path: Path, conf: dict[str, Any]) -> Path:
    """JSON is json5: the file zenoh reads is also the operator's record of the policy."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(conf, indent=2) + "\n")
    return path


def tls_fields(ident: certs.Identity) -> dict[str, Any]:
    """ZenohSettings keyword arguments that make a session present `ident` (mutual TLS)."""
    return {"tls_ca": ident.ca, "tls_cert": ident.cert, "tls_key": ident.key}


def client_settings(ident: certs.Identity, endpoint: str) -> ZenohSettings:
    """A client session of the secure router that presents `ident` (no gossip, no listening)."""
    return ZenohSettings(mode="client", connect=(endpoint,), gossip=False, **tls_fields(ident))


def agent_identity(certs_dir: Path, robot_id: int | None) -> tuple[int, certs.Identity]:
    """Robot K's files; without an id, the only `robot-K.pem` in the directory decides K."""
    if robot_id is None:
        found = sorted(
            k
            for p in certs_dir.glob("robot-*.pem")
            if (k := certs.robot_id_of_cn(p.stem)) is not None
        )
        if len(found) != 1:
            raise ValueError(f"{certs_dir} holds {len(found)} robot certificates: give --robot-id")
        robot_id = found[0]
    return robot_id, certs.Identity.of(certs_dir, certs.robot_cn(robot_id))


def party_identity(
    certs_dir: Path,
    name: str,
    listen: Sequence[str] | None,
    connect: Sequence[str] | None,
    mode: str = "client",
) -> certs.Identity:
    """`name`'s files, after checking its session can only be a TLS client of the router."""
    if listen or mode != "client":
        raise ValueError(
            f"with --certs the {name} is a client of the secure router: a listening "
            "session would accept links past the router's access control"
        )
    if not connect:
        raise ValueError("--certs needs --connect tls/HOST:PORT (the secure router)")
    for e in connect:
        if not e.startswith("tls/"):
            raise ValueError(f"with --certs, connect over tls/ only, not {e!r}")
    return certs.Identity.of(certs_dir, name)


def check_run_options(
    transport: str,
    listen: Sequence[str],
    connect: Sequence[str],
    certs_dir: Path | None,
    robots: int,
) -> None:
    """`relayswarm run --secure`'s option checks, before any process starts."""
    if transport != "zenoh":
        raise ValueError("--secure needs --transport zenoh (inproc has no network to secure)")
    if connect:
        raise ValueError(
            "--secure does not take --connect: the run's router is the meeting point "
            "(give it more tls/ endpoints with --listen)"
        )
    for e in listen:
        if not e.startswith("tls/"):
            raise ValueError(f"--secure: the router listens on tls/ endpoints only, not {e!r}")
    if certs_dir is not None:
        for name in (certs.ROUTER, certs.WORLD, certs.OPERATOR, certs.robot_cn(robots)):
            certs.Identity.of(certs_dir, name)


# ---------------------------------------------------------------- the router process


def router_command(config_path: Path) -> list[str]:
    return [sys.executable, "-m", "relayswarm.secure", str(config_path)]


def start_router(
    config_path: Path, log: Path, env: dict[str, str] | None = None
) -> subprocess.Popen[bytes]:
    """Start the router process (its output in `log`) and return once it accepts links."""
    from relayswarm.lifecycle import PARENT_ENV

    log.parent.mkdir(parents=True, exist_ok=True)
    child_env = (
        {"RUST_LOG": ROUTER_LOG} | os.environ | {PARENT_ENV: str(os.getpid()), "NO_COLOR": "1"}
    ) | (env or {})
    with log.open("wb") as fh:
        proc = subprocess.Popen(
            router_command(config_path),
            stdin=subprocess.DEVNULL,
            stdout=fh,
            stderr=subprocess.STDOUT,
            env=child_env,
        )
    try:
        wait_router(proc, log)
    except BaseException:
        proc.kill()
        proc.wait()
        raise
    return proc


def wait_router(proc: subprocess.Popen[bytes], log: Path, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while ROUTER_UP not in log.read_text(errors="replace"):
        if proc.poll() is not None:
            raise RuntimeError(
                f"the secure router exited with status {proc.returncode}:\n"
                + log.read_text(errors="replace")[-3000:]
            )
        if time.monotonic() > deadline:
            raise RuntimeError(f"the secure router did not come up within {timeout_s:.0f} s")
        time.sleep(0.05)


_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_THREAD = re.compile(r"ThreadId\(\d+\)")
_CACHING = re.compile(r"ACL \((?P<flow>ingress|egress)\): caching permissions for `(?P<key>[^`]+)`")
_DECISION = re.compile(
    r"(?P<cached>Using cached result: )?[0-9a-f]+ (?:on \S+ )?is (?P<verdict>un)?authorized "
    r"to (?P<what>[A-Za-z/ ]+) \((?P<flow>ingress|egress)\) on (?P<key>\S+)"
)


def denials(log_text: str, flow: str = INGRESS) -> Counter[tuple[str, str]]:
    """(message kind, key) -> how many messages the router denied, from a TRACE-level log.

    Zenoh 1.10 writes one decision line per filtered message: "Using cached result: <zid> is
    unauthorized to <Kind> (<flow>) on <key>" for a key the sender declared, "<zid> on
    <subject> is unauthorized to ..." for one it did not. The same uncached form also lists,
    right after "ACL (<flow>): caching permissions for `<key>`", the verdict for every kind
    of message on a newly declared key: those lines are not messages and are skipped.
    """
    counts: Counter[tuple[str, str]] = Counter()
    block: tuple[str, str, str] | None = None  # (thread, flow, key) of a precomputation
    block_kinds: set[str] = set()
    for line in _ANSI.sub("", log_text).splitlines():
        thread = m.group(0) if (m := _THREAD.search(line)) else ""
        if c := _CACHING.search(line):
            block, block_kinds = (thread, c.group("flow"), c.group("key")), set()
            continue
        d = _DECISION.search(line)
        if d is None:
            continue
        what, key, f = d.group("what"), d.group("key"), d.group("flow")
        if not d.group("cached") and block == (thread, f, key) and what not in block_kinds:
            block_kinds.add(what)
            continue
        block = None
        if d.group("verdict") and f == flow:
            counts[(what, key)] += 1
    return counts


def unknown_subjects(log_text: str) -> int:
    """Sessions the router admitted (right CA) whose CN matched no ACL subject: all denied."""
    return _ANSI.sub("", log_text).count("did not match any configured ACL subject")


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m relayswarm.secure ROUTER.json5`: a zenoh router whose log honours RUST_LOG."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1 or not Path(args[0]).is_file():
        print("usage: python -m relayswarm.secure ROUTER.json5 (an existing file)", file=sys.stderr)
        return 2
    import zenoh

    from relayswarm.lifecycle import die_with_parent, install_signal_handlers
    from relayswarm.router import serve

    die_with_parent()
    zenoh.init_log_from_env_or("error")
    stop = threading.Event()
    install_signal_handlers(stop)
    return serve(ZenohSettings(mode="router", config_file=Path(args[0])), stop)


def free_tls_endpoint(host: str = "127.0.0.1") -> str:
    return f"tls/{host}:{free_tcp_port(host)}"


@dataclass(frozen=True)
class SecureRun:
    """What the launcher needs of a secure run: where the router is, whose files to use."""

    endpoint: str
    certs_dir: Path
    config_path: Path
    log: Path
    generated_certs: bool

    @property
    def observer(self) -> ZenohSettings:
        """The launcher watches the run as the (read-only) operator."""
        return client_settings(certs.Identity.of(self.certs_dir, certs.OPERATOR), self.endpoint)

    def party_args(self) -> list[str]:
        """Command-line arguments that make `relayswarm world|agent` a TLS client of the router."""
        return ["--connect", self.endpoint, "--certs", str(self.certs_dir)]

    def summary(self) -> dict[str, Any]:
        """result.json's `secure` entry: how the run was protected, and who was turned away."""
        acl = json.loads(self.config_path.read_text())["access_control"]
        return {
            "router": self.endpoint,
            "certs": str(self.certs_dir),
            "generated_certs": self.generated_certs,
            "router_config": str(self.config_path),
            "mutual_tls": True,
            "acl_default": acl["default_permission"],
            "acl_rules": len(acl["rules"]),
            "acl_subjects": [s["id"] for s in acl["subjects"]],
            "unknown_subject_sessions": unknown_subjects(self.log.read_text(errors="replace")),
        }


def prepare(
    group: Any,
    out_dir: Path,
    run: str,
    robots: int,
    certs_dir: Path | None = None,
    listen: Sequence[str] = (),
) -> SecureRun:
    """Certificates (new ones in OUT/certs unless given), the router's config, the router.

    The router process joins the launcher's ProcessGroup (role "router"), so it is stopped
    on every way out with the world and the agents.
    """
    from relayswarm.processes import Child

    generated = certs_dir is None
    if certs_dir is None:
        certs_dir = out_dir / "certs"
        certs.make_all(certs_dir, robots)
    endpoint = free_tls_endpoint()
    conf = router_config(certs_dir, [endpoint, *listen], run, robots)
    config_path = write_router_config(out_dir / "router.json5", conf)
    log = group.log_dir / "router.log"
    try:
        proc = start_router(config_path, log)
    except RuntimeError as err:
        raise RunFailed(str(err)) from None
    group.children.append(Child("router", None, proc, log))
    return SecureRun(endpoint, certs_dir.resolve(), config_path, log, generated)


if __name__ == "__main__":
    raise SystemExit(main())
