"""A link's level from how often it is heard (beyond the paper, ``anchored`` mode).

A receiver delivers only the readings at or above its sensitivity s, and a neighbour unheard
for ``neighbour_timeout_ticks`` is forgotten, then starts again from its next reading. So near
the edge of range a robot sees only the upper tail of a link's readings, and their mean says
little about the link: with readings of spread sigma around a true mean mu, what arrives
averages mu + sigma lambda((s - mu) / sigma) (lambda the inverse Mills ratio). With the kind
channel's 2 dB that is s + 1.6 dB for a link exactly at sensitivity, and still s + 0.75 dB for
one 4 dB below it, which the world does not count as a link at all; a single lucky reading
then looks like a live anchor (docs/results.md, session 6: the routers that ended cut off).

How *often* a link is heard does measure it: the share p of ticks with a reading is
Phi((mu - s) / sigma). Rule: per neighbour, p is an exponentially weighted share of the recent
ticks on which it was heard (weight 1 / ``anchor_reception_window_ticks``, starting at 1/2 for
a neighbour heard for the first time: nothing is known yet), and the link's level is read as

    level = min(smoothed RSSI, s + sigma Phi^-1(p)),

the censored-normal estimate of its mean, which leaves a link heard on almost every tick
(p near 1: far above s) to its smoothed RSSI. s is the anchor floor (the receiver's sensitivity)
and sigma the prior ``rssi_sigma_db``: the spread of the censored readings themselves is too
small near s, for the same reason.

Reads: ``Observation.rssi`` (which neighbours were heard this tick). Parameters:
``anchor_reception_window_ticks``, ``rssi_sigma_db``, the floor of :mod:`agent.anchoring`.
"""

from __future__ import annotations

from collections.abc import Iterable
from statistics import NormalDist

from common.scenario import ControllerConfig

FIRST_HEARD = 0.5  # the share a newly heard neighbour starts from
FORGET_BELOW = 0.01  # a neighbour heard this seldom is dropped
CERTAIN = 0.999  # at or above this share the smoothed RSSI is the level
_PHI_INV = NormalDist().inv_cdf


class Reception:
    """Per-neighbour share of ticks heard, and the level it implies."""

    def __init__(self, config: ControllerConfig, floor_dbm: float) -> None:
        self._weight = 1.0 / config.anchor_reception_window_ticks
        self._sigma = config.rssi_sigma_db
        self._floor = floor_dbm
        self.share: dict[int, float] = {}

    def hear(self, heard: Iterable[int]) -> None:
        """One tick: the neighbours heard on it (any order)."""
        w, share = self._weight, self.share
        now = set(heard)
        for nid in list(share):
            p = share[nid] + w * ((nid in now) - share[nid])
            if p < FORGET_BELOW:
                del share[nid]
            else:
                share[nid] = p
        for nid in now:
            if nid not in share:
                share[nid] = FIRST_HEARD

    def level(self, nid: int, smoothed: float) -> float:
        """The link's level in dBm: its smoothed RSSI, capped by what its reception implies."""
        p = self.share.get(nid, FIRST_HEARD)
        if p >= CERTAIN:
            return smoothed
        return min(smoothed, self._floor + self._sigma * _PHI_INV(p))
