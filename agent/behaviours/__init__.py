"""The five behaviours of paper section 3.1, one module each, and the two shapes they output.

A behaviour returns ``None`` when its condition does not hold (inactive), otherwise either a
:class:`Vector` (a desired direction and strength in the robot frame, turned into wheel speeds
by :mod:`agent.motion`) or a :class:`Velocity` (wheel speeds directly, for wall-following whose
paper definition is itself a motion pattern). Keeping the outputs this small is what lets the
behaviour sets in :mod:`agent.behaviour_sets` arbitrate by plain priority.
"""

from __future__ import annotations

import math
from typing import NamedTuple

COLLISION_AVOIDANCE = "collision-avoidance"
RANDOM_WALK = "random-walk"
DISPERSION = "dispersion"
AGGREGATION = "aggregation"
WALL_FOLLOWING = "wall-following"
HOMING = "homing"  # beyond the paper: agent/behaviours/homing.py
DETOUR = "detour"  # beyond the paper: wall-following round a blocked retreat (agent/detour.py)
WAY_OUT = "way-out"  # beyond the paper: wall-following round a blocked push (agent/way_out.py)
PASSING = "passing"  # beyond the paper: past the newest lower id, outwards (agent/passing.py)
STOP = "stop"  # BS1 with no behaviour active: the robot rests by choice


class Vector(NamedTuple):
    """A desired motion in the robot frame (x ahead, y left).

    ``saturation`` is the magnitude at which the robot drives at full speed: the virtual
    forces of eq. (1) and (2) are in dB and use ``force_saturation_db``; the unit vectors of
    collision-avoidance and random-walk use 1. Like :class:`Velocity`, a named tuple rather
    than a frozen dataclass (built every tick; see :class:`Neighbour`).
    """

    x: float
    y: float
    saturation: float = 1.0

    @property
    def norm(self) -> float:
        return math.hypot(self.x, self.y)

    @property
    def angle(self) -> float:
        return math.atan2(self.y, self.x)


class Velocity(NamedTuple):
    """Wheel speeds directly: linear m/s (forward positive), angular rad/s (CCW positive)."""

    linear: float
    angular: float


Output = Vector | Velocity


class Neighbour(NamedTuple):
    """What a force behaviour knows of one neighbour: smoothed RSSI (dBm) and bearing (rad).

    A named tuple, not a frozen dataclass: the controller builds one per neighbour per tick,
    and a tuple is built in C (a frozen dataclass's ``__init__`` sets each field through
    ``object.__setattr__``).
    """

    id: int
    rssi: float
    bearing: float
