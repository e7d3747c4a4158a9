"""Cliff edges (agent/cliff.py): eq. 1 does not push a robot back to where it lost its anchors.

Unit tests mark and query cliffs by hand and drive the anchoring with hand-made readings; the
closed-loop test runs the whole controller in an open room of tests/miniworld.py, with a link to
its one lower id that steps down by 7 dB, below sensitivity, 10 m out: a wall's edge.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from agent.anchoring import Anchoring, link_floor_dbm
from agent.cliff import CLIFF_M, PUSHED_S, Cliffs
from agent.controller import Controller
from common.messages import Observation
from common.radio import NominalRadio
from common.scenario import ControllerConfig
from tests.miniworld import MiniWorld

DT = 0.2


def _next(cliffs: Cliffs, x: float, y: float) -> bool:
    """One tick on, as the anchoring steps it; then whether (x, y) is at a cliff."""
    cliffs.tick()
    return cliffs.at_cliff(x, y)


def test_a_mark_holds_within_cliff_m_for_keep_s_then_is_forgotten() -> None:
    cliffs = Cliffs(keep_s=10.0, dt=DT)
    assert not _next(cliffs, 0.0, 0.0)
    cliffs.pushed()
    cliffs.mark(0.0, 0.0)
    assert _next(cliffs, 0.9 * CLIFF_M, 0.0)
    assert not _next(cliffs, 1.1 * CLIFF_M, 0.0)
    held = [_next(cliffs, 0.0, 0.0) for _ in range(round(10.0 / DT))]
    assert all(held[:-2]) and not held[-1]  # 10 s of ticks from the mark, two of them above


def test_off_never_marks() -> None:
    cliffs = Cliffs(keep_s=0.0, dt=DT)
    cliffs.pushed()
    cliffs.mark(0.0, 0.0)
    assert not _next(cliffs, 0.0, 0.0)


def _config(**extra: object) -> ControllerConfig:
    return ControllerConfig(
        exploration="anchored",
        anchor_disperse_from_lower=True,
        anchor_aggregate_to_lower=True,
        anchor_inward_bearings=True,
        anchor_release_s=0.0,
        **extra,
    )


def _anchored_then_silent(pushed_until: int, follower: bool = True) -> Anchoring:
    """Robot 2 anchored to robot 1, 5 m out along x (eq. 1 moved it on the first
    ``pushed_until`` ticks of the walk), then robot 1 falls silent until a retreat starts.
    With ``follower``, robot 3 is heard strongly all along: robot 2 is not a leaf."""
    cfg = _config(anchor_cliff_s=60.0)
    anchoring = Anchoring(cfg, robot_id=2, dt=DT)
    strong = link_floor_dbm(cfg) + 6.0
    behind = {3: strong} if follower else {}
    both = {1: strong} | behind
    for _ in range(100):  # at the start no link is known yet (a share of 1/2): no mark
        anchoring.observe((0.0, 0.0, 0.0), both, in_bs2=False, rssi=both)
        assert not anchoring.at_cliff
    assert anchoring.homing is None
    for tick in range(50):
        anchoring.observe((0.1, 0.0, 0.0), both, in_bs2=False, rssi=both)
        if tick < pushed_until:
            anchoring.cliffs.pushed()
        assert anchoring.homing is None and not anchoring.at_cliff
    for _ in range(30):  # the neighbour table forgets robot 1
        anchoring.observe((0.0, 0.0, 0.0), behind, in_bs2=False, rssi=behind)
        if anchoring.homing is not None:
            return anchoring
    raise AssertionError("no retreat")


def test_a_retreat_soon_after_eq_1_moved_the_robot_marks_a_cliff_there() -> None:
    anchoring = _anchored_then_silent(pushed_until=50)
    assert anchoring.at_cliff
    behind = {3: link_floor_dbm(_config()) + 6.0}
    for _ in range(round(CLIFF_M / 0.1) + 1):  # walking back 1 m leaves the mark behind
        anchoring.observe((-0.1, 0.0, 0.0), behind, in_bs2=False, rssi=behind)
    assert not anchoring.at_cliff


def test_a_leaf_may_go_on_probing_and_a_retreat_long_after_a_push_marks_nothing() -> None:
    leaf = _anchored_then_silent(pushed_until=50, follower=False)  # it hears no higher id
    assert leaf.homing is not None and not leaf.at_cliff
    rested = round(PUSHED_S / DT) + 1  # 50 ticks walked, then none pushed: past PUSHED_S
    assert not _anchored_then_silent(pushed_until=50 - rested).at_cliff


def test_config_needs_the_anchored_mode() -> None:
    assert ControllerConfig().anchor_cliff_s == 0.0
    with pytest.raises(ValidationError, match="anchor_cliff_s needs"):
        ControllerConfig(anchor_cliff_s=60.0)


EDGE_M = 10.0  # the wall's edge, this far from robot 1: past it the link loses STEP_DB
STEP_DB = 7.0


def _at_the_edge(
    cliff_s: float, seconds: float, seed: int = 1, follower: bool = True
) -> tuple[int, float]:
    """Robot 2 pushed outwards from robot 1 at the origin: (times it went over the edge, share of
    the time it spent past it, where the link is below sensitivity). With ``follower``, robot 3
    is heard well all along: robot 2 is its anchor, not a leaf."""
    cfg = _config(anchor_cliff_s=cliff_s, rest_hysteresis_db=2.0, c=2)
    radio = NominalRadio(p0_dbm=cfg.p0_dbm)
    sensitivity = link_floor_dbm(cfg)
    _, s_d, _ = cfg.thresholds_dbm()
    assert radio.rssi(EDGE_M - 0.1) > s_d and radio.rssi(EDGE_M) - STEP_DB < sensitivity
    world = MiniWorld(
        [(-50, -50, 50, -50), (50, -50, 50, 50), (50, 50, -50, 50), (-50, 50, -50, -50)],
        (3.0, 0.0, 0.0),
    )
    world.dt = DT
    robot = Controller(cfg, robot_id=2, seed=seed, dt=DT)
    rng = np.random.default_rng(seed)
    crossings, past, was_past = 0, 0, False
    ticks = round(seconds / DT)
    for tick in range(ticks):
        d = math.hypot(world.x, world.y)
        mean = radio.rssi(d) - (STEP_DB if d >= EDGE_M else 0.0)
        reading = mean + rng.normal(0.0, 2.0)
        rssi = {1: reading} if reading >= sensitivity else {}
        if follower:
            rssi[3] = sensitivity + 6.0 + rng.normal(0.0, 2.0)
        obs = Observation(
            tick, tick * DT, world.odometry, world.proximity(), world.range, world.bumper, rssi
        )
        command = robot.step(obs)
        world.step(command.linear, command.angular)
        is_past = math.hypot(world.x, world.y) >= EDGE_M
        crossings += is_past and not was_past
        past += is_past
        was_past = is_past
    return crossings, past / ticks


def test_without_the_rule_the_robot_is_pushed_over_the_edge_again_and_again() -> None:
    for seed in (1, 2, 3):
        crossings, past = _at_the_edge(cliff_s=0.0, seconds=600.0, seed=seed)
        assert crossings >= 10 and past > 0.15, (seed, crossings, past)


def test_with_the_rule_it_rests_short_of_the_edge_until_the_mark_expires() -> None:
    for seed in (1, 2, 3):
        crossings, past = _at_the_edge(cliff_s=300.0, seconds=600.0, seed=seed)
        # once at first, once more when the mark expires (300 s): a few seconds each
        assert 1 <= crossings <= 2 and past < 0.03, (seed, crossings, past)


def test_a_leaf_goes_on_probing_the_edge() -> None:
    crossings, _ = _at_the_edge(cliff_s=300.0, seconds=600.0, follower=False)
    assert crossings >= 10
