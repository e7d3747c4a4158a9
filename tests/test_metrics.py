"""Metrics: coverage areas against closed forms, graph properties, deployment time, summary."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
import shapely

from common.scenario import RadioConfig, Scenario
from worldserver import metrics
from worldserver.maps import MapModel
from worldserver.world import World


def lens_area(r: float, d: float) -> float:
    """Area of the intersection of two discs of radius r whose centres are d apart."""
    return 2 * r * r * math.acos(d / (2 * r)) - d / 2 * math.sqrt(4 * r * r - d * d)


def test_single_disc_is_exact() -> None:
    assert metrics.coverage_m2(np.array([[0.0, 0.0]]), 100.0, None) == pytest.approx(
        math.pi * 100.0**2, rel=1e-9
    )


def test_two_overlapping_discs() -> None:
    r, d = 10.0, 12.0
    expect = 2 * math.pi * r * r - lens_area(r, d)
    got = metrics.coverage_m2(np.array([[0.0, 0.0], [d, 0.0]]), r, None)
    assert got == pytest.approx(expect, rel=1e-3)


def test_disc_clipped_by_a_square() -> None:
    # a disc of radius 10 centred on a square's corner: a quarter is inside
    square = shapely.box(0, 0, 50, 50)
    assert metrics.coverage_m2(np.array([[0.0, 0.0]]), 10.0, square) == pytest.approx(
        math.pi * 100 / 4, rel=1e-3
    )
    # centred 4 m from one side: disc minus the circular segment beyond the side
    seg = 100 * math.acos(0.4) - 4 * math.sqrt(100 - 16)
    got = metrics.coverage_m2(np.array([[4.0, 25.0]]), 10.0, square)
    assert got == pytest.approx(math.pi * 100 - seg, rel=1e-3)
    assert metrics.coverage_m2(np.zeros((0, 2)), 10.0, square) == 0.0


def _graph(n: int, edges: list[tuple[int, int]], alive: list[int] | None = None) -> nx.Graph:
    link = np.zeros((n, n), dtype=bool)
    for a, b in edges:
        link[a, b] = link[b, a] = True
    live = np.ones(n, dtype=bool) if alive is None else np.isin(np.arange(n), alive)
    return metrics.link_graph(link, live)


def test_chain_has_articulation_points() -> None:
    g = _graph(4, [(0, 1), (1, 2), (2, 3)])
    assert set(nx.articulation_points(g)) == {1, 2}
    assert not metrics.biconnected(g)
    assert metrics.connected_to_base(g) == {0, 1, 2, 3}
    assert metrics.connected_to_base_fraction(g, [1, 2, 3]) == 1.0
    assert metrics.degrees(g, [1, 2, 3]) == (1, pytest.approx(5 / 3))


def test_triangle_is_biconnected() -> None:
    g = _graph(3, [(0, 1), (1, 2), (0, 2)])
    assert metrics.biconnected(g)
    assert metrics.degrees(g, [1, 2]) == (2, 2.0)


def test_dead_nodes_and_islands() -> None:
    # 0-1-2 and 3-4; node 2 dead: only 1 reaches the base
    g = _graph(5, [(0, 1), (1, 2), (3, 4)], alive=[0, 1, 3, 4])
    assert sorted(g.nodes) == [0, 1, 3, 4] and not g.has_edge(1, 2)
    assert metrics.connected_to_base(g) == {0, 1}
    assert metrics.connected_to_base_fraction(g, [1, 3, 4]) == pytest.approx(1 / 3)
    assert metrics.connected_to_base_fraction(g, []) == 0.0
    assert metrics.degrees(g, []) == (0, 0.0)
    assert not metrics.biconnected(g)
    assert metrics.biconnected(_graph(2, [(0, 1)]))  # networkx: K2 counts
    assert not metrics.biconnected(_graph(1, []))


def test_coverage_discs_are_shapelys_point_buffers_bit_for_bit() -> None:
    """coverage_geometry draws each disc as one ring moved to its centre: the buffer's bits."""
    rng = np.random.default_rng(4)
    for range_m in (0.5, 12.9, 20.0, 100.0):
        r = metrics._area_true_radius(range_m)
        for scale in (1.0, 500.0, 1e5):
            pts = rng.uniform(-scale, scale, (500, 2))
            buffered = shapely.buffer(shapely.points(pts), r, quad_segs=metrics.QUAD_SEGS)
            moved = metrics._disc_at_origin(range_m)[None, :, :] + pts[:, None, :]
            assert np.array_equal(shapely.get_coordinates(buffered).reshape(moved.shape), moved)
    pts = rng.uniform(0.0, 60.0, (21, 2))
    old = shapely.union_all(
        shapely.buffer(shapely.points(pts), metrics._area_true_radius(20.0), quad_segs=32)
    )
    assert shapely.equals_exact(metrics.coverage_geometry(pts, 20.0, None), old, tolerance=0.0)
    assert metrics.coverage_m2(pts, 20.0, None) == old.area


