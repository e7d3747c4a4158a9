"""Commands that arrive late, in process and deterministic: a fixed lag, and a jittered one.

Over the lossy, delayed link of tests/test_netfaults.py a realtime command acts 1-20 ticks
after the reading it answers (mostly 2-3; the world's own count in one run, ``LAG_TICKS``
below). There, at t = 40 s, about a fifth of the realtime runs of 4 robots had not left the
entry room. These tests replay that delivery in process: each robot's commands go through a
delay line, in order as TCP keeps them, and the world applies each robot's latest arrived
command (realtime's rule), so each run is one seed's, repeatable. Both a fixed lag of 3 ticks
and the link's jittered lags deploy as the in-process run does.

The histogram is of the lags the world saw, after TCP's in-order delivery had held commands
behind a late one, so drawing from it and then holding them again doubles the lag (a mean of
6.7 ticks against the link's 3.6; 30 % of commands within 3 ticks against 76 %). The delay
line is fed instead the raw lags whose in-order result is that histogram: the lag seen is
e_t = max(l_t, e_{t-1} - 1), so P(e <= k) = P(l <= k) P(e <= k + 1) and the raw law is
F_l(k) = F_e(k) / F_e(k + 1) (:func:`raw_lag_law`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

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


def raw_lag_law(seen: tuple[tuple[int, int], ...]) -> tuple[np.ndarray, np.ndarray]:
    """The lags to draw, and their probabilities, so that in-order delivery shows ``seen``."""
    lags = np.array([k for k, _ in seen])
    f_seen = np.cumsum([n for _, n in seen], dtype=float)
    f_seen /= f_seen[-1]
    f_raw = np.maximum.accumulate(f_seen / np.append(f_seen[1:], 1.0))  # counts are noisy
    return lags, np.diff(f_raw, prepend=0.0)


LAGS, SHARE = raw_lag_law(LAG_TICKS)  # what the delay line draws from


def _gain(seed: int, lag: np.random.Generator | int) -> float:
    """Coverage at T_S over the start, 4 robots in the office, commands through the delay line."""
    episode = build_episode(*resolve(RunOptions(robots=4, seed=seed, max_time=T_S)))
    sc = episode.scenario
    controllers = {
        r: Controller(sc.controller, r, sc.seed, sc.dt_s) for r in episode.world.robot_ids
    }
    in_flight: dict[int, list[tuple[int, Command]]] = {r: [] for r in controllers}
    arrives: dict[int, int] = {r: -1 for r in controllers}
    held: dict[int, Command] = {}

    def exchange(observations: Mapping[int, Observation]) -> dict[int, Command]:
        tick = episode.world.tick
        for rid, obs in observations.items():
            late = lag if isinstance(lag, int) else int(lag.choice(LAGS, p=SHARE))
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


def test_the_delay_line_shows_the_links_lag_histogram() -> None:
    """The raw law, held in order, gives back the world's counts (each share within 0.5 %)."""
    rng = np.random.default_rng(3)
    arrives, seen = -1, np.zeros(LAGS.max() + 1)
    for tick, late in enumerate(rng.choice(LAGS, size=100_000, p=SHARE)):
        arrives = max(arrives, tick + int(late))
        seen[arrives - tick] += 1
    counts = np.array([n for _, n in LAG_TICKS], dtype=float)
    assert np.allclose(seen[LAGS] / seen.sum(), counts / counts.sum(), atol=0.005)


def test_commands_with_the_lossy_links_jitter_deploy_as_in_process() -> None:
    rng = np.random.default_rng(101)
    gains = {seed: round(_gain(seed, rng), 3) for seed in SEEDS}
    assert all(g > 1.05 for g in gains.values()), gains
