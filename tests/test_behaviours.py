"""The behaviours of paper section 3.1 one by one, with numbers worked by hand.

Wall-following is also driven in a tiny kinematic world (tests/miniworld.py) to check that it
hugs walls and takes the robot through a door.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.behaviour_sets import BS1, BehaviourSets, Inputs
from agent.behaviours import Neighbour, Vector, Velocity
from agent.behaviours.aggregation import aggregation
from agent.behaviours.collision_avoidance import collision_avoidance, ray_angles
from agent.behaviours.dispersion import dispersion
from agent.behaviours.random_walk import RandomWalk
from agent.behaviours.wall_following import Phase, WallFollower
from agent.motion import to_velocity
from agent.neighbours import NeighbourTable, Ranked, attended, ranked, select, strongest
from common.scenario import ControllerConfig
from tests.miniworld import ROOM, MiniWorld

CFG = ControllerConfig()
FREE = (2.0,) * 16


def _n(nid: int, rssi: float, bearing_deg: float) -> Neighbour:
    return Neighbour(nid, rssi, math.radians(bearing_deg))


# ----------------------------------------------------------------- eq. (1) and (2)


def test_dispersion_eq1_by_hand() -> None:
    # S_d = -64: S = -60 ahead pushes back by m_d * 4; S = -62 to the left pushes right by 2 * 2
    neighbours = [_n(1, -60.0, 0.0), _n(2, -62.0, 90.0), _n(3, -70.0, 180.0)]  # 3 is below S_d
    f = dispersion(neighbours, s_d=-64.0, m_d=1.0, c=4, rule="closest-then-filter", saturation=1.0)
    assert f is not None
    assert (f.x, f.y) == pytest.approx((-4.0, -2.0))
    f2 = dispersion(neighbours, s_d=-64.0, m_d=2.0, c=4, rule="closest-then-filter", saturation=1.0)
    assert (f2.x, f2.y) == pytest.approx((-8.0, -4.0))


def test_aggregation_eq2_by_hand() -> None:
    # S_a = -64, m_a = 2: S = -70 behind pulls back by 2 * 6; S = -66 to the right pulls by 2 * 2
    neighbours = [_n(1, -70.0, 180.0), _n(2, -66.0, -90.0), _n(3, -60.0, 0.0)]  # 3 above S_a
    f = aggregation(neighbours, s_a=-64.0, m_a=2.0, c=4, rule="closest-then-filter", saturation=1.0)
    assert f is not None
    assert (f.x, f.y) == pytest.approx((-12.0, -4.0))


def test_forces_inactive_when_no_neighbour_complies() -> None:
    band = [_n(1, -64.0, 0.0)]  # exactly at S_a = S_d: neither strictly above nor below
    assert dispersion(band, -64.0, 1.0, 4, "closest-then-filter", 1.0) is None
    assert aggregation(band, -64.0, 1.0, 4, "closest-then-filter", 1.0) is None
    assert dispersion([], -64.0, 1.0, 4, "closest-then-filter", 1.0) is None


def test_force_saturation_is_carried_for_motion() -> None:
    f = dispersion([_n(1, -63.5, 0.0)], -64.0, 1.0, 4, "closest-then-filter", saturation=1.0)
    assert f is not None and f.norm == pytest.approx(0.5)
    v = to_velocity(f, CFG)  # |F| = 0.5 dB of 1 dB saturation, target behind: turn first
    assert v.linear == 0.0 and abs(v.angular) == CFG.max_turn_rps


# ----------------------------------------------------------------- c-closest selection


NEIGHBOURS = [_n(1, -50.0, 0.0), _n(2, -55.0, 90.0), _n(3, -70.0, 180.0), _n(4, -72.0, -90.0)]


def test_strongest_orders_by_rssi_then_id() -> None:
    tied = [_n(7, -60.0, 0.0), _n(2, -60.0, 0.0), _n(5, -50.0, 0.0)]
    assert [n.id for n in strongest(tied, 2)] == [5, 2]


def test_ranked_and_attended_are_strongest_first_ties_lower_id_whatever_the_table_order() -> None:
    # ranked() sorts id-ordered neighbours by RSSI alone and relies on the sort's stability
    # for the ties: it must give the order of sorting (-rssi, id), from any insertion order
    rng = np.random.default_rng(3)
    for _ in range(200):
        ids = rng.permutation(40)[: rng.integers(0, 25)].tolist()
        levels = rng.choice([-50.0, -60.0, -61.5], size=len(ids))  # many ties
        rssi = {
            n: float(v) + (0.0 if rng.random() < 0.5 else float(rng.normal()))
            for n, v in zip(ids, levels, strict=True)
        }
        bearings = {n: float(rng.uniform(-3, 3)) for n in ids if rng.random() < 0.8}
        got = ranked(rssi, bearings)
        assert isinstance(got, Ranked)
        want = sorted(rssi, key=lambda n: (-rssi[n], n))
        assert [n.id for n in got] == want
        assert all(n.rssi == rssi[n.id] and n.bearing == bearings.get(n.id, 0.0) for n in got)
        assert strongest(got, 3) == strongest(list(got)[::-1], 3)  # the slice equals the sort
        kept = attended(rssi, 5)  # the same order decides who is attended, in table order
        assert list(kept) == [n for n in rssi if n in want[:5]]


def test_closest_then_filter_takes_the_c_strongest_first() -> None:
    weak = lambda s: s < -64.0  # noqa: E731 - the aggregation condition
    # c = 2: the two strongest are 1 and 2, neither is weak: aggregation has nothing
    assert select(NEIGHBOURS, 2, "closest-then-filter", weak) == []
    assert aggregation(NEIGHBOURS, -64.0, 1.0, 2, "closest-then-filter", 1.0) is None
    # c = 3 brings in 3 (the strongest weak one) only
    assert [n.id for n in select(NEIGHBOURS, 3, "closest-then-filter", weak)] == [3]


def test_filter_then_closest_takes_the_c_strongest_that_comply() -> None:
    weak = lambda s: s < -64.0  # noqa: E731
    assert [n.id for n in select(NEIGHBOURS, 2, "filter-then-closest", weak)] == [3, 4]
    assert [n.id for n in select(NEIGHBOURS, 1, "filter-then-closest", weak)] == [3]
    f = aggregation(NEIGHBOURS, -64.0, 1.0, 2, "filter-then-closest", 1.0)
    # 3 at -70 behind: (-6, 0); 4 at -72 to the right: (0, -8)
    assert f is not None and (f.x, f.y) == pytest.approx((-6.0, -8.0))


def test_both_readings_agree_when_everything_complies() -> None:
    strong = lambda s: s > -64.0  # noqa: E731
    a = select(NEIGHBOURS, 2, "closest-then-filter", strong)
    b = select(NEIGHBOURS, 2, "filter-then-closest", strong)
    assert [n.id for n in a] == [n.id for n in b] == [1, 2]


# ----------------------------------------------------------------- RSSI smoothing


def test_rssi_ema_and_forgetting() -> None:
    table = NeighbourTable(smoothing=0.2, timeout_ticks=3)
    assert table.update(0, {1: -60.0}) == {1: -60.0}  # first reading initialises
    assert table.update(1, {1: -50.0})[1] == pytest.approx(-58.0)  # -60 + 0.2 * 10
    assert table.update(2, {1: -50.0})[1] == pytest.approx(-56.4)
    for tick in (3, 4, 5):  # quiet, but kept for 3 ticks with its last value
        assert table.update(tick, {})[1] == pytest.approx(-56.4)
    assert table.update(6, {}) == {}  # 4 ticks unheard: forgotten
    assert table.update(7, {1: -70.0}) == {1: -70.0}  # heard again: starts afresh


# ----------------------------------------------------------------- collision-avoidance


def _rays(**near: float) -> tuple[float, ...]:
    """16 rays at 2 m except the named ones (r0 = ahead, r4 = left, r8 = behind, r12 = right)."""
    out = list(FREE)
    for key, value in near.items():
        out[int(key[1:])] = value
    return tuple(out)


def test_collision_avoidance_inactive_when_clear() -> None:
    assert collision_avoidance(FREE, False, 0.45) is None
    assert collision_avoidance(_rays(r0=0.46), False, 0.45) is None


@pytest.mark.parametrize(
    ("rays", "expected"),
    [
        (_rays(r0=0.2), (-1.0, 0.0)),  # wall ahead: go back
        (_rays(r4=0.2), (0.0, -1.0)),  # wall on the left: go right
        (_rays(r12=0.1), (0.0, 1.0)),  # on the right: go left
        (_rays(r0=0.3, r4=0.3), (-math.sqrt(0.5), -math.sqrt(0.5))),  # corner ahead-left
    ],
)
def test_collision_avoidance_points_away(
    rays: tuple[float, ...], expected: tuple[float, float]
) -> None:
    v = collision_avoidance(rays, False, 0.45)
    assert v is not None
    assert (v.x, v.y) == pytest.approx(expected, abs=1e-12)


def test_collision_avoidance_nearer_rays_push_harder() -> None:
    # ahead at 0.05 m (strength 8/9) beats the left at 0.40 m (strength 1/9): mostly backwards
    v = collision_avoidance(_rays(r0=0.05, r4=0.40), False, 0.45)
    assert v is not None
    assert math.degrees(v.angle) == pytest.approx(-180 + math.degrees(math.atan2(1, 8)), abs=1e-9)


def test_bumper_alone_backs_away_and_symmetric_pushes_find_open_space() -> None:
    v = collision_avoidance(FREE, True, 0.45)
    assert v is not None and (v.x, v.y) == pytest.approx((-1.0, 0.0))
    # bumped; of the rear half (rays 4..12) the open ones are 4, 5, 6: the most behind wins
    v = collision_avoidance(_rays(r8=1.0, r9=1.0, r10=1.0, r11=1.0, r12=1.0, r7=1.5), True, 0.45)
    assert v is not None and math.degrees(v.angle) == pytest.approx(135.0)
    # a corridor exactly as wide on both sides: pushes cancel, go where the longest ray is
    boxed = (1.9, 2.0, 2.0, 2.0, 0.2, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 1.0, 1.0, 1.0)
    v = collision_avoidance(boxed, False, 0.45)
    assert v is not None and math.degrees(v.angle) == pytest.approx(22.5)


def test_ray_angles_counter_clockwise_from_ahead() -> None:
    a = ray_angles(8)
    assert np.degrees(a) == pytest.approx([0, 45, 90, 135, 180, -135, -90, -45])


# ----------------------------------------------------------------- random-walk


def test_random_walk_holds_its_heading_for_the_duration() -> None:
    walk = RandomWalk(duration_s=4.0, rng=np.random.default_rng(3))
    assert walk.step(0.0, heading=0.0, triggered=False) is None
    first = walk.step(0.0, heading=0.0, triggered=True)
    assert first is not None
    target = first.angle
    # the robot turns by 0.5 rad: the wanted direction, in its frame, turns back by 0.5 rad
    later = walk.step(2.0, heading=0.5, triggered=False)
    assert later is not None
    assert later.angle == pytest.approx(math.remainder(target - 0.5, 2 * math.pi))
    assert walk.latched(3.9)
    assert walk.step(4.0, heading=0.5, triggered=False) is None  # over, and not re-triggered
    again = walk.step(4.1, heading=0.5, triggered=True)  # re-evaluated: a new random heading
    assert again is not None and again.angle != pytest.approx(later.angle)


def test_random_walk_bounce_goes_to_the_half_plane_away() -> None:
    walk = RandomWalk(duration_s=4.0, rng=np.random.default_rng(0))
    for k in range(50):
        walk.bounce(float(k), heading=0.0, away=math.pi)
        v = walk.step(float(k), heading=0.0, triggered=False)
        assert v is not None and v.x <= 1e-12  # within 90 degrees of straight behind


# ----------------------------------------------------------------- motion


def test_motion_turns_in_place_when_the_target_is_behind() -> None:
    v = to_velocity(Vector(-1.0, 0.01), CFG)
    assert v.linear == 0.0 and v.angular == pytest.approx(CFG.max_turn_rps)


def test_motion_full_speed_when_aligned_and_saturated() -> None:
    v = to_velocity(Vector(3.0, 0.0, saturation=1.0), CFG)
    assert (v.linear, v.angular) == (CFG.max_speed_mps, 0.0)


def test_motion_heading_gain_and_cos_slowdown() -> None:
    error = math.radians(30)
    v = to_velocity(Vector(math.cos(error), math.sin(error)), CFG)
    assert v.angular == pytest.approx(CFG.heading_gain * error)
    assert v.linear == pytest.approx(CFG.max_speed_mps * math.cos(error))


def test_motion_clips_velocities_and_stops_on_nothing() -> None:
    assert to_velocity(Velocity(9.0, -9.0), CFG) == Velocity(CFG.max_speed_mps, -CFG.max_turn_rps)
    assert to_velocity(None, CFG) == Velocity(0.0, 0.0)


# ----------------------------------------------------------------- wall-following


def test_wall_follower_side_turn_then_arc_towards_the_wall() -> None:
    cfg = ControllerConfig(wall_follow_turn_deg=(30.0, 30.0))
    wf = WallFollower(cfg, np.random.default_rng(0), dt=0.1)
    wf.start(_rays(r4=0.5), 2.0)  # wall on the left
    assert wf.side == 1 and wf.phase is Phase.TURN
    cmd = wf.step(_rays(r4=0.5), dtheta=0.0)
    assert cmd.linear == 0.0 and cmd.angular == pytest.approx(-cfg.max_turn_rps)  # away: CW
    turned = 0.0
    while wf.phase is Phase.TURN:
        turned += abs(cmd.angular) * 0.1
        cmd = wf.step(_rays(r4=0.5), dtheta=cmd.angular * 0.1)
    assert math.degrees(turned) == pytest.approx(30.0)
    assert cmd.linear == cfg.max_speed_mps
    assert cmd.angular == pytest.approx(cfg.wall_follow_curvature * cfg.max_speed_mps)  # CCW


def test_wall_follower_turns_away_again_when_the_wall_is_ahead() -> None:
    wf = WallFollower(ControllerConfig(), np.random.default_rng(0), dt=0.1)
    wf.start(_rays(r12=0.6), 2.0)  # wall on the right
    wf.phase = Phase.ARC
    cmd = wf.step(_rays(r12=0.6), dtheta=0.0)  # beside, not ahead: keep arcing (CW)
    assert wf.phase is Phase.ARC and cmd.angular < 0 < cmd.linear
    cmd = wf.step(_rays(r14=0.5), dtheta=0.0)  # ahead-right within 1.5 x avoid: turn away
    assert wf.phase is Phase.TURN and cmd.linear == 0.0 and cmd.angular > 0


def test_wall_follower_seeks_when_nothing_is_in_range() -> None:
    wf = WallFollower(ControllerConfig(), np.random.default_rng(0), dt=0.1)
    wf.start(FREE, 2.0)
    assert wf.side == 0
    cmd = wf.step(FREE, 0.0)
    assert wf.phase is Phase.SEEK and cmd == Velocity(CFG.max_speed_mps, 0.0)
    wf.step(_rays(r2=0.5), 0.0)  # first wall seen ahead-left: follow it on the left
    assert wf.side == 1 and wf.phase is Phase.TURN


def _follow(seed: int, seconds: float) -> tuple[float | None, list[float]]:
    """BS2 alone (collision-avoidance > wall-following) from beside the bottom wall."""
    cfg = ControllerConfig()
    world = MiniWorld(ROOM, (-6.0, 0.9, 0.0))
    wf = WallFollower(cfg, np.random.default_rng(seed), world.dt)
    wf.start(world.proximity(), world.range)
    clearances = []
    for k in range(int(seconds / world.dt)):
        prox = world.proximity()
        follow = wf.step(prox, world.odometry[2])
        ca = collision_avoidance(prox, world.bumper, cfg.avoid_distance_m)
        v = to_velocity(ca if ca is not None else follow, cfg)
        world.step(v.linear, v.angular)
        clearances.append(world.clearance(world.x, world.y))
        if world.y < -0.5:
            return k * world.dt, clearances
    return None, clearances


def test_wall_following_hugs_the_wall_and_goes_through_the_door() -> None:
    exits = []
    for seed in range(10):
        t, clearances = _follow(seed, seconds=90.0)
        # hugging: mostly within a metre of some wall, never touching it
        assert float(np.median(clearances)) < 1.0
        assert min(clearances) >= 0.0
        exits.append(t)
    through = [t for t in exits if t is not None]
    # the door is ~8 m along the wall: most robots take it the first time they pass it
    assert len(through) >= 8
    assert float(np.median(through)) < 45.0


def test_bs1_decides_the_same_on_a_ranked_list_and_on_a_plain_one() -> None:
    # BS1 reads "too close" off the first of a Ranked list, and any() of a plain one; both,
    # walking and bouncing with the same random stream, must give the same decisions
    s_a, _, s_rw = CFG.thresholds_dbm()
    a = BehaviourSets(CFG, np.random.default_rng(7), 0.2, robot_id=1)
    b = BehaviourSets(CFG, np.random.default_rng(7), 0.2, robot_id=1)
    rng = np.random.default_rng(8)
    seen = set()
    for tick in range(600):
        k = int(rng.integers(0, 8))
        rssi = {n: float(rng.uniform(s_a - 3.0, s_rw + 1.0)) for n in range(k)}
        neighbours = ranked(rssi, {n: float(rng.uniform(-3, 3)) for n in range(k)})
        prox = tuple(float(v) for v in rng.uniform(0.1, 2.0, 16))
        home = Vector(1.0, 0.0) if rng.random() < 0.1 else None
        args = (0.2 * tick, 0.0, 0.0, prox, 2.0, bool(rng.random() < 0.05))
        da = a.run(BS1, Inputs(*args, neighbours, home))
        db = b.run(BS1, Inputs(*args, list(neighbours)[::-1], home))
        assert da == db, f"tick {tick}"
        seen.add(da.behaviour)
    assert len(seen) >= 5  # the inputs reach every branch: walk, forces, avoidance, homing
