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

Reads: ``Observation.odometry`` only. Parameters: ``anchor_inward_bearings``.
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

    def __init__(self) -> None:
        self._pose = Trail()  # the dead-reckoned pose since the start (its crumbs unused)

    def update(self, obs: Observation, present: Collection[int]) -> dict[int, float]:
        self._pose.move(*obs.odometry)
        out = outward_bearing(self._pose.pose)
        inward = math.pi if out is None else wrap(out + math.pi)
        return dict.fromkeys(present, inward)
