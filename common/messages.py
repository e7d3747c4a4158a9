"""Wire messages and their msgpack codec (DESIGN section 6).

Every payload is a msgpack map with a schema version ``v`` and a ``type``. Decoding validates
everything a hostile or broken peer could send (wrong types, NaN/inf, oversized arrays, unknown
versions, ids out of range) and raises :class:`WireError` with the reason; callers count and
drop. Floats travel as float64 so a message decodes to exactly what was encoded, which is what
makes the zenoh and in-process transports give identical runs.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any, TypeVar

import msgpack

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 1 << 20
MAX_RAYS = 360
MAX_NEIGHBOURS = 4096
MAX_ROBOT_ID = 65535
BEHAVIOUR_SETS = ("BS0", "BS1", "BS2")
END_REASONS = ("failed", "finished")  # Control.reason: this robot's hardware died; the run ended


class WireError(ValueError):
    """A payload that is not a valid message of the expected kind."""


@dataclass(frozen=True, slots=True)
class Observation:
    """One robot's sensor reading for one tick: the only thing a robot learns about the world."""

    tick: int
    t: float
    odometry: tuple[float, float, float]  # (dx, dy, dtheta) since the last reading, robot frame
    proximity: tuple[float, ...]  # ranges of a ring of rays, ray i at angle 2*pi*i/len, metres
    proximity_max_m: float
    bumper: bool
    rssi: dict[int, float]  # neighbour id -> dBm, only neighbours heard above sensitivity
    bearing_truth: dict[int, float] | None = None  # sim-only, for the `oracle` bearing mode


@dataclass(frozen=True, slots=True)
class Command:
    robot: int
    tick: int
    linear: float  # m/s
    angular: float  # rad/s


@dataclass(frozen=True, slots=True)
class Telemetry:
    robot: int
    tick: int
    t: float
    behaviour_set: str
    behaviour: str
    acquiescence: float
    bearings: dict[int, float] = field(default_factory=dict)
    rejected: int = 0


@dataclass(frozen=True, slots=True)
class RobotState:
    id: int
    x: float
    y: float
    theta: float
    alive: bool


Ring = tuple[tuple[float, float], ...]
MAX_LINKS = 8192  # one msgpack bin of 8-byte entries (the decoder's bin limit is 64 KiB)
MAX_RING = 4096  # vertices per ring: one bin of float64 pairs


@dataclass(frozen=True, slots=True)
class MapSolid:
    kind: str  # "wall" or "obstacle"
    rings: tuple[Ring, ...]  # exterior first, then holes


@dataclass(frozen=True, slots=True)
class MapView:
    """The map as the world uses it, for observers: outlines only (what a viewer draws)."""

    name: str
    boundary: Ring | None
    solids: tuple[MapSolid, ...]
    base: tuple[float, float]
    spawn: Ring


@dataclass(frozen=True, slots=True)
class WorldState:
    """What observers learn each simulated second (``world/state``).

    The optional fields came later in schema 1 (older decoders ignore unknown fields, and
    older worlds simply leave them out): ``links`` are the mean-channel links above
    sensitivity, ``(i, j, dBm)`` with ``i < j`` node ids; ``reach`` the node ids with a path
    to the ground station; ``map`` the map, sent in the first state, every few states and
    the last one, so an observer that joins late draws the building too.
    """

    tick: int
    t: float
    robots: tuple[RobotState, ...]
    coverage_m2: float
    connected_fraction: float
    finished: bool = False
    links: tuple[tuple[int, int, float], ...] | None = None
    reach: tuple[int, ...] | None = None
    map: MapView | None = None


@dataclass(frozen=True, slots=True)
class Claim:
    """The world's answer to an agent asking for a robot id."""

    robot: int
    seed: int
    dt: float
    controller: dict[str, Any]


