"""Id-ordered anchoring (beyond the paper, ``exploration = "anchored"``): connected by construction.

The rule. Robot k is *anchored* while it hears at least one neighbour with a LOWER id (the
ground station, id 0, counts) whose level is at or above the link floor plus that link's
margin (:mod:`agent.link_margin`). A link's level is its smoothed RSSI, capped by what the
share of ticks it is heard on implies (:mod:`agent.reception`: near the floor, readings below
sensitivity never arrive, so the RSSI alone reads too high). Those neighbours are its anchors.

With ``anchor_links`` = L > 1 a robot counts as anchored only with min(k, L) anchors: with
two, the loss of any one router or link leaves every robot with an anchor, so no single
failure cuts anyone off (biconnected towards the base, by the same induction).

- Anchored: the paper's controller runs unchanged (BS1's forces, BS2's exploration), except
  that BS2 may start only with at least ``anchor_redundancy`` anchors (two buy a spare path
  before a robot stretches away).
- Not anchored: the robot *retreats*: it ends any BS2 episode and walks its own trail back
  (:class:`agent.behaviours.homing.Trail`, kept for the whole run with loops cut, so it leads
  back towards where the robot came from and, in the end, to the spawn beside the base; dead
  reckoning drifts metres over a run, yet every variant that left the trail sooner for the
  radio bearing lost connectivity: docs/results.md, session 7) until
  some lower-id neighbour is again at or above floor + margin + ``anchor_hysteresis_db``. If
  the trail is walked back and a lower-id neighbour is heard at all, it steers at the strongest
  one's estimated bearing.

A slow retreat (``anchor_retreat_speed`` = f < 1). A robot that is still linked (some lower-id
level at or above the floor, only short of the margin) walks back at f of its top speed; one
cut off walks back at full speed. Why: a retreating router moves away from the routers anchored
to it, and they, walking their own trails back at the same speed, never close the gap until it
stops. In a traced office run (seed 5, c = 2, both forces from lower ids) 28 % of the cut-off
router-seconds began so: the cut subtree's root anchored to a router that was retreating
(docs/results.md, sessions 11-12).

Why it gives a connected network: if every robot is anchored then robot k has a link to some
j < k, j to some i < j, and so on down to 0: every robot has a path to the base, whatever the
floor plan, with no message exchanged. A robot only ever breaks the invariant for the few ticks
it takes to notice its anchor link fell below the floor + margin (it is then still above the
floor by up to the margin) and turn back. Higher ids follow lower ids; lower ids never wait.
A router that dies vanishes from the RSSI map (``neighbour_timeout_ticks``); a robot anchored
only to it finds another lower-id neighbour or walks back until it hears one: recovery.

Where the lower ids are: robots leave the spawn one at a time in id order
(:mod:`agent.release`, ``anchor_release_s``), so the lower ids are, mostly, the routers already
placed between a robot and the base, and id order becomes depth order. Without that, ids end up
in random order over the floor and the swarm stays a dense mesh near the base.

Dispersion from those who came before (``anchor_disperse_from_lower``): eq. 1 sums over the
lower-id neighbours only, so a deeper robot never pushes its anchor back towards the base. With
the paper's eq. 1 over everyone, the robots a router anchors push it back, the anchor rule
makes them follow, and the chain contracts: in the office (seed 2) retreats took the robots
476 m net towards the base, 56 % of the 848 m BS1 gained outwards, and robots that had been
30-40 m out ended 11-18 m from the base (docs/results.md, session 8). Collision-avoidance and
random-walk still react to every neighbour.

Aggregation towards those who came before (``anchor_aggregate_to_lower``): eq. 2 likewise sums
over the lower-id neighbours only. With both options a robot's forces look only back along the
chain: it keeps between S_d and S_a of the c closest routers placed before it and on the far
side of them, so each new robot settles on the rim of those already placed (incremental
deployment) instead of inside the mesh, and nobody behind it drags it back.

Reads: ``Observation.rssi`` (smoothed by :mod:`agent.neighbours`, raw for the margins),
``Observation.odometry``, its own robot id. Parameters: ``anchor_floor_dbm`` (the floor: the
receiver's sensitivity) or else ``anchor_link_m`` (the floor as a free-space-equivalent
distance), ``anchor_margin_sigmas``, ``anchor_margin_min_db``, ``anchor_hysteresis_db``,
``anchor_redundancy``, ``anchor_links``, ``anchor_retreat_speed``, ``anchor_release_s``,
``anchor_reception_window_ticks``, ``anchor_disperse_from_lower`` and
``anchor_aggregate_to_lower`` (applied in :mod:`agent.behaviour_sets`), ``anchor_detour_s``
(:mod:`agent.detour`), ``anchor_leaf_explore`` and ``anchor_bs2_leaves_only``
(:mod:`agent.leaf`), ``anchor_follow_newest`` (:mod:`agent.chain`), ``anchor_way_out_s`` and
``anchor_way_out_leaves_only`` (:mod:`agent.way_out`), ``anchor_cliff_s`` (:mod:`agent.cliff`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from enum import Enum

from agent.behaviours import Neighbour, Vector
from agent.behaviours.homing import Trail
from agent.cliff import Cliffs
from agent.detour import Detour
from agent.leaf import is_leaf
from agent.link_margin import LinkMargins
from agent.reception import Reception
from common.radio import NominalRadio
from common.scenario import ControllerConfig


def link_floor_dbm(config: ControllerConfig) -> float:
    """The link floor: ``anchor_floor_dbm``, or else the nominal level at ``anchor_link_m``."""
    if config.anchor_floor_dbm is not None:
        return config.anchor_floor_dbm
    return NominalRadio(p0_dbm=config.p0_dbm).threshold(config.anchor_link_m)


class Retreat(Enum):
    """Why the robot is walking back."""

    WEAK = "weak"  # lower-id neighbours heard, none strong enough
    LOST = "lost"  # no lower-id neighbour heard at all


class Anchoring:
    """The anchors, the run-long trail, and whether the robot is retreating.

    It offers the controller the same hooks as :class:`agent.tether.Tether` (``observe``,
    ``start_episode``, ``direction``, ``homing``, ``may_explore``).
    """

    def __init__(self, config: ControllerConfig, robot_id: int, dt: float) -> None:
        self.enabled = config.exploration == "anchored"
        self.robot_id = robot_id
        self.floor_dbm = link_floor_dbm(config)
        self._hysteresis = config.anchor_hysteresis_db
        self._redundancy = config.anchor_redundancy
        self._slow = config.anchor_retreat_speed
        self._leaves_only = config.anchor_bs2_leaves_only
        self.leaf = True  # no higher id heard at the floor (agent/leaf.py)
        # anchors this robot keeps: robot k has only k lower ids (the base among them)
        self._need = min(robot_id, config.anchor_links)
        self.margins = LinkMargins(config)
        self.reception = Reception(config, self.floor_dbm)
        self.trail = Trail(cut_loops=True)
        self.trail.clear()
        self.anchors: tuple[int, ...] = ()
        self.homing: Retreat | None = None
        self.detour = Detour(config.anchor_detour_s, dt)
        self.detouring = False  # the retreat follows a wall this tick (agent/detour.py)
        self.cliffs = Cliffs(config.anchor_cliff_s, dt)
        self.at_cliff = False  # eq. 1 rests here: a push ended in a retreat nearby (agent/cliff.py)
        # each lower id's level this tick: smoothed RSSI capped by its reception share
        self.levels: dict[int, float] = {}

    def observe(
        self,
        odometry: tuple[float, float, float],
        smoothed: Mapping[int, float],
        in_bs2: bool,
        rssi: Mapping[int, float] | None = None,
    ) -> bool:
        """Update with this tick's odometry and neighbours; True: end the BS2 episode now."""
        if not self.enabled:
            return False
        self.trail.move(*odometry)
        raw = rssi if rssi is not None else smoothed
        self.margins.hear(raw, smoothed)
        self.reception.hear(raw)
        k, level = self.robot_id, self.reception.level
        self.levels = {n: level(n, s) for n, s in smoothed.items() if n < k}
        self.leaf = is_leaf(k, smoothed, self.floor_dbm)
        floor, margin = self.floor_dbm, self.margins.margin
        need = self._need
        was_anchored = len(self.anchors) >= need
        self.anchors = tuple(sorted(n for n, s in self.levels.items() if s >= floor + margin(n)))
        if self.homing is not None:
            restore = self._hysteresis
            if sum(s >= floor + margin(n) + restore for n, s in self.levels.items()) >= need:
                self.homing = None
        elif len(self.anchors) < need:
            self.homing = Retreat.WEAK if self.levels else Retreat.LOST
            if was_anchored:  # not at the start, before any link is known
                self.cliffs.mark(*self.trail.pose[:2])
        self.cliffs.tick()
        # a leaf's fall cuts off nobody else: it may go on probing the edge (agent/cliff.py)
        self.at_cliff = not self.leaf and self.cliffs.at_cliff(*self.trail.pose[:2])
        return in_bs2 and self.homing is not None

    def linked(self) -> bool:
        """Some lower-id neighbour is still at or above the link floor (margin aside)."""
        floor = self.floor_dbm
        return any(s >= floor for s in self.levels.values())

    def start_episode(self, smoothed: Mapping[int, float]) -> None:
        """Nothing to hold on to beyond the anchors, which are re-judged every tick."""

    def may_explore(self) -> bool:
        """BS2 may start: not retreating, with enough anchors for a spare path (and a leaf,
        with ``anchor_bs2_leaves_only``: nobody may be anchored to it, agent/leaf.py)."""
        if not self.enabled:
            return True
        if self._leaves_only and not self.leaf:
            return False
        return self.homing is None and len(self.anchors) >= self._redundancy

    def direction(self, neighbours: Sequence[Neighbour] = ()) -> Vector | None:
        """Where retreating steers this tick (robot frame), or None when not retreating.

        None also while :attr:`detouring`: the robot follows a wall round what blocks its way.
        """
        self.detouring = False
        if self.homing is None:
            self.detour.reset()
            return None
        vector = self.trail.home()
        if vector is not None:
            self.detouring = self.detour.update(self.trail)
            if self.detouring:
                return None
            if self._slow < 1.0 and self.linked():
                return Vector(vector.x * self._slow, vector.y * self._slow)
            return vector
        self.trail.clear()  # walked all the way back: the trail starts again here
        lower = [n for n in neighbours if n.id < self.robot_id]
        if not lower:
            return None  # BS0 wanders until someone is heard
        best = max(lower, key=lambda n: (n.rssi, -n.id))
        return Vector(math.cos(best.bearing), math.sin(best.bearing))
