"""The ros2 driver: CDR bytes by hand, both key conventions, the sensor conversions, the
safety rules, and the real agent runner driving a fake ROS 2 robot over real zenoh."""

from __future__ import annotations

import functools
import math
import signal
import struct
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from agent.drivers import registry, ros2
from agent.drivers.ros2 import (
    LASER_SCAN,
    ODOMETRY,
    TWIST,
    DriverError,
    Limits,
    Pose2D,
    Proximity,
    Ros2Driver,
    Ros2DriverConfig,
    RosLink,
    Scan,
    clip_command,
    decode_odometry,
    encode_twist,
    load_config,
    odometry_increment,
    scan_to_ring,
    topic_key,
    typestore,
)
from agent.drivers.wifi import StaticRssi
from agent.runner import run
from common.messages import Command
from common.zenoh_config import ZenohSettings, free_tcp_port
from tests.conftest import CLI, wait_for
from tests.fake_ros2_robot import FakeRos2Robot

STORE = typestore("jazzy")
LE_CDR = b"\x00\x01\x00\x00"  # encapsulation: CDR, little-endian, options 0
BOX = (("x", 2.0), ("x", -2.0), ("y", 2.0), ("y", -2.0))


# ---------------------------------------------------------------- CDR against hand-built bytes


def test_twist_cdr_bytes_by_hand() -> None:
    # 6 float64 right after the header: offsets 0..48 are all 8-aligned, so no padding
    expected = LE_CDR + struct.pack("<6d", 0.25, 0.0, 0.0, 0.0, 0.0, -0.5)
    got = encode_twist(STORE, 0.25, -0.5)
    assert got == expected and len(got) == 52
    msg = STORE.deserialize_cdr(expected, TWIST)
    assert (msg.linear.x, msg.angular.z, msg.linear.y) == (0.25, -0.5, 0.0)


def odometry_by_hand(x: float, y: float, yaw: float) -> bytes:
    """nav_msgs/Odometry in little-endian CDR; alignment counts from after the header."""
    b = struct.pack("<iI", 7, 500)  # header.stamp: sec int32, nanosec uint32      [0, 8)
    b += struct.pack("<I", 5) + b"odom\x00"  # header.frame_id: length incl. NUL     [8, 17)
    b += b"\x00" * 3  # align the next uint32 to 4                                  [17, 20)
    b += struct.pack("<I", 10) + b"base_link\x00"  # child_frame_id                 [20, 34)
    b += b"\x00" * 6  # align float64 to 8                                          [34, 40)
    b += struct.pack("<3d", x, y, 0.0)  # pose.pose.position
    b += struct.pack("<4d", 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))  # orientation
    b += struct.pack("<36d", *([0.01] + [0.0] * 35))  # pose.covariance
    b += struct.pack("<6d", 0.3, 0.0, 0.0, 0.0, 0.0, 0.1)  # twist.twist
    b += struct.pack("<36d", *([0.0] * 36))  # twist.covariance
    assert len(b) == 720
    return LE_CDR + b


def test_odometry_cdr_bytes_by_hand() -> None:
    raw = odometry_by_hand(1.5, -2.0, 0.75)
    msg = STORE.deserialize_cdr(raw, ODOMETRY)  # the library reads our bytes ...
    assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_link"
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (7, 500)
    assert msg.pose.covariance[0] == 0.01 and msg.twist.twist.angular.z == 0.1
    assert bytes(STORE.serialize_cdr(msg, ODOMETRY)) == raw  # ... and writes the same bytes
    pose = decode_odometry(STORE, raw)
    assert (pose.x, pose.y) == (1.5, -2.0) and pose.yaw == pytest.approx(0.75)


def test_big_endian_odometry_decodes_too() -> None:
    msg = STORE.deserialize_cdr(odometry_by_hand(0.5, 0.25, -1.0), ODOMETRY)
    be = bytes(STORE.serialize_cdr(msg, ODOMETRY, little_endian=False))
    assert be[:4] == b"\x00\x00\x00\x00"  # CDR_BE
    pose = decode_odometry(STORE, be)
    assert (pose.x, pose.y) == (0.5, 0.25) and pose.yaw == pytest.approx(-1.0)


