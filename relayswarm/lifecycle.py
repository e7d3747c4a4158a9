"""How a relayswarm process lives and dies: with its launcher, and on SIGINT/SIGTERM.

A leaf module (nothing of ours below it): the world, the agents, the router, the spawner and the
launcher all use it. Every process the launcher starts asks the kernel for SIGTERM when its
parent dies (PR_SET_PDEATHSIG), so even a SIGKILLed launcher leaves no orphans.
"""

from __future__ import annotations

import ctypes
import math
import os
import signal
import sys
import threading
import time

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
    """SIGINT and SIGTERM set ``stop``, by way of ``signal.set_wakeup_fd`` and a thread.

    A handler that set the Event itself could deadlock: Python runs it between two bytecodes of
    the main thread, which may hold the Event's lock just then. A world SIGTERMed twice in
    quick succession hung inside ``Event.set()`` called from the first signal's handler. The
    interpreter's C-level handler writes the signal number to the wakeup fd, taking no lock,
    and the relay thread sets the Event. Call from the main thread (as signal.signal wants).
    """
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    stopping = {signal.SIGINT, signal.SIGTERM}

    def relay() -> None:
        while os.read(wake_r, 1)[0] not in stopping:  # another handled signal: not a stop
            pass
        stop.set()

    threading.Thread(target=relay, name="signal-relay", daemon=True).start()
    signal.set_wakeup_fd(wake_w, warn_on_full_buffer=False)
    for signum in stopping:
        signal.signal(signum, lambda signum, frame: None)  # the wakeup fd does the work
