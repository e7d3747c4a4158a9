"""The robot's brain: one pure step from an Observation to a Command (DESIGN section 2).

No I/O, no clock, no transport: everything it knows comes from the observations it is given,
and all its randomness from generators seeded by (seed, robot_id), so the same observations
give the same commands, in any process, on any transport. One step:

1. integrate the odometry heading (random-walk holds a direction in that frame);
2. smooth RSSI and forget quiet neighbours (:mod:`agent.neighbours`);
3. estimate bearings (:mod:`agent.bearing`, ``pf`` or ``oracle``; with
   ``anchor_inward_bearings``, towards the robot's start, :mod:`agent.inward`), of the K strongest
   neighbours only when ``bearing_max_neighbours`` = K is set (:func:`agent.neighbours.attended`),
   and of lower ids only with ``bearing_lower_ids_only`` (the anchored forces read no others);
4. judge the previous command with this odometry and update acquiescence
   (:mod:`agent.acquiescence`) and, in ``tether`` mode, the tether (:mod:`agent.tether`), in
   ``anchored`` mode the id-ordered anchors (:mod:`agent.anchoring`) and, with
   ``anchor_leaf_explore``, a leaf at rest counts as blocked (:mod:`agent.leaf`);
5. pick the behaviour set and let its highest-priority active behaviour command
   (:mod:`agent.behaviour_sets`);
6. turn that output into (v, omega) (:mod:`agent.motion`).
"""

from __future__ import annotations

import numpy as np

from agent.acquiescence import Acquiescence, Attempt
from agent.anchoring import Anchoring
from agent.bearing import make_estimator
from agent.behaviour_sets import BS1, BS2, BehaviourSets, Inputs, choose_set
from agent.behaviours import DISPERSION, STOP
from agent.behaviours.random_walk import wrap
from agent.motion import to_velocity
from agent.neighbours import NeighbourTable, attended, ranked
from agent.release import release_time
from agent.tether import Tether
from common.messages import Command, Observation, Telemetry
from common.scenario import ControllerConfig

_tuple_new = tuple.__new__
WAIT = "wait"  # held in the spawn until its release time (agent/release.py)


