"""Bad input on the command line: exit status 2 and one line that names the problem."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conftest import relayswarm


def _map(tmp: Path, features: list[dict]) -> str:
    path = tmp / "m.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return str(path)


def _spawn() -> dict:
    return {
        "type": "Feature",
        "properties": {"kind": "spawn", "radius": 2.0},
        "geometry": {"type": "Point", "coordinates": [0, 0]},
    }


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--robots", "0"], "--robots"),
        (["--c", "-1"], "--c"),
        (["--scenario", "warehouse"], "warehouse"),
        (["--map", "/nonexistent/map.geojson"], "map.geojson"),
        (["--bearing", "psychic"], "--bearing"),
        (["--fail", "banana"], "--fail"),
        (["--fail", "99@10", "--robots", "3"], "robot 99"),
        (["--listen", "nowhere"], "endpoint"),
        (["--run-id", "a/b"], "run id"),
        (["--exploration", "teleport"], "--exploration"),
    ],
)
@pytest.mark.e2e
def test_bad_options_exit_2_with_one_line(args: list[str], needle: str) -> None:
    r = relayswarm("run", "--transport", "inproc", *args, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    assert needle in lines[0]
    assert "Traceback" not in r.stderr


@pytest.mark.e2e
def test_bad_maps_exit_2(tmp_path: Path) -> None:
    cases = {
        "no base": [_spawn()],
        "unknown kind": [
            _spawn(),
            {
                "type": "Feature",
                "properties": {"kind": "lava"},
                "geometry": {"type": "Point", "coordinates": [0, 0]},
            },
        ],
    }
    for needle, features in cases.items():
        r = relayswarm(
            "run", "--transport", "inproc", "--map", _map(tmp_path, features), timeout=60
        )
        assert r.returncode == 2, (needle, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert "Traceback" not in r.stderr
    not_json = tmp_path / "x.geojson"
    not_json.write_text("{ this is not json")
    r = relayswarm("run", "--transport", "inproc", "--map", str(not_json), timeout=60)
    assert r.returncode == 2 and "JSON" in r.stderr


@pytest.mark.e2e
def test_more_robots_than_the_spawn_holds_is_a_clear_error_in_both_transports(
    tmp_path: Path,
) -> None:
    # the office's spawn is drawn for its floor (the open scenario's grows with N instead)
    args = ("--scenario", "office", "--robots", "50", "--max-time", "1")
    r = relayswarm("run", "--transport", "inproc", *args, "--out", str(tmp_path / "i"))
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [
        "error: cannot place 50 robots in the spawn area of map 'office' (16.0 m^2) at least "
        "0.6 m apart, 0.2 m clear of walls and away from the base: at most 36 fit (--robots 36 "
        "or fewer, or a larger spawn: robot.spawn_area_per_robot_m2 grows it with N)"
    ]
    # over zenoh the same line and status, found before any process starts
    r = relayswarm("run", *args, "--out", str(tmp_path / "z"))
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines()[0].startswith("error: cannot place 50 robots")
    assert "Traceback" not in r.stderr and not (tmp_path / "z").exists()


@pytest.mark.e2e
def test_bad_scenario_file_exits_2(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text("robots = 3\n[controller]\nc = 0\n")
    r = relayswarm("run", "--scenario", str(f), timeout=60)
    assert r.returncode == 2 and "controller.c" in r.stderr


@pytest.mark.parametrize("scenario", ["corridor", "twocorridor", "lshape"])
@pytest.mark.e2e
def test_shipped_building_scenarios_run_by_name_in_either_exploration_mode(
    tmp_path: Path, scenario: str
) -> None:
    for mode in ("paper", "tether"):
        out = tmp_path / mode
        done = relayswarm(
            *("run", "--transport", "inproc", "--scenario", scenario, "--exploration", mode),
            *("--robots", "4", "--max-time", "5", "--out", str(out)),
        )
        assert done.returncode == 0, done.stderr
        result = json.loads((out / "result.json").read_text())
        assert (result["scenario"], result["exploration"]) == (scenario, mode)
        assert result["ticks"] > 0
