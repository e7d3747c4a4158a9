"""Follow the newest (beyond the paper, ``anchored`` mode, ``anchor_follow_newest``).

Rule. With forces from lower ids (``anchor_disperse_from_lower``, ``anchor_aggregate_to_lower``),
aggregation (eq. 2) pulls only towards the NEWEST lower id heard at or above the link floor (the
highest id below this robot's), while dispersion (eq. 1) still pushes away from the c strongest
lower ids. Robot k is held within S_a of robot k - 1 and pushed beyond S_d of the routers
placed before that, so it settles past k - 1: the network grows at its tip.

Why: robots leave the spawn in id order (:mod:`agent.release`), so the newest routers are, in
the main, the ones at the rim. With the c strongest, a robot settles against the first routers
it meets, which are those by the base: in a traced office run (seed 5, S2 with the 2 dB dead
band) 5.1 of 20 robots sat in the 12 m hall by the base over the second half, high ids among
them, and the deepest router was at x = 50 m of 100 (docs/results.md, session 14). "The frontier
of an id-ordered chain advances only through robots with higher ids than those at the rim"
(session 13); this rule sends them there.

Tried first and replaced: both forces over the c = 2 newest lower ids. A robot coming from the
base stopped as soon as both were within S_a, behind them, not past them (office seeds 1-2:
96.8 % and 76.5 % connected coverage; docs/results.md, session 16).

"Heard at the link floor" is read from the link's level (:mod:`agent.reception`), not its
smoothed RSSI: near the floor only the readings above sensitivity arrive, so a neighbour heard on
one tick in ten still reads about 1 dB above it, and its filter restarts each time it drops out
(session 20). Read from the RSSI, 11 % of the rule's choices on a tuning floor were such links,
with a median bearing error of 89°: eq. 2 pulled the robot in a random direction (session 21).

Reads: the smoothed RSSI and bearings of the neighbours, the lower ids' link levels
(:class:`agent.anchoring.Anchoring`), its own id, the link floor.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from math import inf

from agent.behaviours import Neighbour


def newest_lower(
    neighbours: Sequence[Neighbour], robot_id: int, floor_dbm: float, levels: Mapping[int, float]
) -> list[Neighbour]:
    """The highest id below ``robot_id`` whose link level is at or above the floor, as a list of
    one (or none)."""
    heard = [n for n in neighbours if n.id < robot_id and levels.get(n.id, -inf) >= floor_dbm]
    return [max(heard, key=lambda n: n.id)] if heard else []
