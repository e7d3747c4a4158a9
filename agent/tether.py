"""The tether (beyond the paper, ``exploration = "tether"``): exploration that keeps its links.

The paper's BS2 lets an exploring robot walk away from any neighbour as long as it still hears
``acquiescence_min_neighbours`` strong ones; a robot that was a bridge can then take the bridge
with it, and with particle-filter bearings the aggregation that should bring it back often
points the wrong way (docs/results.md: 4 of 10 office runs end fully connected). The tether
asks for no message and no bearing:

1. When a BS2 episode starts, the robot's *anchors* are the neighbours it then hears at or above
   S_a (the links it is part of), and it starts a breadcrumb trail (:mod:`agent.behaviours.homing`).
2. If any anchor's smoothed RSSI falls below ``S_a - tether_margin_db``, or it is not heard at all,
   the episode ends at once (acquiescence is set to 0, as on its reset) and the robot homes: it
   walks its trail back until every anchor is again at or above ``S_a - tether_margin_db / 2``
   (hysteresis) or the trail is walked back.
3. A robot that hears nobody at all (it would wander in BS0) homes along its trail too, until it
   hears someone.
4. Once the robot is in BS1 with at least ``acquiescence_min_neighbours`` (and at least one)
   strong neighbours and is not homing, it is safe: the anchors are dropped and the trail
   restarts where it stands.

So exploration may stretch a link only by the margin, never break it for longer than the few
ticks it takes to notice; every path of the network through the exploring robot survives the
episode. With ``exploration = "paper"`` nothing here runs and the controller is the paper's.
Parameters: ``exploration``, ``tether_margin_db``, S_a (``aggregation_m``),
``acquiescence_min_neighbours``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from enum import Enum

from agent.behaviours import Neighbour, Vector
from agent.behaviours.homing import Trail
from common.scenario import ControllerConfig


class Homing(Enum):
    """Why the robot is walking its trail back."""

    STRETCHED = "stretched"  # an anchor's link fell below the tether
    ALONE = "alone"  # nobody is heard at all


class Tether:
    """Anchors, the trail, and whether the robot is homing."""

    def __init__(self, config: ControllerConfig) -> None:
        self.enabled = config.exploration == "tether"
        s_a = config.thresholds_dbm()[0]
        self._s_a = s_a
        self._lost_below = s_a - config.tether_margin_db
        self._restored_at = s_a - config.tether_margin_db / 2.0
        self._safe_strong = max(1, config.acquiescence_min_neighbours)
        self.trail = Trail()
        self.anchors: tuple[int, ...] = ()
        self.homing: Homing | None = None
        self.detouring = False  # the tether never detours (agent/detour.py: anchored mode)

    def observe(
        self,
        odometry: tuple[float, float, float],
        smoothed: Mapping[int, float],
        in_bs2: bool,
        rssi: Mapping[int, float] | None = None,
    ) -> bool:
        """Update with this tick's odometry and neighbours; True: end the BS2 episode now.

        ``rssi`` (the raw readings) is not used: the tether judges smoothed values only.
        """
        if not self.enabled:
            return False
        self.trail.move(*odometry)
        if self._home_reached(smoothed):
            self.homing = None
        if self.homing is not None:
            return False
        if self.anchors and not self._held(smoothed, self._lost_below):
            self.homing = Homing.STRETCHED
            return in_bs2
        if not smoothed and len(self.trail) > 1:
            self.homing = Homing.ALONE
        elif not in_bs2 and self._strong(smoothed) >= self._safe_strong:
            self.anchors = ()
            self.trail.clear()
        return False

    def start_episode(self, smoothed: Mapping[int, float]) -> None:
        """A BS2 episode begins: hold on to every strong link."""
        if not self.enabled:
            return
        self.anchors = tuple(sorted(n for n, s in smoothed.items() if s >= self._s_a))
        self.trail.clear()

    def may_explore(self) -> bool:
        """The tether never keeps BS2 from starting (only ends it)."""
        return True

    def direction(self, neighbours: Sequence[Neighbour] = ()) -> Vector | None:
        """Where homing steers this tick (robot frame), or None when not homing."""
        if self.homing is None:
            return None
        vector = self.trail.home()
        if vector is None:  # walked all the way back
            self.homing = None
            self.anchors = ()
        return vector

    def _home_reached(self, smoothed: Mapping[int, float]) -> bool:
        if self.homing is Homing.STRETCHED:
            return self._held(smoothed, self._restored_at)
        return self.homing is Homing.ALONE and bool(smoothed)

    def _strong(self, smoothed: Mapping[int, float]) -> int:
        return sum(1 for s in smoothed.values() if s >= self._s_a)

    def _held(self, smoothed: Mapping[int, float], floor: float) -> bool:
        return all(smoothed.get(n, float("-inf")) >= floor for n in self.anchors)
