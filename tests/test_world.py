"""World core: spawn, determinism, collision-free motion, sensors, radio in observations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from common.messages import Command
from common.scenario import RadioConfig, RobotConfig, Scenario
from worldserver.geometry import (
    EdgeIndex,
    map_edges,
    point_segment_distance,
    ray_circle_t,
    ray_segment_t,
    sweep_capsules,
    sweep_discs,
    wrap_angle,
)
from worldserver.maps import MapModel, Solid
from worldserver.world import World

R = 0.2  # robot radius used throughout


def scenario(robots: int = 4, seed: int = 7, dt: float = 0.1, **robot: float) -> Scenario:
    radio = RadioConfig(range_m=20.0, shadowing_sigma_db=0.0, wall_attenuation_db=4.0)
    rc = RobotConfig(radius_m=R, max_speed_mps=0.5, max_turn_rps=1.5, **robot)
    return Scenario(robots=robots, seed=seed, dt_s=dt, radio=radio, robot=rc)


def wall(
    x1: float,
    y1: float,
    x2: float,
    y2: float,
    thickness: float = 0.15,
    attenuation_db: float | None = None,
) -> Solid:
    """A LineString wall buffered the way maps.py does it (flat caps)."""
    line = shapely.LineString([(x1, y1), (x2, y2)])
    fp = shapely.buffer(line, thickness / 2, cap_style="flat")
    return Solid(footprint=fp, kind="wall", attenuation_db=attenuation_db, feature=0)


def box_map(
    solids: tuple[Solid, ...] = (),
    size: tuple[float, float] = (20.0, 10.0),
    base: tuple[float, float] = (1.0, 1.0),
    spawn: shapely.Polygon | None = None,
) -> MapModel:
    w, h = size
    return MapModel(
        name="test-box",
        boundary=shapely.box(0, 0, w, h),
        solids=solids,
        base=base,
        spawn=spawn if spawn is not None else shapely.box(2, 2, 5, 5),
    )


def open_map(spawn_radius: float = 5.0) -> MapModel:
    return MapModel(
        name="test-open",
        boundary=None,
        solids=(),
        base=(0.0, 0.0),
        spawn=shapely.Point(0, 0).buffer(spawn_radius),
    )


def cmds(world: World, v: float, w: float = 0.0) -> dict[int, Command]:
    return {rid: Command(rid, world.tick, v, w) for rid in world.robot_ids}


def assert_valid(world: World, tol: float = 1e-6) -> None:
    """The physical invariant, checked independently with shapely."""
    pts = shapely.points(world.positions[1:])
    m = world.map
    for s in m.solids:
        assert not shapely.intersects(s.footprint, pts).any(), "a robot centre is inside a solid"
        assert shapely.distance(s.footprint, pts).min() >= world.radius - tol, (
            "a robot overlaps a solid"
        )
    if m.boundary is not None:
        assert shapely.contains(m.boundary, pts).all(), "a robot left the boundary"
        gap = shapely.distance(m.boundary.exterior, pts).min()
        assert gap >= world.radius - tol, "a robot overlaps the boundary"
    p = world.positions
    d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
    d[np.diag_indices(len(p))] = np.inf
    assert d.min() >= 2 * world.radius - tol, "two nodes overlap"


# ------------------------------------------------------------------------------- geometry


def test_ray_segment_and_circle_by_hand() -> None:
    o = np.array([[0.0, 0.0]])
    dx, dy = np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]])
    seg = np.array([[2.0, -1.0, 2.0, 1.0]])
    assert ray_segment_t(o, dx, dy, seg).tolist() == [[2.0, math.inf]]
    c = np.array([[3.0, 0.0]])
    assert ray_circle_t(o, dx, dy, c, 1.0).tolist() == [[2.0, math.inf]]


def test_sweeps_stop_at_contact_and_let_go() -> None:
    seg = np.array([[0.0, 1.0, 10.0, 1.0]])
    p = np.array([[5.0, 0.0]])
    assert sweep_capsules(p, np.array([[0.0, 1.0]]), seg, 0.2)[0] == pytest.approx(0.8)
    assert sweep_capsules(p, np.array([[1.0, 0.0]]), seg, 0.2)[0] == math.inf  # parallel
    assert sweep_capsules(p, np.array([[0.0, -1.0]]), seg, 0.2)[0] == math.inf  # away
    # end cap: approaching the segment's end head-on along its line
    p2 = np.array([[-1.0, 1.0]])
    assert sweep_capsules(p2, np.array([[1.0, 0.0]]), seg, 0.2)[0] == pytest.approx(0.8)
    # touching: inwards is blocked at 0, outwards and tangential are free
    touch = np.array([[0.0, 0.0]])
    c = np.array([[0.4, 0.0]])
    assert sweep_discs(touch, np.array([[1.0, 0.0]]), c, 0.4)[0] == 0.0
    assert sweep_discs(touch, np.array([[-1.0, 0.0]]), c, 0.4)[0] == math.inf
    assert sweep_discs(touch, np.array([[0.0, 1.0]]), c, 0.4)[0] == math.inf


def test_edge_index_dense_and_tree_agree() -> None:
    rng = np.random.default_rng(3)
    edges = np.hstack([rng.uniform(0, 50, (300, 2)), rng.uniform(0, 50, (300, 2))])
    edges[:, 2:] = edges[:, :2] + rng.uniform(-2, 2, (300, 2))
    pts = rng.uniform(0, 50, (40, 2))
    dense = EdgeIndex(edges, dense_limit=10**9).near(pts, 1.5)
    tree = EdgeIndex(edges, dense_limit=0).near(pts, 1.5)
    assert set(zip(*dense, strict=True)) == set(zip(*tree, strict=True))
    # every edge really within reach is among the candidates
    pi, ei = np.nonzero(
        point_segment_distance(np.repeat(pts, 300, axis=0), np.tile(edges, (40, 1))).reshape(
            40, 300
        )
        <= 1.5
    )
    assert set(zip(pi, ei, strict=True)) <= set(zip(*dense, strict=True))


def test_wrap_angle_range() -> None:
    a = wrap_angle(np.array([math.pi, -math.pi, 3 * math.pi, 0.0, -0.1]))
    assert a.tolist() == pytest.approx([math.pi, math.pi, math.pi, 0.0, -0.1])


def test_map_edges_include_holes_and_boundary() -> None:
    ring = shapely.box(0, 0, 4, 4).difference(shapely.box(1, 1, 3, 3))
    m = box_map(solids=(Solid(ring, "obstacle", None, 0),))
    assert len(map_edges(m)) == 4 + 4 + 4


# ------------------------------------------------------------------------------- spawn


def test_spawn_is_clear_spaced_and_seeded() -> None:
    m = box_map(solids=(wall(4.0, 0.0, 4.0, 10.0),), spawn=shapely.box(2, 2, 6, 6))
    sc = scenario(robots=12)
    a, b = World(sc, m), World(sc, m)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.theta, b.theta)
    assert a.positions[0].tolist() == [1.0, 1.0]
    assert shapely.contains_xy(m.spawn, a.positions[1:, 0], a.positions[1:, 1]).all()
    d = np.hypot(*(a.positions[:, None] - a.positions[None]).transpose(2, 0, 1))
    d[np.diag_indices(13)] = np.inf
    assert d.min() >= sc.robot.spawn_spacing_m
    assert_valid(a)
    c = World(scenario(robots=12, seed=8), m)
    assert not np.array_equal(a.positions, c.positions)


def test_spawn_that_does_not_fit_names_the_problem() -> None:
    m = box_map(spawn=shapely.box(2, 2, 3, 3))
    with pytest.raises(
        ValueError, match=r"cannot place 50 robots in the spawn area of map 'test-box'"
    ):
        World(scenario(robots=50), m)


# ------------------------------------------------------------------------------- basics


def test_tick_zero_and_time() -> None:
    w = World(scenario(), open_map())
    obs = w.observations()
    assert sorted(obs) == [1, 2, 3, 4]
    assert all(o.tick == 0 and o.t == 0.0 and o.odometry == (0.0, 0.0, 0.0) for o in obs.values())
    assert not any(o.bumper for o in obs.values())
    assert all(o.bearing_truth is None for o in obs.values())
    w.step({})
    w.step({})
    assert w.tick == 2 and w.t == pytest.approx(0.2)
    assert next(iter(w.observations().values())).tick == 2
    assert [s.id for s in w.robot_states()] == [1, 2, 3, 4]


def test_unknown_robot_command_is_an_error() -> None:
    w = World(scenario(), open_map())
    with pytest.raises(ValueError, match="robot 9"):
        w.step({9: Command(9, 0, 0.1, 0.0)})


def test_determinism_bit_identical() -> None:
    def run() -> tuple[np.ndarray, np.ndarray, list[object]]:
        m = box_map(solids=(wall(8.0, 0.0, 8.0, 4.0), wall(8.0, 5.0, 8.0, 10.0)))
        sc = Scenario(
            robots=6,
            seed=11,
            radio=RadioConfig(range_m=20.0, shadowing_sigma_db=3.0),
            robot=RobotConfig(radius_m=R),
        )
        w = World(sc, m, oracle=True)
        rng = np.random.default_rng(0)
        seen: list[object] = []
        for _ in range(300):
            seen.append(w.observations())
            w.observations()  # a second call in the same tick changes nothing
            w.step(
                {
                    rid: Command(
                        rid, w.tick, float(rng.uniform(-0.2, 0.6)), float(rng.uniform(-2, 2))
                    )
                    for rid in w.robot_ids
                }
            )
        return w.positions, w.theta, seen

    p1, t1, o1 = run()
    p2, t2, o2 = run()
    assert np.array_equal(p1, p2) and np.array_equal(t1, t2)
    assert o1 == o2


def test_speed_and_turn_are_clipped() -> None:
    sc = scenario(robots=1, odometry_noise=0.0)
    w = World(sc, open_map())
    w.place(1, (3.0, 0.0), 0.0)
    w.step({1: Command(1, 0, 10.0, 10.0)})
    odo = w.observations()[1].odometry
    assert odo[2] == pytest.approx(1.5 * 0.1)
    assert math.hypot(odo[0], odo[1]) == pytest.approx(0.05, rel=1e-3)


# ------------------------------------------------------------------------------- motion


def test_head_on_into_a_wall_stops_touching_it() -> None:
    m = box_map(solids=(wall(10.0, 0.0, 10.0, 10.0),))
    w = World(scenario(robots=1, odometry_noise=0.0), m)
    w.place(1, (9.0, 5.0), 0.0)  # centre 1 m from the wall's centre line, facing it
    face = 10.0 - 0.075
    for _ in range(40):
        w.step(cmds(w, 0.5))
        assert_valid(w)
    assert w.positions[1, 0] == pytest.approx(face - R, abs=1e-6)
    assert w.positions[1, 1] == pytest.approx(5.0)
    assert w.observations()[1].bumper
    w.step(cmds(w, -0.5))  # backing off is always possible
    assert not w.observations()[1].bumper
    assert w.positions[1, 0] == pytest.approx(face - R - 0.05, abs=1e-6)


def test_glancing_contact_slides_along_the_wall() -> None:
    m = box_map(solids=(wall(0.0, 5.0, 20.0, 5.0),))
    w = World(scenario(robots=1), m)
    w.place(1, (2.0, 4.0), math.radians(10))
    for _ in range(200):
        w.step(cmds(w, 0.5))
        assert_valid(w)
    x, y = w.positions[1]
    assert y == pytest.approx(5.0 - 0.075 - R, abs=1e-6)  # against the wall ...
    assert x > 2.0 + 0.9 * 200 * 0.05 * math.cos(math.radians(10)) * 0.9  # ... still progressing
    assert w.observations()[1].bumper


def test_corner_holds_the_robot() -> None:
    w = World(scenario(robots=1), box_map(size=(10.0, 10.0), base=(5.0, 5.0)))
    w.place(1, (8.0, 8.0), math.radians(45))
    for _ in range(200):
        w.step(cmds(w, 0.5))
        assert_valid(w)
    assert w.positions[1].tolist() == pytest.approx([10.0 - R, 10.0 - R], abs=1e-6)


def test_substeps_with_a_long_dt_and_a_thin_wall() -> None:
    thin = wall(5.0, 0.0, 5.0, 10.0, thickness=0.01)
    w = World(scenario(robots=1, dt=2.0), box_map(solids=(thin,)))
    w.place(1, (3.0, 5.0), 0.0)  # 1 m per step, five radii
    for _ in range(10):
        w.step(cmds(w, 0.5))
        assert_valid(w)
    assert w.positions[1, 0] == pytest.approx(5.0 - 0.005 - R, abs=1e-6)


def test_door_is_passable_and_its_jambs_block() -> None:
    # wall at x = 10 with a 0.5 m door between y = 4.75 and y = 5.25 (robot diameter 0.4 m)
    door = (wall(10.0, 0.0, 10.0, 4.75), wall(10.0, 5.25, 10.0, 10.0))
    for y0, passes in [(5.0, True), (4.9, True), (4.5, False), (6.0, False)]:
        w = World(scenario(robots=1), box_map(solids=door))
        w.place(1, (8.0, y0), 0.0)
        for _ in range(100):
            w.step(cmds(w, 0.5))
            assert_valid(w)
        assert bool(w.positions[1, 0] > 11.0) is passes, y0
    # aimed 0.14 m off the door's centre: the disc clips the jamb's corner and slides through
    w = World(scenario(robots=1), box_map(solids=door))
    w.place(1, (8.0, 5.14), 0.0)
    for _ in range(100):
        w.step(cmds(w, 0.5))
        assert_valid(w)
    assert w.positions[1, 0] > 11.0


OFFICE_WALLS = (
    # two rooms and a corridor; doors are gaps of 0.9 m and 0.5 m (just over 2 radii)
    wall(6.0, 0.0, 6.0, 3.0),
    wall(6.0, 3.9, 6.0, 10.0),
    wall(12.0, 0.0, 12.0, 6.0),
    wall(12.0, 6.5, 12.0, 10.0),
    wall(6.0, 7.0, 9.0, 7.0, thickness=0.02),
    wall(9.5, 7.0, 12.0, 7.0, thickness=0.02),
)


@pytest.mark.parametrize("pattern", ["straight", "glancing", "random"])
def test_robots_never_pass_walls_or_each_other(pattern: str) -> None:
    obstacle = Solid(shapely.Polygon([(15, 2), (17, 2.5), (16, 4)]), "obstacle", None, 0)
    m = box_map(solids=(*OFFICE_WALLS, obstacle), spawn=shapely.box(1, 1, 5, 9), base=(0.5, 0.5))
    w = World(scenario(robots=16, seed=3), m)
    rng = np.random.default_rng(42)
    for tick in range(2500):
        if pattern == "straight":
            turn = np.zeros(17)
            if tick % 400 == 0:  # occasionally re-aim, then drive straight at full speed
                w.step(
                    {
                        rid: Command(rid, tick, 0.0, float(rng.uniform(-1.5, 1.5)))
                        for rid in w.robot_ids
                    }
                )
                continue
        elif pattern == "glancing":
            turn = np.full(17, 0.08)
        else:
            turn = rng.uniform(-1.5, 1.5, 17)
        w.step({rid: Command(rid, tick, 0.5, float(turn[rid])) for rid in w.robot_ids})
        if tick % 25 == 0:
            assert_valid(w)
    assert_valid(w)
    assert w.distance_travelled[1:].min() > 1.0  # they really moved


def test_dead_robot_is_still_an_obstacle_and_silent() -> None:
    w = World(scenario(robots=3, odometry_noise=0.0), box_map(base=(1.0, 9.0)))
    w.place(1, (4.0, 5.0), 0.0)
    w.place(2, (6.0, 5.0), 0.0)
    w.place(3, (4.0, 2.0), 0.0)
    w.kill(2)
    w.kill(2)  # twice is fine
    for _ in range(60):
        w.step(cmds(w, 0.5, 0.0) | {2: Command(2, w.tick, 0.5, 1.0)})
    assert w.positions[2].tolist() == [6.0, 5.0] and not w.alive[2]
    assert w.positions[1, 0] == pytest.approx(6.0 - 2 * R, abs=1e-6)  # stopped by the body
    obs = w.observations()
    assert sorted(obs) == [1, 3]
    assert 2 not in obs[1].rssi and 2 not in obs[3].rssi and 0 in obs[1].rssi
    assert obs[1].proximity[0] == pytest.approx(0.0, abs=0.1)  # the front ray sees the body
    links = w.link_matrix()
    assert not links[2].any() and not links[:, 2].any() and links[1, 3]
    with pytest.raises(ValueError):
        w.kill(0)


def test_base_is_an_obstacle() -> None:
    w = World(scenario(robots=1), box_map(base=(5.0, 5.0), spawn=shapely.box(1, 1, 3, 3)))
    w.place(1, (3.0, 5.0), 0.0)
    for _ in range(60):
        w.step(cmds(w, 0.5))
    assert w.positions[1, 0] == pytest.approx(5.0 - 2 * R, abs=1e-6)


def test_place_refuses_overlaps() -> None:
    w = World(scenario(robots=2), box_map(solids=(wall(10.0, 0.0, 10.0, 10.0),)))
    w.place(1, (4.0, 4.0))
    for bad in [(4.1, 4.0), (10.0, 5.0), (9.85, 5.0), (-1.0, 5.0), (1.1, 1.1)]:
        with pytest.raises(ValueError, match="cannot place robot 2"):
            w.place(2, bad)


# ------------------------------------------------------------------------------- sensors


def test_odometry_matches_true_motion() -> None:
    exact = World(scenario(robots=1, odometry_noise=0.0), open_map())
    exact.place(1, (3.0, 3.0), 0.7)
    v, om, dt = 0.4, 1.0, 0.1
    exact.step({1: Command(1, 0, v, om)})
    dx, dy, dth = exact.observations()[1].odometry
    assert dx == pytest.approx(v / om * math.sin(om * dt), abs=1e-12)
    assert dy == pytest.approx(v / om * (1 - math.cos(om * dt)), abs=1e-12)
    assert dth == pytest.approx(om * dt)
    assert exact.theta[1] == pytest.approx(0.7 + om * dt)
    assert exact.distance_travelled[1] == pytest.approx(math.hypot(dx, dy))

    noisy = World(scenario(robots=1, odometry_noise=0.05), open_map())
    noisy.place(1, (3.0, 3.0), 0.7)
    errs = []
    for _ in range(400):
        noisy.step({1: Command(1, noisy.tick, v, om)})
        o = noisy.observations()[1].odometry
        errs.append((o[0] - dx, o[1] - dy, o[2] - dth))
    e = np.array(errs)
    step = math.hypot(dx, dy)
    assert np.abs(e.mean(axis=0)).max() < 0.01 * step
    assert e[:, 0].std() == pytest.approx(0.05 * step, rel=0.2)
    assert e[:, 2].std() == pytest.approx(0.05 * dth, rel=0.2)


def test_proximity_sees_a_wall_at_the_right_distance() -> None:
    m = box_map(solids=(Solid(shapely.box(10.0, 0.0, 10.2, 10.0), "wall", None, 0),))
    w = World(scenario(robots=1, proximity_noise_m=0.0, proximity_rays=8), m)
    w.place(1, (9.0, 5.0), 0.0)  # centre 1 m from the wall's face, facing it
    prox = w.observations()[1].proximity
    assert len(prox) == 8
    assert prox[0] == pytest.approx(1.0 - R)  # readings are from the hull
    assert prox[1] == pytest.approx(math.sqrt(2) - R)  # 45 degrees
    assert prox[4] == 2.0  # behind: nothing within range reads exactly the max
    w.place(1, (9.0, 5.0), math.pi / 2)  # turn left: the wall is now on ray 6 (-90 degrees)
    prox = w.observations()[1].proximity
    assert prox[6] == pytest.approx(1.0 - R) and prox[0] == 2.0

    noisy = World(scenario(robots=1, proximity_noise_m=0.02, proximity_rays=8), m)
    noisy.place(1, (9.0, 5.0), 0.0)
    front = []
    for _ in range(200):
        o = noisy.observations()[1]
        front.append(o.proximity[0])
        assert o.proximity[4] == 2.0 and min(o.proximity) >= 0.0 and max(o.proximity) <= 2.0
        noisy.step({})
    assert np.mean(front) == pytest.approx(0.8, abs=0.005)
    assert np.std(front) == pytest.approx(0.02, rel=0.25)


def test_proximity_sees_other_robots() -> None:
    w = World(scenario(robots=2, proximity_noise_m=0.0, proximity_rays=4), open_map())
    w.place(1, (3.0, 0.0), 0.0)
    w.place(2, (4.0, 0.0), 0.0)
    obs = w.observations()
    assert obs[1].proximity[0] == pytest.approx(1.0 - 2 * R)
    assert obs[2].proximity[2] == pytest.approx(1.0 - 2 * R)


# ------------------------------------------------------------------------------- radio


def _pair_world(solids: tuple[Solid, ...], oracle: bool = False, gap: float = 10.0) -> World:
    m = box_map(solids=solids, size=(40.0, 10.0), base=(39.0, 9.0))
    w = World(scenario(robots=2), m, oracle=oracle)
    w.place(1, (5.0, 5.0), 0.0)
    w.place(2, (5.0 + gap, 5.0), math.pi / 2)
    return w


def test_rssi_is_free_space_without_walls() -> None:
    obs = _pair_world(()).observations()
    assert obs[1].rssi[2] == pytest.approx(-40.0 - 20.0)  # 10 m, exponent 2
    assert obs[2].rssi[1] == obs[1].rssi[2]  # sigma 0: symmetric


def test_rssi_drops_by_the_wall_attenuation() -> None:
    def rssi(*solids: Solid) -> float:
        return _pair_world(solids, gap=5.0).observations()[1].rssi[2]

    free = rssi()
    assert free == pytest.approx(-40.0 - 20.0 * math.log10(5.0))
    assert free - rssi(wall(7.5, 0.0, 7.5, 10.0)) == pytest.approx(4.0)  # the scenario default
    assert free - rssi(wall(7.5, 0.0, 7.5, 10.0, attenuation_db=7.5)) == pytest.approx(7.5)
    thick = Solid(shapely.box(6.5, 0.0, 8.5, 10.0), "wall", None, 0)
    assert free - rssi(thick) == pytest.approx(4.0)  # one crossing however thick
    assert free - rssi(wall(6.5, 0.0, 6.5, 10.0), wall(8.5, 0.0, 8.5, 10.0)) == pytest.approx(8.0)
    crate = Solid(shapely.box(7.0, 4.0, 8.0, 6.0), "obstacle", None, 0)  # None: transparent
    assert rssi(crate) == pytest.approx(free)
    lead = Solid(shapely.box(7.0, 4.0, 8.0, 6.0), "obstacle", 3.0, 0)
    assert free - rssi(lead) == pytest.approx(3.0)
    # a wall strong enough pushes the pair below sensitivity: neither hears the other
    w = _pair_world((wall(7.5, 0.0, 7.5, 10.0, attenuation_db=20.0),), gap=5.0)
    obs = w.observations()
    assert 2 not in obs[1].rssi and 1 not in obs[2].rssi and not w.link_matrix()[1, 2]


def test_rssi_beyond_range_is_absent() -> None:
    w = World(scenario(robots=2), box_map(size=(40.0, 10.0), base=(39.0, 9.0)))
    w.place(1, (5.0, 5.0))
    w.place(2, (24.9, 5.0))  # 19.9 m: heard
    assert 2 in w.observations()[1].rssi and w.link_matrix()[1, 2]
    w.place(2, (25.1, 5.0))  # 20.1 m: beyond the 20 m range
    obs = w.observations()
    assert 2 not in obs[1].rssi and 1 not in obs[2].rssi and not w.link_matrix()[1, 2]
    assert 0 not in obs[1].rssi  # the base is 34 m away
    assert 0 in obs[2].rssi


def test_rssi_noise_is_per_reading_and_thresholded() -> None:
    sc = Scenario(robots=2, radio=RadioConfig(range_m=20.0, shadowing_sigma_db=4.0))
    w = World(sc, box_map(size=(40.0, 10.0), base=(39.0, 9.0)))
    w.place(1, (5.0, 5.0))
    w.place(2, (24.0, 5.0))  # 19 m: mean 0.45 dB above sensitivity
    sens = sc.radio.sensitivity_dbm
    heard, diff = 0, []
    for _ in range(400):
        obs = w.observations()
        a, b = obs[1].rssi.get(2), obs[2].rssi.get(1)
        heard += a is not None
        assert a is None or a >= sens
        if a is not None and b is not None:
            diff.append(a - b)
        assert w.link_matrix()[1, 2]  # the mean channel decides links
        w.step({})
    assert 150 < heard < 350  # about half the readings fall below sensitivity
    assert np.std(diff) > 1.0  # the two directions are drawn independently


def test_bearing_truth_in_oracle_mode() -> None:
    m = box_map(size=(40.0, 10.0), base=(5.0, 9.0))
    w = World(scenario(robots=2), m, oracle=True)
    w.place(1, (5.0, 5.0), 0.0)
    w.place(2, (15.0, 5.0), math.pi / 2)
    obs = w.observations()
    assert obs[1].bearing_truth == {0: pytest.approx(math.pi / 2), 2: pytest.approx(0.0)}
    # robot 2 faces +y; robot 1 is towards -x in the world, so at +90 degrees in its frame
    b2 = obs[2].bearing_truth
    assert b2 is not None and set(b2) == set(obs[2].rssi) == {0, 1}
    assert b2[1] == pytest.approx(math.pi / 2)
    assert b2[0] == pytest.approx(math.atan2(4.0, -10.0) - math.pi / 2)
    w.place(2, (15.0, 5.0), 0.0)  # facing away from robot 1: bearing +pi, never -pi
    b2 = w.observations()[2].bearing_truth
    assert b2 is not None and b2[1] == math.pi
