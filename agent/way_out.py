"""Way out (beyond the paper, ``anchored`` mode, ``anchor_way_out_s``): a push outwards that a wall
blocks follows the wall until the robot is farther out.

Rule, on each BS1 tick on which dispersion (eq. 1, from lower ids) wants to move the robot, with
r its dead-reckoned distance from its own start point:

- progress: r grew by :data:`PROGRESS_M` past the farthest so far; without progress for
  :data:`STALL_S` the push is *blocked*;
- blocked: follow the wall (:class:`agent.behaviours.wall_following.WallFollower`) for up to
  ``anchor_way_out_s``, and leave as soon as r is :data:`LEAVE_M` past where the spell began;
- any tick on which dispersion does not want to move the robot (it is far enough from the
  routers before it, or aggregation pulls it back, or a retreat, random-walk or BS2 has the
  wheels) ends the spell and forgets the progress.

Why. With inward bearings (:mod:`agent.inward`) eq. 1 pushes straight away from the start, so a
robot in a room whose far wall faces outwards presses against that wall: collision-avoidance
and dispersion take turns and it goes nowhere. On hospital tuning floor 9 (kind channel, the
session 25 line) seven of the twenty robots spent 57-85 % of the last 5,000 s of the run in
dispersion or collision-avoidance, the network's tip among them, pressed against one wall from
3,600 s to the end (docs/results.md, session 26). BS2's wall-following is the paper's way out
of a room, but it starts only once acquiescence has built up, runs its fixed 40 s whether or
not the robot got out, and then BS1 pushes the robot back against the same wall. Following a
wall until the goal is closer and then leaving it is the Bug family's rule (Lumelsky &
Stepanov), as in :mod:`agent.detour` for a blocked retreat; here the goal is "farther out".

Leaves only (``anchor_way_out_leaves_only``): only a robot that hears no higher id at the link
floor (:mod:`agent.leaf`) counts as pushed. A router that others are anchored to and that
leaves along a wall drags their links with it; on tuning floor 2 (a warehouse, kind) the rule
for everyone ended with half the routers cut off along the outer wall, for leaves only with
all connected (docs/results.md, session 26).

Reads: the dead-reckoned pose (:class:`agent.behaviours.homing.Trail` of
:class:`agent.anchoring.Anchoring`, from ``Observation.odometry``) and its leaf verdict.
Parameters: ``anchor_way_out_s`` (0: off), ``anchor_way_out_leaves_only``.
"""

from __future__ import annotations

import math

# the detour's stall and leave figures, read here as "farther out": STALL_S pushed without
# PROGRESS_M of progress is blocked; the spell ends LEAVE_M farther out than where it began
from agent.detour import LEAVE_M, PROGRESS_M, STALL_S

__all__ = ["LEAVE_M", "PROGRESS_M", "STALL_S", "WayOut"]


class WayOut:
    """Stall detection on a push outwards, and the wall-following spell that gets round it."""

    def __init__(self, way_out_s: float, dt: float) -> None:
        self._stall_ticks = max(1, round(STALL_S / dt))
        self._spell_ticks = max(1, round(way_out_s / dt))
        self.reset()

    def reset(self) -> None:
        """Dispersion lets go: the next push is judged afresh."""
        self.active = False  # following a wall this tick
        self._best = -math.inf
        self._stalled = 0
        self._left = 0
        self._start = 0.0

    def update(self, pushed: bool, pose: tuple[float, float, float]) -> bool:
        """True: follow the wall this tick instead of obeying eq. 1.

        ``pushed``: dispersion wants to move the robot this tick; ``pose``: odometry since the
        start.
        """
        if not pushed:
            self.reset()
            return False
        r = math.hypot(pose[0], pose[1])
        if self.active:
            self._left -= 1
            if self._left <= 0 or r >= self._start + LEAVE_M:
                self.reset()
                self._best = r
            return self.active
        if r > self._best + PROGRESS_M:
            self._best, self._stalled = r, 0
            return False
        self._stalled += 1
        if self._stalled < self._stall_ticks:
            return False
        self.active, self._left, self._start = True, self._spell_ticks, r
        return True
