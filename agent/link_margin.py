"""Link margins from each link's own observed RSSI spread (beyond the paper, ``anchored`` mode).

Rule: the margin a robot keeps above the link floor on a link is
``max(anchor_margin_min_db, anchor_margin_sigmas * sigma * sqrt(a / (2 - a)))``, where sigma
is the standard deviation of that neighbour's raw readings as this robot has heard them (an
exponentially weighted mean and variance, weight :data:`WEIGHT` per reading) and
``a = rssi_smoothing``: ``sigma * sqrt(a / (2 - a))`` is the standard deviation of the smoothed
RSSI the anchor test reads (an EMA of independent readings), so the margin is that many
standard errors of the robot's own estimate of the link's mean. Until a neighbour has been
heard :data:`MIN_READINGS` times its sigma is the prior ``rssi_sigma_db`` (what the particle
filter assumes). A quiet link gets a thin margin, a fading one a wide margin, so the rule needs
no per-channel tuning: a measured channel with more spread simply gets wider margins.

Why the estimate's spread: the world calls two nodes linked when their *mean* RSSI is above
sensitivity, and the robot sees that mean only through its smoothed readings. A margin of a
few standard errors of that estimate is what keeps a link it judges alive actually alive; a
margin of raw sigmas (this module's first version) was 3 dB on the kind channel, above S_a,
so an anchored robot could never stretch a link to the length the paper's thresholds ask
for. Readings below sensitivity never arrive, which biases the smoothed value upwards near the
floor: :mod:`agent.reception` caps the level by how often the link is heard for that, and
``anchor_margin_min_db`` bounds the margin from below.

Reads: ``Observation.rssi`` (raw readings by neighbour id). Parameters: ``anchor_margin_sigmas``,
``anchor_margin_min_db``, ``rssi_sigma_db``, ``rssi_smoothing``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from common.scenario import ControllerConfig

WEIGHT = 0.05  # per reading: about the last 20 readings (4 s at dt = 0.2 s)
MIN_READINGS = 5


class LinkMargins:
    """Per-neighbour running mean and variance of raw RSSI, and the margin they give."""

    def __init__(self, config: ControllerConfig) -> None:
        a = config.rssi_smoothing
        self._z = config.anchor_margin_sigmas * math.sqrt(a / (2.0 - a))
        self._min_db = config.anchor_margin_min_db
        self._prior_var = config.rssi_sigma_db**2
        self._stats: dict[int, tuple[float, float, int]] = {}  # id -> (mean, var, readings)

    def hear(self, rssi: Mapping[int, float], current: Mapping[int, float]) -> None:
        """Fold in this tick's raw readings; forget neighbours no longer in ``current``."""
        stats = self._stats
        for nid, value in rssi.items():
            old = stats.get(nid)
            if old is None:
                stats[nid] = (value, self._prior_var, 1)
                continue
            mean, var, n = old
            delta = value - mean
            mean += WEIGHT * delta
            var = (1.0 - WEIGHT) * (var + WEIGHT * delta * delta)
            stats[nid] = (mean, var, n + 1)
        for nid in [n for n in stats if n not in current]:
            del stats[nid]

    def sigma(self, nid: int) -> float:
        """The link's observed spread (dB); the prior until it has been heard enough."""
        entry = self._stats.get(nid)
        if entry is None or entry[2] < MIN_READINGS:
            return math.sqrt(self._prior_var)
        return math.sqrt(entry[1])

    def margin(self, nid: int) -> float:
        """dB to keep above the link floor on this link."""
        return max(self._min_db, self._z * self.sigma(nid))
