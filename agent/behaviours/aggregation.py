"""Aggregation (paper section 3.1, eq. 2): "if a neighbour is so far you could lose it, go to it".

Reads: the smoothed RSSI and estimated bearing of each neighbour (from ``Observation.rssi``
through :mod:`agent.neighbours` and :mod:`agent.bearing`).
Parameters: S_a (``aggregation_m`` as dBm), ``m_a``, ``c``, ``closest_rule``.
Equation (2): for each selected neighbour with S < S_a, F_a = m_a (S_a - S) u, u the unit
vector of the bearing to it; the output is the sum, in dB (saturation ``force_saturation_db``).
Inactive (None) when no selected neighbour satisfies S < S_a.
"""

from __future__ import annotations

from collections.abc import Sequence
from math import cos, sin

from agent.behaviours import Neighbour, Vector
from agent.neighbours import ClosestRule, select

_tuple_new = tuple.__new__


def aggregation(
    neighbours: Sequence[Neighbour],
    s_a: float,
    m_a: float,
    c: int,
    rule: ClosestRule,
    saturation: float,
) -> Vector | None:
    """Sum of eq. (2) over the selected neighbours weaker than S_a, or None."""
    chosen = select(neighbours, c, rule, lambda s: s < s_a)
    if not chosen:
        return None
    # one loop, each term's magnitude once: the same left-to-right sum, from 0.0, as sum() of
    # floats on Python 3.11 (3.12's sum() compensates), at a third less cost for c = 4
    fx = fy = 0.0
    for _, rssi, bearing in chosen:
        magnitude = m_a * (s_a - rssi)
        fx += magnitude * cos(bearing)
        fy += magnitude * sin(bearing)
    return _tuple_new(Vector, (fx, fy, saturation))  # Vector(fx, fy, saturation), built in C
