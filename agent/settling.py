"""Settling: a dead band on BS1's forces (beyond the paper, ``rest_hysteresis_db``).

Rule. A robot that rested last tick in BS1 (neither aggregation, eq. 2, nor dispersion, eq. 1,
was active) judges both forces against thresholds widened by h dB, S_a - h and S_d + h; a
robot in motion judges them against the paper's S_a and S_d. So it stops where the paper
stops, and moves again only when a neighbour's smoothed RSSI leaves the band by more than h:
a Schmitt trigger on each force.

Why: the office's S_d..S_a band is 0.56 dB wide, less than the 0.67 dB standard error of a
smoothed reading, so with the paper's rule a router in place is pushed out of rest by noise
alone. An S2 swarm on the office rested 4 % of its robot-time and travelled at 40 % of top
speed all run long (docs/results.md, session 13): churn that makes its links flicker.

Reads: nothing of its own; :class:`agent.behaviour_sets.BehaviourSets` tells it each tick
whether BS1 rested.
"""

from __future__ import annotations


class Settling:
    """The thresholds BS1's forces are judged against this tick, and whether the robot rests."""

    def __init__(self, s_a: float, s_d: float, hysteresis_db: float) -> None:
        self._moving = (s_a, s_d)
        self._resting = (s_a - hysteresis_db, s_d + hysteresis_db)
        self.resting = False

    def thresholds(self) -> tuple[float, float]:
        """(S_a, S_d) for this tick: widened by the dead band while the robot rests."""
        return self._resting if self.resting else self._moving
