"""Commands that arrive late, in process and deterministic: a fixed lag, and a jittered one.

Over the lossy, delayed link of tests/test_netfaults.py a realtime command acts 1-20 ticks
after the reading it answers (mostly 2-3; the world's own count in one run, ``LAG_TICKS``
below). There, at t = 40 s, about a fifth of the realtime runs of 4 robots had not left the
entry room. These tests replay that delivery in process: each robot's commands go through a
delay line, in order as TCP keeps them, and the world applies each robot's latest arrived
command (realtime's rule), so each run is one seed's, repeatable. A fixed lag of 3 ticks
deploys as the in-process run does; the jittered one does not (the bug the strict xfail names).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from agent.controller import Controller
from common.messages import Command, Observation
from relayswarm.inproc import build_episode
from relayswarm.options import RunOptions
from relayswarm.runconfig import resolve
from worldserver.loop import run_ticks

SEEDS = range(1, 11)
T_S = 40.0  # the realtime test's first length: in process, every seed gains 17-30 % by then
# (lag in ticks, commands) counted by the world over one idle run on the lossy, delayed link
LAG_TICKS = ((1, 12), (2, 353), (3, 230), (4, 60), (5, 20), (6, 18), (7, 17), (8, 17), (9, 17))
LAG_TICKS += ((10, 9), (11, 4), (12, 4), (13, 4), (14, 4), (15, 4), (16, 3), (17, 3), (18, 4))
LAG_TICKS += ((19, 3), (20, 1))


def _gain(seed: int, lag: np.random.Generator | int) -> float:
    """Coverage at T_S over the start, 4 robots in the office, commands through the delay line."""
    episode = build_episode(*resolve(RunOptions(robots=4, seed=seed, max_time=T_S)))
    sc = episode.scenario
    controllers = {
        r: Controller(sc.controller, r, sc.seed, sc.dt_s) for r in episode.world.robot_ids
    }
    lags = np.array([k for k, _ in LAG_TICKS])
    share = np.array([n for _, n in LAG_TICKS], dtype=float)
    share /= share.sum()
    in_flight: dict[int, list[tuple[int, Command]]] = {r: [] for r in controllers}
    arrives: dict[int, int] = {r: -1 for r in controllers}
    held: dict[int, Command] = {}

    def exchange(observations: Mapping[int, Observation]) -> dict[int, Command]:
        tick = episode.world.tick
        for rid, obs in observations.items():
            late = lag if isinstance(lag, int) else int(lag.choice(lags, p=share))
            arrives[rid] = max(arrives[rid], tick + late)  # in order: a stall holds the rest
            in_flight[rid].append((arrives[rid], controllers[rid].step(obs)))
        for rid, queue in in_flight.items():
            while queue and queue[0][0] <= tick:
                held[rid] = queue.pop(0)[1]  # realtime: the latest command stands
        return dict(held)

    run_ticks(episode, exchange)
    result = episode.result()
    return result["coverage_m2"] / result["initial_coverage_m2"]


def test_commands_a_fixed_3_ticks_late_deploy_as_in_process() -> None:
    gains = {seed: round(_gain(seed, 3), 3) for seed in SEEDS}
    assert all(g > 1.05 for g in gains.values()), gains


@pytest.mark.xfail(
    strict=True,
    reason="bug: commands held for a jittered number of ticks (1-20, in order) slow the "
    "deployment: 5 of 10 seeds gain 5 % or less by t = 40 s (0.984-1.048); a fixed 3-tick lag "
    "gains 17-27 % on all 10",
)
def test_commands_with_the_lossy_links_jitter_deploy_as_in_process() -> None:
    rng = np.random.default_rng(101)
    gains = {seed: round(_gain(seed, rng), 3) for seed in SEEDS}
    assert all(g > 1.05 for g in gains.values()), gains
