"""Child processes that never outlive their parent, and stop cleanly on SIGINT/SIGTERM.

Every world and agent process the launcher starts asks the kernel for SIGTERM when its parent
dies (PR_SET_PDEATHSIG), so even a SIGKILLed launcher leaves no orphans; the launcher itself
stops every child on every way out (normal end, error, Ctrl-C).

With :meth:`ProcessGroup.start_spawner`, agents are forked by a pre-loaded spawner process
(:mod:`relayswarm.spawner`) instead of each starting a fresh interpreter. They are still this
process's children (it becomes a child subreaper, and adopts them), with the same parent-death
signal, and :class:`relayswarm.spawner.ForkedProcess` is their handle (pid, poll, wait,
signals), the part of ``Popen`` the launcher uses.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from relayswarm.spawner import AgentSpawner

PARENT_ENV = "RELAYSWARM_PARENT_PID"  # the launcher's pid, set on the processes it starts
LAUNCHED_AT_ENV = "RELAYSWARM_LAUNCHED_AT"  # the launcher's time.time() at launch (the world's)
_PR_SET_PDEATHSIG = 1
_launcher_pid: int | None = None  # set by die_with_parent() when our parent is that launcher


def die_with_parent() -> None:
    """Called early in a child: exit (SIGTERM) when the launcher that started us goes away.

    ``RELAYSWARM_PARENT_PID`` is only a claim: it counts when it names this process's parent.
    Inherited by accident (a shell or a grandchild of a launcher, a container's environment)
    it names someone else, and is ignored; nothing an environment carries can stop a command.
    The parent is checked again after asking the kernel: if it changed in between, the launcher
    died just then, and we go with a message.
    """
    global _launcher_pid
    parent = os.environ.get(PARENT_ENV, "")
    if not parent.isascii() or not parent.isdigit() or not sys.platform.startswith("linux"):
        return
    if os.getppid() != int(parent):  # not started by that launcher: not ours to follow
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except OSError:
        return
    if os.getppid() != int(parent):  # the launcher died while we asked
        print(f"relayswarm: the launcher (pid {parent}) has gone: stopping", file=sys.stderr)
        os.kill(os.getpid(), signal.SIGTERM)
        return
    _launcher_pid = int(parent)


def launched_at() -> float | None:
    """When the launcher that started this process launched the run (``startup_s``), if one did.

    ``RELAYSWARM_LAUNCHED_AT`` counts only in a process whose parent is the launcher that
    ``RELAYSWARM_PARENT_PID`` names, and only as a finite time not after now; else None.
    """
    raw = os.environ.get(LAUNCHED_AT_ENV)
    if _launcher_pid is None or raw is None:
        return None
    try:
        value = float(raw)
    except ValueError:
        return None
    return value if math.isfinite(value) and value <= time.time() else None


def install_signal_handlers(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop``, by way of a pipe and a thread.

    A handler that set the Event itself could deadlock: Python runs it between two bytecodes of
    the main thread, which may hold the Event's lock just then. A world SIGTERMed twice in
    quick succession hung inside ``Event.set()`` called from the first signal's handler.
    Writing a byte to a pipe takes no lock, and the relay thread sets the Event.
    """
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)

    def relay() -> None:
        os.read(wake_r, 1)
        stop.set()

    threading.Thread(target=relay, name="signal-relay", daemon=True).start()

    def handler(signum: int, frame: object) -> None:
        with contextlib.suppress(BlockingIOError):  # a byte is already waiting: enough
            os.write(wake_w, b"\0")

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


class ProcessHandle(Protocol):
    """What the launcher uses of a child: ``subprocess.Popen`` or a forked agent's handle."""

    @property
    def pid(self) -> int: ...

    @property
    def returncode(self) -> int | None: ...

    def poll(self) -> int | None: ...

    def wait(self, timeout: float | None = None) -> int: ...

    def send_signal(self, sig: int) -> None: ...

    def kill(self) -> None: ...


@dataclass
class Child:
    role: str
    robot_id: int | None
    proc: ProcessHandle
    log: Path

    @property
    def pid(self) -> int:
        return self.proc.pid


@dataclass
class ProcessGroup:
    log_dir: Path
    children: list[Child] = field(default_factory=list)
    spawner: AgentSpawner | None = None
    _subreaper: bool = field(default=False, init=False, repr=False)

    def _env(self, env: dict[str, str] | None) -> dict[str, str]:
        return os.environ | {PARENT_ENV: str(os.getpid())} | (env or {})

    def start_spawner(self) -> bool:
        """Fork agents from a pre-loaded spawner from now on (it starts loading at once).

        False (agents stay fresh interpreters) where this process cannot adopt them.
        """
        from relayswarm.spawner import AgentSpawner, become_subreaper

        if self.spawner is None:
            if not become_subreaper():
                return False
            self._subreaper = True
            self.log_dir.mkdir(parents=True, exist_ok=True)
            self.spawner = AgentSpawner(self.log_dir / "spawner.log", self._env(None))
        return True

    def close_spawner(self, grace_s: float = 5.0) -> None:
        """The agents are started: the spawner may go (they are ours, not its)."""
        if self.spawner is not None:
            self.spawner.close(grace_s)
            self.spawner = None

    def _log(self, role: str, robot_id: int | None) -> Path:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        return self.log_dir / (f"{role}.log" if robot_id is None else f"{role}-{robot_id}.log")

    def spawn(
        self,
        role: str,
        robot_id: int | None,
        args: Sequence[str],
        env: dict[str, str] | None = None,
    ) -> Child:
        """Start ``python -m relayswarm ARGS`` (forked by the spawner for an agent, if on)."""
        if role == "agent" and self.spawner is not None:
            return self.spawn_agents([(robot_id, args)], env)[0]
        log = self._log(role, robot_id)
        with log.open("wb") as fh:
            proc = subprocess.Popen(
                [sys.executable, "-m", "relayswarm", *args],
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                env=self._env(env),
            )
        child = Child(role, robot_id, proc, log)
        self.children.append(child)
        return child

    def spawn_agents(
        self, jobs: Sequence[tuple[int | None, Sequence[str]]], env: dict[str, str] | None = None
    ) -> list[Child]:
        """Start one agent per (robot_id, args): all forked at once by the spawner, if on."""
        if self.spawner is None:
            return [self.spawn("agent", rid, args, env) for rid, args in jobs]
        logs = [self._log("agent", rid) for rid, _ in jobs]
        procs = self.spawner.spawn(
            [(rid, list(args), log) for (rid, args), log in zip(jobs, logs, strict=True)], env
        )
        children = [
            Child("agent", rid, proc, log)
            for (rid, _), proc, log in zip(jobs, procs, logs, strict=True)
        ]
        self.children.extend(children)
        return children

    def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM everyone still running, then SIGKILL whoever has not left after grace_s.

        A spawner still running goes too.
        """
        try:
            for c in self.children:
                if c.proc.poll() is None:
                    c.proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + grace_s
            for c in self.children:
                try:
                    c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    c.proc.kill()
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        c.proc.wait(timeout=grace_s)
        finally:
            self.close_spawner(grace_s)
            if self._subreaper:  # every adopted agent is reaped: adopt nobody else's orphans
                from relayswarm.spawner import stop_being_subreaper

                stop_being_subreaper()
                self._subreaper = False

    def records(self) -> list[dict[str, object]]:
        """result.json's ``processes``: every child, its pid beside this host's name."""
        host = socket.gethostname()
        return [
            {"role": c.role, "robot_id": c.robot_id, "pid": c.pid, "host": host}
            for c in self.children
        ]
