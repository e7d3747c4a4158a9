"""Random-walk (paper 3.1): "if neighbours are too close, choose a random direction and move away".

Reads: the smoothed RSSI of the neighbours (from ``Observation.rssi``), the robot's heading
integrated from ``Observation.odometry`` (to hold a direction), ``Observation.t``.
Parameters: S_rw (``random_walk_m`` as dBm, DESIGN section 7's third threshold),
``random_walk_duration_s``.
Equation: none. When triggered (any neighbour with smoothed S > S_rw in BS1; always in BS0,
where it is the wandering of "safe wandering") it draws a heading uniformly at random and
holds it for ``random_walk_duration_s``, whatever happens to the trigger meanwhile, then
re-evaluates. When collision-avoidance takes over during a walk the walk is restarted with a
direction drawn from the half-plane away from the obstacle (:meth:`RandomWalk.bounce`), so a
wandering robot does not keep driving into the wall it just left.
"""

from __future__ import annotations

import math

import numpy as np

from agent.behaviours import Vector


def wrap(angle: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class RandomWalk:
    """A held random heading (in the odometry frame) with an expiry time."""

    def __init__(self, duration_s: float, rng: np.random.Generator) -> None:
        self._duration = duration_s
        self._rng = rng
        self._target = 0.0
        self._until: float | None = None

    def latched(self, t: float) -> bool:
        """A walk is under way and has not reached its duration yet."""
        return self._until is not None and t < self._until

    def step(self, t: float, heading: float, triggered: bool) -> Vector | None:
        """Keep walking, start a new walk if triggered, or be inactive."""
        if not self.latched(t):
            self._until = None
            if not triggered:
                return None
            self._start(t, heading + float(self._rng.uniform(-math.pi, math.pi)))
        return self._vector(heading)

    def bounce(self, t: float, heading: float, away: float) -> None:
        """Restart the walk towards a direction within 90 degrees of ``away`` (robot frame)."""
        self._start(t, heading + away + float(self._rng.uniform(-math.pi / 2, math.pi / 2)))

    def cancel(self) -> None:
        self._until = None

    def _start(self, t: float, target: float) -> None:
        self._target = wrap(target)
        self._until = t + self._duration

    def _vector(self, heading: float) -> Vector:
        error = wrap(self._target - heading)
        return Vector(math.cos(error), math.sin(error))
