"""Inward bearings (beyond the paper, ``anchored`` mode, ``anchor_inward_bearings``).

Rule. Every neighbour's bearing is taken to be the direction back to the robot's own start
point, by dead reckoning; at the start itself (nearer than
:data:`agent.passing.MIN_OFFSET_M`), straight behind. No particle filter runs. With the forces
of the anchored mode reading lower ids only (``anchor_disperse_from_lower``,
``anchor_aggregate_to_lower``), eq. 1 then pushes a robot outwards, away from its start, while
a lower id is stronger than S_d, and eq. 2 pulls it back towards the start while the lower id it
follows is weaker than S_a: the RSSI still sets when and how hard, only the direction is the
robot's own.

Why: in a building's channel the filter's bearings are a guess. In ``measured-office`` (static
shadowing of 6.5 dB decorrelating over 4 m) its median bearing error was 84 degrees, where a
uniform guess has 90 (docs/results.md, session 23): over a metre of the robot's own motion the
static field changes a link's RSSI more than the distance does, so the motion the filter reads
bearings from carries little. With the oracle's bearings the same anchored line covered 99.7 %
of the office there, with the filter's 79.4 %. The robots leave the spawn beside the base one
at a time in id order (:mod:`agent.release`), so a robot's lower ids are, mostly, the routers
placed between it and the base: behind it, towards where it started. Odometry drifts metres
over a run; the direction it gives is still inwards over the tens of metres that matter.

With ``anchor_inward_trail_m`` = D, "back" is the point D metres behind along the robot's own
loop-cut trail (:class:`agent.behaviours.homing.Trail`) instead of the start: the way it came,
not the straight line to where it began, so a robot that turned a corner is pushed on along its
path and pulled back round the corner, not into the wall between it and its start.

Reads: ``Observation.odometry`` only. Parameters: ``anchor_inward_bearings``,
``anchor_inward_trail_m``.
"""

from __future__ import annotations

import math
from collections.abc import Collection

from agent.behaviours.homing import Trail
from agent.behaviours.random_walk import wrap
from agent.passing import outward_bearing
from common.messages import Observation


class InwardBearings:
    """The bearing estimator of the rule above: ``update(obs, present) -> {id: bearing rad}``."""

    def __init__(self, trail_m: float | None = None) -> None:
        # the dead-reckoned pose since the start, and with trail_m its loop-free way back
        self._trail = Trail(cut_loops=trail_m is not None)
        self._trail.clear()
        self._back_m = trail_m

    def update(self, obs: Observation, present: Collection[int]) -> dict[int, float]:
        trail = self._trail
        trail.move(*obs.odometry)
        x, y, theta = trail.pose
        behind = None if self._back_m is None else trail.back(self._back_m)
        if behind is not None:  # the pose relative to the point D behind
            x, y = x - behind[0], y - behind[1]
        out = outward_bearing((x, y, theta))
        inward = math.pi if out is None else wrap(out + math.pi)
        return dict.fromkeys(present, inward)
