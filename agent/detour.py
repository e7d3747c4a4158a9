"""Detour (beyond the paper, ``anchor_detour_s``): a retreat blocked by a wall follows the wall.

Why. The anchored mode walks its run-long trail back (:mod:`agent.anchoring`), but dead
reckoning drifts metres over a run, so the next breadcrumb can lie behind a wall: the robot
then sits pressed against it, homing and collision-avoidance taking turns, cut off, for
hundreds of seconds (office seed 6: a sixth of the cut-off router-seconds; docs/results.md,
sessions 7 and 9). Steering at the radio bearing instead lost connectivity (session 7); the
paper's own way round walls is BS2's wall-following, and following a wall until the goal is
closer is the Bug family's rule (Lumelsky & Stepanov) for reaching a goal with proximity
sensing only.

The rule, on each tick of a retreat that steers at a breadcrumb at distance d:

- progress: d fell by :data:`PROGRESS_M` since the best so far; without progress for
  :data:`STALL_S` the retreat is *stalled*;
- stalled within :data:`NEAR_M` of the breadcrumb: take it as reached (it lies in the wall
  the robot is pressed against) and go on to the next;
- stalled farther: follow the wall for up to ``anchor_detour_s``, and leave as soon as the
  breadcrumb is :data:`LEAVE_M` closer than where the detour began.

Reads: the trail (:class:`agent.behaviours.homing.Trail`), built from ``Observation.odometry``.
Parameters: ``anchor_detour_s`` (0: off, the retreat only ever homes).
"""

from __future__ import annotations

import math

from agent.behaviours.homing import Trail

STALL_S = 10.0  # no progress for this long: the way to the breadcrumb is blocked
PROGRESS_M = 0.25  # closer by this much is progress
NEAR_M = 1.5  # a breadcrumb this close but out of reach is in the wall: skip it
LEAVE_M = 1.0  # the detour ends once the breadcrumb is this much closer


class Detour:
    """Stall detection on the way back, and the wall-following spell that gets round it."""

    def __init__(self, detour_s: float, dt: float) -> None:
        self.enabled = detour_s > 0
        self._stall_ticks = max(1, round(STALL_S / dt))
        self._detour_ticks = max(1, round(detour_s / dt))
        self.reset()

    def reset(self) -> None:
        """A new retreat, or a new breadcrumb: judge progress from here."""
        self.active = False  # following a wall this tick
        self._goal: tuple[float, float] | None = None
        self._best = math.inf
        self._stalled = 0
        self._left = 0
        self._start = math.inf

    def update(self, trail: Trail) -> bool:
        """After :meth:`Trail.home`: True to follow the wall this tick, not steer at the crumb."""
        if not self.enabled:
            return False
        goal = trail.goal()
        if goal is None:
            self.reset()
            return False
        if goal != self._goal:  # a breadcrumb reached (or a loop cut): progress, a new goal
            self.reset()
            self._goal = goal
        distance = math.hypot(goal[0] - trail.x, goal[1] - trail.y)
        if self.active:
            self._left -= 1
            if self._left <= 0 or distance <= self._start - LEAVE_M:
                self.reset()
                self._goal = goal
            return self.active
        if distance < self._best - PROGRESS_M:
            self._best, self._stalled = distance, 0
            return False
        self._stalled += 1
        if self._stalled < self._stall_ticks:
            return False
        if distance <= NEAR_M:
            trail.skip()  # the breadcrumb is in the wall: the next one is the goal
            self.reset()
            return False
        self.active, self._left, self._start = True, self._detour_ticks, distance
        return True
