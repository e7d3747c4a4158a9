"""Cliff edges (beyond the paper, ``anchored`` mode, ``anchor_cliff_s``): eq. 1 does not push a
robot back to where it lost its anchors.

Rule. Where a retreat starts (the robot was anchored on the tick before and its anchors fell
below floor + margin, :mod:`agent.anchoring`) within :data:`PUSHED_S` of eq. 1 last moving it,
the robot marks its dead-reckoned position as a *cliff*, and keeps the mark for
``anchor_cliff_s``. While it is within :data:`CLIFF_M` of a marked cliff and is not a leaf
(some higher id is heard at the link floor, :mod:`agent.leaf`), dispersion (eq. 1) is inactive:
the robot rests there, unless aggregation, random-walk, a retreat or BS2 moves it.

Why. A wall's edge is a step in a link's RSSI: the kind channel's walls take 3-4 dB at once,
more than the 2.5 dB between S_d and the link floor. A robot still above S_d next to the edge
is pushed past it by eq. 1, and its anchor link falls below sensitivity in one step. It notices
within a few seconds, walks back a few decimetres, is anchored again, and eq. 1, which still
reads its anchor above S_d, pushes it over the edge again. On warehouse tuning floor 6 (kind,
session 26's line) robot 1 did so against the base's link again and again from 2,820 s to
4,720 s, the world's mean channel at -66.1 dBm against a sensitivity of -66.0 each time it was
past the edge, and each time the 18 routers beyond it were cut off. There, and on hospital
floor 9, 96 % and 81 % of the cut-off router-seconds had a cut subtree's root that had itself
just moved out of its anchor's reach or still counted itself anchored past it (docs/results.md,
session 27). The robot cannot see the edge coming, but it can remember where it fell off one.
Dead reckoning drifts metres over a run, but only centimetres over the minutes a mark is kept.

Only a push marks (a retreat within :data:`PUSHED_S` of eq. 1 moving the robot): a robot whose
anchor walked away has found no edge. Only a robot others are anchored to rests (it is not a
leaf, :mod:`agent.leaf`): a leaf that falls off an edge cuts off nobody else, and leaves are the
network's explorers. Tuning floors 1-10, marks kept 300 s and 1 m wide: with every retreat
marking and every robot resting, connected disc coverage fell from 86.4 to 80.1 %; with leaves
free, to 82.0 %. With only pushes marking, marks 1.5 m wide and kept 1,200 s: 83.7 %, with the
cut-off router-seconds down from 1,604 to 225 a run (docs/results.md, session 27). A held push
does not count as blocked: counted so (acquiescence builds, BS2 takes the robot round), floors
1-7 fell to 72.7 % and floor 1 ended 35 % connected, the held routers' BS2 episodes taking them
over the edge again.

Reads: the dead-reckoned pose (:class:`agent.behaviours.homing.Trail` of
:class:`agent.anchoring.Anchoring`, from ``Observation.odometry``), when a retreat starts, the
leaf verdict, and whether dispersion won the last tick (:class:`agent.controller.Controller`).
Parameter: ``anchor_cliff_s`` (0: off).
"""

from __future__ import annotations

import math

CLIFF_M = 1.5  # within this of a mark, eq. 1 rests (the mark lies up to a metre past the edge)
PUSHED_S = 10.0  # a retreat this soon after eq. 1 last moved the robot marks a cliff


class Cliffs:
    """The marked cliffs and whether the robot stands at one."""

    def __init__(self, keep_s: float, dt: float) -> None:
        self.enabled = keep_s > 0
        self._keep = max(1, round(keep_s / dt))
        self._recent = round(PUSHED_S / dt)
        self._tick = 0
        self._pushed = -self._recent - 1  # the tick eq. 1 last moved the robot
        self._marks: list[tuple[float, float, int]] = []  # (x, y, tick marked)

    def pushed(self) -> None:
        """Eq. 1 moved the robot this tick."""
        self._pushed = self._tick

    def mark(self, x: float, y: float) -> None:
        """A retreat starts here: a cliff if eq. 1 moved the robot within :data:`PUSHED_S`."""
        if self.enabled and self._tick - self._pushed <= self._recent:
            self._marks.append((x, y, self._tick))

    def tick(self) -> None:
        """One tick on: forget the marks older than ``anchor_cliff_s``."""
        if self.enabled:
            self._tick += 1
            oldest = self._tick - self._keep
            while self._marks and self._marks[0][2] < oldest:  # marks are in the order made
                del self._marks[0]

    def at_cliff(self, x: float, y: float) -> bool:
        """Within :data:`CLIFF_M` of a live mark."""
        return any(math.hypot(x - mx, y - my) < CLIFF_M for mx, my, _ in self._marks)
