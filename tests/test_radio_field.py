"""The building's radio (issue 12): the static field's statistics, the temporal part, the presets.

Statistics are measured over many positions of one seeded field (what a robot swarm samples
in one building), against the model asked for: unit variance, correlation exp(-d / L) when
either end moves by d, about 0 beyond a few L, exactly reciprocal, fixed by the seed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from common import scenario as scen
from common.messages import Command
from common.scenario import RadioConfig, Scenario, ScenarioError
from worldserver.field import STATIC_CLIP_SIGMAS, ShadowField
from worldserver.maps import Solid, load_map
from worldserver.radio import SHADOWING_CLIP_SIGMAS, Channel
from worldserver.world import World

L = 4.0
K = 20_000


def far_pairs(rng: np.random.Generator, k: int = K) -> tuple[np.ndarray, np.ndarray]:
    """k pairs of positions 15-40 m apart over a 100 x 100 m floor."""
    p = rng.uniform(0, 100, (k, 2))
    ang = rng.uniform(0, 2 * np.pi, k)
    dist = rng.uniform(15, 40, k)
    return p, p + np.column_stack([np.cos(ang), np.sin(ang)]) * dist[:, None]


def moved(rng: np.random.Generator, p: np.ndarray, d: float) -> np.ndarray:
    ang = rng.uniform(0, 2 * np.pi, len(p))
    return p + np.column_stack([np.cos(ang), np.sin(ang)]) * d


@pytest.fixture(scope="module")
def field() -> ShadowField:
    return ShadowField(L, [1, 3, 7])


def test_unit_variance_zero_mean_and_near_gaussian(field: ShadowField) -> None:
    rng = np.random.default_rng(0)
    s = field.pairs(*far_pairs(rng))
    assert s.std() == pytest.approx(1.0, abs=0.05)
    assert abs(s.mean()) < 0.06
    # Gaussian tails: about 4.6 % beyond 2 sigma, 0.27 % beyond 3
    assert np.mean(np.abs(s) > 2) == pytest.approx(0.0455, abs=0.012)
    assert np.mean(np.abs(s) > 3) < 0.008


@pytest.mark.parametrize("end", ["first", "second"])
def test_correlation_when_either_end_moves(field: ShadowField, end: str) -> None:
    rng = np.random.default_rng(1)
    p, q = far_pairs(rng)
    s0 = field.pairs(p, q)
    for d, lo, hi in ((1.0, 0.70, 0.85), (2.0, 0.53, 0.68), (4.0, 0.30, 0.44)):
        p2, q2 = (moved(rng, p, d), q) if end == "first" else (p, moved(rng, q, d))
        r = np.corrcoef(s0, field.pairs(p2, q2))[0, 1]
        assert lo < r < hi, (d, r, math.exp(-d / L))
    for d in (12.0, 20.0, 40.0):  # decorrelated beyond a few L
        p2, q2 = (moved(rng, p, d), q) if end == "first" else (p, moved(rng, q, d))
        assert abs(np.corrcoef(s0, field.pairs(p2, q2))[0, 1]) < 0.08, d


def test_correlation_at_one_to_two_metres_and_beyond_ten(field: ShadowField) -> None:
    """The issue's bins: receivers 1-2 m apart correlate about exp(-1.5/4) = 0.69, 10+ m not."""
    rng = np.random.default_rng(2)
    p, q = far_pairs(rng)
    s0 = field.pairs(p, q)
    near = np.corrcoef(s0, field.pairs(p, moved(rng, q, 0.0) + 0))[0, 1]
    assert near == pytest.approx(1.0)  # nothing moved: the same value (a steady mean)
    d12 = rng.uniform(1.0, 2.0, K)
    r12 = np.corrcoef(s0, field.pairs(p, q + (moved(rng, q, 1.0) - q) * d12[:, None]))[0, 1]
    assert r12 == pytest.approx(np.mean(np.exp(-d12 / L)), abs=0.06)
    d10 = rng.uniform(10.0, 30.0, K)
    r10 = np.corrcoef(s0, field.pairs(p, q + (moved(rng, q, 1.0) - q) * d10[:, None]))[0, 1]
    assert abs(r10) < 0.08


def test_both_ends_moving_decorrelate_faster(field: ShadowField) -> None:
    rng = np.random.default_rng(3)
    p, q = far_pairs(rng)
    s0 = field.pairs(p, q)
    r = np.corrcoef(s0, field.pairs(moved(rng, p, 2.0), moved(rng, q, 2.0)))[0, 1]
    assert r == pytest.approx(math.exp(-4.0 / L), abs=0.06)


def test_reciprocal_and_fixed_by_the_seed(field: ShadowField) -> None:
    rng = np.random.default_rng(4)
    p, q = far_pairs(rng, 2000)
    s = field.pairs(p, q)
    assert np.array_equal(s, field.pairs(q, p))
    assert np.array_equal(s, ShadowField(L, [1, 3, 7]).pairs(p, q))
    other = ShadowField(L, [2, 3, 7]).pairs(p, q)
    assert abs(np.corrcoef(s, other)[0, 1]) < 0.1
    # the three ways of evaluating it agree: pairs, cross and the nodes' cached features
    cross = field.cross(p[:7], q[:50])
    ref = field.pairs(np.repeat(p[:7], 50, axis=0), np.tile(q[:50], (7, 1))).reshape(7, 50)
    assert np.allclose(cross, ref, atol=1e-5)
    nodes = np.vstack([p[:10], q[:10]])
    i, j = np.triu_indices(20, 1)
    assert np.allclose(field.node_pairs(nodes, i, j), field.pairs(nodes[i], nodes[j]), atol=1e-5)


