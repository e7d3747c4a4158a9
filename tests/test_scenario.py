"""Scenario files: validated into frozen objects; every problem names its key."""

from __future__ import annotations

from pathlib import Path

import pytest

from common import scenario as scen
from common.radio import NominalRadio
from common.scenario import ScenarioError


def test_builtins_load_with_the_papers_thresholds() -> None:
    office = scen.load("office")
    s_a, s_d, s_rw = office.controller.thresholds_dbm()
    radio = NominalRadio(p0_dbm=-40.0)
    assert s_a == pytest.approx(radio.rssi(16.0)) and s_d == pytest.approx(radio.rssi(15.0))
    # 20 log10(16/15): the band between S_a and S_d is only about half a dB wide
    assert s_d - s_a == pytest.approx(0.5606, abs=1e-3)
    assert s_rw > s_d > s_a > office.radio.sensitivity_dbm
    open_ = scen.load("open")
    assert open_.radio.range_m == 100.0 and open_.controller.aggregation_m == 80.0


def test_nominal_radio_round_trip() -> None:
    radio = NominalRadio(p0_dbm=-40.0)
    assert radio.rssi(10.0) == pytest.approx(-60.0)  # -40 - 20 log10(10)
    assert radio.distance(-60.0) == pytest.approx(10.0)


@pytest.mark.parametrize(
    ("data", "names"),
    [
        ({"robots": 0}, "robots"),
        ({"controller": {"c": -1}}, "controller.c"),
        ({"colour": "red"}, "colour: unknown key"),
        ({"radio": {"range_m": -5}}, "radio.range_m"),
        ({"controller": {"aggregation_m": 10.0, "dispersion_m": 15.0}}, "thresholds"),
        ({"mode": "fast"}, "mode"),
    ],
)
def test_bad_values_name_the_key(data: dict, names: str) -> None:
    with pytest.raises(ScenarioError, match=names):
        scen.from_dict(data)


def test_files(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="does not exist"):
        scen.load(str(tmp_path / "nope.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text("robots = [")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        scen.load(str(bad))
    with pytest.raises(ScenarioError, match="unknown scenario"):
        scen.load("warehouse")
    good = tmp_path / "mine.toml"
    good.write_text('name = "mine"\nrobots = 3\n[controller]\nc = 2\n')
    s = scen.load(str(good))
    assert (s.robots, s.controller.c, s.map) == (3, 2, "office")


def test_overrides_are_validated_and_frozen() -> None:
    s = scen.load("office").with_overrides(**{"controller.c": 2, "robots": 6, "seed": None})
    assert (s.controller.c, s.robots) == (2, 6)
    with pytest.raises(ScenarioError, match="robots"):
        s.with_overrides(robots=0)
    with pytest.raises(Exception):  # noqa: B017 - pydantic's frozen error type
        s.robots = 3  # type: ignore[misc]