@pytest.mark.parametrize("raw", [b"", LE_CDR, LE_CDR + b"\x01" * 30, bytes(range(256))])
def test_garbage_odometry_is_a_value_error(raw: bytes) -> None:
    with pytest.raises(ValueError):
        decode_odometry(STORE, raw)


# ---------------------------------------------------------------- keys


def test_bridge_keys_are_topic_names_under_the_namespace() -> None:
    h = STORE.hash_rihs01(TWIST)
    assert topic_key(RosLink(), "cmd_vel", TWIST, h) == "cmd_vel"
    assert topic_key(RosLink(namespace="/robot3/"), "cmd_vel", TWIST, h) == "robot3/cmd_vel"


def test_rmw_zenoh_keys() -> None:
    # the rmw_zenoh design document's own example hash for std_msgs/msg/String
    assert STORE.hash_rihs01("std_msgs/msg/String") == (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )
    ros = RosLink(convention="rmw_zenoh", domain_id=2, namespace="robot1")
    h = STORE.hash_rihs01(TWIST)
    assert topic_key(ros, "cmd_vel", TWIST, h) == (
        f"2/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{h}"
    )


def test_configured_type_hash_wins() -> None:
    fake = "RIHS01_" + "ab" * 32
    cfg = Ros2DriverConfig(
        robot_id=1, ros=RosLink(convention="rmw_zenoh", type_hashes={TWIST: fake})
    )
    d = Ros2Driver(cfg, StaticRssi({}))
    assert d._key("cmd_vel", TWIST).endswith(fake)
    assert d._key("scan", LASER_SCAN).endswith(STORE.hash_rihs01(LASER_SCAN))


# ---------------------------------------------------------------- conversions


def test_odometry_increment_is_in_the_previous_robot_frame() -> None:
    prev = Pose2D(1.0, 1.0, math.pi / 2)  # facing +y
    dx, dy, dth = odometry_increment(prev, Pose2D(1.0, 1.5, math.pi / 2 + 0.1))
    assert (dx, dy, dth) == pytest.approx((0.5, 0.0, 0.1))  # forward, no sideways
    dx, dy, _ = odometry_increment(prev, Pose2D(0.8, 1.0, math.pi / 2))
    assert (dx, dy) == pytest.approx((0.0, 0.2))  # world -x is the robot's left
    _, _, dth = odometry_increment(Pose2D(0, 0, 3.1), Pose2D(0, 0, -3.1))
    assert dth == pytest.approx(2 * math.pi - 6.2)  # wraps across +-pi


def test_scan_to_ring_min_per_sector_from_the_body() -> None:
    p = Proximity(rays=4, max_range_m=2.0, body_radius_m=0.2)
    angles = np.linspace(-math.pi, math.pi, 8, endpoint=False)  # -pi, -3pi/4, ..., 3pi/4
    ranges = np.array([1.0, 5.0, 0.9, 0.7, 0.5, 0.6, np.inf, np.nan])
    scan = Scan(float(angles[0]), float(angles[1] - angles[0]), 0.1, 3.0, ranges)
    ring = scan_to_ring(scan, p)
    # sector i is centred on ray i (i * pi/2) and spans +-pi/4
    assert ring[0] == pytest.approx(0.5 - 0.2)  # ahead: min of 0.7, 0.5, 0.6
    assert ring[1] == 2.0  # left: only +inf (nothing seen)
    assert ring[2] == pytest.approx(1.0 - 0.2)  # behind: 5.0 > range_max and NaN skipped
    assert ring[3] == pytest.approx(0.9 - 0.2)  # right


def test_scan_to_ring_rep117_values_and_laser_yaw() -> None:
    p = Proximity(rays=4, max_range_m=2.0, body_radius_m=0.0, laser_yaw_rad=math.pi)
    scan = Scan(0.0, math.pi / 2, 0.1, 3.0, np.array([-np.inf, 0.05, np.inf, 1.0]))
    ring = scan_to_ring(scan, p)
    # laser mounted backwards: its beam 0 is the robot's ray 2
    assert ring[2] == 0.0  # -inf: something too close
    assert ring[3] == 2.0  # 0.05 < range_min: invalid, nothing known
    assert ring[0] == 2.0  # +inf: nothing seen
    assert ring[1] == 1.0