def test_connected_fraction_is_the_graphs_on_random_link_matrices() -> None:
    """The episode's per-second search gives what the networkx graph gives, node for node."""
    rng = np.random.default_rng(8)
    for _ in range(400):
        n = int(rng.integers(1, 40))
        link = rng.random((n, n)) < rng.uniform(0.0, 0.3)
        alive = rng.random(n) < rng.uniform(0.3, 1.0)
        routers = [int(i) for i in np.flatnonzero(alive) if i != 0]
        expected = metrics.connected_to_base_fraction(metrics.link_graph(link, alive), routers)
        assert metrics.connected_fraction(link, alive) == expected


def test_connected_fraction_follows_a_long_chain_and_stops_at_a_dead_router() -> None:
    """One search level per hop: a 300-node chain is reached to its end, or up to a dead link."""
    n = 300
    link = np.zeros((n, n), dtype=bool)
    hops = np.arange(n - 1)
    link[hops, hops + 1] = link[hops + 1, hops] = True
    alive = np.ones(n, dtype=bool)
    assert metrics.connected_fraction(link, alive) == 1.0
    alive[200] = False  # 1..199 reach the base, 201..299 do not
    assert metrics.connected_fraction(link, alive) == 199 / 298
    alive[0] = False  # no base: nobody is connected
    assert metrics.connected_fraction(link, alive) == 0.0


def test_deploy_time() -> None:
    t = [0, 10, 20, 30, 40, 50]
    c = [100, 300, 900, 960, 1010, 1000]
    assert metrics.deploy_time_s(t, c) == 30  # 95 % of the final 1000: 960 at t = 30
    assert metrics.deploy_time_s(t, c, fraction=0.9) == 20  # 900 reaches 90 %
    assert metrics.deploy_time_s(t, c, fraction=1.01) == 40  # overshoot counts (1010 >= 1010)
    assert metrics.deploy_time_s(t[:3], [5, 5, 5], 0.95) == 0
    with pytest.raises(ValueError):
        metrics.deploy_time_s([], [])


def test_summary_of_a_world() -> None:
    boundary = shapely.box(-50, -50, 50, 50)
    m = MapModel("sq", boundary, (), (0.0, 0.0), shapely.box(-5, -5, 5, 5))
    sc = Scenario(robots=3, radio=RadioConfig(range_m=20.0, shadowing_sigma_db=0.0))
    w = World(sc, m)
    w.place(1, (15.0, 0.0))
    w.place(2, (30.0, 0.0))
    w.place(3, (-40.0, -40.0))  # out of everyone's range
    s = metrics.summary(w, boundary)
    assert s["connected_to_base_fraction"] == pytest.approx(2 / 3)
    assert s["min_degree"] == 0 and s["mean_degree"] == pytest.approx((2 + 1 + 0) / 3)
    assert not s["biconnected"]
    chain = metrics.coverage_m2(w.positions[:3], 20.0, boundary)
    assert s["connected_coverage_m2"] == pytest.approx(chain)
    assert s["coverage_m2"] == pytest.approx(metrics.coverage_m2(w.positions, 20.0, boundary))
    assert s["coverage_fraction"] == pytest.approx(s["coverage_m2"] / 10_000)
    assert metrics.summary(w, None, 5.0)["coverage_fraction"] is None


def _links(n: int, edges: list[tuple[int, int]]) -> np.ndarray:
    link = np.zeros((n, n), dtype=bool)
    for i, j in edges:
        link[i, j] = link[j, i] = True
    return link


