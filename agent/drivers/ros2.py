"""The ROS 2 driver: the same robot program on a real ROS 2 base, over zenoh, without ROS.

The agent speaks to the robot's ROS 2 graph through zenoh, either via zenoh-bridge-ros2dds
on the robot (keys are the plain topic names, under an optional bridge namespace) or
directly to nodes running rmw_zenoh (keys ``<domain>/<topic>/<dds type>/<RIHS01 hash>``).
Messages are CDR, encoded and decoded with the ``rosbags`` type store, so nothing from ROS
needs installing on the agent's machine:

- ``geometry_msgs/msg/Twist`` out on ``cmd_vel``;
- ``nav_msgs/msg/Odometry`` in: the pose, turned into increments in the previous robot frame;
- ``sensor_msgs/msg/LaserScan`` in: the minimum range per sector of the proximity ring,
  measured from the robot's body (range minus ``body_radius_m``) as the simulator does.

Safety lives here, not in the controller: speeds are clipped to the config's limits; motors
move only between ``activate()`` and ``deactivate()``; a stop goes out on deactivate/close,
when odometry or the scan goes stale, and when the control loop stops writing (a watchdog
thread). ``read()`` paces a fixed-rate loop: one Observation per period, built from the
latest odometry, scan and RSSI; an overrun skips ahead instead of bursting.
"""

from __future__ import annotations

import math
import re
import secrets
import struct
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from agent.driver import Assignment
from agent.drivers.wifi import RssiConfig, RssiSource, make_rssi_source
from common import keys
from common.messages import MAX_RAYS, Command, Observation, Telemetry, encode
from common.scenario import ControllerConfig
from common.zenoh_config import ZenohSettings, check_endpoint

TWIST = "geometry_msgs/msg/Twist"
ODOMETRY = "nav_msgs/msg/Odometry"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")
_HASH = re.compile(r"^RIHS01_[0-9a-f]{64}$")
DISTROS = ("humble", "iron", "jazzy", "kilted")


class DriverError(RuntimeError):
    """The robot cannot be driven (bad config, no sensors, another owner); says why."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _ros_name(value: str, what: str, allow_empty: bool = False) -> str:
    name = value.strip("/")
    if (name or not allow_empty) and not _NAME.match(name):
        raise ValueError(f"{what} {value!r} is not a ROS 2 name (letters, digits, _ and /)")
    return name


class ZenohLink(_Strict):
    """How this agent reaches the robot's zenoh (the bridge, or an rmw_zenoh router)."""

    mode: Literal["client", "peer"] = "client"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    listen: tuple[str, ...] = ()

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for e in value:
            check_endpoint(e)
        return value


class RosLink(_Strict):
    """Topic names and the zenoh key convention."""

    convention: Literal["bridge", "rmw_zenoh"] = "bridge"
    namespace: str = Field("", description="bridge namespace or ROS namespace, e.g. robot3")
    domain_id: int = Field(0, ge=0, le=232, description="rmw_zenoh: ROS_DOMAIN_ID")
    distro: Literal["humble", "iron", "jazzy", "kilted"] = "jazzy"
    cmd_vel: str = "cmd_vel"
    odom: str = "odom"
    scan: str = "scan"
    type_hashes: dict[str, str] = Field(
        default_factory=dict, description="rmw_zenoh: override a type's RIHS01 hash"
    )

    @field_validator("namespace")
    @classmethod
    def _ns(cls, value: str) -> str:
        return _ros_name(value, "namespace", allow_empty=True)

    @field_validator("cmd_vel", "odom", "scan")
    @classmethod
    def _topic(cls, value: str) -> str:
        return _ros_name(value, "topic")

    @field_validator("type_hashes")
    @classmethod
    def _hashes(cls, value: dict[str, str]) -> dict[str, str]:
        for t, h in value.items():
            if t not in (TWIST, ODOMETRY, LASER_SCAN) or not _HASH.match(h):
                raise ValueError(f"type_hashes: {t} = {h!r} is not a known type and RIHS01 hash")
        return value


