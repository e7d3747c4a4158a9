"""Shared test helpers: run the real CLI, wait on conditions with a deadline, reap processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import psutil
import pytest

# numpy picks its exp/log/sin kernels by CPU at import, and its AVX-512 ones round differently
# from the AVX2 ones: the controller streams recorded on an AVX2 machine
# (tests/test_recorded_streams.py) replay bit for bit only with the same kernels. Pinned here,
# before anything imports numpy, for this process and every process a test starts; names a CPU
# lacks are ignored.
NUMPY_KERNELS_PINNED = "X86_V4 AVX512_ICL AVX512_SPR"
os.environ.setdefault("NPY_DISABLE_CPU_FEATURES", NUMPY_KERNELS_PINNED)

CLI = [sys.executable, "-m", "relayswarm"]


def relayswarm(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*CLI, *args], capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL
    )


def wait_for(cond: Callable[[], Any], timeout: float, what: str, every: float = 0.05) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def interruptible() -> None:
    """``preexec_fn`` for a process the test will Ctrl-C: SIGINT back to its default.

    A shell starts a background job (``bash .ci/run &``) with SIGINT ignored, an ignored signal
    stays ignored across exec, and Python then installs no KeyboardInterrupt handler: the
    launcher under test would never see the Ctrl-C (a terminal's foreground job always does).
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def read_result(out: Path) -> dict[str, Any]:
    return json.loads((out / "result.json").read_text())


def run_on_both_transports(tmp_path: Path, *args: str) -> dict[str, dict[str, Any]]:
    """`relayswarm run ARGS` over zenoh and in process; each transport's result.json."""
    results = {}
    for transport in ("zenoh", "inproc"):
        out = tmp_path / transport
        r = relayswarm("run", *args, "--transport", transport, "--out", str(out), timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
        results[transport] = read_result(out)
    return results


@pytest.fixture
def reaper() -> Iterator[list[subprocess.Popen[bytes]]]:
    """Popen objects appended here, and their children, are killed after the test, pass or fail."""
    procs: list[subprocess.Popen[bytes]] = []
    yield procs
    for p in procs:
        kill_tree(p)


def kill_tree(p: subprocess.Popen[bytes]) -> None:
    """SIGKILL a process we started and all its descendants, by pid, then reap it."""
    try:
        family = [psutil.Process(p.pid), *psutil.Process(p.pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        family = []
    for q in family:
        try:
            q.kill()
        except psutil.NoSuchProcess:
            pass
    p.wait(timeout=10)


@pytest.fixture(autouse=True)
def _processes_only_in_e2e_tests(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch):
    """A test that starts an OS process must say so (``@pytest.mark.e2e``).

    Then ``pytest -m "not e2e"`` is a process-free run by construction: an unmarked test that
    reaches ``subprocess`` or ``os.fork`` (multiprocessing, the spawner) fails on the spot.
    """
    if request.node.get_closest_marker("e2e") is None:
        where = request.node.nodeid

        def refuse(*_args: Any, **_kwargs: Any) -> Any:
            raise AssertionError(f"{where} starts an OS process: mark it @pytest.mark.e2e")

        monkeypatch.setattr(subprocess.Popen, "_execute_child", refuse)
        monkeypatch.setattr(os, "fork", refuse)
    yield
