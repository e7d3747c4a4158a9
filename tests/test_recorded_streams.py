"""The controller against its own recorded past: the same observations give the same bits.

tests/fixtures/streams/ holds observation streams of real in-process runs (office, open space,
a capped crowd) and what the implementation of 2026-12-18 did with them, pf and oracle: every
command and behaviour, and a digest of every tick's bearings. The speed-ups of issue 16 must
leave all of it unchanged; a change that alters results is an option, not the default.
"""

from __future__ import annotations

import gzip
import sys
from pathlib import Path

import msgpack
import pytest

from agent.controller import Controller
from common import scenario as scen
from common.messages import Observation, decode

STREAMS = Path(__file__).parent / "fixtures" / "streams"
sys.path.insert(0, str(STREAMS))
from record import digest  # noqa: E402

RECORDED = msgpack.unpackb(
    gzip.decompress((STREAMS / "controller_streams.msgpack.gz").read_bytes()),
    strict_map_key=False,
)


@pytest.mark.parametrize("bearing", ["pf", "oracle"])
@pytest.mark.parametrize(
    "stream", RECORDED, ids=[f"{s['scenario']}-robot{s['robot']}" for s in RECORDED]
)
def test_replayed_stream_gives_the_recorded_commands_and_bearings(stream, bearing) -> None:
    sc = scen.load(stream["scenario"]).with_overrides(
        **stream["overrides"], **{"controller.bearing": bearing}
    )
    ctl = Controller(sc.controller, stream["robot"], stream["seed"], sc.dt_s)
    want = stream[bearing]
    for tick, payload in enumerate(stream["observations"]):
        cmd = ctl.step(decode(payload, Observation))
        got = [cmd.linear, cmd.angular, ctl.behaviour_set, ctl.behaviour]
        assert got == want["commands"][tick], f"tick {tick}: command differs"
        assert digest(ctl.telemetry().bearings) == want["bearings"][tick], (
            f"tick {tick}: bearings differ"
        )
