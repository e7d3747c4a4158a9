"""Stretch (beyond the paper, ``anchored`` mode): spread away from lower ids down to S_a.

Rule: eq. (1) of dispersion, applied only to the neighbours with a LOWER id than the robot's
(its possible anchors, :mod:`agent.anchoring`) and with S_a in place of S_d: for each selected
lower-id neighbour with S > S_a, F = -m_d (S - S_a) u. Inactive when none is above S_a.

Why: with staggered release (:mod:`agent.release`) the lower ids are the routers already
placed between this robot and the base. The paper's dispersion stops once every neighbour is
below S_d, which through a wall or two happens a few metres out, so the swarm piles up near
the base (BS1 alone covers about half of the office, paper table). Pushing away from the
lower ids until their links are down to S_a, the link quality the paper aggregates to, makes
each router take the longest hop its anchor link allows: the network grows outwards hop by
hop, and the anchor rule (floor + margin, below S_a) still holds it back before it breaks.

Reads: neighbours' smoothed RSSI and bearings, their ids against the robot's own.
Parameters: S_a, ``m_d``, ``c``, ``closest_rule``, ``force_saturation_db``.
"""

from __future__ import annotations

from collections.abc import Sequence

from agent.behaviours import Neighbour, Vector
from agent.behaviours.dispersion import dispersion
from agent.neighbours import ClosestRule


def stretch(
    lower: Sequence[Neighbour],
    s_a: float,
    m_d: float,
    c: int,
    rule: ClosestRule,
    saturation: float,
) -> Vector | None:
    """Eq. (1) against the lower-id neighbours stronger than S_a, or None."""
    return dispersion(lower, s_a, m_d, c, rule, saturation)
