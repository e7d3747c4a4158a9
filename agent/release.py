"""Staggered release (beyond the paper, ``anchored`` mode): robot k leaves the spawn at (k - 1) x D.

Rule: a robot holds still (it observes, filters and learns its neighbours, but commands zero
velocity) until the simulated time reaches ``(robot_id - 1) * anchor_release_s``; from then on
the controller runs as configured. Robot 1 leaves at once, robot 20 of 20 after 19 x D.

Why: id-ordered anchoring (:mod:`agent.anchoring`) keeps robot k within reach of a lower id,
so a router d hops from the base needs a chain of d routers whose ids fall towards the base.
If all robots leave together, the ids end up in random order over the floor, long falling
chains are rare and the swarm stays a dense mesh near the base. Released in id order, each
robot finds the lower ids already spread out and takes its place beyond them, so id order
becomes depth order, as in the incremental deployment of Howard, Mataric and Sukhatme (2002),
here without their messages: the shared clock and the robot's own id are all it reads.

Reads: ``Observation.t``, the robot id. Parameter: ``anchor_release_s`` (0: everyone at once).
"""

from __future__ import annotations


def release_time(robot_id: int, stagger_s: float) -> float:
    """The simulated time at which this robot may first move."""
    return max(0, robot_id - 1) * stagger_s