class Limits(_Strict):
    """Enforced by the driver whatever the controller asks."""

    max_linear_mps: float = Field(0.3, gt=0, le=5)
    max_angular_rps: float = Field(1.0, gt=0, le=10)
    allow_reverse: bool = False


class Proximity(_Strict):
    rays: int = Field(16, ge=4, le=MAX_RAYS, description="sectors of the proximity ring")
    max_range_m: float = Field(2.0, gt=0, le=50)
    body_radius_m: float = Field(0.2, ge=0, le=5, description="laser centre to body edge")
    laser_yaw_rad: float = Field(0.0, ge=-math.pi, le=math.pi, description="laser mount yaw")


class Ros2DriverConfig(_Strict):
    """A driver config file (TOML): who this robot is and how to reach its ROS 2 graph."""

    robot_id: int = Field(ge=1, le=65535)
    seed: int = Field(1, ge=0, le=2**32 - 1)
    rate_hz: float = Field(10.0, ge=0.5, le=100)
    stale_after_s: float = Field(0.5, gt=0, le=10, description="sensor age that stops the robot")
    command_timeout_s: float = Field(
        0.5, gt=0, le=10, description="no command from the loop for this long: stop"
    )
    startup_timeout_s: float = Field(10.0, gt=0, le=600)
    telemetry_key: str | None = Field(None, description="zenoh key for msgpack telemetry")
    zenoh: ZenohLink = ZenohLink()
    ros: RosLink = RosLink()
    limits: Limits = Limits()
    proximity: Proximity = Proximity()
    rssi: RssiConfig = RssiConfig()
    controller: ControllerConfig = ControllerConfig()


def load_config(path: Path) -> Ros2DriverConfig:
    """Read and validate a driver config; errors name the key."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise DriverError(f"driver config {path}: {err}") from None
    try:
        return Ros2DriverConfig.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "(top level)"
        raise DriverError(f"driver config {path}: {where}: {first['msg']}") from None


# ---------------------------------------------------------------- keys


def dds_type_name(typename: str) -> str:
    """``geometry_msgs/msg/Twist`` -> ``geometry_msgs::msg::dds_::Twist_`` (rmw_zenoh keys)."""
    pkg, kind, name = typename.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def topic_key(ros: RosLink, topic: str, typename: str, type_hash: str) -> str:
    """The zenoh key of one topic under the configured convention."""
    name = "/".join(p for p in (ros.namespace, topic) if p)
    if ros.convention == "bridge":
        return name
    return f"{ros.domain_id}/{name}/{dds_type_name(typename)}/{type_hash}"


# ---------------------------------------------------------------- CDR codec


def typestore(distro: str = "jazzy") -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores(f"ros2_{distro}"))


@dataclass(frozen=True, slots=True)
class Pose2D:
    x: float
    y: float
    yaw: float


@dataclass(frozen=True, slots=True)
class Scan:
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray


def encode_twist(store: Any, linear: float, angular: float) -> bytes:
    """CDR bytes of a planar Twist (linear.x, angular.z; the rest zero)."""
    t = store.types
    vec = t["geometry_msgs/msg/Vector3"]
    msg = t[TWIST](linear=vec(x=linear, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=angular))
    return bytes(store.serialize_cdr(msg, TWIST))


def decode_odometry(store: Any, payload: bytes) -> Pose2D:
    """The planar pose of an Odometry message; ValueError when it is not one."""
    try:
        msg = store.deserialize_cdr(payload, ODOMETRY)
    except Exception as err:  # rosbags raises assorted errors on truncated/garbled bytes
        raise ValueError(f"not a CDR Odometry: {type(err).__name__}") from None
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    values = (p.x, p.y, yaw)
    if not all(math.isfinite(v) for v in values):
        raise ValueError("Odometry pose is not finite")
    return Pose2D(*values)


def decode_scan(store: Any, payload: bytes) -> Scan:
    """The geometry and ranges of a LaserScan; ValueError when it is not one."""
    try:
        msg = store.deserialize_cdr(payload, LASER_SCAN)
    except Exception as err:
        raise ValueError(f"not a CDR LaserScan: {type(err).__name__}") from None
    head = (msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max)
    if not all(math.isfinite(v) for v in head) or msg.angle_increment == 0:
        raise ValueError("LaserScan geometry is not usable")
    return Scan(*(float(v) for v in head), np.asarray(msg.ranges, dtype=float))


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def odometry_increment(prev: Pose2D, cur: Pose2D) -> tuple[float, float, float]:
    """(dx, dy, dtheta) from prev to cur, in prev's robot frame (what Observation carries)."""
    wx, wy = cur.x - prev.x, cur.y - prev.y
    c, s = math.cos(prev.yaw), math.sin(prev.yaw)
    return (c * wx + s * wy, -s * wx + c * wy, wrap(cur.yaw - prev.yaw))


