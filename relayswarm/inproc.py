"""The in-process transport: the same World and the same Controller, one process, no zenoh.

The world hands each controller its Observation object as it is, and takes the Command back
the same way: the world builds them of plain ints, floats, tuples and dicts, which is exactly
what the wire codec gives back after a round trip (``codec=True`` does the round trip anyway,
and tests/test_inproc.py checks both give the same run), so a robot sees what it would get
over zenoh and in lockstep the two transports give the same run for a seed. Skipping the codec
saves about 10 % of an office run's CPU. Used for fast sweeps and tests.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping

import numpy as np

from agent.controller import Controller
from common.messages import Command, Observation, decode, encode
from common.scenario import Scenario
from worldserver.episode import Episode, FailSpec
from worldserver.loop import run_ticks
from worldserver.maps import MapModel
from worldserver.world import World


def build_episode(scenario: Scenario, world_map: MapModel, failures: list[FailSpec]) -> Episode:
    world = World(scenario, world_map, oracle=scenario.controller.bearing == "oracle")
    return Episode(world, scenario, world_map, scenario.max_time_s, failures)


def run_inproc(
    episode: Episode,
    progress: Callable[[Episode], None] | None = None,
    stop_requested: Callable[[], bool] = lambda: False,
    observer: Callable[[Episode, Mapping[int, Controller]], None] | None = None,
    codec: bool = False,
) -> float:
    """Run the episode to its end; return the wall seconds from tick 0.

    ``observer`` (optional) sees the world and every controller after the controllers stepped
    and before the world moves, i.e. the state the observations of this tick were taken from;
    it must only read (the bearing-error ablation uses it). ``codec``: pass every observation
    and command through the wire codec, as the zenoh transport does (the same run, slower).
    """
    sc = episode.scenario
    controllers = {
        rid: Controller(sc.controller, rid, sc.seed, sc.dt_s) for rid in episode.world.robot_ids
    }

    def failures_due() -> None:
        for f in episode.due_failures():
            controllers.pop(f.robot_id, None)
            episode.robot_died(f.robot_id, f.t)

    def exchange(observations: Mapping[int, Observation]) -> dict[int, Command]:
        commands: dict[int, Command] = {}
        for rid, obs in observations.items():
            ctl = controllers[rid]
            if codec:
                cmd = decode(encode(ctl.step(decode(encode(obs), Observation))), Command)
            else:
                cmd = ctl.step(obs)
            commands[rid] = cmd
            episode.behaviour_sets[rid] = ctl.behaviour_set
        if observer is not None:
            observer(episode, controllers)
        return commands

    def after() -> None:
        if progress is not None:
            progress(episode)

    start = time.monotonic()
    run_ticks(episode, exchange, failures_due, after, stop_requested)
    return time.monotonic() - start


class BearingErrorSampler:
    """An ``observer`` for :func:`run_inproc`: every robot's bearing estimates against the truth.

    Once per ``every_s`` simulated seconds, for each robot and each neighbour it currently
    estimates (its particle filters, or the oracle's noisy truth), the absolute angle between
    the estimate (robot frame) and the true bearing from world positions and headings. The pf
    ablation reports its median and 90th percentile; only the in-process transport has both
    the controllers and the world at hand.
    """

    def __init__(self, every_s: float = 1.0) -> None:
        self.every_s = every_s
        self.errors_deg: list[float] = []

    def __call__(self, episode: Episode, controllers: Mapping[int, Controller]) -> None:
        world = episode.world
        every = max(1, round(self.every_s / world.dt))
        if world.tick % every:
            return
        pos, theta, alive = world.positions, world.theta, world.alive
        for rid, ctl in controllers.items():
            estimates = ctl.telemetry().bearings
            ids = [n for n in estimates if 0 <= n < len(pos) and alive[n]]
            if not ids:
                continue
            d = pos[ids] - pos[rid]
            truth = np.arctan2(d[:, 1], d[:, 0]) - theta[rid]
            est = np.array([estimates[n] for n in ids])
            err = np.abs((est - truth + math.pi) % (2.0 * math.pi) - math.pi)
            self.errors_deg.extend(np.degrees(err).tolist())

    def summary(self) -> dict[str, float | int | None]:
        """Median and 90th percentile (degrees) and the sample count: keys for result.json."""
        if not self.errors_deg:
            return {
                "bearing_error_median_deg": None,
                "bearing_error_p90_deg": None,
                "bearing_error_samples": 0,
            }
        e = np.array(self.errors_deg)
        return {
            "bearing_error_median_deg": round(float(np.median(e)), 2),
            "bearing_error_p90_deg": round(float(np.percentile(e, 90)), 2),
            "bearing_error_samples": len(e),
        }
