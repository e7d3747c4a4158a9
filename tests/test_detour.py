"""The detour (agent/detour.py): a retreat blocked by a wall follows the wall round it.

Unit tests feed a trail by hand; the closed-loop test drives the anchored retreat through the
behaviour sets in the kinematic world of tests/miniworld.py, with the trail's next breadcrumbs
behind a wall (as drift puts them) and a door 8 m along it.
"""

from __future__ import annotations

import math

import numpy as np

from agent.anchoring import Anchoring, Retreat
from agent.behaviour_sets import BS0, BehaviourSets, Inputs
from agent.behaviours import DETOUR
from agent.behaviours.homing import Trail
from agent.detour import LEAVE_M, NEAR_M, STALL_S, Detour
from agent.motion import to_velocity
from common.radio import NominalRadio
from common.scenario import ControllerConfig
from tests.miniworld import ROOM, MiniWorld

DT = 0.2
STALL = round(STALL_S / DT)


def trail_to(x: float, y: float) -> Trail:
    """A trail whose next breadcrumb is at (x, y), the robot at the origin."""
    trail = Trail(cut_loops=True)
    trail.x, trail.y = x, y
    trail.clear()
    trail.x, trail.y = 0.0, 0.0  # how drift and a loop cut leave it: the crumb is far
    return trail


def settle(detour: Detour, trail: Trail, ticks: int) -> list[bool]:
    return [detour.update(trail) for _ in range(ticks)]


def test_a_retreat_that_gets_closer_never_detours() -> None:
    trail, detour = trail_to(0.0, -8.0), Detour(30.0, DT)
    for _ in range(3 * STALL):
        trail.x, trail.y = trail.x, trail.y - 0.05  # walking to it at 0.25 m/s
        assert not detour.update(trail)


def test_stalled_far_from_the_breadcrumb_follows_the_wall_until_closer() -> None:
    trail, detour = trail_to(0.0, -3.0), Detour(30.0, DT)
    active = settle(detour, trail, STALL + 1)  # the first look, then STALL_S without progress
    assert not any(active[:-1]) and active[-1]
    start = math.dist(trail.goal(), (trail.x, trail.y))  # type: ignore[arg-type]
    assert start > NEAR_M
    assert detour.update(trail)  # still following the wall
    # round the obstacle: the same breadcrumb, LEAVE_M closer
    trail.x, trail.y = trail.x, trail.y - (LEAVE_M + 0.01)
    assert not detour.update(trail)


def test_a_detour_ends_after_anchor_detour_s() -> None:
    trail, detour = trail_to(0.0, -3.0), Detour(4.0, DT)
    settle(detour, trail, STALL + 1)
    assert detour.active
    spell = [detour.update(trail) for _ in range(round(4.0 / DT))]
    assert all(spell[:-1]) and not spell[-1]


def test_stalled_beside_the_breadcrumb_skips_it() -> None:
    trail, detour = trail_to(0.0, -1.0), Detour(30.0, DT)
    goal = trail.goal()
    assert goal is not None and math.dist(goal, (trail.x, trail.y)) <= NEAR_M
    assert not any(settle(detour, trail, STALL + 1))
    assert trail.goal() != goal  # it lies in the wall: the next one is the goal


def test_off_by_default() -> None:
    assert ControllerConfig().anchor_detour_s == 0.0
    trail, detour = trail_to(0.0, -3.0), Detour(0.0, DT)
    assert not any(detour.update(trail) for _ in range(5 * STALL))


def _retreat(seed: int, detour_s: float, seconds: float) -> float:
    """Metres from the trail's start at the end: the retreat's goal is beyond the wall."""
    world = MiniWorld(ROOM, (-6.0, 1.0, 0.0))
    cfg = ControllerConfig(exploration="anchored", anchor_detour_s=detour_s)
    anchoring = Anchoring(cfg, robot_id=2, dt=world.dt)
    # drift: the trail says the robot came up from (-6, -2), straight through the wall
    anchoring.trail.x, anchoring.trail.y = 0.0, -3.0
    anchoring.trail.clear()
    for _ in range(30):
        anchoring.trail.move(0.0, 0.1, 0.0)
    sets = BehaviourSets(cfg, np.random.default_rng(seed), world.dt, robot_id=2)
    weak = {1: NominalRadio(p0_dbm=cfg.p0_dbm).threshold(cfg.anchor_link_m) - 3.0}
    heading = 0.0
    best = math.inf
    for _ in range(int(seconds / world.dt)):
        anchoring.observe(world.odometry, weak, in_bs2=False, rssi=weak)
        assert anchoring.homing is Retreat.WEAK
        heading += world.odometry[2]
        home = anchoring.direction()
        prox = world.proximity()
        inputs = Inputs(0.0, heading, world.odometry[2], prox, world.range, world.bumper, [], home)
        decision = sets.run(BS0, inputs._replace(detour=anchoring.detouring))
        if anchoring.detouring:
            assert decision.behaviour in (DETOUR, "collision-avoidance")
        v = to_velocity(decision.output, cfg)
        world.step(v.linear, v.angular)
        best = min(best, math.hypot(world.x + 6.0, world.y + 2.0))
    return best


def test_a_retreat_blocked_by_a_wall_gets_round_it_through_the_door() -> None:
    reached = [_retreat(seed, detour_s=30.0, seconds=300.0) for seed in range(6)]
    assert sum(d < 1.0 for d in reached) >= 5, reached
    # without the detour the robot stays pressed against the wall, 2-3 m from its goal
    assert _retreat(0, detour_s=0.0, seconds=300.0) > 2.0
