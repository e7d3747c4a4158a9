"""A tiny kinematic world for closed-loop behaviour tests: a disc robot among wall segments.

A ring of rays measured from the hull, as the world server does; odometry in the robot frame;
the bumper when a step would go into a wall (the robot then stays put).
"""

from __future__ import annotations

import math

import numpy as np

# a 20 x 8 m room whose bottom wall (y = 0) has a 1.5 m door at x in [2, 3.5], and a room below
ROOM = [(-10, 0, 2, 0), (3.5, 0, 10, 0), (10, 0, 10, 8), (10, 8, -10, 8), (-10, 8, -10, 0)]
ROOM += [(-10, -8, 10, -8), (-10, -8, -10, 0), (10, -8, 10, 0)]


class MiniWorld:
    """A disc robot among wall segments; rays from the centre report hull distances."""

    def __init__(
        self, walls: list[tuple[float, float, float, float]], pose: tuple[float, float, float]
    ) -> None:
        self.walls = np.asarray(walls, dtype=float)
        self.x, self.y, self.th = pose
        self.radius, self.rays, self.range, self.dt = 0.2, 16, 2.0, 0.1
        self.odometry = (0.0, 0.0, 0.0)
        self.bumper = False

    def proximity(self) -> tuple[float, ...]:
        a = self.th + 2 * np.pi * np.arange(self.rays) / self.rays
        dx, dy = np.cos(a)[:, None], np.sin(a)[:, None]
        x1, y1, x2, y2 = (self.walls[:, i][None, :] for i in range(4))
        ex, ey = x2 - x1, y2 - y1
        den = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((x1 - self.x) * ey - (y1 - self.y) * ex) / den
            u = ((x1 - self.x) * dy - (y1 - self.y) * dx) / den
        hit = (np.abs(den) > 1e-12) & (t >= 0) & (u >= 0) & (u <= 1)
        t = np.where(hit, t, np.inf).min(axis=1) - self.radius
        return tuple(np.clip(t, 0.0, self.range).tolist())

    def clearance(self, x: float, y: float) -> float:
        x1, y1, x2, y2 = self.walls.T
        ex, ey = x2 - x1, y2 - y1
        u = np.clip(((x - x1) * ex + (y - y1) * ey) / (ex * ex + ey * ey), 0.0, 1.0)
        return float(np.hypot(x1 + u * ex - x, y1 + u * ey - y).min()) - self.radius

    def step(self, v: float, w: float) -> None:
        mid = self.th + 0.5 * w * self.dt
        nx, ny = self.x + v * self.dt * math.cos(mid), self.y + v * self.dt * math.sin(mid)
        gap = self.clearance(nx, ny)
        self.bumper = gap < 0 and gap < self.clearance(self.x, self.y)
        if self.bumper:
            nx, ny = self.x, self.y
        c, s = math.cos(self.th), math.sin(self.th)
        dx, dy = nx - self.x, ny - self.y
        self.odometry = (c * dx + s * dy, c * dy - s * dx, w * self.dt)
        self.x, self.y, self.th = nx, ny, math.remainder(self.th + w * self.dt, 2 * math.pi)
