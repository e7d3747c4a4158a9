"""One run of the world from tick 0 to its end, independent of the transport.

Both the zenoh server and the in-process transport drive an Episode the same way, in the same
order (failures due -> observations -> commands -> step -> sample), which is what makes their
lockstep results identical for a seed. It samples the paper's metrics once per simulated
second, ends the run at max time or once the network has settled (coverage flat within the
scenario's tolerance and the fraction connected to the base unchanged, for a whole settle
window), and assembles the `result.json` fields it owns (DESIGN section 4). Its state can be
saved and loaded as plain data (``snapshot``/``restore``), so that a world server killed
mid-run can be restarted from its last checkpoint instead of from tick 0.
"""

from __future__ import annotations

import bisect
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common.scenario import Scenario
from worldserver import metrics
from worldserver.maps import MapModel
from worldserver.world import World

_FAIL = re.compile(r"^\s*(\d+|central)\s*@\s*(\d+(?:\.\d*)?|\.\d+)\s*$")
CENTRAL = 0  # FailSpec.robot_id of `--fail central@T`: the most central router at time T


@dataclass(frozen=True)
class FailSpec:
    """`--fail K@T`: kill robot K's process at simulated second T.

    ``--fail central@T`` (robot_id :data:`CENTRAL`) picks the router at time T whose loss cuts
    the most others off from the base (:func:`worldserver.metrics.most_central_router`).
    """

    robot_id: int
    t: float


def parse_fail(spec: str, robots: int) -> FailSpec:
    m = _FAIL.match(spec)
    if not m:
        raise ValueError(f"--fail {spec!r} must be ROBOT@SECONDS or central@SECONDS, e.g. 3@120")
    if m.group(1) == "central":
        return FailSpec(CENTRAL, float(m.group(2)))
    rid, t = int(m.group(1)), float(m.group(2))
    if not 1 <= rid <= robots:
        raise ValueError(f"--fail {spec!r}: robot {rid} does not exist (robots are 1..{robots})")
    return FailSpec(rid, t)


@dataclass
class Sample:
    t: float
    coverage_m2: float
    connected_fraction: float
    routers_alive: int = 0  # with connected_fraction: how many routers were cut off