def test_clip_command() -> None:
    lim = Limits(max_linear_mps=0.3, max_angular_rps=1.0)
    assert clip_command(0.5, -2.0, lim) == (0.3, -1.0)
    assert clip_command(-0.2, 0.1, lim) == (0.0, 0.1)  # no reverse unless allowed
    assert clip_command(-0.5, 0.0, Limits(allow_reverse=True)) == (-0.3, 0.0)
    assert clip_command(math.nan, 0.5, lim) == (0.0, 0.0)


def test_config_file_errors_name_the_key(tmp_path: Path) -> None:
    f = tmp_path / "robot.toml"
    f.write_text('robot_id = 3\n[ros]\nconvention = "bridge"\ncmdvel = "x"\n')
    with pytest.raises(DriverError, match=r"ros\.cmdvel: Extra inputs"):
        load_config(f)
    f.write_text("robot_id = 3\n[limits]\nmax_linear_mps = 50\n")
    with pytest.raises(DriverError, match=r"limits\.max_linear_mps"):
        load_config(f)
    f.write_text('robot_id = 3\n[zenoh]\nconnect = ["localhost:7447"]\n')
    with pytest.raises(DriverError, match=r"zenoh\.connect"):
        load_config(f)
    f.write_text("seed = 1\n")
    with pytest.raises(DriverError, match="robot_id"):
        load_config(f)
    f.write_text("robot_id = 3\n[controller]\nc = 2\n[rssi]\nstatic = { 0 = -50.0 }\n")
    cfg = load_config(f)
    assert cfg.controller.c == 2 and cfg.rssi.static == {0: -50.0}


# ---------------------------------------------------------------- against the fake robot


def config(endpoint: str, **over: object) -> Ros2DriverConfig:
    data: dict[str, object] = {
        "robot_id": 1,
        "zenoh": {"connect": [endpoint]},
        "limits": {"max_linear_mps": 0.3, "max_angular_rps": 1.0},
        "startup_timeout_s": 5.0,
    }
    data.update(over)
    return Ros2DriverConfig.model_validate(data)


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_tcp_port()}"


def run_agent(driver: Ros2Driver, seconds: float) -> None:
    stop = threading.Event()
    th = threading.Thread(target=run, args=(registry.Lifecycle(driver), stop))
    th.start()
    time.sleep(seconds)
    stop.set()
    th.join(timeout=10)
    assert not th.is_alive()


def test_agent_deploys_the_fake_robot_without_hitting_walls(endpoint: str) -> None:
    robot = FakeRos2Robot(endpoint, walls=BOX).start()  # a 4 x 4 m room
    try:
        # a neighbour heard far too loud: the controller random-walks away from it
        driver = Ros2Driver(config(endpoint), StaticRssi({0: -42.0}))
        run_agent(driver, 15.0)
        time.sleep(0.3)
    finally:
        robot.stop()
    twists = robot.twists()
    moving = [t for t in twists if t.linear != 0.0 or t.angular != 0.0]
    assert len(moving) > 50
    assert max(abs(t.linear) for t in twists) <= 0.3 + 1e-12
    assert max(abs(t.angular) for t in twists) <= 1.0 + 1e-12
    assert all(t.linear >= 0.0 for t in twists)
    s = robot.state
    assert s.min_gap < 1.0, "the robot never came near a wall: the test proves nothing"
    assert s.min_gap > 0.2 and not s.collided
    assert (twists[-1].linear, twists[-1].angular) == (0.0, 0.0)  # stopped on close
    assert driver.stats.clipped > 0  # the controller asked for more than the limits
    assert driver.stats.overruns <= 2


