"""Inward bearings (agent/inward.py): every neighbour is taken to lie towards the robot's start,
by dead reckoning; the estimator on hand-made odometry, then the anchored forces it steers."""

from __future__ import annotations

import math

import pytest

from agent.controller import Controller
from agent.inward import InwardBearings
from common.messages import Observation
from common.scenario import ControllerConfig

DT = 0.2
FREE = (2.0,) * 16
HEARD = 60  # ticks of steady reception before a new neighbour counts (agent/reception.py)


def _obs(tick: int, odometry: tuple[float, float, float], heard: dict[int, float]) -> Observation:
    truth = {n: 0.0 for n in heard}  # the simulator's truth says "ahead": nothing may read it
    return Observation(tick, tick * DT, odometry, FREE, 2.0, False, heard, truth)


def test_the_start_lies_behind_then_where_odometry_puts_it() -> None:
    est = InwardBearings()
    assert est.update(_obs(0, (0.0, 0.0, 0.0), {}), [2, 4]) == {2: math.pi, 4: math.pi}
    for tick in range(1, 61):  # 6 m straight ahead
        bearings = est.update(_obs(tick, (0.1, 0.0, 0.0), {}), [2, 4])
    assert bearings[2] == pytest.approx(-math.pi) and bearings[4] == bearings[2]
    bearings = est.update(_obs(61, (0.0, 0.0, math.pi / 2), {}), [4])  # turned left, to face +y
    assert bearings == {4: pytest.approx(math.pi / 2)}  # the start (-x) is on its left
    for tick in range(62, 102):  # 4 m along +y, world frame: the start is at (-6, -4) from here
        bearings = est.update(_obs(tick, (0.1, 0.0, 0.0), {}), [4])
    assert bearings[4] == pytest.approx(math.atan2(-4.0, -6.0) - math.pi / 2 + 2.0 * math.pi)
    assert est.update(_obs(102, (0.0, 0.0, 0.0), {}), []) == {}  # nobody present, nobody given


def _config(**extra: object) -> ControllerConfig:
    return ControllerConfig(
        exploration="anchored",
        anchor_disperse_from_lower=True,
        anchor_aggregate_to_lower=True,
        anchor_inward_bearings=True,
        anchor_release_s=0.0,
        anchor_floor_dbm=-75.0,  # 11 dB below S_a: a link weaker than S_a still anchors
        c=2,
        rssi_smoothing=1.0,
        **extra,
    )


def _carried(cfg: ControllerConfig, heard: dict[int, float]) -> Controller:
    """Robot 5 carried 6 m along +x from its start, facing away from it, then held still."""
    ctl = Controller(cfg, robot_id=5, seed=1, dt=DT)
    for tick in range(HEARD + 5):
        odo = (0.1, 0.0, 0.0) if tick < 60 else (0.0, 0.0, 0.0)
        ctl.step(_obs(tick, odo, heard))
    assert ctl.exploration.homing is None and ctl.behaviour_set == "BS1"
    return ctl


def test_eq1_pushes_outwards_and_eq2_pulls_back_whatever_the_truth_says() -> None:
    cfg = _config()
    s_a, s_d, s_rw = cfg.thresholds_dbm()
    ctl = _carried(cfg, {3: (s_d + s_rw) / 2.0})  # too close to lower id 3: eq. 1
    assert ctl.behaviour == "dispersion"
    cmd = ctl.step(_obs(HEARD + 5, (0.0, 0.0, 0.0), {3: (s_d + s_rw) / 2.0}))
    assert cmd.linear > 0.0 and cmd.angular == pytest.approx(0.0, abs=1e-9)  # straight on, out
    # lower id 3 weaker than S_a (above the link floor + margin): eq. 2 turns it back inwards
    weak = s_a - 2.0
    ctl = _carried(cfg, {3: weak})
    assert ctl.behaviour == "aggregation"
    cmd = ctl.step(_obs(HEARD + 5, (0.0, 0.0, 0.0), {3: weak}))
    assert cmd.linear == pytest.approx(0.0) and abs(cmd.angular) == cfg.max_turn_rps
    # a higher id too close pushes nobody: eq. 1 reads lower ids only
    assert _carried(cfg, {3: (s_a + s_d) / 2.0, 7: (s_d + s_rw) / 2.0}).behaviour == "stop"


def test_no_filter_runs_every_bearing_is_the_way_back() -> None:
    ctl = _carried(_config(bearing="pf"), {1: -60.0, 3: -62.0})
    assert ctl.telemetry().bearings == {1: pytest.approx(-math.pi), 3: pytest.approx(-math.pi)}


@pytest.mark.parametrize(
    "config",
    [
        {"exploration": "paper"},
        {"exploration": "anchored", "anchor_disperse_from_lower": True},
        {"exploration": "anchored", "anchor_aggregate_to_lower": True},
    ],
)
def test_inward_bearings_need_both_forces_from_lower_ids(config: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="anchor_inward_bearings needs"):
        ControllerConfig(anchor_inward_bearings=True, **config)


def test_inward_bearings_and_the_passing_cone_exclude_each_other() -> None:
    with pytest.raises(ValueError, match="cannot go with anchor_inward_bearings"):
        _config(anchor_follow_newest=True, anchor_pass_cone_deg=60.0)