class Controller:
    """Paper section 3 on one robot: ``step(observation) -> command``."""

    def __init__(self, config: ControllerConfig, robot_id: int, seed: int, dt: float) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.config = config
        self.robot_id = robot_id
        self.dt = dt
        # independent streams, so that e.g. the bearing mode does not change the random walks
        behaviour_seq, bearing_seq = np.random.SeedSequence([seed, robot_id]).spawn(2)
        self._neighbours = NeighbourTable(config.rssi_smoothing, config.neighbour_timeout_ticks)
        self._bearings = make_estimator(config, np.random.default_rng(bearing_seq), dt)
        self._acquiescence = Acquiescence(config, dt)
        self._sets = BehaviourSets(config, np.random.default_rng(behaviour_seq), dt, robot_id)
        self._tether: Tether | Anchoring = (
            Anchoring(config, robot_id, dt) if config.exploration == "anchored" else Tether(config)
        )
        self._s_a = config.thresholds_dbm()[0]
        anchored = config.exploration == "anchored"
        self._release_at = release_time(robot_id, config.anchor_release_s) if anchored else 0.0
        # with anchor_leaf_explore, the anchoring whose leaf verdict counts (agent/leaf.py)
        mode = self._tether
        leaves = config.anchor_leaf_explore
        self._leaves = mode if isinstance(mode, Anchoring) and leaves else None
        # with anchor_follow_newest, whose link levels pick the newest (agent/chain.py)
        newest = config.anchor_follow_newest
        self._levels_of = mode if isinstance(mode, Anchoring) and newest else None
        # whose dead-reckoned pose and leaf verdict passing and the way out read
        # (agent/passing.py, agent/way_out.py)
        self._pose_of = mode if isinstance(mode, Anchoring) and mode.enabled else None
        self._lower_only = config.bearing_lower_ids_only
        self._heading = 0.0
        self._set = BS1
        self._behaviour = STOP
        self._estimates: dict[int, float] = {}
        self._tick = 0
        self._t = 0.0

    @property
    def behaviour_set(self) -> str:
        """The set that commanded the last step: "BS0", "BS1" or "BS2"."""
        return self._set

    @property
    def behaviour(self) -> str:
        """The behaviour that won the last step (or "stop")."""
        return self._behaviour

    @property
    def acquiescence(self) -> float:
        return self._acquiescence.value

    @property
    def patience(self) -> float:
        """The acquiescence threshold now (it grows with each fruitless BS2 episode)."""
        return self._acquiescence.threshold

    @property
    def exploration(self) -> Tether | Anchoring:
        """The exploration rule's state (the tether or the anchoring), for observers."""
        return self._tether

    def step(self, obs: Observation) -> Command:
        """One control step: everything the robot does on a tick."""
        dx, _, dtheta = obs.odometry
        self._heading = wrap(self._heading + dtheta)
        self._tick, self._t = obs.tick, obs.t
        smoothed = self._neighbours.update(obs.tick, obs.rssi)
        # the K strongest only, with bearing_max_neighbours = K (None: all, the same object)
        tracked = attended(smoothed, self.config.bearing_max_neighbours)
        estimated = tracked.keys()
        if self._lower_only:  # no force reads a higher id's bearing: it stays 0 in ranked()
            k = self.robot_id
            estimated = [n for n in estimated if n < k]
        self._estimates = self._bearings.update(obs, estimated)
        neighbours = ranked(tracked, self._estimates)  # strongest first: selections slice it

        acq = self._acquiescence
        s_a = self._s_a
        strong = len([s for s in smoothed.values() if s >= s_a])
        tether = self._tether
        if tether.observe(obs.odometry, smoothed, in_bs2=self._set == BS2, rssi=obs.rssi):
            acq.abort()
        acq.update(dx, strong, bs2_running=self._set == BS2)
        if obs.t < self._release_at:  # not its turn to leave the spawn yet (agent/release.py)
            self._behaviour = WAIT
            acq.record(Attempt.NONE, 0.0)
            return Command(self.robot_id, obs.tick, 0.0, 0.0)
        reached = acq.reached() and tether.homing is None and tether.may_explore()
        chosen = choose_set(self._set, bool(smoothed), reached, acq.exhausted(), self.config.bs2)
        if chosen == BS2 and self._set != BS2:
            tether.start_episode(smoothed)
        home = tether.direction(neighbours)
        inputs = _tuple_new(  # Inputs(...) without its Python-level __new__: the same tuple
            Inputs,
            (
                obs.t,
                self._heading,
                dtheta,
                obs.proximity,
                obs.proximity_max_m,
                obs.bumper,
                neighbours,
                home,
                tether.detouring,
                self._levels_of.levels if self._levels_of is not None else None,
                self._pose_of.trail.pose if self._pose_of is not None else None,
                self._pose_of is not None and self._pose_of.leaf,
                self._pose_of is not None and self._pose_of.at_cliff,
            ),
        )
        if chosen != self._set:
            self._sets.enter(chosen, inputs)
        self._set = chosen

        decision = self._sets.run(chosen, inputs)
        velocity = to_velocity(decision.output, self.config)
        self._behaviour = decision.behaviour
        if decision.behaviour == DISPERSION and self._pose_of is not None:
            self._pose_of.cliffs.pushed()  # a retreat soon after marks a cliff (agent/cliff.py)
        if decision.interrupted:
            attempt = Attempt.INTERRUPTED
        elif decision.positioning:
            attempt = Attempt.DRIVE if velocity.linear > 0.0 else Attempt.TURN
        elif (
            self._leaves is not None
            and chosen == BS1
            and self._leaves.homing is None
            and self._leaves.leaf
        ):
            attempt = Attempt.INTERRUPTED  # a leaf at rest: as if blocked (agent/leaf.py)
        else:
            attempt = Attempt.NONE
        acq.record(attempt, velocity.linear)
        return Command(self.robot_id, obs.tick, velocity.linear, velocity.angular)

    def telemetry(self) -> Telemetry:
        """The state after the last step, for observers (never read by other robots)."""
        return Telemetry(
            robot=self.robot_id,
            tick=self._tick,
            t=self._t,
            behaviour_set=self._set,
            behaviour=self._behaviour,
            acquiescence=self._acquiescence.value,
            bearings=dict(self._estimates),
        )