def test_stale_scan_stops_the_robot_and_it_resumes(endpoint: str) -> None:
    robot = FakeRos2Robot(endpoint, walls=BOX).start()
    driver = Ros2Driver(config(endpoint, stale_after_s=0.4), StaticRssi({0: -42.0}))
    stop = threading.Event()
    th = threading.Thread(target=run, args=(registry.Lifecycle(driver), stop))
    th.start()
    try:
        wait_for(lambda: any(t.linear > 0 for t in robot.twists()), 10, "the robot to move")
        robot.publish_scan.clear()  # the laser dies
        silent_at = time.monotonic()
        time.sleep(1.5)
        late = [t for t in robot.twists() if t.t > silent_at + 0.4 + 0.3]
        assert late, "stops must keep coming while the scan is stale"
        assert all((t.linear, t.angular) == (0.0, 0.0) for t in late)
        assert robot.state.v == 0.0
        robot.publish_scan.set()  # the laser is back: the robot carries on
        back = time.monotonic()
        wait_for(lambda: any(t.t > back and t.linear > 0 for t in robot.twists()), 10, "to resume")
    finally:
        stop.set()
        th.join(timeout=10)
        robot.stop()
    assert driver.stats.stale_stops > 0


def test_rmw_zenoh_convention_with_attachment(endpoint: str) -> None:
    ros = {"convention": "rmw_zenoh", "namespace": "robot7", "domain_id": 3}
    robot = FakeRos2Robot(endpoint, RosLink.model_validate(ros), walls=BOX).start()
    assert robot.keys["odom"].startswith("3/robot7/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_")
    try:
        driver = Ros2Driver(config(endpoint, ros=ros), StaticRssi({0: -42.0}))
        run_agent(driver, 3.0)
        time.sleep(0.3)
    finally:
        robot.stop()
    twists = robot.twists()
    assert any(t.linear > 0 for t in twists)
    att = [t.attachment for t in twists]
    assert all(a is not None and len(a) == 8 + 8 + 1 + 16 and a[16] == 16 for a in att)
    seqs = [struct.unpack_from("<q", a)[0] for a in att if a is not None]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)


def test_malformed_odometry_is_counted_and_the_robot_still_drives(endpoint: str) -> None:
    robot = FakeRos2Robot(endpoint, walls=BOX, garbage_every=3).start()
    try:
        driver = Ros2Driver(config(endpoint), StaticRssi({0: -42.0}))
        run_agent(driver, 3.0)
    finally:
        robot.stop()
    assert driver.rejected > 0
    assert any(t.linear > 0 for t in robot.twists())


def test_motors_only_move_between_activate_and_deactivate(endpoint: str) -> None:
    robot = FakeRos2Robot(endpoint).start()
    driver = Ros2Driver(config(endpoint), StaticRssi({}))
    try:
        driver.open()
        driver.write(Command(1, 0, 0.2, 0.5))  # not active yet: becomes a stop
        driver.activate()
        driver.write(Command(1, 1, 0.2, 0.5))
        driver.deactivate()
        driver.write(Command(1, 2, 0.2, 0.5))  # deactivated: a stop again
        wait_for(lambda: len(robot.twists()) >= 4, 5, "four twists")
    finally:
        driver.close()
        driver.close()  # twice is fine
        robot.stop()
    got = [(t.linear, t.angular) for t in robot.twists()]
    assert got[:4] == [(0.0, 0.0), (0.2, 0.5), (0.0, 0.0), (0.0, 0.0)]
    assert driver.stats.suppressed == 2