def scan_to_ring(scan: Scan, p: Proximity) -> tuple[float, ...]:
    """Min range per ring sector (ray i at 2*pi*i/n, sector +-pi/n), from the body edge.

    REP 117: +inf or beyond range_max is "nothing seen" (the ring's max), -inf is "too close"
    (0), NaN and finite values below range_min are invalid and skipped. Sectors the laser
    does not cover read the max, as the sim's rays that hit nothing do.
    """
    n = p.rays
    ring = np.full(n, p.max_range_m)
    r = scan.ranges
    if r.size == 0:
        return tuple(float(v) for v in ring)
    angles = scan.angle_min + scan.angle_increment * np.arange(r.size) + p.laser_yaw_rad
    dist = np.where(np.isneginf(r), 0.0, r)
    valid = ~np.isnan(dist) & ((dist >= scan.range_min) | np.isneginf(r))
    valid &= dist <= scan.range_max
    sector = np.mod(np.rint(angles / (2.0 * math.pi / n)).astype(int), n)
    edge = np.clip(dist - p.body_radius_m, 0.0, p.max_range_m)
    np.minimum.at(ring, sector[valid], edge[valid])
    return tuple(float(v) for v in ring)


def clip_command(linear: float, angular: float, limits: Limits) -> tuple[float, float]:
    """The command the motors get: finite, within the limits (NaN/inf -> stop)."""
    if not (math.isfinite(linear) and math.isfinite(angular)):
        return 0.0, 0.0
    lo = -limits.max_linear_mps if limits.allow_reverse else 0.0
    lin = min(max(linear, lo), limits.max_linear_mps)
    ang = min(max(angular, -limits.max_angular_rps), limits.max_angular_rps)
    return lin, ang


def rmw_attachment(seq: int, gid: bytes) -> bytes:
    """rmw_zenoh's per-sample attachment: seq (i64 LE), source time ns (i64 LE), len, gid."""
    return struct.pack("<qqB", seq, time.time_ns(), len(gid)) + gid


# ---------------------------------------------------------------- the driver


@dataclass
class Ros2Stats:
    observations: int = 0
    overruns: int = 0
    clipped: int = 0
    stale_stops: int = 0
    watchdog_stops: int = 0
    suppressed: int = 0  # commands turned into stops: inactive or stale sensors
    twists: int = 0


class _Latest:
    """The newest raw payload of one topic and when it arrived (written from a callback)."""

    def __init__(self) -> None:
        self.payload: bytes | None = None
        self.arrived = 0.0
        self.seq = 0

    def put(self, payload: bytes) -> None:
        self.payload, self.arrived, self.seq = payload, time.monotonic(), self.seq + 1