def test_node_pairs_in_blocks_are_the_whole_einsum_bit_for_bit() -> None:
    """node_pairs sums each pair's row on its own (blocks of 48, for speed): the same bits as
    one einsum over all pairs at once, which is what the world computed before the blocks."""
    rng = np.random.default_rng(12)
    field = ShadowField(4.0, [5, 3])
    for n in (2, 21, 101, 400):
        nodes = rng.uniform(-150.0, 150.0, (n, 2))
        m = int(rng.integers(1, 3000))
        i, j = rng.integers(0, n, m), rng.integers(0, n, m)
        f1, f2 = field.features(nodes)
        whole = np.einsum("km,km->k", f1[i], f2[j]) + np.einsum("km,km->k", f1[j], f2[i])
        want = whole / field.norm(np.hypot(*(nodes[i] - nodes[j]).T))
        got = field.node_pairs(nodes, i, j, (f1, f2))
        assert got.dtype == want.dtype and np.array_equal(got, want)


def measured(**over: object) -> RadioConfig:
    sc = scen.with_radio(scen.load("office"), "measured-office")
    return sc.radio.model_copy(update=over)


def test_channel_static_part_is_clipped_and_the_prefilter_exact() -> None:
    radio = measured()
    ch = Channel(radio, [], field_seed=[5])
    rng = np.random.default_rng(5)
    p, q = far_pairs(rng)
    static = ch.static_db(p, q)
    assert np.abs(static).max() <= STATIC_CLIP_SIGMAS * radio.static_sigma_db + 1e-9
    assert static.std() == pytest.approx(radio.static_sigma_db, rel=0.06)
    # nothing beyond max_distance_m can be heard, whatever the field and the temporal part
    a = rng.uniform(-500, 500, (5000, 2))
    b = moved(rng, a, ch.max_distance_m * 1.0001)
    best = ch.mean_dbm(a, b) + SHADOWING_CLIP_SIGMAS * radio.shadowing_sigma_db
    assert (best < ch.sensitivity_dbm).all()
    headroom = (
        radio.p0_dbm
        + STATIC_CLIP_SIGMAS * radio.static_sigma_db
        + SHADOWING_CLIP_SIGMAS * radio.shadowing_sigma_db
        - radio.sensitivity_dbm
    )
    assert ch.max_distance_m == pytest.approx(10 ** (headroom / 34.5), rel=2e-3)


def _two_robot_world(radio: RadioConfig, seed: int = 1) -> World:
    sc = Scenario(robots=2, seed=seed, radio=radio, controller={"p0_dbm": radio.p0_dbm})
    world = World(sc, load_map("open"))
    world.place(1, (10.0, 0.0))
    world.place(2, (-6.0, 8.0))
    return world


def test_a_still_robot_reads_a_steady_mean_and_the_temporal_part_on_top() -> None:
    """Standing still: readings scatter by the temporal sigma around one fixed value."""
    radio = measured(receiver_sensitivity_dbm=-120.0)
    world = _two_robot_world(radio)
    links = world.channel.links(world.positions, world.alive)
    k = int(np.flatnonzero((links.i == 1) & (links.j == 2))[0])
    mean = float(links.mean_dbm[k])
    free = float(world.channel.path_loss_dbm(np.hypot(16.0, 8.0)))
    assert mean != pytest.approx(free, abs=1e-6)  # the field is on
    readings = []
    for _ in range(400):
        obs = world.observations()
        readings.append((obs[1].rssi[2], obs[2].rssi[1]))
        world.step({})  # no command: nobody moves
    r = np.array(readings)
    assert r.mean() == pytest.approx(mean, abs=0.15)
    assert r.std() == pytest.approx(radio.shadowing_sigma_db, rel=0.1)
    assert abs(r[:, 0].mean() - r[:, 1].mean()) < 0.25  # reciprocal in the mean
    # the same building (seed and map) again: the same mean, another seed: another one
    again = _two_robot_world(radio).channel.links(world.positions, world.alive).mean_dbm[k]
    assert again == mean
    other = _two_robot_world(radio, seed=2).channel.links(world.positions, world.alive)
    assert other.mean_dbm[k] != mean


