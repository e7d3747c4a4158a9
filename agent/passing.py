"""Pass the newest (beyond the paper, ``anchored`` mode, ``anchor_pass_cone_deg``).

Rule. With ``anchor_follow_newest``, a robot in BS1 that is a leaf (no higher id heard at the
link floor, :mod:`agent.leaf`) and whose newest lower id (:mod:`agent.chain`) lies ahead of it
outwards, that is within the cone's half-angle of the direction away from the robot's own start
point (dead reckoning), drives towards it at full speed whatever its RSSI, until it has passed
it and the newest lies outside the cone. This ranks above aggregation and dispersion; once
past, eq. 2 and eq. 1 hold the robot in the S_a..S_d band on the far side.

Why: eq. 2 pulls a robot towards its newest lower id only while that link is weaker than S_a,
so a robot coming from the base stops as soon as the link reaches S_a, on the base side of it:
the chain folds back, and 20 routers end in a mesh three to four deep across the first half of
a long floor where a planner with the same links lays one chain along it (docs/results.md,
sessions 17 and 19). The disc metric's radius is the radio's range (20 m in the office), so a
router beside another covers little new floor; one past it does. Without a map, "past" is
"further from where I started": the spawn is by the base.

Only a leaf: a router that higher ids may anchor to holds, since driving off at full speed cuts
its dependants off. Without that condition, office seed 1 and floor 101 were connected only
0.775 of the time (5 of 20 routers cut off for hundreds of seconds late in the run;
docs/results.md, session 22).

Reads: the anchoring's leaf verdict and dead-reckoned pose
(:class:`agent.behaviours.homing.Trail`), and the newest lower id's estimated bearing. Odometry
drifts metres over a run; the direction it gives is still outwards over the tens of metres
that matter.
"""

from __future__ import annotations

from math import atan2, cos, hypot, sin

from agent.behaviours import Neighbour, Vector
from agent.behaviours.random_walk import wrap

# nearer the start than this, "away from the start" has no direction worth driving
MIN_OFFSET_M = 0.5

_tuple_new = tuple.__new__


def outward_bearing(pose: tuple[float, float, float]) -> float | None:
    """The direction away from the start point in the robot frame, rad (None: at the start)."""
    x, y, theta = pose
    if hypot(x, y) < MIN_OFFSET_M:
        return None
    return atan2(y, x) - theta


def pass_newest(
    pose: tuple[float, float, float], newest: Neighbour, cone_rad: float
) -> Vector | None:
    """Full speed towards the newest lower id while it lies within the cone outwards, or None."""
    out = outward_bearing(pose)
    if out is None:
        return None
    if abs(wrap(newest.bearing - out)) >= cone_rad:
        return None
    return _tuple_new(Vector, (cos(newest.bearing), sin(newest.bearing), 1.0))
