"""The three behaviour sets of paper section 3.2 (Fig. 2) and the motivations that pick one.

Set selection (cross-inhibition; exactly one set runs each tick), :func:`choose_set`:

- BS2 (collision-avoidance + wall-following-exploration) starts when acquiescence reaches
  its threshold (only if ``bs2`` is on) and runs until acquiescence has decayed to 0; while
  it runs it inhibits BS1 and BS0.
- BS0 (collision-avoidance + random-walk, "safe wandering") runs when no neighbour is heard
  at all and BS2 is not running.
- BS1 (collision-avoidance, random-walk, aggregation, dispersion) otherwise: the default.

Inside a set one behaviour wins by fixed priority (section 3.2):
BS0: collision-avoidance > random-walk (always triggered: the robot wanders);
BS1: collision-avoidance > random-walk (a neighbour above S_rw) > aggregation (eq. 2) >
dispersion (eq. 1) > stop (the robot rests by choice; with ``rest_hysteresis_db``,
:mod:`agent.settling`, a robot at rest judges the forces against a band widened by that much);
with ``exploration = "tether"`` (beyond the paper, :mod:`agent.tether`), homing ranks right
after collision-avoidance in BS0 and BS1 while the tether says so (in the anchored mode, with
``anchor_detour_s``, a blocked retreat's detour, wall-following, takes homing's place);
BS2: collision-avoidance > wall-following.
With ``anchor_disperse_from_lower`` (anchored mode), dispersion's eq. 1 sums over the lower ids
only instead of every neighbour; with ``anchor_aggregate_to_lower``, aggregation's eq. 2 does
(:mod:`agent.anchoring`); with ``anchor_follow_newest`` as well, eq. 2 pulls towards the highest
of those ids whose link level is at the link floor alone (:mod:`agent.chain`); with
``anchor_way_out_s``, wall-following takes eq. 1's place while its push outwards is blocked
(:mod:`agent.way_out`); with ``anchor_cliff_s``, eq. 1 is inactive, for a robot others are
anchored to, within 1.5 m of where a push ended in a retreat (:mod:`agent.cliff`).

Each decision also tells acquiescence whether BS1 was positioning the robot (aggregation or
dispersion won) or was trying to and got overruled by collision-avoidance. Entering BS2
starts a new wall-following episode; entering BS1 cancels a walk left over from BS0; when
collision-avoidance takes over during a walk, the walk restarts away from the obstacle.

Reads (through :class:`Inputs`): ``Observation.t``, ``proximity``, ``proximity_max_m``,
``bumper``, the odometry rotation and integrated heading, and the neighbours' smoothed RSSI
and bearings. Parameters: ``avoid_distance_m``, ``m_a``, ``m_d``, ``c``, ``closest_rule``,
``force_saturation_db``, ``random_walk_duration_s``, the thresholds S_a, S_d, S_rw, and the
wall-following ones.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from math import radians
from typing import NamedTuple

import numpy as np

from agent.anchoring import link_floor_dbm
from agent.behaviours import (
    AGGREGATION,
    COLLISION_AVOIDANCE,
    DETOUR,
    DISPERSION,
    HOMING,
    PASSING,
    RANDOM_WALK,
    STOP,
    WALL_FOLLOWING,
    WAY_OUT,
    Neighbour,
    Output,
    Vector,
)
from agent.behaviours.aggregation import aggregation
from agent.behaviours.collision_avoidance import collision_avoidance
from agent.behaviours.dispersion import dispersion
from agent.behaviours.random_walk import RandomWalk
from agent.behaviours.wall_following import WallFollower
from agent.chain import newest_lower
from agent.neighbours import Ranked
from agent.passing import pass_newest
from agent.settling import Settling
from agent.way_out import WayOut
from common.scenario import ControllerConfig

BS0 = "BS0"
BS1 = "BS1"
BS2 = "BS2"


class Inputs(NamedTuple):
    """Everything the behaviours see on one tick (derived only from Observations).

    Named tuples, this and :class:`Decision`: built every tick, and a tuple is built in C.
    """

    t: float
    heading: float  # integrated odometry heading, rad: lets random-walk hold a direction
    dtheta: float  # odometry rotation since the last reading
    proximity: tuple[float, ...]
    proximity_max_m: float
    bumper: bool
    neighbours: Sequence[Neighbour]
    home: Vector | None = None  # the tether's way back (agent/tether.py), when homing
    detour: bool = False  # a blocked retreat follows the wall instead (agent/detour.py)
    levels: Mapping[int, float] | None = None  # lower ids' link levels (agent/anchoring.py)
    pose: tuple[float, float, float] | None = None  # odometry since the start (agent/passing.py)
    leaf: bool = False  # no higher id heard at the link floor: nobody's anchor (agent/leaf.py)
    cliff: bool = False  # at a cliff's mark and not a leaf: eq. 1 rests (agent/cliff.py)


class Decision(NamedTuple):
    """The winning behaviour, its output, and what acquiescence should make of it."""

    behaviour: str
    output: Output | None
    positioning: bool = False  # aggregation or dispersion commands the robot
    interrupted: bool = False  # collision-avoidance overrides a wanted aggregation/dispersion


_RESTING = Decision(STOP, None)  # tuples are immutable: one for every tick that rests
_tuple_new = tuple.__new__


def choose_set(
    current: str, has_neighbours: bool, reached: bool, exhausted: bool, bs2_enabled: bool
) -> str:
    """The motivational behaviours of Fig. 2: which set runs this tick."""
    if bs2_enabled and ((current == BS2 and not exhausted) or (current != BS2 and reached)):
        return BS2
    return BS1 if has_neighbours else BS0


class BehaviourSets:
    """The behaviours that keep state (random-walk, wall-following) and the per-set priorities."""

    def __init__(
        self,
        config: ControllerConfig,
        rng: np.random.Generator,
        dt: float,
        robot_id: int,
    ) -> None:
        self._cfg = config
        anchored = config.exploration == "anchored"
        # eq. 1 / eq. 2 over the ids below this one only (anchor_disperse_from_lower,
        # anchor_aggregate_to_lower); None: over everyone, as the paper
        self._disperse_below = robot_id if anchored and config.anchor_disperse_from_lower else None
        self._aggregate_below = robot_id if anchored and config.anchor_aggregate_to_lower else None
        # eq. 2 towards the newest of those heard at the link floor only (anchor_follow_newest,
        # agent/chain.py)
        self._newest_floor = (
            link_floor_dbm(config) if anchored and config.anchor_follow_newest else None
        )
        # past the newest lower id when it lies in this cone outwards (agent/passing.py)
        cone = config.anchor_pass_cone_deg
        self._pass_cone = None if cone is None or self._newest_floor is None else radians(cone)
        self.s_a, self.s_d, self.s_rw = config.thresholds_dbm()
        self.settling = Settling(self.s_a, self.s_d, config.rest_hysteresis_db)
        self.random_walk = RandomWalk(config.random_walk_duration_s, rng)
        self.wall_follower = WallFollower(config, rng, dt)
        self._avoiding = False
        self._detouring = False
        # a blocked push outwards follows the wall (anchor_way_out_s, agent/way_out.py)
        out_s = config.anchor_way_out_s
        self._way_out = WayOut(out_s, dt) if anchored and out_s > 0 else None
        self._way_out_leaves = config.anchor_way_out_leaves_only
        self._leaving = False  # the wall-follower runs for the way out

    def enter(self, behaviour_set: str, inputs: Inputs) -> None:
        """Called on a set change: BS2 starts a new wall-following episode; BS1 starts fresh.

        A walk begun in BS0 is not carried into BS1: a robot that hears a neighbour again
        should act on it at once, not finish wandering.
        """
        self.settling.resting = False
        self._let_go()
        if behaviour_set == BS2:
            self.wall_follower.start(inputs.proximity, inputs.proximity_max_m)
        elif behaviour_set == BS1:
            self.random_walk.cancel()

    def run(self, behaviour_set: str, inputs: Inputs) -> Decision:
        if behaviour_set == BS0:
            return self._bs0(inputs)
        if behaviour_set == BS1:
            return self._bs1(inputs)
        if behaviour_set == BS2:
            return self._bs2(inputs)
        raise ValueError(f"unknown behaviour set {behaviour_set!r}")

    def _avoid(self, inputs: Inputs) -> Output | None:
        ca = collision_avoidance(inputs.proximity, inputs.bumper, self._cfg.avoid_distance_m)
        rising = ca is not None and not self._avoiding
        self._avoiding = ca is not None
        if rising and self.random_walk.latched(inputs.t):
            self.random_walk.bounce(inputs.t, inputs.heading, ca.angle)  # type: ignore[union-attr]
        return ca

    def _detour(self, inputs: Inputs) -> Output | None:
        """Wall-following while a retreat is blocked, started afresh at each detour."""
        if not inputs.detour:
            self._detouring = False
            return None
        if not self._detouring:
            self.wall_follower.start(inputs.proximity, inputs.proximity_max_m)
            self._detouring = True
        return self.wall_follower.step(inputs.proximity, inputs.dtheta)

    def _bs0(self, inputs: Inputs) -> Decision:
        walk = self.random_walk.step(inputs.t, inputs.heading, triggered=True)
        follow = self._detour(inputs)
        ca = self._avoid(inputs)
        if ca is not None:
            return Decision(COLLISION_AVOIDANCE, ca)
        if follow is not None:
            return Decision(DETOUR, follow)
        if inputs.home is not None:
            return Decision(HOMING, inputs.home)
        return Decision(RANDOM_WALK, walk)

    def _bs1(self, inputs: Inputs) -> Decision:
        cfg = self._cfg
        neighbours = inputs.neighbours
        if isinstance(neighbours, Ranked):  # strongest first: the strongest decides
            too_close = bool(neighbours) and neighbours[0].rssi > self.s_rw
        else:
            too_close = any(n.rssi > self.s_rw for n in neighbours)
        walk = self.random_walk.step(inputs.t, inputs.heading, triggered=too_close)
        follow = self._detour(inputs)
        ca = self._avoid(inputs)
        home = inputs.home
        way_out = self._way_out
        if way_out is not None and (walk is not None or home is not None or follow is not None):
            self._let_go()
        if walk is None and home is None and follow is None:
            # the forces can matter only here (they rank below homing and random-walk), and
            # they are pure: dispersion is computed only when aggregation is inactive
            c, rule, sat = cfg.c, cfg.closest_rule, cfg.force_saturation_db
            s_a, s_d = self.settling.thresholds()
            towards = self._towards(neighbours, inputs)
            force = None if self._pass_cone is None else self._passing(towards, inputs)
            name = PASSING
            if force is None:
                name, force = AGGREGATION, aggregation(towards, s_a, cfg.m_a, c, rule, sat)
            if force is None:
                away = () if inputs.cliff else _below(neighbours, self._disperse_below)
                name, force = DISPERSION, dispersion(away, s_d, cfg.m_d, c, rule, sat)
                if way_out is not None:
                    name, force = self._leave(way_out, force, inputs)
            elif way_out is not None:
                self._let_go()
            self.settling.resting = force is None
            if ca is not None:
                return Decision(COLLISION_AVOIDANCE, ca, interrupted=force is not None)
            if force is not None:  # Decision(name, force, positioning=True), built in C
                return _tuple_new(Decision, (name, force, True, False))
            return _RESTING
        self.settling.resting = False
        if ca is not None:
            return Decision(COLLISION_AVOIDANCE, ca)
        if follow is not None:
            return Decision(DETOUR, follow)
        if home is not None:
            return Decision(HOMING, home)
        return Decision(RANDOM_WALK, walk)

    def _leave(
        self, way_out: WayOut, push: Vector | None, inputs: Inputs
    ) -> tuple[str, Output | None]:
        """Eq. 1's push, or the wall-follower while that push is blocked (agent/way_out.py)."""
        assert inputs.pose is not None
        pushed = push is not None and (inputs.leaf or not self._way_out_leaves)
        if not way_out.update(pushed, inputs.pose):
            self._leaving = False
            return DISPERSION, push
        if not self._leaving:
            self.wall_follower.start(inputs.proximity, inputs.proximity_max_m)
            self._leaving = True
        return WAY_OUT, self.wall_follower.step(inputs.proximity, inputs.dtheta)

    def _let_go(self) -> None:
        """Eq. 1 does not push this tick: any way-out spell ends, its stall is forgotten."""
        self._leaving = False
        if self._way_out is not None:
            self._way_out.reset()

    def _towards(self, neighbours: Sequence[Neighbour], inputs: Inputs) -> Sequence[Neighbour]:
        """Aggregation's neighbours: all, the lower ids, or the newest lower id at the floor."""
        below = self._aggregate_below
        if below is not None and self._newest_floor is not None:
            return newest_lower(neighbours, below, self._newest_floor, inputs.levels or {})
        return _below(neighbours, below)

    def _passing(self, towards: Sequence[Neighbour], inputs: Inputs) -> Vector | None:
        """Past the newest lower id while it lies ahead, outwards, if a leaf (agent/passing.py)."""
        assert self._pass_cone is not None
        if not towards or inputs.pose is None or not inputs.leaf:
            return None
        return pass_newest(inputs.pose, towards[0], self._pass_cone)

    def _bs2(self, inputs: Inputs) -> Decision:
        follow = self.wall_follower.step(inputs.proximity, inputs.dtheta)
        ca = self._avoid(inputs)
        if ca is not None:
            return Decision(COLLISION_AVOIDANCE, ca)
        return Decision(WALL_FOLLOWING, follow)


def _below(neighbours: Sequence[Neighbour], robot_id: int | None) -> Sequence[Neighbour]:
    """The neighbours with ids below ``robot_id``, in their order (None: all of them)."""
    if robot_id is None:
        return neighbours
    keep = Ranked if isinstance(neighbours, Ranked) else list  # a ranked list stays one
    return keep(n for n in neighbours if n.id < robot_id)
