"""`relayswarm experiment paper` stays runnable: a short run of every condition, two seeds."""

from __future__ import annotations

import json
from pathlib import Path

from tests.conftest import relayswarm


def test_short_experiment_writes_tables_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "exp"
    r = relayswarm(
        "experiment",
        "paper",
        "--runs",
        "2",
        "--max-time",
        "10",
        "--jobs",
        "2",
        "--out",
        str(out),
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads((out / "results.json").read_text())
    names = list(doc["conditions"])
    assert names == [
        "open c=2",
        "open c=3",
        "open c=4",
        "open c=5",
        "office BS1",
        "office BS2",
        "office BS2 pf",
    ]
    for name, cond in doc["conditions"].items():
        assert [run["seed"] for run in cond["runs"]] == [1, 2], name
        assert cond["summary"]["runs"] == 2
        assert cond["summary"]["coverage_m2"]["mean"] > 0
        assert all(run["sim_time_s"] == 10.0 for run in cond["runs"])
    assert doc["conditions"]["office BS1"]["runs"][0]["coverage_fraction"] is not None
    table = (out / "results.md").read_text()
    assert "| open c=2 | coverage_m2 |" in table and "204,847" in table  # the paper's figure
    for png in (
        "coverage_over_time.png",
        "min_connections.png",
        "runs/open_c2/s1/final.png",
        "runs/office_BS2/s2/final.png",
    ):
        assert (out / png).read_bytes()[:4] == b"\x89PNG", png
