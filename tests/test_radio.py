"""The channel: path-loss numbers worked by hand, wall crossings, prefilter, cache, shadowing."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from common.scenario import RadioConfig
from worldserver.maps import Solid
from worldserver.radio import SHADOWING_CLIP_SIGMAS, Channel, solid_attenuations


def wall_x(x: float, thickness: float = 0.15, attenuation_db: float | None = None) -> Solid:
    return Solid(
        shapely.box(x - thickness / 2, -50, x + thickness / 2, 50), "wall", attenuation_db, 0
    )


def test_path_loss_by_hand() -> None:
    ch = Channel(RadioConfig(p0_dbm=-40.0, path_loss_exponent=2.0), [])
    # -40 - 20 log10(d): 1 m -> -40, 10 m -> -60, 100 m -> -80, 20 m -> -66.0206
    got = ch.path_loss_dbm(np.array([1.0, 10.0, 100.0, 20.0]))
    assert got.tolist() == pytest.approx([-40.0, -60.0, -80.0, -66.020599913])
    # below 0.1 m the distance is clamped: -40 - 20 log10(0.1) = -20
    assert ch.path_loss_dbm(np.array([0.0, 0.05, 0.1])).tolist() == pytest.approx([-20.0] * 3)
    ch3 = Channel(RadioConfig(p0_dbm=-30.0, path_loss_exponent=3.0), [])
    assert float(ch3.path_loss_dbm(10.0)) == pytest.approx(-60.0)  # -30 - 30 * 1
    assert float(ch3.path_loss_dbm(2.0)) == pytest.approx(-30.0 - 30.0 * math.log10(2.0))


def test_sensitivity_is_free_space_rssi_at_range() -> None:
    ch = Channel(RadioConfig(range_m=100.0, p0_dbm=-40.0, path_loss_exponent=3.0), [])
    assert ch.sensitivity_dbm == pytest.approx(-80.0)  # exponent 2 by definition (DESIGN 7)


def test_prefilter_distance_by_hand() -> None:
    # sigma 2 dB clipped at 3 sigma = 6 dB of headroom: 100 m * 10^(6/20) = 199.53 m
    ch = Channel(RadioConfig(range_m=100.0, shadowing_sigma_db=2.0), [])
    assert ch.max_distance_m == pytest.approx(100.0 * 10 ** (6 / 20), rel=2e-3)
    # exponent 3, no shadowing: -40 - 30 log10(d) = -80 at d = 10^(4/3) = 21.54 m
    ch3 = Channel(RadioConfig(range_m=100.0, shadowing_sigma_db=0.0, path_loss_exponent=3.0), [])
    assert ch3.max_distance_m == pytest.approx(10 ** (4 / 3), rel=2e-3)


def test_wall_losses() -> None:
    radio = RadioConfig(wall_attenuation_db=4.0)
    solids = [
        wall_x(5.0),
        wall_x(10.0, thickness=3.0),  # thick: still one crossing
        wall_x(15.0, attenuation_db=6.5),
        Solid(shapely.box(19, -1, 21, 1), "obstacle", None, 0),  # transparent by default
        Solid(shapely.box(24, -1, 26, 1), "obstacle", 2.0, 0),
    ]
    assert solid_attenuations(solids, 4.0).tolist() == [4.0, 4.0, 6.5, 0.0, 2.0]
    ch = Channel(radio, solids)
    a = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 10.0], [6.0, 0.0]])
    b = np.array([[4.0, 0.0], [7.0, 0.0], [12.0, 0.0], [30.0, 0.0], [30.0, 10.0], [9.0, 0.0]])
    assert ch.wall_loss_db(a, b).tolist() == pytest.approx([0.0, 4.0, 8.0, 16.5, 14.5, 4.0])
    # mean = free space minus walls: 12 m across two walls
    assert float(ch.mean_dbm(a[2], b[2])[0]) == pytest.approx(-40 - 20 * math.log10(12) - 8)


def test_links_prefilter_and_cache() -> None:
    radio = RadioConfig(range_m=20.0, shadowing_sigma_db=2.0)
    solids = [wall_x(10.0)]
    ch = Channel(radio, solids)
    pos = np.array([[0.0, 0.0], [5.0, 0.0], [15.0, 0.0], [60.0, 0.0], [16.0, 3.0]])
    active = np.array([True, True, True, True, False])
    links = ch.links(pos, active)
    assert list(zip(links.i.tolist(), links.j.tolist(), strict=True)) == [(0, 1), (0, 2), (1, 2)]
    expect = [-40 - 20 * math.log10(5), -40 - 20 * math.log10(15) - 4, -60.0 - 4]
    assert links.mean_dbm.tolist() == pytest.approx(expect)
    # move node 1 across the wall: its pairs are recomputed, the others come from the cache
    pos2 = pos.copy()
    pos2[1] = (12.0, 0.0)
    again = ch.links(pos2, active)
    fresh = Channel(radio, solids).links(pos2, active)
    assert again.mean_dbm.tolist() == pytest.approx(fresh.mean_dbm.tolist())
    assert again.mean_dbm[0] == pytest.approx(-40 - 20 * math.log10(12) - 4)
    assert again.mean_dbm[2] == pytest.approx(-40 - 20 * math.log10(3))
    m = ch.link_matrix(again, 5)
    assert (m == m.T).all() and not m.diagonal().any()
    assert m[0, 1] and m[1, 2] and not m[0, 3] and not m[4].any()


def test_links_tree_path_matches_dense_path() -> None:
    rng = np.random.default_rng(5)
    pos = rng.uniform(0, 200, (300, 2))
    active = rng.random(300) < 0.9
    ch = Channel(RadioConfig(range_m=20.0, shadowing_sigma_db=3.0), [wall_x(100.0)])
    big = ch.links(pos, active)  # 270 nodes: KD-tree
    keys = set(zip(big.i.tolist(), big.j.tolist(), strict=True))
    nodes = np.flatnonzero(active)
    d = np.hypot(*(pos[nodes][:, None] - pos[nodes][None]).transpose(2, 0, 1))
    ii, jj = np.nonzero(np.triu(d <= ch.max_distance_m, 1))
    assert keys == set(zip(nodes[ii].tolist(), nodes[jj].tolist(), strict=True))
    assert (big.i < big.j).all() and (np.diff(big.i * 300 + big.j) > 0).all()


def test_shadowing_is_clipped_gaussian() -> None:
    ch = Channel(RadioConfig(shadowing_sigma_db=4.0), [])
    x = ch.shadowing(100_000, np.random.default_rng(1))
    assert x.shape == (100_000, 2)
    assert np.abs(x).max() <= SHADOWING_CLIP_SIGMAS * 4.0
    assert abs(x.mean()) < 0.05 and x.std() == pytest.approx(4.0 * 0.986, rel=0.02)
    assert (
        not Channel(RadioConfig(shadowing_sigma_db=0.0), [])
        .shadowing(5, np.random.default_rng(1))
        .any()
    )