def test_articulation_routers_on_hand_made_graphs() -> None:
    alive = np.ones(6, dtype=bool)
    # 0-1-2-3 chain with 4 hanging off 2 and 5 alone: 1 and 2 cut others off; 3, 4, 5 do not
    g = metrics.link_graph(_links(6, [(0, 1), (1, 2), (2, 3), (2, 4)]), alive)
    assert metrics.articulation_routers(g) == [1, 2]
    # a ring through the base: nobody's loss cuts anyone off
    ring = metrics.link_graph(_links(6, [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0)]), alive)
    assert metrics.articulation_routers(ring) == []
    # the base itself is never listed, though it joins two branches
    star = metrics.link_graph(_links(3, [(0, 1), (0, 2)]), np.ones(3, dtype=bool))
    assert metrics.articulation_routers(star) == []
    # a dead router is no articulation point; its death made 3 an island
    dead = alive.copy()
    dead[2] = False
    assert (
        metrics.articulation_routers(metrics.link_graph(_links(6, [(0, 1), (1, 2), (2, 3)]), dead))
        == []
    )


def test_connected_time_weights_each_sample_until_the_next() -> None:
    t = [0.0, 1.0, 2.0, 4.0, 5.0]
    frac = [1.0, 0.5, 1.0, 0.75, 0.75]
    alive = [4, 4, 4, 4, 4]
    share, cut = metrics.connected_time(t, frac, alive)
    assert share == pytest.approx(3.0 / 5.0)  # 0-1 and 2-4 connected, 1-2 and 4-5 not
    assert cut == pytest.approx(2 * 1.0 + 1 * 1.0)  # two routers for 1 s, one for 1 s
    assert metrics.connected_time([0.0], [1.0], [3]) == (1.0, 0.0)
    with pytest.raises(ValueError):
        metrics.connected_time([0.0, 1.0], [1.0], [3, 3])


def test_connectivity_keys_of_a_run() -> None:
    """A short office run: the keys agree with the coverage series and with brute force."""
    from relayswarm.inproc import build_episode, run_inproc
    from worldserver.episode import FailSpec
    from worldserver.maps import load_map

    sc = Scenario.model_validate({"map": "office", "robots": 8, "max_time_s": 150.0, "dt_s": 0.2})
    ep = build_episode(sc, load_map("office"), [FailSpec(3, 60.0)])
    run_inproc(ep)
    result = ep.result()
    series = np.array(result["coverage_series"])
    full = series[:-1, 2] >= 1.0 - 1e-9
    dt = np.diff(series[:, 0])
    assert result["connected_time_fraction"] == pytest.approx(dt[full].sum() / dt.sum(), abs=1e-4)
    assert (result["disconnected_router_seconds"] == 0) == (result["connected_time_fraction"] == 1)
    graph = metrics.link_graph(ep.world.link_matrix(), ep.world.alive)
    reach = metrics.connected_to_base(graph)
    brute = []
    for r in sorted(n for n in graph if n != 0):
        without = graph.copy()
        without.remove_node(r)
        if len(metrics.connected_to_base(without)) < len(reach - {r}):
            brute.append(r)
    assert result["articulation_routers"] == brute
    assert 3 not in result["articulation_routers"]  # dead


def test_most_central_router_cuts_the_most_off() -> None:
    alive = np.ones(7, dtype=bool)
    # 0-1-2-3-4 chain, 5 and 6 hang off 3: losing 2 cuts off 3, 4, 5, 6; losing 3 only 4, 5, 6
    chain = metrics.link_graph(_links(7, [(0, 1), (1, 2), (2, 3), (3, 4), (3, 5), (3, 6)]), alive)
    assert metrics.most_central_router(chain) == 1  # 1 cuts off everyone else
    ring = _links(7, [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 0)])
    # a ring through the base: nobody cuts anyone off, betweenness is the same: the lower id
    assert metrics.most_central_router(metrics.link_graph(ring, alive)) == 1
    ring[2, 5] = ring[5, 2] = True  # a chord through 2 and 5: they carry the most paths
    assert metrics.most_central_router(metrics.link_graph(ring, alive)) == 2
    assert metrics.most_central_router(metrics.link_graph(_links(1, []), alive[:1])) is None


def test_fail_central_parses() -> None:
    from worldserver.episode import CENTRAL, FailSpec, parse_fail

    assert parse_fail("central@300", 20) == FailSpec(CENTRAL, 300.0)
    with pytest.raises(ValueError, match="central@SECONDS"):
        parse_fail("middle@300", 20)