@dataclass(frozen=True, slots=True)
class Control:
    """The world to one robot: stop for good. ``failed``: a `--fail` killed its hardware at
    sim time ``t``; ``finished``: the run ended at ``t``. Either way the agent exits."""

    robot: int
    reason: str
    t: float


Message = Observation | Command | Telemetry | WorldState | Claim | Control
M = TypeVar("M", Observation, Command, Telemetry, WorldState, Claim, Control)


# ---------------------------------------------------------------- encoding


def _plain(value: Any) -> Any:
    """msgpack's hook for what it cannot pack itself: numpy scalars, as Python numbers."""
    item = getattr(value, "item", None)
    if getattr(value, "ndim", None) == 0 and callable(item):
        plain = item()
        if type(plain) in (int, float, bool):
            return plain
    raise TypeError(f"cannot encode a {type(value).__name__} in a message")


def _pack(kind: str, body: dict[str, Any]) -> bytes:
    body["v"] = SCHEMA_VERSION
    body["type"] = kind
    return msgpack.packb(body, use_bin_type=True, default=_plain)


def encode(msg: Message) -> bytes:
    if isinstance(msg, Observation):
        # the sequences and maps go to msgpack as they are (a float64 subclass packs as a
        # float, a numpy integer through _plain): no per-entry copy, which at 100 robots was
        # the largest part of the world's encoding (O(N^2) entries a tick)
        body: dict[str, Any] = {
            "tick": msg.tick,
            "t": float(msg.t),
            "odom": msg.odometry,
            "prox": msg.proximity,
            "prox_max": float(msg.proximity_max_m),
            "bumper": bool(msg.bumper),
            "rssi": msg.rssi,
        }
        if msg.bearing_truth is not None:
            body["bearing_truth"] = msg.bearing_truth
        return _pack("obs", body)
    if isinstance(msg, Command):
        return _pack(
            "cmd",
            {
                "robot": msg.robot,
                "tick": msg.tick,
                "lin": float(msg.linear),
                "ang": float(msg.angular),
            },
        )
    if isinstance(msg, Telemetry):
        return _pack(
            "tel",
            {
                "robot": msg.robot,
                "tick": msg.tick,
                "t": float(msg.t),
                "bs": msg.behaviour_set,
                "beh": msg.behaviour,
                "acq": float(msg.acquiescence),
                "bearings": {int(k): float(v) for k, v in msg.bearings.items()},
                "rejected": int(msg.rejected),
            },
        )
    if isinstance(msg, WorldState):
        state: dict[str, Any] = {
            "tick": msg.tick,
            "t": float(msg.t),
            "robots": [
                [r.id, float(r.x), float(r.y), float(r.theta), bool(r.alive)] for r in msg.robots
            ],
            "coverage": float(msg.coverage_m2),
            "connected": float(msg.connected_fraction),
            "finished": bool(msg.finished),
        }
        if msg.links is not None:
            if len(msg.links) > MAX_LINKS:
                raise ValueError(f"{len(msg.links)} links, more than {MAX_LINKS} in one state")
            state["links"] = b"".join(_LINK.pack(i, j, dbm) for i, j, dbm in msg.links)
        if msg.reach is not None:
            state["reach"] = list(msg.reach)
        if msg.map is not None:
            state["map"] = _encode_map(msg.map)
        return _pack("state", state)
    if isinstance(msg, Claim):
        return _pack(
            "claim",
            {
                "robot": msg.robot,
                "seed": msg.seed,
                "dt": float(msg.dt),
                "controller": msg.controller,
            },
        )
    if isinstance(msg, Control):
        return _pack("control", {"robot": msg.robot, "reason": msg.reason, "t": float(msg.t)})
    raise TypeError(f"not a relayswarm message: {type(msg).__name__}")


_LINK = struct.Struct("<HHf")  # node i, node j, mean RSSI in dBm


