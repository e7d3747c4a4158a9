"""Cliff edges (beyond the paper, ``anchored`` mode, ``anchor_cliff_s``): eq. 1 does not push a
robot back to where it lost its anchors.

Rule. Where a retreat starts (the robot was anchored on the tick before and its anchors fell
below floor + margin, :mod:`agent.anchoring`), the robot marks its dead-reckoned position as a
*cliff*, and keeps the mark for ``anchor_cliff_s``. While it is within :data:`CLIFF_M` of a
marked cliff, dispersion (eq. 1) is inactive: the robot rests there, unless aggregation,
random-walk, a retreat or BS2 moves it.

Why. A wall's edge is a step in a link's RSSI: the kind channel's walls take 3-4 dB at once,
more than the 2.5 dB between S_d and the link floor. A robot still above S_d next to the
edge is pushed past it by eq. 1 and its anchor link falls below sensitivity at one step. It notices
within a few seconds, walks back a few decimetres, is anchored again, and eq. 1, which still
reads its anchor above S_d, pushes it over the edge again. On warehouse tuning floor 6 (kind,
session 26's line) robot 1 did so against the base's link every ten seconds or so for 2,000 s,
the world's mean channel at -66.1 dBm against a sensitivity of -66.0 each time it was past the
edge, and each time the 18 routers beyond it were cut off. A fifth to a half of the cut-off
router-seconds on tuning floors 6 and 9 began so (docs/results.md, session 27). The robot
cannot see the edge coming, but it can remember where it fell off one. Dead reckoning drifts
metres over a run, but only centimetres over the minutes a mark is kept.

Reads: the dead-reckoned pose (:class:`agent.behaviours.homing.Trail` of
:class:`agent.anchoring.Anchoring`, from ``Observation.odometry``) and when a retreat starts.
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

    def at_cliff(self, x: float, y: float) -> bool:
        """One tick on: forget old marks; True while within :data:`CLIFF_M` of a live one."""
        if not self.enabled:
            return False
        self._tick += 1
        oldest = self._tick - self._keep
        marks = self._marks = [m for m in self._marks if m[2] >= oldest]
        return any(math.hypot(x - mx, y - my) < CLIFF_M for mx, my, _ in marks)
