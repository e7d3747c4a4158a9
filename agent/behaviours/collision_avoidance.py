"""Collision-avoidance (paper section 3.1): "if an obstacle is detected too close, get away".

Reads: ``Observation.proximity`` (ray i at angle 2*pi*i/n, robot frame) and ``Observation.bumper``.
Parameters: ``avoid_distance_m``.
Equation: none in the paper; a repulsion away from the near rays. Each ray closer than
``avoid_distance_m`` pushes with strength (avoid - r) / avoid along the opposite of its angle;
the behaviour returns the unit vector of the sum, so the robot turns away and leaves at full
speed. When the pushes cancel (boxed in symmetrically) it heads for the longest ray (the most
open space). When only the bumper knows about the contact (a thin corner between two rays) the
obstacle is ahead, since the controller only ever drives forward: it heads for the longest ray
of the rear half, straight behind on ties. It has the highest priority in every set.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np

from agent.behaviours import Vector

_DEGENERATE = 1e-9


@functools.cache
def ray_angles(n: int) -> np.ndarray:
    """Angles of a ring of n rays in the robot frame, wrapped to (-pi, pi] (read-only, cached)."""
    a = 2.0 * np.pi * np.arange(n) / n
    a = np.where(a > np.pi, a - 2.0 * np.pi, a)
    a.setflags(write=False)
    return a


def collision_avoidance(
    proximity: Sequence[float], bumper: bool, avoid_distance_m: float
) -> Vector | None:
    """Unit vector away from the obstacles nearer than avoid_distance_m, or None when clear."""
    # the usual case, in plain Python: no bump, every ray clear (a NaN never counts as near,
    # and Python's min() returns a number only when it is the least of the non-NaN ones);
    # no ``default=`` for the empty ring: parsing that keyword costs min() more than 16 rays
    if not bumper and (len(proximity) == 0 or min(proximity) >= avoid_distance_m):
        return None
    ranges = np.asarray(proximity, dtype=float)
    near = ranges < avoid_distance_m
    if not bumper and not near.any():
        return None
    if ranges.size == 0:
        return Vector(-1.0, 0.0)
    angles = ray_angles(ranges.size)
    strength = (avoid_distance_m - ranges[near]) / avoid_distance_m
    fx = -float(np.sum(strength * np.cos(angles[near])))
    fy = -float(np.sum(strength * np.sin(angles[near])))
    norm = math.hypot(fx, fy)
    if norm > _DEGENERATE:
        return Vector(fx / norm, fy / norm)
    if near.any():  # pushes cancel (boxed in symmetrically): head for the most open space
        free = float(angles[int(np.argmax(ranges))])
    else:  # a bump no ray sees: the robot only drives forward, so leave through the rear half
        rear = np.flatnonzero(np.abs(angles) >= math.pi / 2)
        if rear.size == 0:
            return Vector(-1.0, 0.0)
        behindness = np.abs(np.abs(angles[rear]) - math.pi)  # ties go to straight behind
        free = float(angles[rear[np.lexsort((behindness, -ranges[rear]))[0]]])
    return Vector(math.cos(free), math.sin(free))
