"""Turn a behaviour's output into a velocity command for a differential-drive base.

A :class:`Vector` (desired direction and strength in the robot frame) becomes
``omega = clip(heading_gain * error, +-max_turn_rps)`` and
``v = max_speed_mps * min(1, |F| / saturation) * max(0, cos(error))``, error being the angle of
the vector: the robot turns in place first when the target is behind it and blends into
straight motion as it lines up, and a weak force (a neighbour just past a threshold) gives a
slow approach instead of overshooting across the 0.56 dB band between S_a and S_d. A
:class:`Velocity` is only clipped to the same limits.

Parameters: ``max_speed_mps``, ``max_turn_rps``, ``heading_gain`` (``force_saturation_db``
reaches here through ``Vector.saturation``).
"""

from __future__ import annotations

import math

from agent.behaviours import Output, Vector, Velocity
from common.scenario import ControllerConfig

_tuple_new = tuple.__new__


def _clip(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def to_velocity(output: Output | None, config: ControllerConfig) -> Velocity:
    """The wheel speeds for a behaviour output; no output means stand still."""
    if output is None:
        return Velocity(0.0, 0.0)
    if isinstance(output, Velocity):
        return Velocity(
            _clip(output.linear, config.max_speed_mps),
            _clip(output.angular, config.max_turn_rps),
        )
    return _vector_to_velocity(output, config)


def _vector_to_velocity(vec: Vector, config: ControllerConfig) -> Velocity:
    x, y, saturation = vec  # Vector.norm and .angle, without two property calls
    norm = math.hypot(x, y)
    if norm == 0.0:
        return Velocity(0.0, 0.0)
    error = math.atan2(y, x)
    omega = _clip(config.heading_gain * error, config.max_turn_rps)
    speed = config.max_speed_mps * min(1.0, norm / saturation) * max(0.0, math.cos(error))
    return _tuple_new(Velocity, (speed, omega))  # Velocity(speed, omega), built in C
