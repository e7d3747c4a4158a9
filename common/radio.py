"""The nominal radio model both sides agree on.

The paper states thresholds as distances ("S_a equivalent to 80 m"). DESIGN section 7 fixes
what that means: the RSSI a receiver would measure at that distance in free space
(log-distance path loss with exponent 2, no walls, no shadowing). The world's channel adds
walls, a scenario exponent and shadowing on top; the agents only ever use this nominal curve
to turn distances into dBm thresholds and back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FREE_SPACE_EXPONENT = 2.0


@dataclass(frozen=True)
class NominalRadio:
    """RSSI(d) = P0 - 10 n log10(d / 1 m), clamped at d >= 0.1 m so a zero distance stays finite."""

    p0_dbm: float = -40.0
    exponent: float = FREE_SPACE_EXPONENT
    min_distance_m: float = 0.1

    def rssi(self, distance_m: float | np.ndarray) -> float | np.ndarray:
        d = np.maximum(distance_m, self.min_distance_m)
        value = self.p0_dbm - 10.0 * self.exponent * np.log10(d)
        return float(value) if np.ndim(value) == 0 else value

    def distance(self, rssi_dbm: float | np.ndarray) -> float | np.ndarray:
        value = 10.0 ** ((self.p0_dbm - np.asarray(rssi_dbm, dtype=float)) / (10.0 * self.exponent))
        return float(value) if np.ndim(value) == 0 else value

    def threshold(self, distance_m: float) -> float:
        """The dBm threshold 'equivalent to distance_m metres'."""
        if not math.isfinite(distance_m) or distance_m <= 0:
            raise ValueError(
                f"threshold distance must be a positive number of metres, got {distance_m}"
            )
        return float(self.rssi(distance_m))
