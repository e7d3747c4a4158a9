"""Shared helpers for the benchmarks: timing loops and the figure table / JSON output."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

# The benches measure the source tree they sit in, installed or not (a fresh clone).
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def time_calls(fn: Callable[[], object], repeats: int, warmup: int = 20) -> np.ndarray:
    """Wall seconds of each of `repeats` calls after `warmup` untimed ones."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    for k in range(repeats):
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
