"""Bearing estimators: the particle filter against a small kinematic simulation, and the oracle.

The simulation is written here on purpose (no world server): a robot drives and turns near a
static neighbour, its odometry is the exact motion in the previous robot frame plus a little
noise, and the RSSI is the nominal free-space model plus 2 dB of Gaussian shadowing.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.bearing import (
    BearingUnavailable,
    OracleBearings,
    ParticleBearings,
    make_estimator,
    spread_rows,
    systematic_resample_rows,
)
from agent.controller import Controller
from agent.neighbours import NeighbourTable, attended
from common.messages import Observation
from common.radio import NominalRadio
from common.scenario import ControllerConfig

RADIO = NominalRadio(p0_dbm=-40.0)
DT = 0.1


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _drive(
    estimator: ParticleBearings | OracleBearings,
    neighbours: dict[int, tuple[float, float]],
    steps: int,
    seed: int,
    with_truth: bool = False,
    unheard: range = range(0),
    channel: NominalRadio = RADIO,
) -> list[dict[int, float]]:
    """Drive a robot along a wandering path; return the bearing error per step per neighbour.

    During the steps in ``unheard`` no neighbour is heard (nor present): a dropout.
    ``channel``: the log-distance curve the RSSI is drawn from (default: the filter's own).
    """
    rng = np.random.default_rng(seed)
    x, y, th = 0.0, 0.0, 0.0
    errors: list[dict[int, float]] = []
    for k in range(steps):
        v = 0.5
        omega = 0.8 * math.sin(0.02 * k) + 0.3  # keeps turning: a range-only baseline
        dth = omega * DT
        # exact unicycle motion over the tick, expressed in the previous robot frame
        if abs(dth) > 1e-12:
            fx, fy = v / omega * math.sin(dth), v / omega * (1 - math.cos(dth))
        else:
            fx, fy = v * DT, 0.0
        x += fx * math.cos(th) - fy * math.sin(th)
        y += fx * math.sin(th) + fy * math.cos(th)
        th = _wrap(th + dth)
        odom = (fx + rng.normal(0, 0.002), fy + rng.normal(0, 0.002), dth + rng.normal(0, 0.002))
        rssi: dict[int, float] = {}
        truth: dict[int, float] = {}
        for nid, (nx, ny) in neighbours.items():
            d = math.hypot(nx - x, ny - y)
            rssi[nid] = float(channel.rssi(d)) + float(rng.normal(0, 2.0))
            truth[nid] = _wrap(math.atan2(ny - y, nx - x) - th)
        obs = Observation(
            tick=k,
            t=k * DT,
            odometry=odom,
            proximity=(2.0,) * 16,
            proximity_max_m=2.0,
            bumper=False,
            rssi=rssi,
            bearing_truth=truth if with_truth else None,
        )
        if k in unheard:
            obs = Observation(k, k * DT, odom, (2.0,) * 16, 2.0, False, {})
        est = estimator.update(obs, obs.rssi.keys())
        errors.append({nid: abs(_wrap(est[nid] - truth[nid])) for nid in est})
    return errors


def _pf(seed: int = 7, particles: int = 128, memory_ticks: int = 0) -> ParticleBearings:
    rng = np.random.default_rng(seed)
    return ParticleBearings(particles, 3.0, RADIO, 0.5 * DT, rng, memory_ticks=memory_ticks)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_pf_bearing_converges_for_a_moving_turning_robot(seed: int) -> None:
    errors = _drive(_pf(seed), {0: (6.0, 3.0)}, steps=300, seed=seed)
    last = [math.degrees(e[0]) for e in errors[-100:]]
    assert float(np.median(last)) < 30.0


def test_pf_tracks_several_neighbours_at_once() -> None:
    neighbours = {0: (6.0, 3.0), 4: (-5.0, 8.0), 9: (2.0, -10.0)}
    errors = _drive(_pf(11), neighbours, steps=300, seed=11)
    for nid in neighbours:
        assert float(np.median([math.degrees(e[nid]) for e in errors[-100:]])) < 30.0


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_pf_memory_resumes_a_neighbour_after_a_dropout(seed: int) -> None:
    """A converged filter, unheard for 8 ticks, is predicted through the gap and still right."""
    gap = range(300, 308)
    remembered = _drive(_pf(seed, memory_ticks=20), {0: (6.0, 3.0)}, 320, seed, unheard=gap)
    assert all(not remembered[k] for k in gap)  # no bearing while it is not present
    after = [math.degrees(e[0]) for e in remembered[308:313]]
    assert max(after) < 30.0, after
    forgot = _drive(_pf(seed), {0: (6.0, 3.0)}, 320, seed, unheard=gap)
    assert float(np.median([math.degrees(e[0]) for e in forgot[308:313]])) > max(after)


def test_pf_memory_drops_a_filter_after_its_ticks() -> None:
    pf = _pf(memory_ticks=3)
    heard = Observation(0, 0.0, (0.0, 0.0, 0.0), (), 2.0, False, {1: -55.0, 2: -60.0})
    pf.update(heard, heard.rssi.keys())
    cloud = pf.positions[0].copy()
    for tick in (1, 2, 3):
        out = pf.update(
            Observation(tick, 0.1 * tick, (0.0, 0.0, 0.0), (), 2.0, False, {2: -60.0}), [2]
        )
        assert pf.ids == [1, 2] and list(out) == [2]
    assert np.abs(pf.positions[0] - cloud).max() < 3 * 0.5 * DT  # predicted, not re-drawn
    pf.update(Observation(4, 0.4, (0.0, 0.0, 0.0), (), 2.0, False, {2: -60.0}), [2])
    assert pf.ids == [2]


BUILDING = NominalRadio(p0_dbm=-40.0, exponent=3.45)  # measured-office's fitted exponent


def test_pf_assuming_the_buildings_exponent_tracks_better_than_free_space() -> None:
    """In a channel of exponent 3.45 a filter that assumes 2 puts a neighbour at 7 m some 20 m
    away, where the robot's motion barely turns it; with `pf_path_loss_exponent` = 3.45 the
    six drives converge (median error 2-10 degrees over the last 100 steps, against 9-43)."""
    neighbours = {0: (6.0, 3.0), 4: (-5.0, 8.0)}
    medians: dict[str, list[float]] = {"matched": [], "free space": []}
    for seed in range(1, 7):
        config = ControllerConfig(p0_dbm=-40.0, pf_path_loss_exponent=BUILDING.exponent)
        matched = make_estimator(config, np.random.default_rng(seed), DT)
        assert isinstance(matched, ParticleBearings) and matched._radio == BUILDING
        for name, pf in (("matched", matched), ("free space", _pf(seed))):
            errors = _drive(pf, neighbours, steps=300, seed=seed, channel=BUILDING)
            last = [math.degrees(e[n]) for e in errors[-100:] for n in e]
            medians[name].append(float(np.median(last)))
    assert max(medians["matched"]) < 15.0, medians
    assert np.mean(medians["free space"]) > 2.0 * np.mean(medians["matched"]), medians


def test_pf_ring_initialisation_at_the_nominal_distance() -> None:
    pf = _pf()
    obs = Observation(0, 0.0, (0.0, 0.0, 0.0), (), 2.0, False, {3: float(RADIO.rssi(8.0))})
    pf.update(obs, [3])
    radius = np.hypot(pf.positions[0, :, 0], pf.positions[0, :, 1])
    assert pf.ids == [3]
    assert 6.0 < float(np.median(radius)) < 10.0
    angles = np.arctan2(pf.positions[0, :, 1], pf.positions[0, :, 0])
    # bearings uniform on the ring: every quadrant populated
    assert len(np.unique(np.floor((angles + np.pi) / (np.pi / 2)))) == 4


def test_pf_drops_vanished_neighbours_and_reinitialises_reappearing_ones() -> None:
    pf = _pf()
    both = {1: -55.0, 2: -60.0}
    pf.update(Observation(0, 0.0, (0.0, 0.0, 0.0), (), 2.0, False, both), both.keys())
    assert pf.ids == [1, 2]
    pf.update(Observation(1, 0.1, (0.0, 0.0, 0.0), (), 2.0, False, {2: -60.0}), [2])
    assert pf.ids == [2]
    assert pf.positions.shape == (1, 128, 2)
    pf.update(Observation(2, 0.2, (0.0, 0.0, 0.0), (), 2.0, False, both), both.keys())
    assert pf.ids == [2, 1]
    radius = np.hypot(pf.positions[1, :, 0], pf.positions[1, :, 1])  # a fresh ring at ~5.6 m
    assert float(np.median(radius)) == pytest.approx(float(RADIO.distance(-55.0)), rel=0.25)


def test_pf_unheard_neighbour_is_only_predicted() -> None:
    pf = _pf()
    pf.update(Observation(0, 0.0, (0.0, 0.0, 0.0), (), 2.0, False, {5: -60.0}), [5])
    before = pf.weights.copy()
    pf.update(Observation(1, 0.1, (0.1, 0.0, 0.0), (), 2.0, False, {}), [5])  # kept, not heard
    np.testing.assert_allclose(pf.weights, before, rtol=1e-12)


def test_pf_prediction_undoes_the_robots_motion() -> None:
    pf = ParticleBearings(64, 3.0, RADIO, 0.0, np.random.default_rng(0))  # no process noise
    pf.update(Observation(0, 0.0, (0.0, 0.0, 0.0), (), 2.0, False, {1: -60.0}), [1])
    pf.positions[:] = (5.0, 0.0)  # neighbour certainly 5 m straight ahead
    # robot drives 1 m forward and turns +90 degrees: the neighbour is now 4 m to its right
    bearing = pf.step((1.0, 0.0, math.pi / 2), np.array([np.nan]))
    np.testing.assert_allclose(pf.positions[0], np.tile([0.0, -4.0], (64, 1)), atol=1e-9)
    assert bearing[0] == pytest.approx(-math.pi / 2)


def test_systematic_resample_rows_matches_filterpy(monkeypatch: pytest.MonkeyPatch) -> None:
    import filterpy.monte_carlo.resampling as fr

    rng = np.random.default_rng(5)
    weights = rng.random((6, 50)) ** 4
    weights /= weights.sum(axis=1, keepdims=True)
    offsets = rng.random(6)
    ours = systematic_resample_rows(weights, offsets)
    for row in range(6):
        monkeypatch.setattr(fr, "random", lambda u=offsets[row]: u)
        np.testing.assert_array_equal(ours[row], fr.systematic_resample(weights[row]))


def test_spread_rows_is_numpys_std_bit_for_bit() -> None:
    """The filter's roughening uses spread_rows for np.std: any difference changes every run."""
    rng = np.random.default_rng(11)
    for _ in range(500):
        m, p = int(rng.integers(1, 40)), int(rng.choice([8, 100, 128, 129, 1000]))
        cloud = rng.normal(rng.uniform(-80, 80), 10 ** rng.uniform(-6, 4), (m, p, 2))
        np.testing.assert_array_equal(spread_rows(cloud), cloud.std(axis=1))
    same = np.full((3, 128, 2), 7.25)
    np.testing.assert_array_equal(spread_rows(same), np.zeros((3, 2)))


def test_oracle_error_matches_the_configured_noise() -> None:
    oracle = OracleBearings(10.0, np.random.default_rng(3))
    errors = _drive(oracle, {0: (6.0, 3.0), 1: (-4.0, -4.0)}, steps=500, seed=3, with_truth=True)
    errs = np.array([math.degrees(e[n]) for e in errors for n in e])
    # |N(0, 10 deg)|: mean 10 * sqrt(2/pi) = 7.98 deg
    assert errs.mean() == pytest.approx(7.98, rel=0.1)


def test_oracle_without_truth_is_a_clear_error() -> None:
    oracle = make_estimator(ControllerConfig(bearing="oracle"), np.random.default_rng(0), DT)
    obs = Observation(0, 0.0, (0.0, 0.0, 0.0), (), 2.0, False, {1: -50.0})
    with pytest.raises(BearingUnavailable, match="bearing_truth"):
        oracle.update(obs, [1])


def test_oracle_zero_noise_is_the_truth() -> None:
    oracle = OracleBearings(0.0, np.random.default_rng(0))
    obs = Observation(0, 0.0, (0.0, 0.0, 0.0), (), 2.0, False, {1: -50.0}, {1: 0.7})
    assert oracle.update(obs, [1]) == {1: pytest.approx(0.7)}


# ------------------------------------------------------------ the cap: bearing_max_neighbours


def _crowd(ticks: int, n: int, seed: int) -> list[Observation]:
    """A robot among n neighbours whose distances drift, so the strongest K keep changing."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(3.0, 15.0, n)
    phase = rng.uniform(0.0, 2 * math.pi, n)
    angle = rng.uniform(-math.pi, math.pi, n)
    out = []
    for k in range(ticks):
        d = np.maximum(base + 4.0 * np.sin(0.05 * k + phase), 1.0)
        heard = rng.random(n) > 0.1  # a few readings lost every tick
        rssi = {
            j: float(RADIO.rssi(d[j])) + float(rng.normal(0, 2.0)) for j in range(n) if heard[j]
        }
        truth = {j: float(angle[j]) for j in rssi}
        odom = (0.05, 0.0, 0.02 * math.sin(0.1 * k))
        out.append(Observation(k, k * DT, odom, (2.0,) * 16, 2.0, False, rssi, truth))
    return out


def _controller(**fields: object) -> Controller:
    return Controller(ControllerConfig(**fields), 3, 1, DT)  # type: ignore[arg-type]


@pytest.mark.parametrize("bearing", ["pf", "oracle"])
def test_the_cap_bounds_the_filters_to_the_k_strongest(bearing: str) -> None:
    k = 6
    ctl = _controller(bearing=bearing, bearing_max_neighbours=k)
    table = NeighbourTable(ctl.config.rssi_smoothing, ctl.config.neighbour_timeout_ticks)
    changes, previous = 0, set()
    for obs in _crowd(300, 40, seed=4):
        ctl.step(obs)
        smoothed = table.update(obs.tick, obs.rssi)
        top = set(sorted(smoothed, key=lambda n: (-smoothed[n], n))[:k])
        estimated = set(ctl.telemetry().bearings)
        assert estimated <= top and len(estimated) <= k
        if bearing == "pf":  # the filters themselves, not only what is reported
            pf = ctl._bearings
            assert isinstance(pf, ParticleBearings)
            assert set(pf.ids) == estimated and pf.positions.shape[0] <= k
        changes += estimated != previous
        previous = estimated
    assert changes > 5  # the crowd did reshuffle: filters were dropped and started


def test_without_the_cap_every_neighbour_gets_a_filter() -> None:
    ctl = _controller()
    for obs in _crowd(50, 40, seed=4):
        ctl.step(obs)
    assert ctl.config.bearing_max_neighbours is None
    assert len(ctl.telemetry().bearings) > 30


def test_attended_without_a_cap_is_the_table_itself() -> None:
    smoothed = {4: -60.0, 1: -50.0, 9: -70.0}
    assert attended(smoothed, None) is smoothed  # the cap off is the old code path, unchanged
    assert attended(smoothed, 3) is smoothed
    assert attended(smoothed, 2) == {4: -60.0, 1: -50.0}
    assert list(attended({5: -50.0, 2: -50.0, 7: -50.0}, 2)) == [5, 2]  # ties: lower ids


@pytest.mark.parametrize("bearing", ["pf", "oracle"])
def test_a_cap_that_never_binds_changes_nothing(bearing: str) -> None:
    plain, capped = (
        _controller(bearing=bearing),
        _controller(bearing=bearing, bearing_max_neighbours=40),
    )
    for obs in _crowd(300, 40, seed=6):
        assert plain.step(obs) == capped.step(obs)
        assert plain.telemetry() == capped.telemetry()


def test_a_cap_of_c_or_more_leaves_the_force_sums_alone() -> None:
    # exact bearings (oracle, no noise): the c strongest are always among the K >= c attended,
    # so aggregation and dispersion, and so every command, are the same as without the cap
    plain = _controller(bearing="oracle", oracle_noise_deg=0.0, bs2=False)
    capped = _controller(
        bearing="oracle", oracle_noise_deg=0.0, bs2=False, bearing_max_neighbours=4
    )
    assert capped.config.c == 4
    for obs in _crowd(300, 40, seed=8):
        assert plain.step(obs) == capped.step(obs)
