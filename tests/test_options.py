"""The scenario options are declared once (relayswarm/options.py) and every use follows them."""

from __future__ import annotations

from dataclasses import fields

import typer
from typer.testing import CliRunner

from common import scenario
from relayswarm.options import RunOptions, override_keys, scenario_options
from relayswarm.runconfig import resolve

EVERY = RunOptions(
    scenario="open",
    map="open",
    robots=3,
    c=2,
    bs2=False,
    bearing="oracle",
    seed=7,
    max_time=12.5,
    mode="realtime",
    closest_rule="filter-then-closest",
    exploration="tether",
    pf_kernel="numba",
    fail=("1@3", "2@4"),
    radio="measured-office",
    base="1,2",
    spawn="3,4,5",
)


def _parsed(args: list[str]) -> RunOptions:
    """What a command decorated with scenario_options hands its body for these arguments."""
    seen: list[RunOptions] = []
    app = typer.Typer()

    @app.command()
    @scenario_options()
    def cmd(opts: RunOptions, other: int = 0) -> None:
        seen.append(opts)

    result = CliRunner().invoke(app, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return seen[0]


def test_every_field_is_set_in_the_example() -> None:
    assert all(getattr(EVERY, f.name) != f.default for f in fields(RunOptions))


def test_as_args_parses_back_to_the_same_options() -> None:
    assert _parsed(EVERY.as_args()) == EVERY
    assert _parsed([]) == RunOptions()
    assert _parsed(["--bs2"]).bs2 is True and _parsed(["--no-bs2"]).bs2 is False


def test_given_names_the_flags_set() -> None:
    assert RunOptions(scenario=None).given() == []  # type: ignore[arg-type]
    assert RunOptions(seed=3, fail=("1@2",)).given() == ["--scenario", "--seed", "--fail"]


def test_each_override_names_a_scenario_key() -> None:
    keys = override_keys()
    assert keys["c"] == "controller.c" and keys["max_time"] == "max_time_s"
    values = {"map": "office", "bearing": "oracle", "mode": "realtime", "exploration": "tether"}
    values |= {"closest_rule": "filter-then-closest", "bs2": False}
    sc = scenario.load("office")
    for name, key in keys.items():
        value = values.get(name, getattr(EVERY, name))
        changed = sc.with_overrides(**{key: value})  # an unknown key would raise
        node = changed.model_dump()
        for part in key.split("."):
            node = node[part]
        assert node == value, key


def test_resolve_applies_the_options_over_extra_overrides() -> None:
    opts = RunOptions(scenario="office", c=2, seed=5, max_time=9.0, fail=("2@1",))
    sc, _, failures = resolve(opts, {"controller.c": 3, "radio.shadowing_sigma_db": 1.5})
    assert (sc.controller.c, sc.seed, sc.max_time_s) == (2, 5, 9.0)
    assert sc.radio.shadowing_sigma_db == 1.5
    assert [(f.robot_id, f.t) for f in failures] == [(2, 1.0)]


def test_keys_given_with_a_radio_preset_go_on_top_of_the_preset() -> None:
    """`--radio` then `--set` of a key the preset also sets: the key given wins (it was lost)."""
    opts = RunOptions(scenario="office", radio="measured-office")
    extra = {"controller.aggregation_dbm": -80.0, "radio.static_sigma_db": 3.0}
    sc, _, _ = resolve(opts, extra)
    assert sc.radio.preset == "measured-office" and sc.radio.path_loss_exponent == 3.45
    assert sc.controller.aggregation_dbm == -80.0 and sc.radio.static_sigma_db == 3.0
    assert sc.controller.dispersion_dbm == -73.0  # the preset's, where nothing was given
