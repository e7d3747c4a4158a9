"""Wall-following-exploration (paper section 3.1), the behaviour that takes robots out of rooms.

The paper: "The robot follows the wall by turning a random angle and moving forward with a small
curvature until it bumps/detects the wall; once it does, it turns away a small angle and starts
moving forward with the same small curvature again until it bumps/detects the wall once more."

A three-state machine, restarted at every BS2 activation (:meth:`WallFollower.start`):

- SEEK (no wall known): straight ahead at full speed until a ray in the front half sees
  something within ``detect`` = ``wall_follow_detect_factor * avoid_distance_m``; the side
  of that ray becomes the followed side.
- TURN: rotate in place, away from the followed side, by an angle drawn uniformly from
  ``wall_follow_turn_deg`` (measured with odometry, with a time limit in case the robot is
  held), then ARC.
- ARC: forward at ``max_speed_mps`` with angular speed ``side * wall_follow_curvature * v``,
  bending towards the followed wall so the robot keeps coming back to it, until a ray in the
  sector ahead of the robot on the wall side (-20..+45 degrees, mirrored for a wall on the
  right) sees the wall within ``detect``: TURN again.

The result is a tight zigzag along the wall. Where the wall ends (a door jamb, an outer
corner) nothing is ahead any more and the arc wraps round the end, so the robot goes through
the door and follows the wall on the other side: that is what lets BS2 move robots from room
to room and along corridors. Two choices make this work and are measured in
tests/test_behaviours.py (a 1.5 m door within 90 s: 37 of seeds 0-39 measured, the test runs 10):
the curvature (default 1.2 /m, a 0.8 m turning radius; at 0.4 /m the arc cannot turn into a
1.5 m door and almost never takes it), and a sector that stops at 45 degrees on the wall side,
so a jamb beside the robot is "beside", not "ahead". The side is chosen at activation from the
nearest obstacle in range (the wall that blocked BS1) and kept for the episode; a ray straight
ahead or behind leaves the side to a coin toss.

Reads: ``Observation.proximity``, ``Observation.proximity_max_m``, the rotation of
``Observation.odometry``. Parameters: ``max_speed_mps``, ``max_turn_rps``,
``wall_follow_curvature``, ``wall_follow_turn_deg``, ``wall_follow_detect_factor``,
``avoid_distance_m``. Equation: none (section 3.1 prose). Output: a :class:`Velocity`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from enum import Enum

import numpy as np

from agent.behaviours import Velocity
from agent.behaviours.collision_avoidance import ray_angles
from common.scenario import ControllerConfig

SECTOR_BEHIND_DEG = 20.0  # detection sector on the far side of straight ahead
SECTOR_WALL_SIDE_DEG = 45.0  # on the wall side; beyond is "beside", where a door jamb is
SEEK_SECTOR_DEG = 90.0
_SIDE_EPS = 1e-6


@functools.cache
def _ahead_sector(n: int, side: int) -> np.ndarray:
    """The rays (of n) ahead of the robot on the wall side: -20..+45 degrees, mirrored."""
    relative = side * ray_angles(n)
    sector = (relative >= -math.radians(SECTOR_BEHIND_DEG)) & (
        relative <= math.radians(SECTOR_WALL_SIDE_DEG)
    )
    sector.setflags(write=False)
    return sector


class Phase(Enum):
    SEEK = "seek"
    TURN = "turn"
    ARC = "arc"


class WallFollower:
    """The SEEK / TURN / ARC machine; one episode per BS2 activation."""

    def __init__(self, config: ControllerConfig, rng: np.random.Generator, dt: float) -> None:
        self._cfg = config
        self._rng = rng
        self._dt = dt
        self._detect = config.wall_follow_detect_factor * config.avoid_distance_m
        self.phase = Phase.SEEK
        self.side = 0  # +1: wall on the left (bend CCW), -1: on the right, 0: not known yet
        self._turn_target = 0.0
        self._turned = 0.0
        self._turn_ticks = 0
        self._turn_limit = 0

    def start(self, proximity: Sequence[float], proximity_max_m: float) -> None:
        """Begin an episode: follow the nearest obstacle in sensor range, or seek one."""
        ranges = np.asarray(proximity, dtype=float)
        self.side = 0
        self.phase = Phase.SEEK
        if ranges.size and float(ranges.min()) < proximity_max_m:
            nearest = int(np.argmin(ranges))
            self.side = self._side_of(float(ray_angles(ranges.size)[nearest]))
            self._begin_turn()

    def step(self, proximity: Sequence[float], dtheta: float) -> Velocity:
        """Advance one tick; ``dtheta`` is the odometry rotation produced by the last command."""
        ranges = np.asarray(proximity, dtype=float)
        angles = ray_angles(ranges.size)
        if self.phase is Phase.TURN:
            self._turned += -self.side * dtheta
            self._turn_ticks += 1
            if self._turned >= self._turn_target - 1e-9 or self._turn_ticks > self._turn_limit:
                self.phase = Phase.ARC
        if self.phase is Phase.SEEK:
            seen = (np.abs(angles) <= math.radians(SEEK_SECTOR_DEG)) & (ranges < self._detect)
            if seen.any():
                nearest = int(np.flatnonzero(seen)[np.argmin(ranges[seen])])
                self.side = self._side_of(float(angles[nearest]))
                self._begin_turn()
        elif self.phase is Phase.ARC and self._wall_ahead(ranges, angles):
            self._begin_turn()
        return self._command()

    def _wall_ahead(self, ranges: np.ndarray, angles: np.ndarray) -> bool:
        sector = _ahead_sector(ranges.size, self.side)
        return bool((ranges[sector] < self._detect).any())

    def _command(self) -> Velocity:
        cfg = self._cfg
        if self.phase is Phase.SEEK:
            return Velocity(cfg.max_speed_mps, 0.0)
        if self.phase is Phase.TURN:
            remaining = max(self._turn_target - self._turned, 0.0)
            return Velocity(0.0, -self.side * min(cfg.max_turn_rps, remaining / self._dt))
        omega = min(cfg.wall_follow_curvature * cfg.max_speed_mps, cfg.max_turn_rps)
        return Velocity(cfg.max_speed_mps, self.side * omega)

    def _begin_turn(self) -> None:
        lo, hi = self._cfg.wall_follow_turn_deg
        self._turn_target = math.radians(float(self._rng.uniform(lo, hi)))
        self._turned = 0.0
        self._turn_ticks = 0
        # twice the nominal duration plus a second, for a robot that cannot rotate freely
        nominal_s = self._turn_target / self._cfg.max_turn_rps
        self._turn_limit = math.ceil((2.0 * nominal_s + 1.0) / self._dt)
        self.phase = Phase.TURN

    def _side_of(self, angle: float) -> int:
        s = math.sin(angle)
        if abs(s) < _SIDE_EPS:
            return 1 if self._rng.random() < 0.5 else -1
        return 1 if s > 0 else -1
