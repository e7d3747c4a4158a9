"""Shared helpers for the benchmarks: timing loops and the figure table / JSON output."""

from __future__ import annotations

import contextlib
import json
import os
import struct
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

# The benches measure the source tree they sit in, installed or not (a fresh clone).
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


@contextlib.contextmanager
def cpus_poll_when_idle() -> Iterator[None]:
    """Ask the kernel for 0 us wake-up latency (PM QoS) while the block runs: idle CPUs poll.

    On this machine (a Firecracker VM, cpuidle driver haltpoll, guest_halt_poll_ns=0) an idle
    vCPU halts, and a process woken on it then runs its first hundreds of microseconds cold
    (docs/performance.md, "In situ"). The request lasts while /dev/cpu_dma_latency is held
    open: closing it (or this process dying) restores the default. Needs root.
    """
    try:
        fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
    except OSError as err:
        raise SystemExit(f"--poll-idle needs write access to /dev/cpu_dma_latency: {err}") from None
    try:
        os.write(fd, struct.pack("i", 0))
        yield
    finally:
        os.close(fd)


def time_calls(
    fn: Callable[[], object], repeats: int, warmup: int = 20, gap_s: float = 0.0
) -> np.ndarray:
    """Wall seconds of each of `repeats` calls after `warmup` untimed ones.

    ``gap_s``: sleep that long before each call, as a robot's process waits for its next
    reading: the CPU idles (or runs other processes) and the call starts with cold caches.
    """
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    for k in range(repeats):
        if gap_s:
            time.sleep(gap_s)
        t0 = time.perf_counter()
        fn()
        out[k] = time.perf_counter() - t0
    return out


def report(
    title: str,
    rows: list[tuple[str, float, float]],
    unit: str,
    figures: dict[str, float],
    json_path: Path | None,
) -> None:
    """Print a table of (case, median, p90) and write the figures as JSON if asked."""
    print(title)
    print(f"{'case':<34}{'median ' + unit:>16}{'p90 ' + unit:>14}")
    for name, med, p90 in rows:
        print(f"{name:<34}{med:>16.2f}{p90:>14.2f}")
    if json_path is not None:
        json_path.write_text(json.dumps(figures, indent=2) + "\n")
        print(f"wrote {json_path}")