@dataclass
class Episode:
    world: World
    scenario: Scenario
    map: MapModel
    max_time_s: float
    failures: list[FailSpec] = field(default_factory=list)
    sample_every_s: float = 1.0
    samples: list[Sample] = field(default_factory=list)
    behaviour_sets: dict[int, str] = field(default_factory=dict)
    died: list[dict[str, Any]] = field(default_factory=list)
    late_commands: int = 0
    rejected_messages: int = 0
    settled: bool = False
    resumed: list[dict[str, Any]] = field(default_factory=list)  # each restart from a checkpoint
    signal: metrics.SignalMap | None = None  # the end's signal coverage, set by result()

    def __post_init__(self) -> None:
        self._pending_failures = sorted(self.failures, key=lambda f: f.t)
        self._next_sample_t = 0.0
        self._initial: Sample | None = None
        self._stays_dead: set[int] = set()  # crashed, then their --fail came: no rejoin
        # per entry of `died`: the connected share right after that death (the sample of that
        # second was taken before it, so it cannot tell)
        self._connected_after_death: list[float] = []
        self.sample()

    # ------------------------------------------------------------ schedule

    def due_failures(self) -> list[FailSpec]:
        """Failures whose time has come; each is returned once."""
        due = [f for f in self._pending_failures if f.t <= self.world.t + 1e-9]
        self._pending_failures = [f for f in self._pending_failures if f not in due]
        return [self._resolve(f) for f in due]

    def _resolve(self, f: FailSpec) -> FailSpec:
        """A `central@T` failure becomes the most central live router now."""
        if f.robot_id != CENTRAL:
            return f
        w = self.world
        rid = metrics.most_central_router(metrics.link_graph(w.link_matrix(), w.alive))
        return FailSpec(rid if rid is not None else 1, f.t)

    def robot_died(
        self,
        robot_id: int,
        scheduled_t: float | None = None,
        last_answered_t: float | None = None,
    ) -> None:
        """Mark a robot dead in the world and record when it died and how long we took to see it.

        ``scheduled_t``: a `--fail` (the fault injection; such a robot stays dead), else its
        process died on its own (a crash: it may rejoin). ``last_answered_t``: the sim time of
        the last observation it answered, so ``detected_after_s`` is detection minus that; None
        means the tick before this one (in process every robot answers every tick).
        """
        if not self.world.alive[robot_id]:
            if scheduled_t is not None:  # a --fail due while it was down: it stays dead now
                self._stays_dead.add(robot_id)
            return
        self.world.kill(robot_id)
        now = self.world.t
        t_died = now if scheduled_t is None else scheduled_t
        if last_answered_t is None:
            last_answered_t = max(now - self.world.dt, 0.0)
        self.died.append(
            {
                "robot_id": robot_id,
                "t": round(t_died, 6),
                "detected_after_s": round(max(now - last_answered_t, 0.0), 6),
                "cause": "crash" if scheduled_t is None else "fail",
                "last_answered_s": round(last_answered_t, 6),
                "detected_at_s": round(now, 6),
                "rejoined_at_s": None,
            }
        )
        w = self.world
        self._connected_after_death.append(metrics.connected_fraction(w.link_matrix(), w.alive))

    def _last_death(self, robot_id: int) -> dict[str, Any] | None:
        return next((d for d in reversed(self.died) if d["robot_id"] == robot_id), None)

    def can_rejoin(self, robot_id: int) -> bool:
        """Dead because its process died (not a `--fail`): a restarted agent may take it back."""
        last = self._last_death(robot_id)
        crashed = last is not None and last["cause"] == "crash"
        return crashed and not self.world.alive[robot_id] and robot_id not in self._stays_dead

    def robot_rejoined(self, robot_id: int) -> None:
        """A restarted agent took a crashed robot back: it carries on from where it stopped."""
        last = self._last_death(robot_id)
        if last is None or not self.can_rejoin(robot_id):
            raise ValueError(f"robot {robot_id} cannot rejoin: it is alive or was killed by --fail")
        self.world.revive(robot_id)
        last["rejoined_at_s"] = round(self.world.t, 6)

    # ------------------------------------------------------------ sampling

    def sample(self) -> Sample:
        w = self.world
        alive = np.flatnonzero(w.alive)
        coverage = metrics.coverage_m2(
            w.positions[alive], self.scenario.radio.mean_range_m, self.map.boundary
        )
        fraction = metrics.connected_fraction(w.link_matrix(), w.alive)
        s = Sample(w.t, coverage, fraction, int(w.alive[1:].sum()))
        self.samples.append(s)
        if self._initial is None:
            self._initial = s
        self._next_sample_t = w.t + self.sample_every_s - 1e-9
        return s

    def after_step(self) -> None:
        if self.world.t >= self._next_sample_t:
            self.sample()
            self.settled = self._is_settled()

    def _is_settled(self) -> bool:
        sc = self.scenario
        t = self.world.t
        if t < max(sc.min_time_s, sc.settle_window_s):
            return False
        # samples are in time order: bisect, not a scan of the whole run every second
        start = bisect.bisect_left(self.samples, t - sc.settle_window_s, key=lambda s: s.t)
        window = self.samples[start:]
        cover = [s.coverage_m2 for s in window]
        connected = {s.connected_fraction for s in window}
        top = max(cover)
        # Settled: coverage flat and the graph's reach to the base unchanged for a whole window.
        flat = top > 0 and (top - min(cover)) / top <= sc.settle_tolerance
        return flat and len(connected) == 1

    # ------------------------------------------------------------ checkpoints

    def snapshot(self) -> dict[str, Any]:
        """Everything that changes as the run goes, as JSON-safe data (see restore)."""
        first = self._initial
        assert first is not None
        return {
            "world": self.world.snapshot(),
            "samples": [
                [s.t, s.coverage_m2, s.connected_fraction, s.routers_alive] for s in self.samples
            ],
            "initial": [first.t, first.coverage_m2, first.connected_fraction, first.routers_alive],
            "next_sample_t": self._next_sample_t,
            "pending_failures": [[f.robot_id, f.t] for f in self._pending_failures],
            "behaviour_sets": {str(k): v for k, v in self.behaviour_sets.items()},
            "died": self.died,
            "late_commands": self.late_commands,
            "rejected_messages": self.rejected_messages,
            "settled": self.settled,
            "resumed": self.resumed,
            "stays_dead": sorted(self._stays_dead),
            "connected_after_death": self._connected_after_death,
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Continue from a snapshot() of an episode built from the same scenario and map.

        The failures still pending come from the snapshot (the ones before it have happened).
        """
        self.world.restore(state["world"])
        self.samples = [Sample(*row) for row in state["samples"]]
        self._initial = Sample(*state["initial"])
        self._next_sample_t = float(state["next_sample_t"])
        self._pending_failures = [FailSpec(int(k), float(t)) for k, t in state["pending_failures"]]
        self.failures = list(self._pending_failures)
        self.behaviour_sets = {int(k): v for k, v in state["behaviour_sets"].items()}
        self.died = [dict(d) for d in state["died"]]
        self.late_commands = int(state["late_commands"])
        self.rejected_messages = int(state["rejected_messages"])
        self.settled = bool(state["settled"])
        self._stays_dead = {int(k) for k in state["stays_dead"]}
        self._connected_after_death = [float(x) for x in state.get("connected_after_death", [])]
        self.resumed = [*state["resumed"], {"tick": self.world.tick, "t": round(self.world.t, 6)}]

    @property
    def latest(self) -> Sample:
        return self.samples[-1]

    def finished(self) -> bool:
        return self.settled or self.world.t >= self.max_time_s - 1e-9

    # ------------------------------------------------------------ result

    def _reconnected_after(self, k: int, death: dict[str, Any]) -> float | None:
        """Seconds from death k until every live router is connected again (0: nobody was cut
        off; None: not before the end). Only samples taken after the death count: the one of
        the second it died in was taken while it was still alive."""
        shares = self._connected_after_death
        if k < len(shares) and shares[k] >= 1.0 - 1e-9:
            return 0.0
        after = (s for s in self.samples if s.t > death["detected_at_s"] + 1e-9)
        back = next((s.t for s in after if s.connected_fraction >= 1.0 - 1e-9), None)
        return None if back is None else round(back - death["t"], 3)

    def result(self) -> dict[str, Any]:
        w = self.world
        sc = self.scenario
        final = self.sample() if self.samples[-1].t < w.t else self.samples[-1]
        summary = metrics.summary(w, self.map.boundary, sc.radio.mean_range_m)
        self.signal = metrics.signal_map(w, self.map.boundary)  # kept for final.png
        times = np.array([s.t for s in self.samples])
        cover = np.array([s.coverage_m2 for s in self.samples])
        for k, d in enumerate(self.died):
            d["reconnected_after_s"] = self._reconnected_after(k, d)
        connected_share, cut_seconds = metrics.connected_time(
            times,
            [s.connected_fraction for s in self.samples],
            [s.routers_alive for s in self.samples],
        )
        robots_final = [
            {
                "id": r.id,
                "x": round(r.x, 6),
                "y": round(r.y, 6),
                "theta": round(r.theta, 6),
                "alive": r.alive,
                "behaviour_set": self.behaviour_sets.get(r.id, "BS1") if r.alive else "dead",
            }
            for r in w.robot_states()
        ]
        assert self._initial is not None
        return {
            "scenario": sc.name,
            "map": self.map.name,
            "robots": sc.robots,
            "c": sc.controller.c,
            "bs2": sc.controller.bs2,
            "bearing": sc.controller.bearing,
            "pf_kernel": sc.controller.pf_kernel,  # numba runs differ from numpy ones in the bits
            "closest_rule": sc.controller.closest_rule,
            "exploration": sc.controller.exploration,
            "seed": sc.seed,
            "mode": sc.mode,
            "dt_s": sc.dt_s,
            "ticks": w.tick,
            "sim_time_s": round(w.t, 6),
            "settled": self.settled,
            "initial_coverage_m2": round(self._initial.coverage_m2, 3),
            "coverage_m2": round(final.coverage_m2, 3),
            "connected_coverage_m2": round(summary["connected_coverage_m2"], 3),
            "coverage_fraction": summary["coverage_fraction"],
            "min_degree": summary["min_degree"],
            "mean_degree": summary["mean_degree"],
            "connected_to_base_fraction": summary["connected_to_base_fraction"],
            "biconnected": summary["biconnected"],
            "connected_time_fraction": round(connected_share, 6),
            "disconnected_router_seconds": round(cut_seconds, 3),
            "articulation_routers": summary["articulation_routers"],
            "deploy_time_s": round(metrics.deploy_time_s(times, cover, 0.95), 3),
            "distance_travelled_m": round(float(w.distance_travelled.sum()), 3),
            "robots_final": robots_final,
            "radio": sc.radio.model_dump()
            | {
                "sensitivity_dbm": sc.radio.sensitivity_dbm,
                "mean_range_m": round(sc.radio.mean_range_m, 6),
            },
            "signal_coverage_m2": round(self.signal.covered_m2(), 3),
            "signal_coverage_fraction": self.signal.fraction(),
            "connected_signal_coverage_fraction": self.signal.fraction(connected=True),
            "rejected_messages": self.rejected_messages,
            "late_commands": self.late_commands,
            "failures": self.died,
            "resumed": self.resumed,
            "coverage_series": [
                [round(s.t, 3), round(s.coverage_m2, 3), round(s.connected_fraction, 4)]
                for s in self.samples
            ],
        }
