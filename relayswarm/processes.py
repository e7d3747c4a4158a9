"""Child processes that never outlive their parent, and stop cleanly on SIGINT/SIGTERM.

Every world and agent process the launcher starts dies with it (:mod:`relayswarm.lifecycle`);
the launcher itself stops every child on every way out (normal end, error, Ctrl-C).

With :meth:`ProcessGroup.start_spawner`, agents are forked by a pre-loaded spawner process
(:mod:`relayswarm.spawner`) instead of each starting a fresh interpreter. They are still this
process's children (it becomes a child subreaper, and adopts them), with the same parent-death
signal, and :class:`relayswarm.spawner.ForkedProcess` is their handle (pid, poll, wait,
signals), the part of ``Popen`` the launcher uses.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from relayswarm.lifecycle import PARENT_ENV
from relayswarm.spawner import AgentSpawner, become_subreaper, stop_being_subreaper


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

    def start_spawner(self, env: dict[str, str] | None = None) -> bool:
        """Fork agents from a pre-loaded spawner from now on (it starts loading at once).

        False (agents stay fresh interpreters) where this process cannot adopt them. ``env``:
        added to the spawner's environment (e.g. ``RELAYSWARM_PRELOAD``).
        """
        if self.spawner is None:
            if not become_subreaper():
                return False
            self._subreaper = True
            self.log_dir.mkdir(parents=True, exist_ok=True)
            self.spawner = AgentSpawner(self.log_dir / "spawner.log", self._env(env))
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
                stop_being_subreaper()
                self._subreaper = False

    def records(self) -> list[dict[str, object]]:
        """result.json's ``processes``: every child, its pid beside this host's name."""
        host = socket.gethostname()
        return [
            {"role": c.role, "robot_id": c.robot_id, "pid": c.pid, "host": host}
            for c in self.children
        ]