class Ros2Driver:
    """A ROS 2 base over zenoh; lifecycle open -> activate -> ... -> deactivate -> close."""

    def __init__(self, config: Ros2DriverConfig, rssi: RssiSource | None = None) -> None:
        self.config = config
        self._rssi = rssi if rssi is not None else make_rssi_source(config.rssi)
        self._store = typestore(config.ros.distro)
        self._period = 1.0 / config.rate_hz
        self._odom, self._scan = _Latest(), _Latest()
        self._odom_seen, self._scan_seen = 0, 0
        self._odom_ok_at = self._scan_ok_at = -math.inf
        self._pose: Pose2D | None = None  # latest decoded
        self._last_pose: Pose2D | None = None  # the pose at the previous observation
        self._ring: tuple[float, ...] = (config.proximity.max_range_m,) * config.proximity.rays
        self._rejected = 0
        self._lock = threading.Lock()  # the publisher and the motor state
        self._session: Any = None
        self._entities: list[Any] = []
        self._cmd_pub: Any = None  # moves: dropped under congestion, the next one replaces it
        self._stop_pub: Any = None  # stops: never dropped (see open())
        self._tel_pub: Any = None
        self._active = False
        self._stopped = True  # the last twist sent was a stop (or none was sent)
        self._last_write = 0.0
        self._last_stop_sent = 0.0
        self._next: float | None = None
        self._tick = 0
        self._t0 = 0.0
        self._seq = 0
        self._gid = secrets.token_bytes(16)
        self._watchdog: threading.Thread | None = None
        self._halt = threading.Event()
        self.stats = Ros2Stats()
        self.keys: dict[str, str] = {}
        self.assignment: Assignment | None = None

    @classmethod
    def from_config_file(cls, path: Path) -> Ros2Driver:
        return cls(load_config(path))

    # -------------------------------------------------------------- lifecycle

    def _key(self, topic: str, typename: str) -> str:
        h = self.config.ros.type_hashes.get(typename) or self._store.hash_rihs01(typename)
        return topic_key(self.config.ros, topic, typename, h)

    def open(self) -> Assignment:
        """Connect, subscribe, claim the robot and wait for its first odometry and scan."""
        if self._session is not None:
            raise DriverError("the driver is already open (a driver has a single owner)")
        import zenoh

        cfg = self.config
        self.keys = {
            "cmd_vel": self._key(cfg.ros.cmd_vel, TWIST),
            "odom": self._key(cfg.ros.odom, ODOMETRY),
            "scan": self._key(cfg.ros.scan, LASER_SCAN),
        }
        settings = ZenohSettings(
            mode=cfg.zenoh.mode, connect=cfg.zenoh.connect, listen=cfg.zenoh.listen, gossip=False
        )
        self._session = s = zenoh.open(settings.to_config())
        try:
            self._claim_ownership()
            # Callbacks only store bytes: no zenoh calls, no decoding, no blocking in them.
            for name, slot in (("odom", self._odom), ("scan", self._scan)):
                self._entities.append(
                    s.declare_subscriber(
                        self.keys[name],
                        lambda sample, slot=slot: slot.put(sample.payload.to_bytes()),
                    )
                )

            def cmd_vel_publisher(congestion: Any) -> Any:
                pub = s.declare_publisher(
                    self.keys["cmd_vel"],
                    congestion_control=congestion,
                    reliability=zenoh.Reliability.RELIABLE,
                    express=True,
                )
                self._entities.append(pub)
                return pub

            self._cmd_pub = cmd_vel_publisher(zenoh.CongestionControl.DROP)
            # A stop must not be dropped: with DROP, zenoh gives a put 1 ms to find room in the
            # link's queue (two batches; express puts take one each), so a stop right after a
            # move or two (deactivate, a stale sensor) was lost whenever the tx thread was not
            # scheduled within 1 ms on a loaded machine, and nothing repeats a stop once
            # inactive: the base kept the last move. Same key and queue, so order is kept.
            self._stop_pub = cmd_vel_publisher(zenoh.CongestionControl.BLOCK)
            if cfg.telemetry_key is not None:
                self._tel_pub = s.declare_publisher(cfg.telemetry_key)
                self._entities.append(self._tel_pub)
            self._wait_for_sensors()
            self._rssi.start()
        except BaseException:
            self._teardown()
            raise
        self._halt.clear()
        self._watchdog = threading.Thread(target=self._guard, name="ros2-watchdog", daemon=True)
        self._watchdog.start()
        self.assignment = Assignment(cfg.robot_id, cfg.seed, self._period, cfg.controller)
        return self.assignment

    def _claim_ownership(self) -> None:
        """One agent per cmd_vel: refuse when another relayswarm driver holds this robot."""
        owner = keys.driver_owner(self.keys["cmd_vel"])
        for reply in self._session.liveliness().get(owner, timeout=0.5):
            if reply.ok is not None:
                raise DriverError(f"another relayswarm agent already drives {self.keys['cmd_vel']}")
        self._entities.append(self._session.liveliness().declare_token(owner))

    def _wait_for_sensors(self) -> None:
        deadline = time.monotonic() + self.config.startup_timeout_s
        while time.monotonic() < deadline:
            self._refresh()
            if self._pose is not None and self._fresh():
                return
            time.sleep(0.02)
        now, limit = time.monotonic(), self.config.stale_after_s
        missing = [
            name
            for name, at in (("odometry", self._odom_ok_at), ("scan", self._scan_ok_at))
            if now - at > limit
        ]
        raise DriverError(
            f"no usable {' or '.join(missing)} on {self.keys['odom']!r} / {self.keys['scan']!r} "
            f"within {self.config.startup_timeout_s:g} s ({self._rejected} malformed): is the "
            "bridge or rmw_zenoh router reachable at " + ", ".join(self.config.zenoh.connect) + "?"
        )

    def activate(self) -> None:
        """Allow the motors to move (until deactivate); needs fresh sensors."""
        if self._session is None:
            raise DriverError("activate() before open()")
        self._refresh()
        if not self._fresh():
            raise DriverError("cannot activate: odometry or scan is stale")
        with self._lock:
            self._active = True
            self._last_write = time.monotonic()
        self._t0 = time.monotonic()

    def deactivate(self) -> None:
        """Stop the motors and refuse to move them again until activate()."""
        with self._lock:
            self._active = False
        if self._cmd_pub is not None:
            self._send_stop()

    def close(self) -> None:
        """Stop and release everything; safe to call twice."""
        if self._session is None:
            return
        try:
            self.deactivate()
        finally:
            self._teardown()

    def _teardown(self) -> None:
        self._halt.set()
        if self._watchdog is not None and self._watchdog is not threading.current_thread():
            self._watchdog.join(timeout=2.0)
        self._watchdog = None
        self._rssi.close()
        try:
            for entity in reversed(self._entities):
                try:
                    entity.undeclare()
                except Exception:  # already gone with a dead session: nothing to release
                    pass
        finally:
            self._entities.clear()
            self._cmd_pub = self._stop_pub = self._tel_pub = None
            if self._session is not None:
                self._session.close()
            self._session = None

    # -------------------------------------------------------------- sensors

    def _refresh(self) -> None:
        """Decode the newest odometry/scan if new ones arrived; count the bad ones."""
        odom, scan = self._odom, self._scan
        if odom.seq != self._odom_seen and odom.payload is not None:
            self._odom_seen, payload, arrived = odom.seq, odom.payload, odom.arrived
            try:
                self._pose = decode_odometry(self._store, payload)
                self._odom_ok_at = arrived
            except ValueError:
                self._rejected += 1
        if scan.seq != self._scan_seen and scan.payload is not None:
            self._scan_seen, payload, arrived = scan.seq, scan.payload, scan.arrived
            try:
                self._ring = scan_to_ring(decode_scan(self._store, payload), self.config.proximity)
                self._scan_ok_at = arrived
            except ValueError:
                self._rejected += 1

    def _fresh(self, scan_only: bool = False) -> bool:
        now, limit = time.monotonic(), self.config.stale_after_s
        scan_ok = now - self._scan_ok_at <= limit
        return scan_ok if scan_only else scan_ok and now - self._odom_ok_at <= limit

    # -------------------------------------------------------------- motors

    def _put_twist(self, linear: float, angular: float) -> None:
        # caller holds self._lock
        payload = encode_twist(self._store, linear, angular)
        stop = linear == 0.0 and angular == 0.0
        pub = self._stop_pub if stop else self._cmd_pub
        if self.config.ros.convention == "rmw_zenoh":
            self._seq += 1
            pub.put(payload, attachment=rmw_attachment(self._seq, self._gid))
        else:
            pub.put(payload)
        self.stats.twists += 1
        self._stopped = stop
        if self._stopped:
            self._last_stop_sent = time.monotonic()

    def _send_stop(self) -> None:
        with self._lock:
            if self._cmd_pub is not None:
                self._put_twist(0.0, 0.0)

    def _guard(self) -> None:
        """Watchdog: stop the base when sensors go stale or the loop stops writing."""
        while not self._halt.wait(self._period / 2):
            with self._lock:
                if not self._active or self._cmd_pub is None:
                    continue
                quiet = time.monotonic() - self._last_write > self.config.command_timeout_s
                stale = not self._fresh()
                # repeat the stop at 2 Hz while the reason lasts: one lost stop is not enough
                if (quiet or stale) and (
                    not self._stopped or time.monotonic() - self._last_stop_sent > 0.5
                ):
                    self._put_twist(0.0, 0.0)
                    self.stats.watchdog_stops += 1

    # -------------------------------------------------------------- I/O

    def read(self, timeout: float) -> Observation | None:
        """The next fixed-rate Observation, or None (timeout, or stale sensors: stopped)."""
        now = time.monotonic()
        if self._next is None:
            self._next = now
        wait = self._next - now
        if wait > timeout:
            time.sleep(max(timeout, 0.0))
            return None
        if wait > 0:
            time.sleep(wait)
        self._next += self._period
        if self._next < time.monotonic():  # overran a whole period: skip ahead, never burst
            self.stats.overruns += 1
            self._next = time.monotonic() + self._period
        self._refresh()
        if not self._fresh() or self._pose is None:
            self.stats.stale_stops += 1
            self._send_stop()
            return None
        pose = self._pose
        inc = (
            (0.0, 0.0, 0.0)
            if self._last_pose is None
            else odometry_increment(self._last_pose, pose)
        )
        self._last_pose = pose
        obs = Observation(
            tick=self._tick,
            t=max(time.monotonic() - self._t0, 0.0) if self._active else 0.0,
            odometry=inc,
            proximity=self._ring,
            proximity_max_m=self.config.proximity.max_range_m,
            bumper=False,
            rssi=self._rssi.latest(),
        )
        self._tick += 1
        self.stats.observations += 1
        return obs

    def write(self, command: Command) -> None:
        """Send the command, clipped to the limits; a stop instead when inactive or stale."""
        lin, ang = clip_command(command.linear, command.angular, self.config.limits)
        if (lin, ang) != (command.linear, command.angular):
            self.stats.clipped += 1
        with self._lock:
            if self._cmd_pub is None:
                return
            if not self._active or not self._fresh():
                if lin or ang:
                    self.stats.suppressed += 1
                lin = ang = 0.0
            self._last_write = time.monotonic()
            self._put_twist(lin, ang)

    def publish(self, telemetry: Telemetry) -> None:
        """Telemetry has no world server to go to: a zenoh key if configured, else kept."""
        self.last_telemetry = telemetry
        if self._tel_pub is not None:
            self._tel_pub.put(encode(telemetry))

    last_telemetry: Telemetry | None = None

    @property
    def rejected(self) -> int:
        return self._rejected + self._rssi.skipped
