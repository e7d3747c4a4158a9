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

AVX512 = ("X86_V4", "AVX512_ICL", "AVX512_SPR")  # numpy's dispatch targets beyond AVX2


def test_numpy_runs_the_kernels_the_streams_were_recorded_with() -> None:
    # the recording is of AVX2 arithmetic; tests/conftest.py pins numpy to it before import
    from numpy._core._multiarray_umath import __cpu_features__

    on = [f for f in AVX512 if __cpu_features__.get(f)]
    assert not on, f"numpy dispatches {on}: set NPY_DISABLE_CPU_FEATURES before numpy's import"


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
