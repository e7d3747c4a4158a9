"""tools/trace_run.py, the trace docs/results.md's analyses read, runs and says what it promises."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.e2e
def test_trace_has_every_robot_every_sample_and_the_worlds_verdict(tmp_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text(
        'base = "office"\nrobots = 4\n[controller]\nexploration = "anchored"\n'
        "anchor_release_s = 5.0\n"
    )
    out = tmp_path / "trace.jsonl"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    args = ["--scenario", str(scenario), "--seed", "3", "--max-time", "60", "--every", "5"]
    r = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "trace_run.py"), *args, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        env=env,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    samples = [json.loads(line) for line in out.read_text().splitlines()]
    assert [s["t"] for s in samples] == [5.0 * k for k in range(len(samples))]
    assert len(samples) >= 12  # 0 .. 55 s at least
    for s in samples:
        assert sorted(r["id"] for r in s["robots"]) == [1, 2, 3, 4]
    first, last = samples[0]["robots"], samples[-1]["robots"]
    assert all(r["behaviour"] == "wait" for r in first if r["id"] > 1)  # staggered release
    assert all(r["reach"] for r in last if r["anchors"])  # anchored to a lower id, linked
    assert "BS1" in r.stdout  # the net moves by state
