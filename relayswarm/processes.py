"""Child processes that never outlive their parent.

Every world and agent process the launcher starts asks the kernel for SIGTERM when its parent
dies (PR_SET_PDEATHSIG), so even a SIGKILLed launcher leaves no orphans; the launcher itself
stops every child on every way out (normal end, error, Ctrl-C).
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

PARENT_ENV = "RELAYSWARM_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Called early in a child: exit (SIGTERM) when the launcher that started us goes away."""
    parent = os.environ.get(PARENT_ENV)
    if not parent or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except OSError:
        return
    if str(os.getppid()) != parent:  # the parent died before we asked
        os.kill(os.getpid(), signal.SIGTERM)


@dataclass
class Child:
    role: str
    robot_id: int | None
    proc: subprocess.Popen[bytes]
    log: Path

    @property
    def pid(self) -> int:
        return self.proc.pid


@dataclass
class ProcessGroup:
    log_dir: Path
    children: list[Child] = field(default_factory=list)

    def spawn(
        self,
        role: str,
        robot_id: int | None,
        args: Sequence[str],
        env: dict[str, str] | None = None,
    ) -> Child:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        name = role if robot_id is None else f"{role}-{robot_id}"
        log = self.log_dir / f"{name}.log"
        child_env = os.environ | {PARENT_ENV: str(os.getpid())} | (env or {})
        with log.open("wb") as fh:
            proc = subprocess.Popen(
                [sys.executable, "-m", "relayswarm", *args],
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                env=child_env,
            )
        child = Child(role, robot_id, proc, log)
        self.children.append(child)
        return child

    def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM everyone still running, then SIGKILL whoever has not left after grace_s."""
        for c in self.children:
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for c in self.children:
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()

    def records(self) -> list[dict[str, object]]:
        return [{"role": c.role, "robot_id": c.robot_id, "pid": c.pid} for c in self.children]
