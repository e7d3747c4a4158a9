"""The run ends once the network has settled: coverage flat and reach unchanged for a window.

The episode samples every simulated second and looks back exactly ``settle_window_s``; these
pin where that window starts, with robots driven by hand (no controller), in open space.
"""

from __future__ import annotations

from common import scenario as scen
from common.messages import Command
from relayswarm.inproc import build_episode
from worldserver.episode import Episode
from worldserver.maps import load_map

MIN_TIME_S = 10.0
WINDOW_S = 5.0


def _episode() -> Episode:
    sc = scen.load("open").with_overrides(
        robots=3, seed=1, min_time_s=MIN_TIME_S, settle_window_s=WINDOW_S, max_time_s=120.0
    )
    return build_episode(sc, load_map(sc.map), [])


def _end_time(episode: Episode, drive_until_s: float) -> float:
    """Robot 1 drives straight at 1 m/s until ``drive_until_s``, the others stand; the end."""
    world = episode.world
    episode.sample()
    while not episode.finished():
        speed = 1.0 if world.t < drive_until_s - 1e-9 else 0.0
        world.step({1: Command(robot=1, tick=0, linear=speed, angular=0.0)})
        episode.after_step()
    return world.t


def test_robots_that_stand_still_settle_at_the_minimum_time() -> None:
    episode = _episode()
    assert abs(_end_time(episode, drive_until_s=0.0) - MIN_TIME_S) < 1e-6
    assert episode.settled


def test_the_window_starts_where_the_robot_stopped() -> None:
    """Coverage grows ~0.6 % a second while robot 1 drives (a 100 m disc moving 1 m/s), so the
    window is flat only once it holds no driving second: 5 s after the stop, not before."""
    episode = _episode()
    end = _end_time(episode, drive_until_s=20.0)
    assert episode.settled
    assert 20.0 + WINDOW_S - 1e-6 <= end <= 20.0 + WINDOW_S + 1.0
