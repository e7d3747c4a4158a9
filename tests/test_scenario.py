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


def test_a_scenario_inherits_its_base_and_overrides_key_by_key(tmp_path: Path) -> None:
    (tmp_path / "parent.toml").write_text(
        'base = "office"\nname = "parent"\nrobots = 7\n[controller]\nc = 2\n'
    )
    (tmp_path / "sub").mkdir()
    child = tmp_path / "sub" / "child.toml"
    child.write_text('base = "../parent.toml"\nname = "child"\n[controller]\nbs2 = false\n')
    s = scen.load(str(child))
    office = scen.load("office")
    assert (s.name, s.robots, s.controller.c, s.controller.bs2) == ("child", 7, 2, False)
    # everything else is the office's, down to the nested tables' other keys
    assert s.radio == office.radio and s.robot == office.robot
    assert s.controller.aggregation_m == office.controller.aggregation_m
    assert s.max_time_s == office.max_time_s


def test_the_shipped_buildings_are_the_office_but_for_name_and_map() -> None:
    office = scen.load("office").model_dump()
    for name in ("corridor", "twocorridor", "lshape"):
        building = scen.load(name).model_dump()
        assert (building["name"], building["map"]) == (name, name)
        assert {k: v for k, v in building.items() if k not in ("name", "map")} == {
            k: v for k, v in office.items() if k not in ("name", "map")
        }


def test_inheritance_errors_are_one_line(tmp_path: Path) -> None:
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text('base = "b.toml"\n')
    b.write_text('base = "a.toml"\n')
    with pytest.raises(ScenarioError, match="base cycle") as cycle:
        scen.load(str(a))
    own = tmp_path / "own.toml"
    own.write_text(f'base = "{own}"\n')
    with pytest.raises(ScenarioError, match="base cycle"):
        scen.load(str(own))
    missing = tmp_path / "missing.toml"
    missing.write_text('base = "nowhere"\n')
    with pytest.raises(
        ScenarioError, match=r"missing\.toml: base: unknown scenario 'nowhere'"
    ) as e:
        scen.load(str(missing))
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("base = 3\n")
    with pytest.raises(ScenarioError, match="base: must be"):
        scen.load(str(wrong))
    bad_child = tmp_path / "bad_child.toml"
    bad_child.write_text('base = "office"\n[controller]\nc = 0\n')
    with pytest.raises(ScenarioError, match=r"bad_child\.toml: controller\.c"):
        scen.load(str(bad_child))
    for err in (cycle.value, e.value):
        assert "\n" not in str(err)
