"""The in-process transport: the same World and the same Controller, one process, no zenoh.

Every observation and command still goes through the wire codec, so a robot sees exactly the
bytes-equivalent of what it would get over zenoh; in lockstep the two transports give the same
run for a seed. Used for fast sweeps and tests.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from agent.controller import Controller
from common.messages import Command, Observation, decode, encode
from common.scenario import Scenario
from worldserver.episode import Episode, FailSpec
from worldserver.maps import MapModel
from worldserver.world import World


def build_episode(scenario: Scenario, world_map: MapModel, failures: list[FailSpec]) -> Episode:
    world = World(scenario, world_map, oracle=scenario.controller.bearing == "oracle")
    return Episode(world, scenario, world_map, scenario.max_time_s, failures)


def run_inproc(
    episode: Episode,
    progress: Callable[[Episode], None] | None = None,
    stop_requested: Callable[[], bool] = lambda: False,
) -> float:
    """Run the episode to its end; return the wall seconds from tick 0."""
    sc = episode.scenario
    world = episode.world
    controllers = {rid: Controller(sc.controller, rid, sc.seed, sc.dt_s) for rid in world.robot_ids}
    start = time.monotonic()
    while not episode.finished() and not stop_requested():
        for f in episode.due_failures():
            controllers.pop(f.robot_id, None)
            episode.robot_died(f.robot_id, f.t)
        commands: dict[int, Command] = {}
        for rid, obs in world.observations().items():
            ctl = controllers[rid]
            cmd = ctl.step(decode(encode(obs), Observation))
            commands[rid] = decode(encode(cmd), Command)
            episode.behaviour_sets[rid] = ctl.behaviour_set
        world.step(commands)
        episode.after_step()
        if progress is not None:
            progress(episode)
    return time.monotonic() - start
