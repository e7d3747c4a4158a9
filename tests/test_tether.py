"""The tether (agent/tether.py) and homing (agent/behaviours/homing.py), closed-loop on a unicycle.

The robot's true pose is integrated here from the commands the behaviours produce; the
behaviours see only odometry increments and RSSI computed from the true distance, as in the
world server.
"""

from __future__ import annotations

import math

import pytest

from agent.acquiescence import Acquiescence, Attempt
from agent.behaviours.homing import REACHED_M, Trail
from agent.motion import to_velocity
from agent.tether import Homing, Tether
from common.radio import NominalRadio
from common.scenario import ControllerConfig

DT = 0.1
CFG = ControllerConfig(exploration="tether", tether_margin_db=1.0, acquiescence_min_neighbours=2)
RADIO = NominalRadio(p0_dbm=CFG.p0_dbm)


class Unicycle:
    """True pose; odometry is the increment in the previous robot frame (noise-free here)."""

    def __init__(self, x: float, y: float, theta: float = 0.0) -> None:
        self.x, self.y, self.theta = x, y, theta

    def drive(self, linear: float, angular: float) -> tuple[float, float, float]:
        dtheta = angular * DT
        dx = linear * DT
        self.x += math.cos(self.theta) * dx
        self.y += math.sin(self.theta) * dx
        self.theta += dtheta
        return (dx, 0.0, dtheta)


def rssi_at(robot: Unicycle, anchor: tuple[float, float]) -> float:
    return RADIO.threshold(math.hypot(robot.x - anchor[0], robot.y - anchor[1]))


def test_trail_retraces_the_path_around_a_corner_not_the_diagonal() -> None:
    robot, trail = Unicycle(0.0, 0.0), Trail()
    trail.clear()
    for turn in (0.0, math.pi / 2):  # 5 m east, turn left in place, 5 m north
        trail.move(*robot.drive(0.0, turn / DT))
        for _ in range(100):
            trail.move(*robot.drive(0.5, 0.0))
    assert len(trail) > 15
    visited: list[tuple[float, float]] = []
    for _ in range(2000):
        vector = trail.home()
        if vector is None:
            break
        v = to_velocity(vector, CFG)
        trail.move(*robot.drive(v.linear, v.angular))
        visited.append((robot.x, robot.y))
    else:
        pytest.fail("homing never finished")
    assert math.hypot(robot.x, robot.y) < REACHED_M + 0.1  # back at the start
    near_corner = min(math.hypot(x - 5.0, y) for x, y in visited)
    assert near_corner < 0.6  # it went back through the corner
    off_diagonal = max(abs(x - y) for x, y in visited)
    assert off_diagonal > 4.0  # a straight line home would keep |x - y| small


def test_exploring_robot_never_breaks_its_anchor_link() -> None:
    """Drive away from the anchor (as wall-following might); the tether turns it back in time."""
    s_a = CFG.thresholds_dbm()[0]
    lost_m = CFG.aggregation_m * 10 ** (CFG.tether_margin_db / 20)
    restored_m = CFG.aggregation_m * 10 ** (CFG.tether_margin_db / 40)
    anchor = (0.0, 0.0)
    robot = Unicycle(10.0, 0.0)
    tether = Tether(CFG)
    heard = {1: rssi_at(robot, anchor), 2: s_a + 10.0}
    tether.start_episode(heard)
    assert tether.anchors == (1, 2)
    farthest, ended_at = 0.0, None
    odometry = (0.0, 0.0, 0.0)
    for tick in range(3000):
        heard = {1: rssi_at(robot, anchor), 2: s_a + 10.0}
        if tether.observe(odometry, heard, in_bs2=ended_at is None):
            ended_at = tick
        if ended_at is None:
            odometry = robot.drive(0.5, 0.0)  # exploring: straight away from the anchor
        else:
            vector = tether.direction()
            if vector is None:
                break
            v = to_velocity(vector, CFG)
            odometry = robot.drive(v.linear, v.angular)
        farthest = max(farthest, math.hypot(robot.x, robot.y))
    assert ended_at is not None, "the tether never ended the episode"
    assert tether.homing is None
    assert farthest < lost_m + 0.5 * DT + 1e-6  # stretched by the margin, never broken (20 m)
    assert math.hypot(robot.x, robot.y) <= restored_m + 1e-6


def test_a_robot_that_hears_nobody_walks_back_until_it_hears_someone() -> None:
    tether = Tether(CFG)
    s_a = CFG.thresholds_dbm()[0]
    assert not tether.observe((0.0, 0.0, 0.0), {1: s_a + 5, 2: s_a + 5}, in_bs2=False)  # safe
    for _ in range(20):
        tether.observe((0.1, 0.0, 0.0), {1: s_a - 0.5}, in_bs2=False)  # moving on, one weak link
    assert tether.homing is None
    tether.observe((0.1, 0.0, 0.0), {}, in_bs2=False)
    assert tether.homing is Homing.ALONE
    vector = tether.direction()
    assert vector is not None and vector.x < -0.99  # straight back
    tether.observe((0.0, 0.0, 0.0), {1: s_a - 0.5}, in_bs2=False)
    assert tether.homing is None and tether.direction() is None


def test_paper_mode_has_no_tether() -> None:
    tether = Tether(ControllerConfig())
    s_a = ControllerConfig().thresholds_dbm()[0]
    tether.start_episode({1: s_a + 5})
    assert tether.anchors == ()
    for _ in range(50):
        assert not tether.observe((0.1, 0.0, 0.0), {}, in_bs2=True)
    assert tether.homing is None and tether.direction() is None


def test_an_episode_the_tether_cuts_short_does_not_grow_patience() -> None:
    cfg = ControllerConfig(acquiescence_growth=1.5, acquiescence_threshold=1.0)
    acq = Acquiescence(cfg, DT)
    for _ in range(10):
        acq.record(Attempt.INTERRUPTED, 0.0)
        acq.update(0.0, strong_neighbours=5, bs2_running=False)
    assert acq.reached()
    acq.update(0.0, strong_neighbours=5, bs2_running=True)
    acq.abort()
    acq.update(0.0, strong_neighbours=5, bs2_running=True)
    assert acq.exhausted() and acq.threshold == pytest.approx(1.0)  # cut short: unchanged
    for _ in range(10):
        acq.record(Attempt.INTERRUPTED, 0.0)
        acq.update(0.0, strong_neighbours=5, bs2_running=False)
    while not acq.exhausted():
        acq.update(0.0, strong_neighbours=5, bs2_running=True)
    assert acq.threshold == pytest.approx(1.5)  # spent: patience grows


def _square(trail: Trail, side_m: float) -> None:
    """Drive a square (counter-clockwise, 0.1 m steps) back to where it started."""
    for _ in range(4):
        for _ in range(round(side_m / 0.1)):
            trail.move(0.1, 0.0, 0.0)
        trail.move(0.0, 0.0, math.pi / 2)


def test_a_closed_loop_is_cut_so_the_way_back_skips_it() -> None:
    lengths = {}
    for cut in (True, False):
        trail = Trail(cut_loops=cut)
        trail.clear()
        for _ in range(30):  # 3 m out along x
            trail.move(0.1, 0.0, 0.0)
        out = len(trail)
        _square(trail, 2.0)  # an 8 m loop that ends where it began
        lengths[cut] = len(trail) - out
    assert lengths[False] >= 12  # a crumb every 0.5-0.6 m of the loop
    assert lengths[True] <= 2  # the loop is gone: the way back is the 3 m out
