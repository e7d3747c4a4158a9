"""`relayswarm experiment SUITE` stays runnable: short runs of every suite (paper: every
condition, two seeds; the others: a few conditions, one seed), and the runner's contracts."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from common import scenario
from relayswarm.experiment import (
    SUITES,
    _finished,
    _run_key,
    _slug,
    _zenoh_args,
    channel_label,
    in_channel,
    run_one,
    with_overrides,
)
from relayswarm.options import RunOptions
from relayswarm.runconfig import resolve
from tests.conftest import relayswarm

PNG = b"\x89PNG"
MAPS = ("office", "corridor", "twocorridor", "lshape")


@pytest.mark.e2e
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
    assert re.search(r"^experiment: 14 runs, 2 jobs, wall time [\d,]+\.\d s$", r.stdout, re.M)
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


def _short_suite(tmp_path: Path, suite: str, *only: str) -> dict[str, Any]:
    """`relayswarm experiment SUITE` for a few simulated seconds, one seed, a few conditions."""
    out = tmp_path / suite
    args = [a for name in only for a in ("--only", name)]
    r = relayswarm(
        "experiment", suite, "--runs", "1", "--max-time", "4", "--jobs", "2", "--out", str(out),
        *args, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads((out / "results.json").read_text())
    for name, cond in doc["conditions"].items():
        assert cond["summary"]["runs"] == 1, name
        assert cond["runs"][0]["sim_time_s"] == 4.0, name
        assert cond["summary"]["coverage_m2"]["mean"] > 0, name
        assert cond["groups"], name
        assert (out / "runs" / _slug(name) / "s1" / "final.png").read_bytes()[:4] == PNG, name
    assert (out / "coverage_over_time.png").read_bytes()[:4] == PNG
    doc["table"] = (out / "results.md").read_text()
    doc["out"] = out
    return doc


@pytest.mark.e2e
def test_ablations_suite_tables_and_bearing_error(tmp_path: Path) -> None:
    doc = _short_suite(tmp_path, "ablations", "c=2", "office BS2", "shadowing 8", "decay 0.5")
    names = list(doc["conditions"])
    assert names == [
        "open c=2 closest-then-filter",
        "open c=2 filter-then-closest",
        "open c=2 pf",
        "office BS2 pf (default)",
        "office BS2 oracle",
        "office shadowing 8 dB",
        "office acquiescence decay 0.5 /s",
    ]
    runs = {n: c["runs"][0] for n, c in doc["conditions"].items()}
    # the oracle's error is its own noise (10°): median of |N(0, 10°)| is 6.7°
    assert 3.0 < runs["office BS2 oracle"]["bearing_error_median_deg"] < 12.0
    assert runs["office BS2 pf (default)"]["bearing_error_p90_deg"] > 0
    assert "bearing_error_median_deg" not in runs["office shadowing 8 dB"]
    table = doc["table"]
    for title in ("### closest rule", "### bearings", "### radio", "### thresholds"):
        assert title in table
    assert "| office shadowing 8 dB | 1 |" in table and "bearing error median / p90" in table
    assert (doc["out"] / "c_trend_closest_rule.png").read_bytes()[:4] == PNG


@pytest.mark.e2e
def test_buildings_suite_runs_every_shipped_map(tmp_path: Path) -> None:
    doc = _short_suite(tmp_path, "buildings")
    assert list(doc["conditions"]) == ["corridor", "twocorridor", "lshape"]
    for name, cond in doc["conditions"].items():
        assert cond["runs"][0]["coverage_fraction"] is not None, name
    assert "| lshape | 1 |" in doc["table"]


@pytest.mark.e2e
def test_beyond_suite_defines_paper_and_tether_pairs(tmp_path: Path) -> None:
    names = [c.name for c in SUITES["beyond"]]
    assert names == [f"{m} {v}" for m in MAPS for v in ("paper", "tether")]
    doc = _short_suite(tmp_path, "beyond", "lshape")
    assert list(doc["conditions"]) == ["lshape paper", "lshape tether"]


@pytest.mark.e2e
def test_only_that_matches_nothing_is_a_usage_error() -> None:
    r = relayswarm("experiment", "buildings", "--only", "no such condition")
    assert r.returncode == 2 and "no condition matches" in r.stderr


def test_bearing_error_sampling_leaves_the_run_unchanged(tmp_path: Path) -> None:
    cond = next(c for c in SUITES["ablations"] if c.name == "office BS2 pf (default)")
    plain = replace(cond, bearing_error=False)
    sampled = run_one(cond, 3, 6.0, "inproc", tmp_path / "a")
    unsampled = run_one(plain, 3, 6.0, "inproc", tmp_path / "b")
    assert sampled["robots_final"] == unsampled["robots_final"]
    assert sampled["bearing_error_samples"] > 0 and "bearing_error_samples" not in unsampled


def test_zenoh_overrides_go_through_a_scenario_file(tmp_path: Path) -> None:
    cond = next(c for c in SUITES["ablations"] if c.name == "office shadowing 8 dB")
    args = _zenoh_args(cond, 2, 30.0, tmp_path)
    assert args[args.index("--scenario") + 1] == str(tmp_path / "scenario.toml")
    sc = scenario.load(str(tmp_path / "scenario.toml"))
    assert sc.radio.shadowing_sigma_db == 8.0
    assert sc == scenario.load("office").with_overrides(**{"radio.shadowing_sigma_db": 8.0})
    paper = next(c for c in SUITES["paper"] if c.name == "open c=3")
    args = _zenoh_args(paper, 1, None, tmp_path)  # the paper's conditions keep their flags
    assert args[args.index("--scenario") + 1] == "open" and "--c" in args


def test_zenoh_runs_keep_a_key_set_with_a_radio_preset(tmp_path: Path) -> None:
    """`--set controller.aggregation_dbm=-82` on a measured-office condition: the file and the
    `run --radio` that reads it both keep -82 (the preset used to overwrite it)."""
    cond = next(c for c in SUITES["connectivity"] if c.name == "office anchored measured-office")
    (cond,) = with_overrides([cond], {"controller.aggregation_dbm": -82.0})
    args = _zenoh_args(cond, 1, 30.0, tmp_path)
    radio = args[args.index("--radio") + 1]
    assert radio == "measured-office"
    opts = RunOptions(scenario=args[args.index("--scenario") + 1], radio=radio)
    sc, _, _ = resolve(opts)
    assert sc.radio.preset == "measured-office" and sc.controller.aggregation_dbm == -82.0
    assert sc.controller.dispersion_dbm == -73.0


@pytest.mark.e2e
def test_resume_reuses_finished_runs_and_tabulates_the_rest(tmp_path: Path) -> None:
    out = tmp_path / "abl"
    base = ("experiment", "ablations", "--max-time", "3", "--jobs", "1", "--out", str(out))
    r = relayswarm(*base, "--runs", "2", "--only", "c=2 closest", timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    first = json.loads((out / "results.json").read_text())["conditions"]
    r = relayswarm(
        *base, "--runs", "1", "--only", "c=3 closest", "--only", "c=2 closest", "--resume",
        timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert "open c=2 closest-then-filter seed 1: reused" in r.stderr
    doc = json.loads((out / "results.json").read_text())["conditions"]
    assert list(doc) == ["open c=2 closest-then-filter", "open c=3 closest-then-filter"]
    # seed 2 of c=2 is kept although --runs is 1; the header says the counts differ
    assert (
        doc["open c=2 closest-then-filter"]["runs"] == first["open c=2 closest-then-filter"]["runs"]
    )
    assert "Runs per condition: 1-2" in (out / "results.md").read_text()
    cond = next(c for c in SUITES["ablations"] if c.name == "open c=3 closest-then-filter")
    assert _finished(out / "runs" / _slug(cond.name) / "s1", _run_key(cond, 3.0)) is not None
    assert _finished(out / "runs" / _slug(cond.name) / "s1", _run_key(cond, 5.0)) is None


def test_a_child_runs_scenario_file_loads_back_to_the_same_scenario(tmp_path: Path) -> None:
    from common import scenario as scen
    from relayswarm.experiment import scenario_toml

    for name in ("office", "open", "lshape"):
        sc = scen.load(name).with_overrides(**{"controller.c": 3, "seed": 9})
        path = tmp_path / f"{name}.toml"
        path.write_text(scenario_toml(sc.model_dump()))
        assert scen.load(str(path)) == sc


@pytest.mark.e2e
def test_connectivity_suite_generated_floor_and_central_failure(tmp_path: Path) -> None:
    """Issue 13's suite: a generated floor per seed, the central router killed at mid-run."""
    out = tmp_path / "conn"
    r = relayswarm(
        *("experiment", "connectivity", "--runs", "1", "--max-time", "40", "--jobs", "2"),
        *("--out", str(out), "--only", "generated anchored", "--only", "office anchored central"),
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads((out / "results.json").read_text())
    gen = doc["conditions"]["generated anchored kind"]["runs"][0]
    assert gen["seed"] == 101  # the evaluation floors, not 1..K
    assert 0.0 <= gen["entry_room_fraction"] <= 1.0
    assert 0.0 <= gen["connected_time_fraction"] <= 1.0
    floor = out / "runs" / "generated_anchored_kind" / "s101" / "floor.geojson"
    assert json.loads(floor.read_text())["name"] == "gen-hospital-101"  # style by seed (101 % 4)
    failed = json.loads(
        (out / "runs" / "office_anchored_central_killed" / "s1" / "result.json").read_text()
    )
    assert [f["t"] for f in failed["failures"]] == [20.0]  # max time / 2
    assert failed["failures"][0]["reconnected_after_s"] is not None  # all bunched: at once
    md = (out / "results.md").read_text()
    assert "connectivity: generated floors" in md and "reconnected <= 300 s" in md
    assert (out / "connected_over_time.png").read_bytes().startswith(PNG)
    names = [c.name for c in SUITES["connectivity"]]
    assert {"office paper kind", "office tether kind", "office anchored kind"} <= set(names)


def test_the_progress_count_is_the_runs_planned_not_runs_times_conditions() -> None:
    """`[k/N]`: conditions with their own seeds run at most that many, whatever --runs says."""
    from relayswarm.experiment import planned_runs, select

    office, generated = select(SUITES["connectivity"], ["office anchored kind", "generated anc"])
    assert planned_runs([office], 20) == 10  # ten office seeds
    assert planned_runs([office, generated], 20) == 30  # and the twenty evaluation floors
    assert planned_runs([office, generated], 3) == 6
    assert planned_runs(SUITES["paper"], 2) == 2 * len(SUITES["paper"])


def test_tuning_floors_are_never_the_evaluation_floors() -> None:
    """`experiment tuning` runs the connectivity modes on floors 1-20; 101-120 stay unseen."""
    from relayswarm.experiment import planned_runs

    tuning = SUITES["tuning"]
    evaluation = [c for c in SUITES["connectivity"] if c.generated]
    assert [c.name for c in tuning] == ["tuning paper kind", "tuning tether kind",
                                        "tuning anchored kind"]  # fmt: skip
    assert all(c.generated and c.seeds == tuple(range(1, 21)) for c in tuning)
    assert [c.overrides for c in tuning] == [c.overrides for c in evaluation]
    assert not {s for c in tuning for s in c.seeds or ()} & {
        s for c in evaluation for s in c.seeds or ()
    }
    assert planned_runs(tuning, 6) == 18


def test_pf_kernel_reaches_every_run_of_a_suite() -> None:
    """`experiment --pf-kernel numba`: each run's options carry it, and its --resume key."""
    from relayswarm.experiment import run_options, with_overrides

    cond = next(c for c in SUITES["paper"] if c.name == "office BS2 pf")
    (fast,) = with_overrides([cond], {"controller.pf_kernel": "numba"})
    opts, rest = run_options(fast, 1, None)
    assert opts.pf_kernel == "numba" and rest == {}
    assert opts.as_args()[opts.as_args().index("--pf-kernel") + 1] == "numba"
    assert _run_key(fast, None) != _run_key(cond, None)
    assert run_options(cond, 1, None)[0].pf_kernel is None


@pytest.mark.e2e
def test_a_set_key_of_one_mode_is_judged_on_the_conditions_it_reaches(tmp_path: Path) -> None:
    # bearing_lower_ids_only is valid only in the anchored mode: a suite whose paper row would
    # get it is refused before any run, naming the row; the anchored row alone takes it
    sets = ("--set", "controller.anchor_disperse_from_lower=true")
    sets += ("--set", "controller.anchor_aggregate_to_lower=true")
    sets += ("--set", "controller.bearing_lower_ids_only=true")
    base = ("experiment", "tuning", "--runs", "1", "--max-time", "2", "--jobs", "1", *sets)
    r = relayswarm(*base, "--out", str(tmp_path / "all"), timeout=120)
    assert r.returncode == 2, r.stderr[-3000:]
    assert "tuning paper kind" in r.stderr and "bearing_lower_ids_only needs" in r.stderr
    assert not (tmp_path / "all").exists()
    out = tmp_path / "anchored"
    r = relayswarm(*base, "--only", "tuning anchored kind", "--out", str(out), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    key = json.loads((out / "runs" / "tuning_anchored_kind" / "s1" / "condition.json").read_text())
    assert key["overrides"]["controller.bearing_lower_ids_only"] is True


@pytest.mark.e2e
def test_pf_kernel_and_set_runs_are_not_reused_for_the_reference_kernel(tmp_path: Path) -> None:
    out = tmp_path / "k"
    base = ("experiment", "paper", "--runs", "1", "--max-time", "2", "--jobs", "1")
    base += ("--out", str(out), "--only", "office BS2 pf")
    sets = ("--set", "controller.anchor_detour_s=30", "--set", "controller.bs2=true")
    r = relayswarm(*base, "--pf-kernel", "numba", *sets, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    key = json.loads((out / "runs" / "office_BS2_pf" / "s1" / "condition.json").read_text())
    assert key["overrides"]["controller.pf_kernel"] == "numba"
    assert key["overrides"]["controller.anchor_detour_s"] == 30  # --set: read as TOML
    assert key["overrides"]["controller.bs2"] is True
    r = relayswarm(*base, "--resume", timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "reused" not in r.stderr  # a numba run is no numpy run
    key = json.loads((out / "runs" / "office_BS2_pf" / "s1" / "condition.json").read_text())
    assert "controller.pf_kernel" not in key["overrides"]
    r = relayswarm("experiment", "paper", "--pf-kernel", "fortran", timeout=60)
    assert r.returncode == 2 and "fortran" in r.stderr
    for bad, named in (("controller.nope=1", "controller.nope"), ("c", "KEY=VALUE")):
        r = relayswarm("experiment", "paper", "--set", bad, timeout=60)
        assert r.returncode == 2 and named in r.stderr, r.stderr


def test_conditions_under_radio_are_named_for_the_channel_they_run_in() -> None:
    moved = {c.name: c for c in in_channel(SUITES["connectivity"], "measured-office")}
    gen = moved["generated anchored measured-office"]
    assert gen.radio == "measured-office" and gen.seeds == tuple(range(101, 121))
    assert gen.groups == ("connectivity: generated floors 101-120 (one run each), measured-office",)
    assert moved["office anchored measured-office"].groups == (
        "connectivity: office, measured-office channel",
    )
    assert "office anchored central killed measured-office" in moved  # no channel named: added
    assert not any(re.search(r"\bkind\b", n) for n in moved)
    # the suite's own kind and measured-office rows of one mode are one condition now
    assert len(moved) == len(SUITES["connectivity"]) - 12
    assert channel_label("generated anchored kind", "itu-office") == "generated anchored itu-office"
    assert channel_label("anchored", "itu-office") == "anchored"  # an --only filter: unchanged


@pytest.mark.e2e
def test_an_experiment_under_radio_tabulates_its_runs_under_that_channel(tmp_path: Path) -> None:
    out = tmp_path / "mo"
    base = ("experiment", "tuning", "--runs", "1", "--max-time", "2", "--jobs", "1")
    base += ("--radio", "measured-office", "--out", str(out))
    r = relayswarm(*base, "--only", "tuning anchored kind", timeout=300)  # the suite's own name
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads((out / "results.json").read_text())
    assert list(doc["conditions"]) == ["tuning anchored measured-office"]
    key = json.loads(
        (out / "runs" / "tuning_anchored_measured-office" / "s1" / "condition.json").read_text()
    )
    assert key["radio"] == "measured-office"
    assert "tuning: generated floors 1-20 (one run each), measured-office" in r.stdout
    r = relayswarm(*base, "--only", "tuning anchored measured-office", "--resume", timeout=300)
    assert r.returncode == 0 and "reused the finished run" in r.stderr, r.stderr[-3000:]


def test_radio_refuses_to_merge_two_different_conditions_into_one_name() -> None:
    kind, measured = [c for c in SUITES["connectivity"] if c.name.startswith("office paper ")][:2]
    assert (kind.name, measured.name) == ("office paper kind", "office paper measured-office")
    other = replace(measured, overrides={"controller.c": 3})
    with pytest.raises(
        ValueError, match="two different conditions named 'office paper itu-office'"
    ):
        in_channel((kind, other), "itu-office")
    for suite in SUITES.values():  # no suite of ours has such a pair
        for preset in ("kind", "measured-office", "itu-office"):
            in_channel(suite, preset)