def test_a_stop_is_not_dropped_when_the_queue_to_the_base_is_full(
    endpoint: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """deactivate()'s stop reaches the base even when zenoh's queue to it is full.

    Moves may be dropped under congestion (the next one replaces them); a stop may not, and
    nothing repeats it once the driver is inactive. On a loaded machine zenoh's tx thread
    sometimes does not run within the 1 ms a droppable put waits for room, so the stop after
    a move was lost (test_motors_only_move_... timed out waiting for four twists once, at
    load 5). Here the driver's link has one batch and no wait, which makes the loss likely
    enough to see: with stops as droppable as moves, 8 of 10 bursts of that test delivered
    only their first twist, and 4 of 5 runs of this one with 3 cycles instead of 10 failed.
    """
    tight = {
        "transport/link/tx/queue/size/data": 1,
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop": 0,
    }
    monkeypatch.setattr(ros2, "ZenohSettings", functools.partial(ZenohSettings, extra=tight))
    robot = FakeRos2Robot(endpoint).start()
    driver = Ros2Driver(config(endpoint), StaticRssi({}))

    def stops() -> int:
        return sum((t.linear, t.angular) == (0.0, 0.0) for t in robot.twists())

    try:
        driver.open()
        for k in range(10):
            driver.activate()
            driver.write(Command(1, 2 * k, 0.2, 0.5))  # two moves fill the queue
            driver.write(Command(1, 2 * k + 1, 0.2, 0.5))
            driver.deactivate()
        wait_for(lambda: stops() >= 10, 5, "the ten stops of deactivate")
    finally:
        driver.close()
        robot.stop()
    last = robot.twists()[-1]
    assert (last.linear, last.angular) == (0.0, 0.0)


def test_a_robot_has_a_single_owner(endpoint: str) -> None:
    robot = FakeRos2Robot(endpoint).start()
    first = Ros2Driver(config(endpoint), StaticRssi({}))
    second = Ros2Driver(config(endpoint), StaticRssi({}))
    try:
        first.open()
        with pytest.raises(DriverError, match="already drives"):
            second.open()
        with pytest.raises(DriverError, match="already open"):
            first.open()
    finally:
        first.close()
        second.close()
        robot.stop()


def test_open_without_a_robot_says_what_is_missing(endpoint: str) -> None:
    robot = FakeRos2Robot(endpoint).start()
    robot.publish_scan.clear()
    try:
        driver = Ros2Driver(config(endpoint, startup_timeout_s=1.0), StaticRssi({}))
        with pytest.raises(DriverError, match="no usable scan"):
            driver.open()
        driver.close()
    finally:
        robot.stop()
    assert all((t.linear, t.angular) == (0.0, 0.0) for t in robot.twists())


# ---------------------------------------------------------------- the command line


@pytest.mark.e2e
def test_drivers_command_lists_sim_and_ros2() -> None:
    out = subprocess.run([*CLI, "drivers"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    names = [line.split()[0] for line in out.stdout.splitlines()]
    assert "sim" in names and "ros2" in names
    assert set(registry.available()) >= {"sim", "ros2"}


@pytest.mark.e2e
def test_agent_cli_usage_errors(tmp_path: Path) -> None:
    def agent(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([*CLI, "agent", *args], capture_output=True, text=True, timeout=60)

    bad = agent("--driver", "nosuch", "--driver-config", str(tmp_path / "x.toml"))
    assert bad.returncode == 2 and "no driver named 'nosuch'" in bad.stderr
    assert agent("--driver", "ros2").returncode == 2
    (tmp_path / "x.toml").write_text("robot_id = 0\n")
    out = agent("--driver", "ros2", "--driver-config", str(tmp_path / "x.toml"))
    assert out.returncode == 2 and "robot_id" in out.stderr


@pytest.mark.e2e
def test_agent_cli_drives_the_fake_robot(endpoint: str, tmp_path: Path) -> None:
    cfg = tmp_path / "robot.toml"
    cfg.write_text(
        f"""robot_id = 4
rate_hz = 10
[zenoh]
connect = ["{endpoint}"]
[limits]
max_linear_mps = 0.25
max_angular_rps = 0.8
[rssi]
source = "static"
static = {{ 0 = -42.0 }}
"""
    )
    robot = FakeRos2Robot(endpoint, walls=BOX).start()
    proc = subprocess.Popen(
        [*CLI, "agent", "--driver", "ros2", "--driver-config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(lambda: sum(t.linear > 0 for t in robot.twists()) > 10, 30, "twists")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
        time.sleep(0.3)
    finally:
        if proc.poll() is None:
            proc.kill()
        robot.stop()
    assert proc.returncode == 0, err
    assert "agent done (ros2)" in out
    twists = robot.twists()
    assert max(t.linear for t in twists) <= 0.25 and max(abs(t.angular) for t in twists) <= 0.8
    assert (twists[-1].linear, twists[-1].angular) == (0.0, 0.0)
