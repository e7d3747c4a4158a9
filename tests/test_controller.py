"""The controller as a whole: behaviour sets, their priorities, acquiescence, determinism.

Most tests feed hand-made observations with ``rssi_smoothing = 1`` (the smoothed RSSI is the
reading) and the ``oracle`` estimator without noise (bearings are exact), so every command can
be worked out by hand. Thresholds with the default config: S_a = -64.08 dBm (16 m),
S_d = -63.52 dBm (15 m), S_rw = -47.60 dBm (2.4 m).
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from agent.bearing import BearingUnavailable
from agent.controller import Controller
from common.messages import Command, Observation, Telemetry, decode, encode
from common.radio import NominalRadio
from common.scenario import ControllerConfig
from tests.miniworld import ROOM, MiniWorld

DT = 0.1
FREE = (2.0,) * 16
WALL_AHEAD = (0.3,) + (2.0,) * 15  # ray 0 (straight ahead) at 0.3 m < avoid_distance_m 0.45
EXACT = {"rssi_smoothing": 1.0, "bearing": "oracle", "oracle_noise_deg": 0.0}


def _config(**overrides: object) -> ControllerConfig:
    return ControllerConfig(**{**EXACT, **overrides})


def _obs(
    tick: int,
    rssi: dict[int, float],
    bearings: dict[int, float] | None = None,
    proximity: tuple[float, ...] = FREE,
    odometry: tuple[float, float, float] = (0.0, 0.0, 0.0),
    bumper: bool = False,
) -> Observation:
    truth = {nid: 0.0 for nid in rssi} if bearings is None else bearings
    return Observation(tick, tick * DT, odometry, proximity, 2.0, bumper, dict(rssi), truth)


def test_thresholds_used_here() -> None:
    s_a, s_d, s_rw = ControllerConfig().thresholds_dbm()
    assert (s_a, s_d, s_rw) == pytest.approx((-64.082, -63.522, -47.604), abs=1e-3)


# ----------------------------------------------------------------- BS0 and BS1 priorities


def test_bs0_wanders_when_no_neighbour_is_heard() -> None:
    ctl = Controller(_config(), robot_id=3, seed=1, dt=DT)
    cmd = ctl.step(_obs(0, {}))
    assert ctl.behaviour_set == "BS0" and ctl.behaviour == "random-walk"
    assert (cmd.linear, cmd.angular) != (0.0, 0.0)
    ctl.step(_obs(1, {}, proximity=WALL_AHEAD))
    assert ctl.behaviour_set == "BS0" and ctl.behaviour == "collision-avoidance"


def test_bs0_after_the_last_neighbour_is_forgotten() -> None:
    ctl = Controller(_config(), 1, 1, DT)
    ctl.step(_obs(0, {7: -63.8}))
    assert ctl.behaviour_set == "BS1"
    for tick in (1, 2, 3):  # neighbour_timeout_ticks = 3: still remembered
        ctl.step(_obs(tick, {}))
        assert ctl.behaviour_set == "BS1"
    ctl.step(_obs(4, {}))
    assert ctl.behaviour_set == "BS0"


def test_hearing_a_neighbour_again_ends_the_wander_at_once() -> None:
    ctl = Controller(_config(), 1, 1, DT)
    ctl.step(_obs(0, {}))
    assert ctl.behaviour == "random-walk"
    cmd = ctl.step(_obs(1, {5: -70.0}, {5: 0.0}))  # weak neighbour straight ahead
    assert (ctl.behaviour_set, ctl.behaviour) == ("BS1", "aggregation")
    assert (cmd.linear, cmd.angular) == (pytest.approx(0.5), 0.0)


@pytest.mark.parametrize(
    ("rssi", "bearings", "proximity", "expected"),
    [
        # an obstacle beats everything
        ({1: -40.0, 2: -70.0}, None, WALL_AHEAD, "collision-avoidance"),
        # a neighbour above S_rw: random-walk beats aggregation and dispersion
        ({1: -40.0, 2: -70.0}, None, FREE, "random-walk"),
        # one neighbour below S_a and one above S_d: aggregation beats dispersion
        ({1: -70.0, 2: -55.0}, None, FREE, "aggregation"),
        ({2: -55.0}, None, FREE, "dispersion"),
        # inside the 0.56 dB band between S_a and S_d: nothing to do, rest
        ({1: -63.8}, None, FREE, "stop"),
    ],
)
def test_bs1_priority(
    rssi: dict[int, float],
    bearings: dict[int, float] | None,
    proximity: tuple[float, ...],
    expected: str,
) -> None:
    ctl = Controller(_config(), 1, 1, DT)
    ctl.step(_obs(0, rssi, bearings, proximity))
    assert ctl.behaviour_set == "BS1"
    assert ctl.behaviour == expected


def test_bs1_commands_worked_by_hand() -> None:
    # aggregation towards a weak neighbour at +90 deg: F_a = (S_a + 70) u = 5.92 dB to the left,
    # error 90 deg: turn in place at the limit (heading_gain * pi/2 = 3.1 > 1.5 rad/s)
    ctl = Controller(_config(), 1, 1, DT)
    cmd = ctl.step(_obs(0, {1: -70.0}, {1: math.pi / 2}))
    assert (cmd.linear, cmd.angular) == (pytest.approx(0.0, abs=1e-12), pytest.approx(1.5))
    # dispersion from a neighbour at -30 deg: F_d points to +150 deg: turn left, no speed
    ctl = Controller(_config(), 1, 1, DT)
    cmd = ctl.step(_obs(0, {2: -60.0}, {2: -math.pi / 6}))
    assert (cmd.linear, cmd.angular) == (0.0, pytest.approx(1.5))
    # dispersion from a neighbour behind-left at 160 deg: push towards -20 deg
    ctl = Controller(_config(), 1, 1, DT)
    cmd = ctl.step(_obs(0, {2: -63.0}, {2: math.radians(160)}))
    # |F| = 0.52 dB < 1 dB saturation: v = 0.5 * 0.522 * cos(20 deg); omega = 2 * (-20 deg)
    assert cmd.linear == pytest.approx(0.5 * (63.522 - 63.0) * math.cos(math.radians(20)), rel=1e-3)
    assert cmd.angular == pytest.approx(-2.0 * math.radians(20))
    # resting by choice
    ctl = Controller(_config(), 1, 1, DT)
    cmd = ctl.step(_obs(0, {1: -63.8}))
    assert (cmd.linear, cmd.angular) == (0.0, 0.0)


def test_rest_hysteresis_holds_a_resting_robot_until_the_band_is_left_by_that_much() -> None:
    s_a, s_d, _ = ControllerConfig().thresholds_dbm()
    inside = (s_a + s_d) / 2.0
    # (reading after rest, hysteresis, what the robot does): a robot at rest moves again only
    # when a neighbour leaves the S_a..S_d band by more than the hysteresis
    for reading, hysteresis, expected in (
        (s_d + 0.5, 0.0, "dispersion"),  # the paper: any step past S_d moves it
        (s_d + 0.5, 1.0, "stop"),
        (s_d + 1.1, 1.0, "dispersion"),
        (s_a - 0.5, 1.0, "stop"),
        (s_a - 1.1, 1.0, "aggregation"),
    ):
        ctl = Controller(_config(rest_hysteresis_db=hysteresis), 1, 1, DT)
        ctl.step(_obs(0, {2: inside}))
        assert ctl.behaviour == "stop"
        ctl.step(_obs(1, {2: reading}))
        assert ctl.behaviour == expected, (reading - s_d, hysteresis)
    # once moving, it stops where the paper stops: just past S_d it keeps dispersing
    ctl = Controller(_config(rest_hysteresis_db=1.0), 1, 1, DT)
    for tick, reading, expected in (
        (0, s_d + 1.5, "dispersion"),
        (1, s_d + 0.5, "dispersion"),
        (2, s_d - 0.1, "stop"),
        (3, s_d + 0.5, "stop"),
    ):
        ctl.step(_obs(tick, {2: reading}))
        assert ctl.behaviour == expected, tick


# ----------------------------------------------------------------- acquiescence and BS2

PUSHED_FORWARD = {2: -55.0}  # above S_d (and above S_a: a strong neighbour), straight behind
BEHIND = {2: math.pi}


def _blocked(ctl: Controller, ticks: range, proximity: tuple[float, ...] = WALL_AHEAD) -> list[str]:
    """Dispersion pushes the robot ahead; the odometry says it never moves."""
    sets = []
    for tick in ticks:
        ctl.step(_obs(tick, PUSHED_FORWARD, BEHIND, proximity))
        sets.append(ctl.behaviour_set)
    return sets


def test_acquiescence_builds_up_while_collision_avoidance_keeps_interrupting() -> None:
    ctl = Controller(_config(), 1, 1, DT)
    sets = _blocked(ctl, range(0, 260))
    assert ctl.telemetry().behaviour == "collision-avoidance"
    # +dt per tick from tick 1 on: 20 s threshold reached at tick 200
    assert sets.index("BS2") == 200
    assert set(sets[:200]) == {"BS1"}


def test_acquiescence_builds_up_when_odometry_shows_no_progress() -> None:
    ctl = Controller(_config(), 1, 1, DT)
    ctl.step(_obs(0, PUSHED_FORWARD, BEHIND))
    assert ctl.behaviour == "dispersion"
    assert ctl.telemetry().acquiescence == 0.0
    sets = _blocked(ctl, range(1, 260), proximity=FREE)  # an obstacle the rays cannot see
    assert ctl.behaviour == "wall-following"
    assert sets.index("BS2") + 1 == 200
    assert ctl.telemetry().acquiescence < ctl.config.acquiescence_threshold  # now decaying


@pytest.mark.parametrize(("progress", "first_bs2"), [(1.0, None), (0.8, None), (0.5, 534)])
def test_acquiescence_grows_with_missing_progress(progress: float, first_bs2: int | None) -> None:
    # half the commanded displacement: +dt * (1 - 0.5 / 0.8) = 0.0375 per tick: 20 / 0.0375 = 533.3
    ctl = Controller(_config(), 1, 1, DT)
    cmd = ctl.step(_obs(0, PUSHED_FORWARD, BEHIND))
    first = None
    for tick in range(1, 700):
        cmd = ctl.step(
            _obs(tick, PUSHED_FORWARD, BEHIND, odometry=(progress * cmd.linear * DT, 0.0, 0.0))
        )
        if ctl.behaviour_set == "BS2":
            first = tick
            break
    assert first == first_bs2


def test_no_acquiescence_while_resting_by_choice_or_random_walking() -> None:
    ctl = Controller(_config(), 1, 1, DT)
    for tick in range(400):
        ctl.step(_obs(tick, {1: -63.8}, proximity=WALL_AHEAD if tick % 2 else FREE))
    assert ctl.acquiescence == 0.0
    for tick in range(
        400, 800
    ):  # too close: random-walk (interrupted by the wall) is not positioning
        ctl.step(_obs(tick, {1: -40.0}, proximity=WALL_AHEAD))
    assert ctl.acquiescence == 0.0


def test_acquiescence_decays_in_bs2_and_hands_back_to_bs1() -> None:
    ctl = Controller(_config(), 1, 1, DT)
    sets = _blocked(ctl, range(0, 700))
    start = sets.index("BS2")
    end = sets.index("BS1", start)
    # 20 / 0.5 = 40 s of BS2 = 400 ticks, then BS1 (where it builds up again)
    assert (start, end) == (200, 600)
    assert set(sets[start:end]) == {"BS2"}


def test_acquiescence_reset_when_strong_neighbours_are_lost() -> None:
    ctl = Controller(_config(), 1, 1, DT)
    _blocked(ctl, range(0, 101))
    assert ctl.acquiescence == pytest.approx(10.0)
    ctl.step(_obs(101, {2: -70.0}, BEHIND, WALL_AHEAD))  # below S_a: no strong neighbour left
    assert ctl.acquiescence == 0.0
    # the same in BS2: the set ends at once and aggregation can act
    ctl = Controller(_config(), 1, 1, DT)
    _blocked(ctl, range(0, 300))
    assert ctl.behaviour_set == "BS2"
    ctl.step(_obs(300, {2: -70.0}, BEHIND))
    assert (ctl.behaviour_set, ctl.behaviour, ctl.acquiescence) == ("BS1", "aggregation", 0.0)


def test_acquiescence_min_neighbours_zero_never_resets() -> None:
    ctl = Controller(_config(acquiescence_min_neighbours=0), 1, 1, DT)
    _blocked(ctl, range(0, 101))
    ctl.step(_obs(101, {2: -70.0}, BEHIND, WALL_AHEAD))
    assert ctl.acquiescence == pytest.approx(10.1)


def test_bs2_never_with_bs2_off() -> None:
    ctl = Controller(_config(bs2=False), 1, 1, DT)
    sets = _blocked(ctl, range(0, 1000))
    assert set(sets) == {"BS1"}
    assert ctl.acquiescence == ctl.config.acquiescence_threshold  # capped


# ----------------------------------------------------------------- purity and determinism


def _random_observations(seed: int, n: int) -> list[Observation]:
    rng = np.random.default_rng(seed)
    out = []
    for tick in range(n):
        quiet = 200 <= tick < 260  # nobody heard for a while: BS0
        heard = {
            nid: float(rng.uniform(-75, -40))
            for nid in (0, 2, 5, 9)
            if rng.random() < 0.8 and not quiet
        }
        prox = tuple(float(v) for v in np.clip(rng.uniform(0.0, 4.0, 16), 0.0, 2.0))
        odo = (float(rng.uniform(0, 0.05)), float(rng.normal(0, 0.005)), float(rng.normal(0, 0.05)))
        out.append(Observation(tick, tick * DT, odo, prox, 2.0, bool(rng.random() < 0.05), heard))
    return out


@pytest.mark.parametrize("bearing", ["pf", "oracle"])
def test_same_seed_same_commands(bearing: str) -> None:
    cfg = ControllerConfig(bearing=bearing, acquiescence_threshold=2.0)  # visit BS2 too
    observations = _random_observations(4, 600)
    if bearing == "oracle":
        observations = [
            Observation(
                o.tick,
                o.t,
                o.odometry,
                o.proximity,
                2.0,
                o.bumper,
                o.rssi,
                dict.fromkeys(o.rssi, 0.3),
            )
            for o in observations
        ]

    def run(seed: int) -> list[tuple[float, float, str]]:
        ctl = Controller(cfg, robot_id=2, seed=seed, dt=DT)
        out = []
        for o in observations:
            cmd = ctl.step(o)
            out.append((cmd.linear, cmd.angular, ctl.behaviour_set))
        return out

    first = run(11)
    assert first == run(11)
    assert first != run(12)
    assert {s for _, _, s in first} >= {"BS0", "BS1"}


def test_command_and_telemetry_carry_the_robot_and_tick() -> None:
    ctl = Controller(_config(), robot_id=7, seed=1, dt=DT)
    cmd = ctl.step(_obs(41, {1: -70.0, 3: -60.0}, {1: 0.5, 3: -2.0}))
    assert isinstance(cmd, Command) and (cmd.robot, cmd.tick) == (7, 41)
    tel = ctl.telemetry()
    assert isinstance(tel, Telemetry)
    assert tel.t == pytest.approx(4.1)
    assert (tel.robot, tel.tick, tel.behaviour_set, tel.behaviour) == (7, 41, "BS1", "aggregation")
    assert tel.bearings == {1: pytest.approx(0.5), 3: pytest.approx(-2.0)}
    assert decode(encode(tel), Telemetry) == tel  # fits the wire contract
    assert decode(encode(cmd), Command) == cmd


def test_pf_needs_nothing_but_the_observation() -> None:
    ctl = Controller(ControllerConfig(bearing="pf"), 1, 1, DT)
    obs = Observation(0, 0.0, (0.0, 0.0, 0.0), FREE, 2.0, False, {4: -60.0})  # no bearing_truth
    ctl.step(obs)
    assert set(ctl.telemetry().bearings) == {4}
    oracle = Controller(ControllerConfig(bearing="oracle"), 1, 1, DT)
    with pytest.raises(BearingUnavailable):
        oracle.step(obs)


@pytest.mark.e2e
def test_agent_imports_stay_light() -> None:
    code = (
        "import sys, agent.controller, agent.bearing\n"
        "heavy = [m for m in ('zenoh', 'shapely', 'matplotlib', 'scipy') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# ----------------------------------------------------------------- in a small world


def _wall_crossings(a: tuple[float, float], b: tuple[float, float]) -> int:
    n = 0
    (ax, ay), (bx, by) = a, b
    for x1, y1, x2, y2 in ROOM:
        d = (bx - ax) * (y2 - y1) - (by - ay) * (x2 - x1)
        if abs(d) < 1e-12:
            continue
        t = ((x1 - ax) * (y2 - y1) - (y1 - ay) * (x2 - x1)) / d
        u = ((x1 - ax) * (by - ay) - (y1 - ay) * (bx - ax)) / d
        n += 0 <= t <= 1 and 0 <= u <= 1
    return n


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_robot_pushed_against_a_wall_gives_up_and_explores(seed: int) -> None:
    """Dispersion pushes a robot straight into the bottom wall of a room: BS2 takes it along.

    Oracle bearings (10 degrees of noise) keep the push perpendicular to the wall: with pf
    bearings the early errors give it a sideways component and the robot often just slides
    along the wall to somewhere acceptable, which is fine but not what this test is about.
    """
    radio = NominalRadio()
    rng = np.random.default_rng(seed)
    base = (-4.0, 5.0)  # a static neighbour 3.5 m above the robot: S > S_d, pushes it down
    world = MiniWorld(ROOM, (-4.0, 1.5, -1.2))
    ctl = Controller(ControllerConfig(bearing="oracle"), 1, seed, world.dt)
    first_bs2, stuck_at = None, (0.0, 0.0)
    for tick in range(int(150 / world.dt)):
        d = math.hypot(world.x - base[0], world.y - base[1])
        walls = _wall_crossings((world.x, world.y), base)
        rssi = float(radio.rssi(d)) - 4.0 * walls + float(rng.normal(0, 2))
        bearing = math.atan2(base[1] - world.y, base[0] - world.x) - world.th
        obs = Observation(
            tick, tick * world.dt, world.odometry, world.proximity(), 2.0, world.bumper,
            {0: rssi}, {0: math.remainder(bearing, 2 * math.pi)},
        )  # fmt: skip
        cmd = ctl.step(obs)
        if first_bs2 is None and ctl.behaviour_set == "BS2":
            first_bs2, stuck_at = tick * world.dt, (world.x, world.y)
        world.step(cmd.linear, cmd.angular)
        if first_bs2 is not None and ctl.behaviour_set == "BS1":
            break
    assert first_bs2 is not None and 20.0 <= first_bs2 <= 120.0
    assert stuck_at[1] < 1.2  # it was at the wall when it gave up
    assert math.hypot(world.x - stuck_at[0], world.y - stuck_at[1]) > 3.0  # BS2 moved it on
