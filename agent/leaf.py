"""Leaves explore (beyond the paper, ``anchored`` mode, ``anchor_leaf_explore``).

Rule. A robot is a *leaf* when it hears no higher-id neighbour at or above the link floor: in
the anchored mode only higher ids can hold it as an anchor (:mod:`agent.anchoring`, above the
floor plus a margin), so while it is a leaf its moving away cuts nobody off. A leaf at rest in
BS1 (no positioning behaviour wants to move it) builds acquiescence as a blocked robot does,
dt per tick (paper Fig. 3a, the ``INTERRUPTED`` case of :mod:`agent.acquiescence`), so after
``acquiescence_threshold`` seconds it starts a BS2 episode, under the anchor rule: it walks
back once its own anchors weaken.

Why: the paper's motivation grows only when motion fails, so a swarm whose robots have all
found their S_d..S_a spacing stops exploring for good. With both forces from lower ids the
generated floor 116 had stopped growing by 500 s of its 6,000 (1,130 m^2 of 2,500, every
router in the rooms by the base, none down the corridor: docs/results.md, session 13). Its
leaves, the robots at the edge of the network and the last released, are the ones that may
probe further at no risk to anyone else.

Only leaves explore (``anchor_bs2_leaves_only``, :meth:`agent.anchoring.Anchoring.may_explore`):
a robot that some higher id hears at the floor may not start BS2 at all. A BS2 episode is 40 s
of wall-following (the paper's threshold / decay), time enough to take a router out of reach of
those anchored to it; only a retreat (its own anchors weakening) moves it far then.

Reads: the smoothed RSSI by neighbour id, its own robot id, the anchor floor.
"""

from __future__ import annotations

from collections.abc import Mapping


def is_leaf(robot_id: int, smoothed: Mapping[int, float], floor_dbm: float) -> bool:
    """No higher-id neighbour is heard at or above the link floor: nobody's possible anchor."""
    return not any(n > robot_id and s >= floor_dbm for n, s in smoothed.items())
