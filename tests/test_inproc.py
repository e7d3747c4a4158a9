"""The in-process transport without the codec gives the run the codec gives.

run_inproc hands the world's Observation objects to the controllers as they are (no msgpack
round trip: about 10 % of an office run's CPU). That is only the same run if what the world
builds is exactly what the codec returns: the same values and the same plain Python types
(a numpy scalar would compute the same sums but is not what a robot over zenoh gets).
"""

from __future__ import annotations

import numpy as np
import pytest

from common import scenario as scen
from common.messages import Observation, decode, encode
from relayswarm.inproc import build_episode, run_inproc
from worldserver.maps import load_map


def _types(value: object) -> object:
    """The type tree of a message field: containers by content, leaves by type."""
    if isinstance(value, dict):
        return {k: (type(k), _types(v)) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return (type(value), [_types(v) for v in value])
    return type(value)


@pytest.mark.parametrize("bearing", ["pf", "oracle"])
def test_world_observations_are_what_the_codec_returns(bearing: str) -> None:
    sc = scen.load("office").with_overrides(max_time_s=30.0, **{"controller.bearing": bearing})
    episode = build_episode(sc, load_map(sc.map), [])
    seen = 0

    def check(ep, _controllers) -> None:
        nonlocal seen
        for obs in ep.world.observations().values():
            back = decode(encode(obs), Observation)
            assert back == obs
            for field in Observation.__slots__:
                assert _types(getattr(back, field)) == _types(getattr(obs, field)), field
            seen += 1

    run_inproc(episode, observer=check)
    assert seen == 20 * episode.world.tick


def _final(codec: bool, scenario: str, **overrides: object):
    sc = scen.load(scenario).with_overrides(**overrides)
    episode = build_episode(sc, load_map(sc.map), [])
    run_inproc(episode, codec=codec)
    world = episode.world
    return world.positions.copy(), world.theta.copy(), episode.result()


@pytest.mark.parametrize(
    ("scenario", "overrides"),
    [
        ("office", {"max_time_s": 60.0}),
        ("open", {"max_time_s": 40.0, "robots": 12, "controller.bearing": "pf"}),
    ],
)
def test_run_without_the_codec_is_the_run_with_it(scenario: str, overrides: dict) -> None:
    with_codec = _final(True, scenario, **overrides)
    without = _final(False, scenario, **overrides)
    np.testing.assert_array_equal(without[0], with_codec[0])
    np.testing.assert_array_equal(without[1], with_codec[1])
    assert without[2] == with_codec[2]
    assert np.abs(without[0]).sum() > 0  # the robots moved
