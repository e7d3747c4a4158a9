"""The wire codec: round trips are exact, and garbage is rejected with a reason, never a crash."""

from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import keys
from common.messages import (
    SCHEMA_VERSION,
    Claim,
    Command,
    Observation,
    RobotState,
    Telemetry,
    WireError,
    WorldState,
    decode,
    encode,
)

OBS = Observation(
    7,
    0.7,
    (0.05, -0.001, 0.02),
    (1.0, 2.0, 0.3),
    2.0,
    True,
    {0: -61.5, 3: -70.25},
    {0: 1.0, 3: -2.0},
)
MESSAGES = [
    OBS,
    Observation(0, 0.0, (0.0, 0.0, 0.0), (), 2.0, False, {}),
    Command(3, 7, 0.5, -1.25),
    Telemetry(3, 7, 0.7, "BS2", "wall_following", 12.5, {0: 0.1}, 4),
    WorldState(
        9,
        0.9,
        (RobotState(1, 1.0, 2.0, 0.5, True), RobotState(2, 3.0, 4.0, -0.5, False)),
        1234.5,
        0.95,
        True,
    ),
    Claim(4, 11, 0.1, {"c": 4, "bs2": True}),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip_is_exact(msg: object) -> None:
    assert decode(encode(msg), type(msg)) == msg


def test_float64_survives_bit_for_bit() -> None:
    x = 0.1 + 0.2
    cmd = decode(encode(Command(1, 0, x, math.pi)), Command)
    assert cmd.linear == x and cmd.angular == math.pi


def test_numpy_numbers_encode_as_the_same_plain_numbers() -> None:
    """A world may hand over numpy scalars (ids, readings): they go on the wire as numbers."""
    np = pytest.importorskip("numpy")
    obs = Observation(
        np.int64(7),
        np.float64(0.7),
        (np.float32(0.05), np.float64(-0.001), 0.02),
        (np.float64(1.0), 2, 0.3),
        2.0,
        np.bool_(True),
        {np.int64(0): np.float64(-61.5), np.int32(3): np.float32(-70.25)},
        {np.int64(0): np.float64(1.0)},
    )
    got = decode(encode(obs), Observation)
    odometry = (float(np.float32(0.05)), -0.001, 0.02)  # float32's own 0.05, widened
    assert got == Observation(
        7, 0.7, odometry, (1.0, 2.0, 0.3), 2.0, True, {0: -61.5, 3: -70.25}, {0: 1.0}
    )
    assert type(got.tick) is int and all(type(k) is int for k in got.rssi)
    assert all(type(v) is float for v in (*got.odometry, *got.proximity, *got.rssi.values()))


def test_what_is_not_a_number_does_not_encode() -> None:
    np = pytest.importorskip("numpy")
    for bad in (np.zeros(2), object(), 1j):
        with pytest.raises(TypeError, match="cannot encode"):
            encode(Observation(1, 0.1, (0.0, 0.0, 0.0), (), 2.0, False, {1: bad}))


def _body(**changes: object) -> bytes:
    body = {
        "v": SCHEMA_VERSION,
        "type": "cmd",
        "robot": 1,
        "tick": 3,
        "lin": 0.1,
        "ang": 0.0,
    } | changes
    return msgpack.packb({k: v for k, v in body.items() if v is not ...}, use_bin_type=True)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"", "empty"),
        (b"\xc1", "not msgpack"),
        (msgpack.packb([1, 2]), "map"),
        (_body(v=99), "schema version"),
        (_body(v=...), "schema version"),
        (_body(type="nope"), "unknown message type"),
        (_body(type="obs"), "expected a Command"),
        (_body(lin=float("nan")), "finite"),
        (_body(ang=float("inf")), "finite"),
        (_body(lin="fast"), "number"),
        (_body(robot=0), "out of range"),
        (_body(robot=70000), "out of range"),
        (_body(tick=-1), "out of range"),
        (_body(tick=True), "integer"),
        (b"\x00" * (2 << 20), "exceeds"),
    ],
)
def test_bad_commands_are_rejected_with_a_reason(payload: bytes, reason: str) -> None:
    with pytest.raises(WireError, match=reason):
        decode(payload, Command)


def test_oversized_arrays_are_rejected() -> None:
    body = msgpack.unpackb(encode(OBS), strict_map_key=False)
    body["prox"] = [1.0] * 1000
    with pytest.raises(WireError, match="more than"):
        decode(msgpack.packb(body), Observation)
    body["prox"] = [1.0] * 5000
    with pytest.raises(WireError):
        decode(msgpack.packb(body), Observation)


def test_neighbour_ids_must_be_node_ids() -> None:
    body = msgpack.unpackb(encode(OBS), strict_map_key=False)
    body["rssi"] = {"three": -60.0}
    with pytest.raises(WireError, match="node id"):
        decode(msgpack.packb(body), Observation)


json_like = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**63 - 1)
    | st.floats()
    | st.text(max_size=8)
    | st.binary(max_size=8),
    lambda children: (
        st.lists(children, max_size=5)
        | st.dictionaries(
            st.text(max_size=5) | st.integers(-(2**63), 2**63 - 1), children, max_size=5
        )
    ),
    max_leaves=30,
)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_never_crash(payload: bytes) -> None:
    for kind in (Observation, Command, Telemetry, WorldState, Claim):
        try:
            decode(payload, kind)
        except WireError:
            pass


@settings(max_examples=300, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(
            [
                "v",
                "type",
                "tick",
                "t",
                "odom",
                "prox",
                "prox_max",
                "bumper",
                "rssi",
                "robot",
                "lin",
                "ang",
                "bs",
                "robots",
                "controller",
            ]
        ),
        json_like,
        max_size=10,
    ),
    st.sampled_from(["obs", "cmd", "tel", "state", "claim"]),
)
def test_well_formed_msgpack_with_wrong_fields_never_crashes(body: dict, kind: str) -> None:
    body = {"v": SCHEMA_VERSION, "type": kind} | body
    payload = msgpack.packb(body, use_bin_type=True)
    for cls in (Observation, Command, Telemetry, WorldState, Claim):
        try:
            decode(payload, cls)
        except WireError:
            pass


@pytest.mark.parametrize("spelling", ["٣", " 3", "+3", "0_3", "03", "3 ", "-3", "0"])
def test_a_robot_id_in_a_key_has_one_spelling(spelling: str) -> None:
    """int() reads all of these as 3 (or 0): a key spelled so must not pass for robot 3's."""
    assert keys.robot_id_of(f"relayswarm/run/robot/{spelling}/cmd") is None
    assert keys.claim_robot_id_of(f"relayswarm/run/world/claim/{spelling}") is None
    assert keys.robot_id_of("relayswarm/run/robot/3/cmd") == 3
    assert keys.claim_robot_id_of("relayswarm/run/world/claim/3") == 3
