"""`--radio` end to end: the real CLI, zenoh processes and in process, the same building."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import relayswarm, run_on_both_transports


@pytest.mark.e2e
def test_measured_office_same_result_over_zenoh_and_inproc(tmp_path: Path) -> None:
    """The static field lives in the world: both transports see the same building."""
    common = ["--robots", "5", "--max-time", "30", "--seed", "3", "--radio", "measured-office"]
    results = run_on_both_transports(tmp_path, *common)
    z, i = results["zenoh"], results["inproc"]
    assert z["robots_final"] == i["robots_final"]
    assert any(abs(r["x"] - 1.5) + abs(r["y"] - 15) > 0.5 for r in i["robots_final"])
    for res in (z, i):
        assert res["radio"]["preset"] == "measured-office"
        assert res["radio"]["static_sigma_db"] == 6.5
        assert res["radio"]["sensitivity_dbm"] == -85.0
        assert res["radio"]["mean_range_m"] == pytest.approx(28.137, abs=1e-3)
        assert 0 < res["signal_coverage_fraction"] <= 1
        assert res["connected_signal_coverage_fraction"] <= res["signal_coverage_fraction"]
        assert res["signal_coverage_m2"] == pytest.approx(3000 * res["signal_coverage_fraction"])
    assert z["signal_coverage_m2"] == i["signal_coverage_m2"]


@pytest.mark.e2e
def test_unknown_radio_preset_is_one_line_exit_2(tmp_path: Path) -> None:
    for cmd in (["run", "--transport", "inproc"], ["world"], ["experiment", "radio"]):
        r = relayswarm(*cmd, "--radio", "cave", "--out", str(tmp_path / "x"), timeout=60)
        assert r.returncode == 2, (cmd, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "itu-office, kind, measured-office" in lines[0], lines
