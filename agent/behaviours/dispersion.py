"""Dispersion (paper section 3.1, eq. 1): "if close, spread away from neighbouring routers".

Reads: the smoothed RSSI and estimated bearing of each neighbour (from ``Observation.rssi``
through :mod:`agent.neighbours` and :mod:`agent.bearing`).
Parameters: S_d (``dispersion_m`` as dBm), ``m_d``, ``c``, ``closest_rule``.
Equation (1): for each selected neighbour with S > S_d, F_d = -m_d (S - S_d) u, u the unit
vector of the bearing to it; the output is the sum, in dB (saturation ``force_saturation_db``).
Inactive (None) when no selected neighbour satisfies S > S_d.
"""

from __future__ import annotations

from collections.abc import Sequence
from math import cos, sin

from agent.behaviours import Neighbour, Vector
from agent.neighbours import ClosestRule, select

_tuple_new = tuple.__new__


def dispersion(
    neighbours: Sequence[Neighbour],
    s_d: float,
    m_d: float,
    c: int,
    rule: ClosestRule,
    saturation: float,
) -> Vector | None:
    """Sum of eq. (1) over the selected neighbours stronger than S_d, or None."""
    chosen = select(neighbours, c, rule, lambda s: s > s_d)
    if not chosen:
        return None
    # one loop, each term's magnitude once: the same left-to-right sum, from 0.0, as sum() of
    # floats on Python 3.11 (3.12's sum() compensates), at a third less cost for c = 4
    fx = fy = 0.0
    for _, rssi, bearing in chosen:
        magnitude = -m_d * (rssi - s_d)
        fx += magnitude * cos(bearing)
        fy += magnitude * sin(bearing)
    return _tuple_new(Vector, (fx, fy, saturation))  # Vector(fx, fy, saturation), built in C
