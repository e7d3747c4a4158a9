"""Homing (beyond the paper): go back the way you came, along your own odometry.

Reads: ``Observation.odometry`` only (dx, dy in the previous robot frame, dtheta). Parameters:
none from the scenario (breadcrumb spacing and trail length are constants below).
Equation: none. The robot dead-reckons its pose, pose_k = pose_{k-1} + R(theta_{k-1}) (dx, dy),
theta_k = theta_{k-1} + dtheta, and drops a breadcrumb every :data:`SPACING_M` metres. When
homing, it steers at the newest breadcrumb and pops it once within :data:`REACHED_M`. A path
it has just driven is one it can drive again (no map needed, no wall crossed), and over the
tens of metres of one exploration episode the odometry drift is a few per cent, far less than a
radio link's length. :mod:`agent.tether` decides when to home.

Not so over a whole run, which is how the ``anchored`` mode keeps its trail: in the office
(6,000 s, the simulator's 2 % odometry noise) the dead-reckoned pose was off by a median 8.6 m
at the end, up to 30 m, headings by up to 80 degrees, so old breadcrumbs can lie behind walls
(docs/results.md, session 7).
"""

from __future__ import annotations

import math

from agent.behaviours import Vector

SPACING_M = 0.5  # one breadcrumb per half metre: finer than a doorway
REACHED_M = 0.4  # a breadcrumb closer than this is reached
MAX_CRUMBS = 1000  # 500 m of path; older crumbs are dropped (the robot goes back that far)
LOOP_SKIP = 3  # the newest crumbs are neighbours by construction, never a loop


class Trail:
    """The dead-reckoned pose and the breadcrumbs since :meth:`clear`.

    With ``cut_loops`` (the ``anchored`` mode keeps one trail for the whole run), a breadcrumb
    dropped within :data:`SPACING_M` of an older one (not among the last :data:`LOOP_SKIP`)
    cuts the loop in between: the trail stays the loop-free way back, not every detour of a
    random walk.
    """

    def __init__(self, cut_loops: bool = False) -> None:
        self.x = 0.0
        self.y = 0.0
        self.theta = 0.0
        self._crumbs: list[tuple[float, float]] = []
        self._cut_loops = cut_loops

    def __len__(self) -> int:
        return len(self._crumbs)

    @property
    def pose(self) -> tuple[float, float, float]:
        """(x, y, theta) since :meth:`clear`, in the frame of the start."""
        return (self.x, self.y, self.theta)

    def move(self, dx: float, dy: float, dtheta: float) -> None:
        """Integrate one odometry increment; drop a breadcrumb every SPACING_M."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        self.x += c * dx - s * dy
        self.y += s * dx + c * dy
        self.theta += dtheta
        last = self._crumbs[-1] if self._crumbs else None
        if last is None or math.hypot(self.x - last[0], self.y - last[1]) >= SPACING_M:
            self._crumbs.append((self.x, self.y))
            if len(self._crumbs) > MAX_CRUMBS:
                del self._crumbs[0]
            if self._cut_loops:
                self._cut_loop()

    def _cut_loop(self) -> None:
        x, y = self.x, self.y
        crumbs = self._crumbs
        for k in range(len(crumbs) - LOOP_SKIP - 1):
            cx, cy = crumbs[k]
            if (cx - x) ** 2 + (cy - y) ** 2 < SPACING_M * SPACING_M:
                del crumbs[k + 1 :]
                crumbs.append((x, y))
                return

    def clear(self) -> None:
        """Start a new trail here (the current pose is the first breadcrumb)."""
        self._crumbs = [(self.x, self.y)]

    def goal(self) -> tuple[float, float] | None:
        """The breadcrumb homing steers at (the newest), or None when there is none."""
        return self._crumbs[-1] if self._crumbs else None

    def skip(self) -> None:
        """Give up the newest breadcrumb (:mod:`agent.detour`: it lies in a wall)."""
        if self._crumbs:
            self._crumbs.pop()

    def home(self) -> Vector | None:
        """A unit vector (robot frame) back along the trail; None when it is walked back."""
        while self._crumbs:
            tx, ty = self._crumbs[-1]
            ex, ey = tx - self.x, ty - self.y
            if math.hypot(ex, ey) >= REACHED_M or len(self._crumbs) == 1:
                break
            self._crumbs.pop()
        if not self._crumbs:
            return None
        tx, ty = self._crumbs[-1]
        ex, ey = tx - self.x, ty - self.y
        distance = math.hypot(ex, ey)
        if distance < REACHED_M:  # the first breadcrumb: the trail is walked back
            self._crumbs.clear()
            return None
        bearing = math.atan2(ey, ex) - self.theta
        return Vector(math.cos(bearing), math.sin(bearing))