def test_moving_robots_see_the_field_change_and_the_cache_stays_exact() -> None:
    """Cached per settled pair, recomputed per moved node: always equal to a fresh channel."""
    sc = scen.with_radio(scen.load("office"), "measured-office").with_overrides(robots=8)
    world = World(sc, load_map("office"))
    rng = np.random.default_rng(0)
    for tick in range(30):
        cmds = {
            rid: Command(rid, world.tick, 0.5 if (rid + tick) % 3 else 0.0, float(rng.normal()))
            for rid in world.robot_ids
        }
        world.observations()
        world.step(cmds)
        links = world.channel.links(world.positions, world.alive)
        fresh = Channel(sc.radio, list(world.map.solids), world.channel_field_seed)
        ref = fresh.links(world.positions, world.alive)
        assert np.array_equal(links.i, ref.i) and np.array_equal(links.j, ref.j)
        assert np.allclose(links.mean_dbm, ref.mean_dbm, atol=1e-9)


def test_kind_is_todays_channel() -> None:
    office = scen.load("office")
    assert scen.with_radio(office, "kind") is office
    assert office.radio.preset == "kind" and office.radio.static_sigma_db == 0.0
    world = World(office, load_map("office"))
    assert world.channel.field is None
    assert office.radio.mean_range_m == office.radio.range_m == 20.0
    assert office.radio.sensitivity_dbm == pytest.approx(-40 - 20 * math.log10(20))


def test_measured_office_preset_is_in_dbm_and_its_range_uses_the_exponent() -> None:
    sc = scen.with_radio(scen.load("office"), "measured-office")
    r = sc.radio
    assert (r.p0_dbm, r.path_loss_exponent, r.static_sigma_db, r.decorrelation_m) == (
        -35.0,
        3.45,
        6.5,
        4.0,
    )
    assert r.wall_attenuation_db == 3.4  # COST 231 light wall
    assert r.sensitivity_dbm == -85.0
    assert r.mean_range_m == pytest.approx(10 ** (50 / 34.5))  # 28.1 m, not the 316 m of n = 2
    assert r.nominal().threshold(r.range_m) == pytest.approx(-85.0, abs=0.01)
    assert sc.controller.thresholds_dbm() == (-75.0, -73.0, -50.0)
    assert sc.controller.p0_dbm == -35.0
    # back to kind: the defaults of today's channel and the thresholds in metres again
    kind = scen.with_radio(sc, "kind")
    assert kind.radio.static_sigma_db == 0.0 and kind.controller.aggregation_dbm is None


def test_presets_in_a_scenario_file_and_their_errors(tmp_path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('base = "office"\n[radio]\npreset = "itu-office"\nstatic_sigma_db = 5.0\n')
    sc = scen.load(str(f))
    assert sc.radio.preset == "itu-office" and sc.radio.path_loss_exponent == 3.0
    assert sc.radio.static_sigma_db == 5.0  # the scenario's own key wins over the preset
    assert sc.controller.aggregation_dbm == -75.0
    assert sc == scen.from_dict(sc.model_dump())  # a dump loads back the same
    f.write_text('[radio]\npreset = "cave"\n')
    with pytest.raises(ScenarioError, match="itu-office, kind, measured-office") as err:
        scen.load(str(f))
    assert "\n" not in str(err.value)
    f.write_text('[radio]\nwall_attenuation_db = "paper"\n')
    with pytest.raises(ScenarioError, match=r"radio\.wall_attenuation_db"):
        scen.load(str(f))
    f.write_text('[radio]\nwall_attenuation_db = "heavy"\n')
    assert scen.load(str(f)).radio.wall_attenuation_db == 6.9
    f.write_text("[controller]\naggregation_dbm = -60.0\ndispersion_dbm = -70.0\n")
    with pytest.raises(ScenarioError, match="dispersion >= aggregation"):
        scen.load(str(f))


def test_signal_coverage_by_hand() -> None:
    """One node, no walls, no field: the covered cells are the disc of the mean range."""
    from worldserver import metrics

    radio = RadioConfig(shadowing_sigma_db=0.0, path_loss_exponent=3.0)  # range 20 ** (2/3)
    sc = Scenario(robots=1, radio=radio)
    m = load_map("office")
    world = World(sc, m)
    world.kill(1)
    sm = metrics.signal_map(world, m.boundary, step_m=0.5)
    r = radio.mean_range_m
    assert r == pytest.approx(20 ** (2 / 3))
    base = shapely.Point(m.base)
    walls_free = shapely.intersection(base.buffer(r, quad_segs=64), m.boundary).area
    # walls cost 4 dB each here, so the heard area is at most the disc and well above a part
    assert 0.3 * walls_free < sm.covered_m2() <= walls_free * 1.02
    empty = Channel(radio, [])
    assert (
        empty.mean_from(np.array([m.base]), np.array([[m.base[0] + r * 0.99, m.base[1]]]))[0, 0]
        >= radio.sensitivity_dbm
    )
    assert sm.fraction() == pytest.approx(sm.covered_m2() / 3000.0, rel=0.01)
    assert sm.fraction(connected=True) == sm.fraction()  # the base is connected to itself


def test_walls_block_the_signal_map() -> None:
    wall = Solid(shapely.box(4.9, -50, 5.1, 50), "wall", 30.0, 0)
    ch = Channel(RadioConfig(shadowing_sigma_db=0.0), [wall])
    vals = ch.mean_from(np.array([[0.0, 0.0]]), np.array([[4.0, 0.0], [6.0, 0.0]]))[0]
    assert vals[0] - vals[1] > 30.0
