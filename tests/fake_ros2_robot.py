"""A fake ROS 2 robot on zenoh, for testing the ros2 driver without ROS or hardware.

It speaks the same keys and the same CDR bytes a real base does through zenoh-bridge-ros2dds
or rmw_zenoh: it publishes ``nav_msgs/msg/Odometry`` from a unicycle model and
``sensor_msgs/msg/LaserScan`` of one infinite wall at ``x = wall_x`` (the robot starts at the
origin facing it; ``walls`` adds more, e.g. a box), and records every
``geometry_msgs/msg/Twist`` it receives. Its session
listens on an explicit loopback endpoint with multicast scouting off.

Run it as a thread (:class:`FakeRos2Robot`) or as a process::

    python tests/fake_ros2_robot.py --listen tcp/127.0.0.1:7447 --seconds 30 --out twists.json
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agent.drivers.ros2 import LASER_SCAN, ODOMETRY, TWIST, RosLink, topic_key, typestore
from common.zenoh_config import ZenohSettings


@dataclass
class Received:
    t: float
    linear: float
    angular: float
    attachment: bytes | None


@dataclass
class FakeState:
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    v: float = 0.0
    w: float = 0.0
    min_gap: float = math.inf  # closest the body came to the wall
    collided: bool = False
    twists: list[Received] = field(default_factory=list)
    garbage_sent: int = 0


class FakeRos2Robot:
    """A kinematic base with a laser, one wall, and a zenoh session of its own."""

    def __init__(
        self,
        listen: str,
        ros: RosLink | None = None,
        wall_x: float = 2.0,
        walls: tuple[tuple[str, float], ...] | None = None,
        radius_m: float = 0.2,
        beams: int = 360,
        range_max: float = 3.5,
        odom_hz: float = 20.0,
        scan_hz: float = 10.0,
        garbage_every: int = 0,
    ) -> None:
        self.listen = listen
        self.ros = ros or RosLink()
        self.walls = walls if walls is not None else (("x", wall_x),)  # (axis, position)
        self.radius = radius_m
        self.beams = beams
        self.range_max = range_max
        self.odom_period = 1.0 / odom_hz
        self.scan_period = 1.0 / scan_hz
        self.garbage_every = garbage_every  # every Nth odometry is random bytes (0 = never)
        self.state = FakeState()
        self.publish_scan = threading.Event()
        self.publish_scan.set()
        self.publish_odom = threading.Event()
        self.publish_odom.set()
        self._store = typestore(self.ros.distro)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self.keys = {
            name: topic_key(self.ros, topic, ty, self._store.hash_rihs01(ty))
            for name, topic, ty in (
                ("cmd_vel", self.ros.cmd_vel, TWIST),
                ("odom", self.ros.odom, ODOMETRY),
                ("scan", self.ros.scan, LASER_SCAN),
            )
        }

    # ------------------------------------------------------------ messages

    def odometry_bytes(self) -> bytes:
        t = self._store.types
        s = self.state
        now = time.time()
        msg = t[ODOMETRY](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=int(now), nanosec=int((now % 1) * 1e9)),
                frame_id="odom",
            ),
            child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=s.x, y=s.y, z=0.0),
                    orientation=t["geometry_msgs/msg/Quaternion"](
                        x=0.0, y=0.0, z=math.sin(s.yaw / 2), w=math.cos(s.yaw / 2)
                    ),
                ),
                covariance=np.zeros(36),
            ),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t[TWIST](
                    linear=t["geometry_msgs/msg/Vector3"](x=s.v, y=0.0, z=0.0),
                    angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=s.w),
                ),
                covariance=np.zeros(36),
            ),
        )
        return bytes(self._store.serialize_cdr(msg, ODOMETRY))

    def scan_ranges(self) -> np.ndarray:
        s = self.state
        inc = 2 * math.pi / self.beams
        a = -math.pi + inc * np.arange(self.beams) + s.yaw
        r = np.full(self.beams, np.inf)
        for axis, pos in self.walls:
            d = np.cos(a) if axis == "x" else np.sin(a)
            gap = pos - (s.x if axis == "x" else s.y)
            with np.errstate(divide="ignore", invalid="ignore"):
                hit = np.where(d * gap > 1e-12, gap / d, np.inf)
            r = np.minimum(r, hit)
        return np.where(r > self.range_max, np.inf, r).astype(np.float32)

    def scan_bytes(self) -> bytes:
        t = self._store.types
        inc = 2 * math.pi / self.beams
        msg = t[LASER_SCAN](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="laser"
            ),
            angle_min=-math.pi,
            angle_max=math.pi - inc,
            angle_increment=inc,
            time_increment=0.0,
            scan_time=self.scan_period,
            range_min=0.12,
            range_max=self.range_max,
            ranges=self.scan_ranges(),
            intensities=np.zeros(0, dtype=np.float32),
        )
        return bytes(self._store.serialize_cdr(msg, LASER_SCAN))

    # ------------------------------------------------------------ the robot

    def _on_twist(self, sample: Any) -> None:
        att = sample.attachment
        try:
            msg = self._store.deserialize_cdr(sample.payload.to_bytes(), TWIST)
        except Exception:
            return
        with self._lock:
            self.state.v, self.state.w = float(msg.linear.x), float(msg.angular.z)
            self.state.twists.append(
                Received(
                    time.monotonic(),
                    self.state.v,
                    self.state.w,
                    None if att is None else att.to_bytes(),
                )
            )

    def _step(self, dt: float) -> None:
        with self._lock:
            s = self.state
            s.yaw = (s.yaw + s.w * dt + math.pi) % (2 * math.pi) - math.pi
            s.x += s.v * math.cos(s.yaw) * dt
            s.y += s.v * math.sin(s.yaw) * dt
            for axis, pos in self.walls:
                c = s.x if axis == "x" else s.y
                side = 1.0 if pos > c else -1.0
                gap = abs(pos - c) - self.radius
                if gap <= 0:  # the wall stops the body
                    c, s.collided, gap = pos - side * self.radius, True, 0.0
                    if axis == "x":
                        s.x = c
                    else:
                        s.y = c
                s.min_gap = min(s.min_gap, gap)

    def _run(self) -> None:
        import zenoh

        conf = ZenohSettings(mode="peer", listen=(self.listen,)).to_config()
        with zenoh.open(conf) as session:
            sub = session.declare_subscriber(self.keys["cmd_vel"], self._on_twist)
            odom_pub = session.declare_publisher(self.keys["odom"])
            scan_pub = session.declare_publisher(self.keys["scan"])
            self._ready.set()
            last = time.monotonic()
            next_odom = next_scan = last
            n_odom = 0
            while not self._stop.is_set():
                now = time.monotonic()
                self._step(now - last)
                last = now
                if now >= next_odom:
                    next_odom = now + self.odom_period
                    n_odom += 1
                    if self.publish_odom.is_set():
                        if self.garbage_every and n_odom % self.garbage_every == 0:
                            odom_pub.put(bytes(range(40)))
                            self.state.garbage_sent += 1
                        else:
                            odom_pub.put(self.odometry_bytes())
                if now >= next_scan:
                    next_scan = now + self.scan_period
                    if self.publish_scan.is_set():
                        scan_pub.put(self.scan_bytes())
                self._stop.wait(0.01)
            sub.undeclare()

    def start(self) -> FakeRos2Robot:
        self._thread = threading.Thread(target=self._run, name="fake-ros2-robot", daemon=True)
        self._thread.start()
        if not self._ready.wait(10):
            raise RuntimeError("the fake robot's zenoh session did not open")
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def twists(self) -> list[Received]:
        with self._lock:
            return list(self.state.twists)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--listen", required=True)
    p.add_argument("--convention", choices=("bridge", "rmw_zenoh"), default="bridge")
    p.add_argument("--namespace", default="")
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--out", help="write the received twists and the closest gap here (JSON)")
    a = p.parse_args()
    robot = FakeRos2Robot(a.listen, RosLink(convention=a.convention, namespace=a.namespace))
    robot.start()
    try:
        time.sleep(a.seconds)
    except KeyboardInterrupt:
        pass
    finally:
        robot.stop()
    if a.out:
        s = robot.state
        with open(a.out, "w") as f:
            json.dump(
                {
                    "min_gap": s.min_gap,
                    "collided": s.collided,
                    "twists": [[r.t, r.linear, r.angular] for r in s.twists],
                },
                f,
            )


if __name__ == "__main__":
    main()