def _ring_bytes(ring: Ring) -> bytes:
    if len(ring) > MAX_RING:  # a display outline: thin it rather than fail the message
        step = math.ceil(len(ring) / MAX_RING)
        ring = ring[::step]
    return struct.pack(f"<{2 * len(ring)}d", *(c for p in ring for c in p))


def _encode_map(m: MapView) -> dict[str, Any]:
    return {
        "name": m.name[:64],
        "boundary": None if m.boundary is None else _ring_bytes(m.boundary),
        "solids": [[s.kind, [_ring_bytes(r) for r in s.rings]] for s in m.solids],
        "base": [float(m.base[0]), float(m.base[1])],
        "spawn": _ring_bytes(m.spawn),
    }


# ---------------------------------------------------------------- decoding


def _int(body: dict[str, Any], key: str, lo: int = 0, hi: int = 2**62) -> int:
    value = body.get(key)
    if type(value) is not int:
        raise WireError(f"field {key!r} must be an integer, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise WireError(f"field {key!r}={value} is out of range [{lo}, {hi}]")
    return value


def _float(body: dict[str, Any], key: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    return _as_float(body.get(key), key, lo, hi)


def _as_float(value: Any, what: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if type(value) not in (float, int):
        raise WireError(f"{what!r} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise WireError(f"{what!r} must be finite, got {value}")
    if not lo <= value <= hi:
        raise WireError(f"{what!r}={value} is out of range [{lo}, {hi}]")
    return value


def _bool(body: dict[str, Any], key: str) -> bool:
    value = body.get(key)
    if type(value) is not bool:
        raise WireError(f"field {key!r} must be a boolean, got {type(value).__name__}")
    return value


def _str(body: dict[str, Any], key: str, max_len: int = 64) -> str:
    value = body.get(key)
    if type(value) is not str or len(value) > max_len:
        raise WireError(f"field {key!r} must be a string of at most {max_len} characters")
    return value


def _floats(
    body: dict[str, Any], key: str, max_len: int, lo: float = -math.inf
) -> tuple[float, ...]:
    value = body.get(key)
    if type(value) is not list:
        raise WireError(f"field {key!r} must be an array, got {type(value).__name__}")
    if len(value) > max_len:
        raise WireError(f"field {key!r} has {len(value)} entries, more than {max_len}")
    # the fast path, what a world sends: finite floats above lo (NaN fails every comparison);
    # anything else goes value by value, to convert ints and name what is wrong
    if all(type(v) is float and lo <= v and -math.inf < v < math.inf for v in value):
        return tuple(value)
    return tuple(_as_float(v, key, lo) for v in value)


def _id_map(
    body: dict[str, Any], key: str, lo: float = -math.inf, hi: float = math.inf
) -> dict[int, float]:
    value = body.get(key)
    if type(value) is not dict:
        raise WireError(f"field {key!r} must be a map, got {type(value).__name__}")
    if len(value) > MAX_NEIGHBOURS:
        raise WireError(f"field {key!r} has {len(value)} entries, more than {MAX_NEIGHBOURS}")
    # the fast path, what a world sends: node ids and finite floats in [lo, hi] (NaN fails
    # every comparison); anything else goes entry by entry, to convert ints and name the bad one
    if (
        -math.inf < lo
        and hi < math.inf
        and all(type(k) is int and 0 <= k <= MAX_ROBOT_ID for k in value)
        and all(type(v) is float and lo <= v <= hi for v in value.values())
    ):
        return dict(value)
    out: dict[int, float] = {}
    for k, v in value.items():
        if type(k) is not int or not 0 <= k <= MAX_ROBOT_ID:
            raise WireError(
                f"field {key!r} has a key {k!r} that is not a node id in [0, {MAX_ROBOT_ID}]"
            )
        out[k] = _as_float(v, f"{key}[{k}]", lo, hi)
    return out


def _unpack(payload: bytes | bytearray | memoryview) -> dict[str, Any]:
    if len(payload) == 0:
        raise WireError("empty payload")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise WireError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        body = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=False,
            max_array_len=MAX_NEIGHBOURS,
            max_map_len=MAX_NEIGHBOURS,
            max_str_len=1 << 16,
            max_bin_len=1 << 16,
        )
    except Exception as exc:  # msgpack raises a zoo of exception types on garbage
        raise WireError(f"not msgpack: {type(exc).__name__}: {exc}") from None
    if type(body) is not dict:
        raise WireError(f"payload must be a msgpack map, got {type(body).__name__}")
    version = body.get("v")
    if version != SCHEMA_VERSION:
        raise WireError(f"unknown schema version {version!r} (this build speaks {SCHEMA_VERSION})")
    return body


def _decode_observation(b: dict[str, Any]) -> Observation:
    odom = _floats(b, "odom", 3)
    if len(odom) != 3:
        raise WireError("field 'odom' must have exactly 3 entries (dx, dy, dtheta)")
    truth = b.get("bearing_truth")
    return Observation(
        tick=_int(b, "tick"),
        t=_float(b, "t", 0.0),
        odometry=(odom[0], odom[1], odom[2]),
        proximity=_floats(b, "prox", MAX_RAYS, 0.0),
        proximity_max_m=_float(b, "prox_max", 0.0),
        bumper=_bool(b, "bumper"),
        rssi=_id_map(b, "rssi", -400.0, 100.0),
        bearing_truth=None if truth is None else _id_map(b, "bearing_truth", -10.0, 10.0),
    )


def _decode_command(b: dict[str, Any]) -> Command:
    return Command(
        robot=_int(b, "robot", 1, MAX_ROBOT_ID),
        tick=_int(b, "tick"),
        linear=_float(b, "lin", -100.0, 100.0),
        angular=_float(b, "ang", -100.0, 100.0),
    )


def _decode_telemetry(b: dict[str, Any]) -> Telemetry:
    bs = _str(b, "bs")
    if bs not in BEHAVIOUR_SETS:
        raise WireError(f"field 'bs'={bs!r} is not one of {BEHAVIOUR_SETS}")
    return Telemetry(
        robot=_int(b, "robot", 1, MAX_ROBOT_ID),
        tick=_int(b, "tick"),
        t=_float(b, "t", 0.0),
        behaviour_set=bs,
        behaviour=_str(b, "beh"),
        acquiescence=_float(b, "acq"),
        bearings=_id_map(b, "bearings", -10.0, 10.0),
        rejected=_int(b, "rejected"),
    )


def _decode_state(b: dict[str, Any]) -> WorldState:
    rows = b.get("robots")
    if type(rows) is not list:
        raise WireError("field 'robots' must be an array")
    robots = []
    for row in rows:
        if type(row) is not list or len(row) != 5:
            raise WireError("each entry of 'robots' must be [id, x, y, theta, alive]")
        rid, x, y, th, alive = row
        if type(rid) is not int or type(alive) is not bool:
            raise WireError("robot entry has a bad id or alive flag")
        robots.append(
            RobotState(rid, _as_float(x, "x"), _as_float(y, "y"), _as_float(th, "theta"), alive)
        )
    return WorldState(
        tick=_int(b, "tick"),
        t=_float(b, "t", 0.0),
        robots=tuple(robots),
        coverage_m2=_float(b, "coverage", 0.0),
        connected_fraction=_float(b, "connected", 0.0, 1.0),
        finished=_bool(b, "finished"),
        links=_decode_links(b["links"]) if "links" in b else None,
        reach=_decode_reach(b["reach"]) if "reach" in b else None,
        map=_decode_map(b["map"]) if "map" in b else None,
    )


def _decode_links(value: Any) -> tuple[tuple[int, int, float], ...]:
    if type(value) is not bytes or len(value) % _LINK.size:
        raise WireError(f"field 'links' must be bytes of {_LINK.size}-byte entries")
    links = tuple(_LINK.iter_unpack(value))
    for i, j, dbm in links:
        if not (i < j and math.isfinite(dbm) and -400.0 <= dbm <= 100.0):
            raise WireError(f"field 'links' has a bad entry ({i}, {j}, {dbm})")
    return links


def _decode_reach(value: Any) -> tuple[int, ...]:
    if type(value) is not list or not all(type(k) is int and 0 <= k <= MAX_ROBOT_ID for k in value):
        raise WireError(f"field 'reach' must be an array of node ids in [0, {MAX_ROBOT_ID}]")
    return tuple(value)


def _decode_ring(value: Any, what: str) -> Ring:
    if type(value) is not bytes or len(value) % 16:
        raise WireError(f"{what} must be bytes of float64 (x, y) pairs")
    flat = struct.unpack(f"<{len(value) // 8}d", value)
    if not all(math.isfinite(c) for c in flat):
        raise WireError(f"{what} has a non-finite coordinate")
    return tuple(zip(flat[0::2], flat[1::2], strict=True))


def _decode_map(value: Any) -> MapView:
    if type(value) is not dict:
        raise WireError("field 'map' must be a map")
    name = _str(value, "name")
    solids_raw = value.get("solids")
    if type(solids_raw) is not list:
        raise WireError("field 'map.solids' must be an array")
    solids = []
    for entry in solids_raw:
        if (
            type(entry) is not list
            or len(entry) != 2
            or entry[0] not in ("wall", "obstacle")
            or type(entry[1]) is not list
            or not entry[1]
        ):
            raise WireError("each entry of 'map.solids' must be [wall|obstacle, [rings]]")
        rings = tuple(_decode_ring(r, "map.solids ring") for r in entry[1])
        solids.append(MapSolid(entry[0], rings))
    base = value.get("base")
    if type(base) is not list or len(base) != 2:
        raise WireError("field 'map.base' must be [x, y]")
    boundary = value.get("boundary")
    return MapView(
        name=name,
        boundary=None if boundary is None else _decode_ring(boundary, "map.boundary"),
        solids=tuple(solids),
        base=(_as_float(base[0], "map.base"), _as_float(base[1], "map.base")),
        spawn=_decode_ring(value.get("spawn"), "map.spawn"),
    )


def _decode_claim(b: dict[str, Any]) -> Claim:
    controller = b.get("controller")
    if type(controller) is not dict:
        raise WireError("field 'controller' must be a map")
    return Claim(
        robot=_int(b, "robot", 1, MAX_ROBOT_ID),
        seed=_int(b, "seed"),
        dt=_float(b, "dt", 1e-4, 10.0),
        controller=controller,
    )


def _decode_control(b: dict[str, Any]) -> Control:
    reason = _str(b, "reason")
    if reason not in END_REASONS:
        raise WireError(f"field 'reason'={reason!r} is not one of {END_REASONS}")
    return Control(robot=_int(b, "robot", 1, MAX_ROBOT_ID), reason=reason, t=_float(b, "t", 0.0))


_DECODERS = {
    "obs": (Observation, _decode_observation),
    "cmd": (Command, _decode_command),
    "tel": (Telemetry, _decode_telemetry),
    "state": (WorldState, _decode_state),
    "claim": (Claim, _decode_claim),
    "control": (Control, _decode_control),
}


def decode(payload: bytes | bytearray | memoryview, expected: type[M]) -> M:
    """Decode a payload that must be a message of type `expected`; raise WireError otherwise."""
    body = _unpack(payload)
    kind = body.get("type")
    entry = _DECODERS.get(kind) if isinstance(kind, str) else None
    if entry is None:
        raise WireError(f"unknown message type {kind!r}")
    cls, decoder = entry
    if cls is not expected:
        raise WireError(f"expected a {expected.__name__} message, got type {kind!r}")
    return decoder(body)  # type: ignore[return-value]
