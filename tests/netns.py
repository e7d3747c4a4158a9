"""Network-namespace hosts for the multihost tests: a bridge, one namespace per role, processes.

Shared by tests/test_multihost.py (router, world, two agent hosts) and tests/test_netfaults.py
(a world host and an agents host with a bad link between them). Everything lives inside
namespaces these helpers create (nothing in the root namespace), so deleting them removes
every veth, the bridge and every iptables rule set in them; the finalizer does that even when
the test fails. Processes are started through `ip netns exec` (which execs, so the pid we
hold is the process itself) and killed by pid with tests.conftest.kill_tree.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from relayswarm.lifecycle import PARENT_ENV
from tests.conftest import CLI, kill_tree

SUBNET = "10.231.7"  # private, and only on the bridge inside the tests' own namespaces


def ip(*args: str) -> None:
    """`ip ARGS`, raising with its stderr on failure (a setup step that must not be ignored)."""
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


def iptables(ns: str, *args: str) -> str:
    """`iptables ARGS` inside namespace ns (its own rule set, gone with the namespace)."""
    r = subprocess.run(
        ["ip", "netns", "exec", ns, "iptables", "-w", "5", *args],
        capture_output=True,
        text=True,
        timeout=20,
    )
    if r.returncode != 0:
        raise RuntimeError(f"iptables {' '.join(args)} in {ns}: {r.stderr.strip()}")
    return r.stdout


def require_root(*tools: tuple[str, str]) -> None:
    """Skip, saying why, unless we are root and have `ip` plus each (command, Debian package)."""
    if os.geteuid() != 0:
        pytest.skip("creating network namespaces needs root (ip netns add)")
    for command, package in (("ip", "iproute2"), *tools):
        if shutil.which(command) is None:
            pytest.skip(f"the `{command}` command (Debian package {package}) is not installed")


@dataclass
class Hosts:
    """Network-namespace hosts on one bridge: role -> namespace name and address."""

    ns: dict[str, str]
    addr: dict[str, str]
    named: bool  # each host's /etc/hosts names every role (as docker's DNS does in compose)

    def endpoint(self, role: str, port: int = 7447) -> str:
        """`tcp/ROLE:PORT` where roles resolve by name, else the role's address."""
        return f"tcp/{role if self.named else self.addr[role]}:{port}"


def make_hosts(
    request: pytest.FixtureRequest, roles: Sequence[str], tag: str = "", subnet: str = SUBNET
) -> Hosts:
    """Namespaces `rs<pid><tag>-sw` (the bridge) and one per role, each with eth0 on the bridge.

    Role k (from 1) gets SUBNET.k. Each host's /etc/hosts (ip netns exec's
    /etc/netns/NS/hosts) names every role, so `tcp/router:7447` works as in compose; when
    /etc is not writable the addresses do the same job. Skips when namespaces cannot be made.
    """
    require_root()
    prefix = f"rs{os.getpid()}{tag}-"
    created: list[str] = []
    etc_dirs: list[Path] = []
    made_etc_netns = not Path("/etc/netns").exists()

    def cleanup() -> None:
        for name in reversed(created):
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=20)
        for d in etc_dirs:
            shutil.rmtree(d, ignore_errors=True)
        if made_etc_netns:
            try:
                Path("/etc/netns").rmdir()
            except OSError:
                pass

    request.addfinalizer(cleanup)
    switch = f"{prefix}sw"
    try:
        ip("netns", "add", switch)
    except RuntimeError as err:
        pytest.skip(f"cannot create network namespaces here: {err}")
    created.append(switch)
    ip("-n", switch, "link", "add", "br0", "type", "bridge")
    ip("-n", switch, "link", "set", "br0", "up")
    ns: dict[str, str] = {}
    addr: dict[str, str] = {}
    for k, role in enumerate(roles, start=1):
        name = f"{prefix}{role}"
        ip("netns", "add", name)
        created.append(name)
        ip("-n", name, "link", "set", "lo", "up")
        ip("-n", name, "link", "add", "eth0", "type", "veth", "peer", "name", f"p{k}")
        ip("-n", name, "link", "set", f"p{k}", "netns", switch)
        ip("-n", switch, "link", "set", f"p{k}", "master", "br0", "up")
        ip("-n", name, "addr", "add", f"{subnet}.{k}/24", "dev", "eth0")
        ip("-n", name, "link", "set", "eth0", "up")
        ns[role], addr[role] = name, f"{subnet}.{k}"
    names = "".join(f"{a} {role}\n" for role, a in addr.items())
    try:
        for name in ns.values():
            d = Path("/etc/netns") / name
            d.mkdir(parents=True)
            etc_dirs.append(d)
            (d / "hosts").write_text(f"127.0.0.1 localhost\n{names}")
    except OSError:
        return Hosts(ns, addr, named=False)
    return Hosts(ns, addr, named=True)


@dataclass
class Procs:
    """Processes started in namespaces; killed (the whole tree, by pid) after the test."""

    logs: Path
    started: list[tuple[str, subprocess.Popen[bytes]]] = field(default_factory=list)

    def start(self, ns: str | None, label: str, *args: str) -> subprocess.Popen[bytes]:
        """`relayswarm ARGS` on host ns (None: this process's own namespace)."""
        return self.start_argv(ns, label, [*CLI, *args])

    def start_argv(
        self, ns: str | None, label: str, argv: Sequence[str]
    ) -> subprocess.Popen[bytes]:
        """Any command on host ns, its output in LOGS/label.log."""
        log = (self.logs / f"{label}.log").open("wb")
        env = os.environ | {PARENT_ENV: str(os.getpid())}  # they die with this test process
        proc = subprocess.Popen(
            [*(["ip", "netns", "exec", ns] if ns else []), *argv],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
        )
        log.close()
        self.started.append((label, proc))
        return proc

    def log(self, label: str) -> str:
        path = self.logs / f"{label}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def all_logs(self) -> str:
        return "\n".join(f"--- {lb}\n{self.log(lb)[-1500:]}" for lb, _ in self.started)

    def kill_all(self) -> None:
        for _, p in self.started:
            kill_tree(p)
