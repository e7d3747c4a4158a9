"""A pre-loaded agent spawner: import the agent program once, fork one process per robot.

Why: a fresh ``python -m relayswarm agent`` spends ~0.4 s of CPU before its first claim, almost
all of it importing (numpy, pydantic, typer, the agent modules, compiled from source when
bytecode caching is off); 100 of them on 2 busy cores took ~50 s to reach tick 0. This process
(``python -m relayswarm.spawner_main``, started by the launcher) imports all that once, opens no
zenoh session and starts no thread of its own, then forks on request: each child is robot K's
own OS process running the unchanged agent program (``relayswarm.cli.main`` with the
arguments ``relayswarm agent ...`` would get), which opens its own zenoh session after the fork.

The agents are the launcher's children, as without the spawner: the launcher makes itself a
child subreaper (PR_SET_CHILD_SUBREAPER) before it starts the spawner, and the spawner forks
each agent through a short-lived intermediate process, so that the agent is adopted by the
launcher the moment the intermediate exits. Only then does the agent ask for SIGTERM when
its parent dies (``die_with_parent``, as every agent does), so the launcher waits for it,
reaps it, sees its real exit status, signals it by pid, and a dead launcher takes it along,
exactly as for a ``subprocess.Popen`` child. The spawner itself is needed only while agents
are being started; it dies with the launcher too. Each agent's command line
(``/proc/PID/cmdline``, ``ps``) is rewritten to the agent's, so tools that look for
``relayswarm agent --robot-id K`` still find it.

Protocol, one JSON object per line. Launcher -> stdin: ``{"robot_id", "args", "log", "env"}``.
Spawner -> stdout: ``{"event": "ready", "pid"}`` once loaded, then ``{"event": "spawned",
"robot_id", "pid"}`` per request (``pid`` null when that fork failed). The spawner leaves when
its stdin closes or on SIGTERM.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import importlib
import json
import os
import queue
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

import setproctitle

from relayswarm.lifecycle import die_with_parent

Entry = Callable[[], object]  # what a forked agent runs: the CLI's main, with sys.argv set

PRELOAD = (  # beside the CLI, which spawner_main imports
    "relayswarm.processes",
    "agent.drivers.sim",
    "agent.runner",
    "agent.controller",
    "common.zenoh_config",
    "zenoh",
)
# more modules to pre-load, comma-separated (the launcher sets it for the scenario); each
# one's warm_up(), if it has one, runs here too (agent.pf_numba: load the compiled kernels once)
PRELOAD_ENV = "RELAYSWARM_PRELOAD"
ADOPTION_TIMEOUT_S = 10.0
_PR_SET_CHILD_SUBREAPER = 36


def become_subreaper() -> bool:
    """Adopt the orphans of our descendants (Linux >= 3.4): the spawner's agents become ours."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def stop_being_subreaper() -> None:
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)


def set_cmdline(argv: list[str]) -> None:
    """Show argv as this process's command line (``ps``, ``/proc/PID/cmdline``): display only.

    setproctitle writes it over the spawner's own argv and environment area. The spawner's
    argv is short and an agent's is longer, so the kernel sees a rewritten title (its last argv
    byte is no longer NUL) and returns it up to its end; psutil and ps split it at the spaces.
    """
    setproctitle.setproctitle(" ".join(argv))


def _send(event: dict[str, Any]) -> None:
    """One line to the launcher; a launcher that is gone is not an error (we are stopping)."""
    with contextlib.suppress(BrokenPipeError):
        os.write(1, (json.dumps(event) + "\n").encode())


def _agent(request: dict[str, Any], launcher: int, middle: int, entry: Entry) -> NoReturn:
    """Runs in the forked agent: wait to be adopted, become robot K's agent; never returns.

    ``middle`` is the intermediate's pid, passed in: reading our parent's pid here could
    already give the launcher's, if the intermediate was quicker.
    """
    code: int = 1
    argv = ["relayswarm", *request["args"]]
    try:
        set_cmdline([sys.executable, "-m", *argv])  # first: ps shows an agent from the start
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        log = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.dup2(log, 1)
        os.dup2(log, 2)
        os.close(log)
        os.close(devnull)
        deadline = time.monotonic() + ADOPTION_TIMEOUT_S
        while os.getppid() == middle and time.monotonic() < deadline:
            time.sleep(0.0005)  # the intermediate is leaving; then we are the launcher's
        if os.getppid() != launcher:
            print(f"error: not adopted by the launcher (pid {launcher})", file=sys.stderr)
            os._exit(1)
        os.environ.update(request.get("env") or {})
        sys.argv = argv
        try:
            entry()  # die_with_parent() in there now watches the launcher, our parent
            code = 0
        except SystemExit as done:
            code = done.code if isinstance(done.code, int) else (0 if done.code is None else 1)
            if isinstance(done.code, str):
                print(done.code, file=sys.stderr)
    except BaseException:
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(code)


