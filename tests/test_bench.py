"""The benches run as documented (docs/performance.md) and write the figures they promise.

Tiny sizes, and no assertion on any time: a bench measures, a test only checks it works.
Each runs as ``python bench/X.py`` from the repository, the way the docs call it, with
PYTHONPATH cleared: a bench must find this tree by itself (a fresh clone needs no install).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def bench(script: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run(
        [sys.executable, str(ROOT / "bench" / script), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        env=env,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    return r


def positive(figures: dict[str, object], key: str) -> float:
    value = figures[key]
    assert isinstance(value, float | int) and math.isfinite(value) and value > 0, (key, value)
    return float(value)


@pytest.mark.e2e
def test_agent_step_writes_both_20_neighbour_medians(tmp_path: Path) -> None:
    out = tmp_path / "agent.json"
    r = bench("agent_step.py", "--repeats", "5", "--gap-ms", "1", "--json", str(out))
    figures = json.loads(out.read_text())
    for key in ("pf_20_neighbours_us", "oracle_20_neighbours_us"):
        positive(figures, key)
    assert figures["gap_ms"] == 1
    assert "pf, 20 neighbours" in r.stdout and "1 ms idle before each step" in r.stdout


@pytest.mark.e2e
def test_agent_step_times_the_anchored_line_with_and_without_the_filter(tmp_path: Path) -> None:
    out = tmp_path / "anchored.json"
    bench(
        "agent_step.py", "--repeats", "5", "--bearings", "anchored-pf-numba", "anchored-inward",
        "anchored-line", "--json", str(out),
    )  # fmt: skip
    figures = json.loads(out.read_text())
    for name in ("anchored_pf_numba", "anchored_inward", "anchored_line"):
        positive(figures, f"{name}_20_neighbours_us")


@pytest.mark.e2e
def test_world_step_writes_office_20_and_open_1000(tmp_path: Path) -> None:
    out = tmp_path / "world.json"
    bench("world_step.py", "--ticks", "3", "--cases", "office:20", "open:1000", "--json", str(out))
    figures = json.loads(out.read_text())
    positive(figures, "office_20_ms")
    positive(figures, "open_1000_ms")


@pytest.mark.e2e
def test_lockstep_runs_both_transports_and_measures_memory(tmp_path: Path) -> None:
    out = tmp_path / "lockstep.json"
    r = bench(
        "lockstep.py",
        "--robots",
        "3",
        "--max-time",
        "2",
        "--transports",
        "zenoh",
        "inproc",
        "--json",
        str(out),
    )
    figures = json.loads(out.read_text())
    for key in ("zenoh_3_ticks_per_s", "inproc_3_ticks_per_s", "zenoh_3_pss_mib"):
        positive(figures, key)
    assert figures["zenoh_3_processes"] == 4  # the world and one process per robot
    assert "inproc / zenoh ticks per s, N=3" in r.stdout


@pytest.mark.e2e
def test_inproc_writes_ticks_per_second_and_the_parts(tmp_path: Path) -> None:
    out = tmp_path / "inproc.json"
    r = bench("inproc.py", "--ticks", "5", "--warmup", "2", "--codec", "--json", str(out))
    figures = json.loads(out.read_text())
    assert figures["robots"] == 20 and figures["scenario"] == "office" and figures["codec"]
    for key in ("ticks_per_s", "world_ms_per_tick", "robots_ms_per_tick", "codec_ms_per_tick"):
        positive(figures, key)
    assert "robots" in r.stdout and "codec" in r.stdout
