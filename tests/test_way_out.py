"""The way out (agent/way_out.py): a push outwards that a wall blocks follows the wall.

Unit tests feed the rule poses by hand; the closed-loop test drives BS1 with inward bearings
(agent/inward.py) in the kinematic world of tests/miniworld.py: a robot in a room whose wall
faces outwards, its one lower id too close, the door 8 m along the wall.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from agent.behaviour_sets import BS1, BehaviourSets, Inputs
from agent.behaviours import DISPERSION, WAY_OUT, Neighbour
from agent.behaviours.homing import Trail
from agent.inward import InwardBearings
from agent.motion import to_velocity
from agent.way_out import LEAVE_M, PROGRESS_M, STALL_S, WayOut
from common.messages import Observation
from common.scenario import ControllerConfig
from tests.miniworld import ROOM, MiniWorld

DT = 0.2
STALL = round(STALL_S / DT)
AT = (0.0, 5.0, 0.0)  # 5 m from the start


def test_a_push_that_gets_farther_out_never_follows_a_wall() -> None:
    way_out = WayOut(30.0, DT)
    for k in range(3 * STALL):
        assert not way_out.update(True, (0.0, 5.0 + 0.05 * k, 0.0))


def test_blocked_for_stall_s_follows_the_wall_until_farther_out() -> None:
    way_out = WayOut(30.0, DT)
    active = [way_out.update(True, AT) for _ in range(STALL + 1)]
    assert not any(active[:-1]) and active[-1]
    assert way_out.update(True, (3.0, 4.0, 0.0))  # round the wall: sideways, no farther out
    assert way_out.update(True, (0.0, 5.0 + LEAVE_M - 0.01, 0.0))
    assert not way_out.update(True, (0.0, 5.0 + LEAVE_M + 0.01, 0.0))


def test_sliding_along_a_wall_counts_only_the_distance_it_gains() -> None:
    way_out = WayOut(30.0, DT)
    slide = [way_out.update(True, (0.1 * k, 5.0, 0.0)) for k in range(STALL + 1)]
    # 2 m along a wall 5 m out gains 0.4 m of distance: more than PROGRESS_M only once
    assert math.hypot(0.1 * STALL, 5.0) - 5.0 > PROGRESS_M
    assert not slide[-1]
    assert any(way_out.update(True, (0.1 * STALL, 5.0, 0.0)) for _ in range(STALL + 1))


def test_a_spell_ends_after_anchor_way_out_s_and_starts_again_if_still_blocked() -> None:
    way_out = WayOut(4.0, DT)
    for _ in range(STALL + 1):
        way_out.update(True, AT)
    spell = [way_out.update(True, AT) for _ in range(round(4.0 / DT))]
    assert all(spell[:-1]) and not spell[-1]
    again = [way_out.update(True, AT) for _ in range(STALL)]  # from the spell's end
    assert not any(again[:-1]) and again[-1]


def test_a_tick_without_the_push_forgets_the_stall() -> None:
    way_out = WayOut(30.0, DT)
    for _ in range(STALL):
        assert not way_out.update(True, AT)
    assert not way_out.update(False, AT)
    assert not any(way_out.update(True, AT) for _ in range(STALL))
    for _ in range(STALL + 1):
        way_out.update(True, AT)
    assert way_out.active
    assert not way_out.update(False, AT)  # far enough from the routers before it: stop
    assert not way_out.active


def test_config_needs_the_anchored_mode_with_dispersion_from_lower_ids() -> None:
    assert ControllerConfig().anchor_way_out_s == 0.0
    ControllerConfig(exploration="anchored", anchor_disperse_from_lower=True, anchor_way_out_s=30)
    with pytest.raises(ValidationError, match="anchor_way_out_s needs"):
        ControllerConfig(exploration="anchored", anchor_way_out_s=30)
    with pytest.raises(ValidationError, match="anchor_way_out_s needs"):
        ControllerConfig(anchor_disperse_from_lower=True, anchor_way_out_s=30)
    with pytest.raises(ValidationError, match="anchor_way_out_leaves_only needs"):
        ControllerConfig(anchor_way_out_leaves_only=True)


def _pushed_out(
    seed: int, way_out_s: float, seconds: float, leaves_only: bool = False, leaf: bool = True
) -> tuple[float, set[str]]:
    """The lowest y reached (the door leads below y = 0) and the behaviours that won.

    The robot started at (-6, 6): outwards is straight down, into the room's bottom wall. Its
    one lower id is heard above S_d all the time, so eq. 1 pushes it outwards throughout.
    """
    world = MiniWorld(ROOM, (-6.0, 1.0, -math.pi / 2))
    cfg = ControllerConfig(
        exploration="anchored",
        anchor_disperse_from_lower=True,
        anchor_aggregate_to_lower=True,
        anchor_inward_bearings=True,
        anchor_way_out_s=way_out_s,
        anchor_way_out_leaves_only=leaves_only,
    )
    sets = BehaviourSets(cfg, np.random.default_rng(seed), world.dt, robot_id=2)
    _, s_d, s_rw = cfg.thresholds_dbm()
    close = s_d + 0.5
    assert close < s_rw  # not so close that random-walk takes over
    bearings = InwardBearings()
    pose = Trail()
    pose.x, pose.y, pose.theta = 0.0, -5.0, -math.pi / 2  # 5 m below the start, facing away
    bearings._pose.x, bearings._pose.y, bearings._pose.theta = pose.pose
    heading, lowest, won = 0.0, world.y, set()
    for tick in range(int(seconds / world.dt)):
        obs = Observation(tick, tick * world.dt, world.odometry, (), 2.0, False, {1: close})
        estimate = bearings.update(obs, [1])
        pose.move(*world.odometry)
        heading += world.odometry[2]
        neighbours = [Neighbour(1, close, estimate[1])]
        inputs = Inputs(
            tick * world.dt,
            heading,
            world.odometry[2],
            world.proximity(),
            world.range,
            world.bumper,
            neighbours,
            pose=pose.pose,
            leaf=leaf,
        )
        decision = sets.run(BS1, inputs)
        won.add(decision.behaviour)
        v = to_velocity(decision.output, cfg)
        world.step(v.linear, v.angular)
        lowest = min(lowest, world.y)
    return lowest, won


def test_a_push_into_a_wall_gets_round_it_through_the_door() -> None:
    runs = [_pushed_out(seed, way_out_s=30.0, seconds=300.0) for seed in range(6)]
    assert sum(y < -1.0 for y, _ in runs) >= 5, [y for y, _ in runs]
    assert all(WAY_OUT in won for _, won in runs)
    # without the way out, eq. 1 holds the robot against the wall, above the door's sill
    lowest, won = _pushed_out(0, way_out_s=0.0, seconds=300.0)
    assert lowest > -0.5 and DISPERSION in won and WAY_OUT not in won


def test_with_leaves_only_an_anchor_stays_and_a_leaf_gets_out() -> None:
    lowest, won = _pushed_out(0, way_out_s=30.0, seconds=300.0, leaves_only=True, leaf=False)
    assert lowest > -0.5 and WAY_OUT not in won  # someone is anchored to it: it holds
    runs = [_pushed_out(s, 30.0, 300.0, leaves_only=True, leaf=True) for s in range(3)]
    assert sum(y < -1.0 for y, _ in runs) >= 2, [y for y, _ in runs]