def _fork_agent(request: dict[str, Any], launcher: int, entry: Entry) -> int | None:
    """Fork the agent through an intermediate that exits at once (so the launcher adopts it)."""
    r, w = os.pipe()
    middle = os.fork()
    if middle == 0:
        try:
            os.close(r)
            me = os.getpid()
            pid = os.fork()
            if pid == 0:
                os.close(w)
                _agent(request, launcher, me, entry)
            os.write(w, str(pid).encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as reply:
        answer = reply.read()
    os.waitpid(middle, 0)
    return int(answer) if answer else None


def serve(entry: Entry) -> int:
    """Read requests until stdin closes; fork one agent each; report its pid."""
    launcher = os.getppid()

    def on_term(signum: int, frame: object) -> None:
        raise SystemExit(0)

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C: the launcher stops the run
    signal.signal(signal.SIGTERM, on_term)
    _send({"event": "ready", "pid": os.getpid()})
    buffer = b""
    while True:
        chunk = os.read(0, 65536)
        if not chunk:
            return 0
        buffer += chunk
        while b"\n" in buffer:
            line, buffer = buffer.split(b"\n", 1)
            if line.strip():
                request = json.loads(line)
                pid = _fork_agent(request, launcher, entry)
                _send({"event": "spawned", "robot_id": request.get("robot_id"), "pid": pid})


def main(entry: Entry) -> int:
    """The spawner process (``python -m relayswarm.spawner_main``): die with the launcher,
    pre-load, serve; each forked agent runs ``entry`` (the CLI's main) on its own argv."""
    die_with_parent()
    for module in PRELOAD:
        __import__(module)
    for name in filter(None, os.environ.get(PRELOAD_ENV, "").split(",")):
        module = importlib.import_module(name)
        if hasattr(module, "warm_up"):
            module.warm_up()
    # The agents' garbage collector then leaves the pre-loaded objects alone instead of
    # touching (and so copying) every shared page on its first full collection.
    gc.freeze()
    return serve(entry)


# ---------------------------------------------------------------- the launcher's side


class SpawnerFailed(RuntimeError):
    """The spawner process is gone or did not answer; the message quotes its log."""


class ForkedProcess:
    """The launcher's handle on an agent the spawner forked and the launcher adopted.

    The agent is the launcher's own child, so this is the part of ``subprocess.Popen`` the
    launcher uses, over the same calls: ``waitpid`` for the status (the pid stays ours, a
    zombie, until we reap it, so signalling it by pid is safe until then), ``kill`` to signal.
    """

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: gone, status unknown
                self.returncode = -255
            else:
                if pid == self.pid:
                    self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Block until the agent exits (its pidfd becomes readable), at most ``timeout`` s."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(f"agent pid {self.pid}", timeout or 0.0)
            try:
                fd = os.pidfd_open(self.pid)
            except ProcessLookupError:  # reaped elsewhere: the next poll() says so
                continue
            try:
                select.select([fd], [], [], left)
            finally:
                os.close(fd)
        return code

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class AgentSpawner:
    """Starts ``python -m relayswarm.spawner`` and has it fork agents for this process.

    The caller must be a child subreaper (:func:`become_subreaper`) before creating it.
    """

    def __init__(self, log: Path, env: dict[str, str]) -> None:
        self.log = log
        with log.open("wb") as fh:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "relayswarm.spawner_main"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=fh,
                env=env,
            )
        self._ready = threading.Event()
        self._events: queue.SimpleQueue[dict[str, Any] | None] = queue.SimpleQueue()
        self._reader = threading.Thread(target=self._read, name="spawner-events", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        """Follow the spawner's events until it exits."""
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                event = json.loads(line)
            except ValueError:
                continue
            if event.get("event") == "ready":
                self._ready.set()
            elif event.get("event") == "spawned":
                self._events.put(event)
        self._ready.set()
        self._events.put(None)

    def _failed(self, what: str) -> SpawnerFailed:
        tail = "\n".join(self.log.read_text(errors="replace").splitlines()[-15:])
        return SpawnerFailed(f"the agent spawner {what}:\n{tail or '(no log)'}")

    def spawn(
        self,
        jobs: list[tuple[int | None, list[str], Path]],
        env: dict[str, str] | None = None,
        timeout_s: float = 60.0,
    ) -> list[ForkedProcess]:
        """Fork one agent per (robot_id, args, log) job, running ``relayswarm ARGS``.

        All requests go out in one write and the pids are collected afterwards: on a
        saturated machine each request-reply round trip would wait for the scheduler.
        """
        if not self._ready.wait(timeout_s) or self.proc.poll() is not None:
            raise self._failed("did not start" if self.proc.poll() is None else "exited")
        lines = [
            json.dumps({"robot_id": rid, "args": list(args), "log": str(log), "env": env or {}})
            for rid, args, log in jobs
        ]
        assert self.proc.stdin is not None
        procs: list[ForkedProcess] = []
        try:
            self.proc.stdin.write(("\n".join(lines) + "\n").encode())
            self.proc.stdin.flush()
            deadline = time.monotonic() + timeout_s
            while len(procs) < len(jobs):
                event = self._events.get(timeout=max(0.0, deadline - time.monotonic()))
                if event is None or event.get("pid") is None:
                    break
                procs.append(ForkedProcess(int(event["pid"])))
        except (BrokenPipeError, queue.Empty):
            pass
        if len(procs) < len(jobs):
            for p in procs:  # no half-started runs: the caller's stop_all never saw these
                p.kill()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(timeout=5.0)
            raise self._failed(f"forked {len(procs)} of {len(jobs)} agents")
        return procs

    def close(self, grace_s: float = 5.0) -> None:
        """No more agents: the spawner exits (SIGKILL after grace_s). Its agents are not its."""
        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        try:
            self.proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=5.0)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
