"""Bearing to each neighbour, in the robot frame: the "u" of eq. (1) and (2). The agent's hot path.

Two estimators behind one interface, ``update(obs, present) -> {id: bearing rad}``, ``present``
being the neighbours the :class:`agent.neighbours.NeighbourTable` currently keeps:

- ``oracle``: the simulator's ``Observation.bearing_truth`` plus Gaussian noise of
  ``oracle_noise_deg`` (the paper's assumption that bearings "can be estimated"). Sim-only: an
  observation without ``bearing_truth`` raises :class:`BearingUnavailable`.
- ``pf``: the paper's reference [9]: one particle filter per neighbour over its position
  (x, y) in the robot frame, from RSSI and odometry only. All neighbours are one (K, P, 2)
  array and one vectorised :meth:`ParticleBearings.step`:

  * predict: undo the robot's own motion (odometry (dx, dy, dtheta) is the motion since the
    last reading, in the previous robot frame, so a static point p becomes R(-dtheta)(p - d)),
    then add uniform noise of +-``max_speed_mps * dt`` per axis: the neighbour may have moved
    up to that far;
  * weight, for the neighbours heard this tick: w *= N(rssi; nominal_rssi(|p|), rssi_sigma_db)
    with :class:`common.radio.NominalRadio` (the free-space model both sides agree on);
  * resample, the neighbours whose effective sample size fell below P/2, systematically,
    then jitter the copies by 10 % of the cloud's spread (roughening: P = 128 particles on a
    ring tens of metres round impoverish fast) and re-draw 2 % of them on the ring of the
    current reading (a way back when the cloud settled on the mirror image of the truth,
    which range-only data allow until the robot turns);
  * bearing = atan2 of the weighted mean position (a circular mean weighted by distance).

  A new (or reappearing) neighbour starts on a ring at the nominal distance of its first
  reading, bearings uniform, radius spread log-normally by the assumed RSSI noise. Bearings
  are unobservable until the robot has moved: range-only measurements need a baseline.
  With ``bearing_memory_ticks`` = M, a neighbour the table forgets keeps its filter for M more
  ticks, only predicted and with no bearing given out, and resumes it if heard again: links
  near S_a drop out for a few ticks at a time (:meth:`ParticleBearings._remember`).

  With ``bearing_max_neighbours`` = K, ``present`` is the K strongest neighbours only, so a
  neighbour that drops out of the top K *drops* its filter (and restarts on the ring if it
  comes back), exactly as one forgotten by the timeout. Keeping it would not be free: a cloud
  left unpredicted goes stale as the robot moves and turns, and predicting it is most of a
  filter's cost, so "keep" would mean "run" and the bound would be gone; and nothing uses its
  bearing, since the force sums take the c <= K strongest. The cost is a fresh filter each time
  two neighbours swap ranks K and K + 1, which is why K should be a few times c.

Resampling uses the systematic scheme of ``filterpy.monte_carlo.systematic_resample``, batched
over the neighbours that need it (:func:`systematic_resample_rows`, tested index-for-index
against filterpy's): filterpy's own function draws its offset from numpy's global generator,
which would make a robot's run depend on the other robots sharing its process (the in-process
transport), it loops in Python (36 us per neighbour at P = 128, most of the budget), and
importing filterpy pulls in scipy.stats (1.3 s of start-up in every agent process).

Reads: ``Observation.rssi``, ``Observation.odometry``, ``Observation.bearing_truth`` (oracle).
Parameters: ``bearing``, ``particles``, ``rssi_sigma_db``, ``p0_dbm``, ``max_speed_mps``,
``oracle_noise_deg``, ``bearing_memory_ticks``, ``pf_kernel`` (``numpy``, the reference above,
or ``numba``: the same step compiled by :mod:`agent.pf_numba`, with the same draws but its own
rounding).
"""

from __future__ import annotations

import math
from collections.abc import Collection
from typing import Protocol

import numpy as np

from agent.inward import InwardBearings
from common.messages import Observation
from common.radio import NominalRadio
from common.scenario import ControllerConfig

FRESH_FRACTION = 0.02  # of a resampled cloud re-drawn on the ring: a way back from a wrong mode
ROUGHENING = 0.1  # jitter after resampling, times the cloud's spread: against impoverishment
_MAX_SQUARED_RESIDUAL = 1400.0  # exp(-700) is near the smallest double: no weight becomes 0


class BearingUnavailable(RuntimeError):
    """The chosen estimator cannot work with what the observations carry."""


class BearingEstimator(Protocol):
    def update(self, obs: Observation, present: Collection[int]) -> dict[int, float]: ...


def make_estimator(
    config: ControllerConfig, rng: np.random.Generator, dt: float
) -> BearingEstimator:
    """The estimator ``config.bearing`` names (none with ``anchor_inward_bearings``)."""
    if config.anchor_inward_bearings:
        return InwardBearings()
    if config.bearing == "oracle":
        return OracleBearings(config.oracle_noise_deg, rng)
    return ParticleBearings(
        particles=config.particles,
        rssi_sigma_db=config.rssi_sigma_db,
        radio=NominalRadio(p0_dbm=config.p0_dbm, exponent=config.pf_path_loss_exponent),
        process_noise_m=config.max_speed_mps * dt,
        rng=rng,
        kernel=config.pf_kernel,
        memory_ticks=config.bearing_memory_ticks,
    )


_TWO_PI = 2.0 * math.pi

try:  # np.einsum without its Python wrapper (a third of its cost on these small arrays)
    from numpy._core.multiarray import c_einsum as _einsum
except ImportError:  # pragma: no cover - another numpy layout
    _einsum = np.einsum


class OracleBearings:
    """True bearing plus Gaussian noise; a neighbour missing from the truth keeps its estimate."""

    def __init__(self, noise_deg: float, rng: np.random.Generator) -> None:
        self._sigma = math.radians(noise_deg)
        self._rng = rng
        self._last: dict[int, float] = {}

    def update(self, obs: Observation, present: Collection[int]) -> dict[int, float]:
        truth = obs.bearing_truth
        if truth is None:
            raise BearingUnavailable(
                "bearing mode 'oracle' needs Observation.bearing_truth, which only the simulator "
                "sends; use bearing 'pf' on this driver"
            )
        dtheta = obs.odometry[2]
        ids = sorted(present)
        noise = (
            self._rng.normal(0.0, self._sigma, size=len(ids)).tolist()
            if self._sigma > 0
            else [0.0] * len(ids)
        )
        # Python floats, not numpy scalars (3x faster a neighbour): the same IEEE sums, and
        # float % is numpy's remainder (fmod, then the divisor's sign), so the same bits
        pi, two_pi, last = math.pi, _TWO_PI, self._last
        out: dict[int, float] = {}
        for nid, e in zip(ids, noise, strict=True):
            b = truth.get(nid)
            if b is not None:
                out[nid] = (b + e + pi) % two_pi - pi
            elif nid in last:  # not in the truth this tick: carry it through our own turn
                out[nid] = (last[nid] - dtheta + pi) % two_pi - pi
        self._last = out
        return dict(out)


def systematic_resample_rows(weights: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Systematic resampling of each row of ``weights`` (m, P), row i with offset ``offsets[i]``.

    Row by row this is filterpy.monte_carlo.systematic_resample: positions (u + arange(P)) / P,
    index j = the first with position < cumsum[j]. The rows are done in one searchsorted by
    shifting row i's cumulative weights and positions by i.
    """
    m, p = weights.shape
    cumulative = np.cumsum(weights, axis=1)
    cumulative /= cumulative[:, -1:]
    rows = np.arange(m)[:, None]
    positions = (offsets[:, None] + np.arange(p)) / p
    flat = np.searchsorted((cumulative + rows).ravel(), (positions + rows).ravel(), side="right")
    return np.minimum(flat.reshape(m, p) - rows * p, p - 1)


def spread_rows(cloud: np.ndarray) -> np.ndarray:
    """``cloud.std(axis=1)`` of an (m, P, 2) cloud, bit for bit, at about a third of the cost.

    numpy's std sums along axis 1 one particle after another (that axis is not the innermost,
    so there is no pairwise summation), two numbers per inner loop. Here each row's x and y are
    made contiguous and summed by ``add.accumulate``, which adds in that same order in one tight
    loop. The rest is std's own two-pass formula: mean, squared deviations, their mean, root.
    ``tests/test_bearing.py`` checks the equality against ``np.std``.
    """
    n = cloud.shape[1]
    rows = np.ascontiguousarray(cloud.transpose(0, 2, 1))  # (m, 2, P)
    mean = np.add.accumulate(rows, axis=2)[..., -1:] / n
    deviation = rows - mean
    np.square(deviation, out=deviation)
    return np.sqrt(np.add.accumulate(deviation, axis=2)[..., -1] / n)


class ParticleBearings:
    """One particle filter per neighbour over its relative position, all vectorised together."""

    def __init__(
        self,
        particles: int,
        rssi_sigma_db: float,
        radio: NominalRadio,
        process_noise_m: float,
        rng: np.random.Generator,
        kernel: str = "numpy",
        memory_ticks: int = 0,
    ) -> None:
        self._p = particles
        self._memory = memory_ticks
        self._absent_since: dict[int, int] = {}  # remembered ids not present now: since when
        self._sigma = rssi_sigma_db
        self._radio = radio
        self._q = process_noise_m
        self._rng = rng
        self._slope = 5.0 * radio.exponent  # rssi = p0 - 5 n log10(d^2)
        self._min_d2 = radio.min_distance_m**2
        self._fresh = max(1, round(FRESH_FRACTION * particles))
        self._log_spread = rssi_sigma_db * math.log(10.0) / (10.0 * radio.exponent)  # of ln d
        self.ids: list[int] = []
        self.positions = np.zeros((0, particles, 2))  # (K, P, 2), robot frame, metres
        self.weights = np.zeros((0, particles))  # (K, P), rows sum to 1
        self._kernel = None
        if kernel == "numba":  # imported only when asked for: numba costs ~0.3 s to import
            from agent import pf_numba

            self._kernel = pf_numba
            values = {"q": process_noise_m, "slope": self._slope, "p0_dbm": radio.p0_dbm}
            values |= {"sigma_db": rssi_sigma_db, "min_d2": self._min_d2}
            values["max_sq"] = _MAX_SQUARED_RESIDUAL
            self._params = np.array([values.get(name, 0.0) for name in pf_numba.PARAMS])

    def update(self, obs: Observation, present: Collection[int]) -> dict[int, float]:
        """Track membership, run one filter step, return the bearing of every present neighbour."""
        if self._memory:
            present = self._remember(obs.tick, present)
        self._membership(obs.rssi, present)
        if not self.ids:
            return {}
        z = np.array([obs.rssi.get(nid, np.nan) for nid in self.ids])
        bearings = self.step(obs.odometry, z)
        out = dict(zip(self.ids, bearings.tolist(), strict=True))
        for nid in self._absent_since:  # remembered, not present: tracked, but no bearing
            del out[nid]
        return out

    def _remember(self, tick: int, present: Collection[int]) -> set[int]:
        """``present`` plus the ids forgotten less than ``memory_ticks`` ago: the filters to keep.

        The neighbour table forgets a neighbour a few ticks after its last reading, and links
        near S_a drop out that often (in the office, half of all filter restarts came back
        within 0.8 s); a remembered filter is only predicted meanwhile and resumes where it was
        when the neighbour is heard again, instead of restarting on the ring.
        """
        current = set(present)
        absent = self._absent_since
        for nid in self.ids:
            if nid in current:
                absent.pop(nid, None)
            elif tick - absent.setdefault(nid, tick) >= self._memory:
                del absent[nid]  # forgotten for good: _membership drops its filter
        return current | absent.keys()

    def step(self, odometry: tuple[float, float, float], rssi: np.ndarray) -> np.ndarray:
        """One predict-weight-resample cycle for all K neighbours; returns their bearings (K,).

        ``rssi`` is aligned with ``self.ids``; NaN where a neighbour was not heard this tick
        (its particles are then only predicted). Written for speed (one pass per operation,
        in place where it helps): it runs every tick on every robot.
        """
        if self._kernel is not None:
            return self._step_compiled(odometry, rssi)
        k, p = self.weights.shape
        w = self.weights
        # predict: p' = R(-dtheta) (p - d), as row vectors p @ R(dtheta) - d @ R(dtheta),
        # plus the neighbour's own motion: uniform in +-q per axis
        dx, dy, dth = odometry
        c, s = math.cos(dth), math.sin(dth)
        rot = np.array([[c, -s], [s, c]])
        shift = -np.array([dx, dy]) @ rot - self._q
        # one (K P, 2) @ (2, 2) product: the same BLAS kernel and bits as K stacked ones, faster
        pos = (self.positions.reshape(-1, 2) @ rot).reshape(k, p, 2)
        self.positions = pos
        noise = self._rng.random((k, p, 2))
        noise *= 2.0 * self._q
        # per axis, not `noise += shift`: broadcasting a (2,) over the last axis runs numpy's
        # inner loop two elements at a time (3x slower); the sums are the same, bit for bit
        flat = noise.reshape(-1, 2)
        flat[:, 0] += shift[0]
        flat[:, 1] += shift[1]
        pos += noise
        # weight by the RSSI likelihood: residual/sigma = (z - p0 + 5 n log10(d^2)) / sigma,
        # scaled to 0 for the neighbours not heard this tick
        heard = ~np.isnan(rssi)
        scale = np.where(heard, self._slope / self._sigma, 0.0)[:, None]
        offset = np.where(heard, (rssi - self._radio.p0_dbm) / self._sigma, 0.0)[:, None]
        np.square(pos, out=noise)  # x * x and y * y, contiguous (noise is spent)
        r = noise[..., 0] + noise[..., 1]
        np.maximum(r, self._min_d2, out=r)
        np.log10(r, out=r)
        r *= scale
        r += offset
        r *= r  # squared standardised residual; the likelihood is exp(-r / 2)
        r -= r.min(axis=1, keepdims=True)
        np.minimum(r, _MAX_SQUARED_RESIDUAL, out=r)
        r *= -0.5
        w *= np.exp(r, out=r)
        total = w.sum(axis=1, keepdims=True)
        if not total.min() > 0.0:  # every particle implausible: keep the cloud, reset weights
            w[(total <= 0.0).ravel()] = 1.0
            total = w.sum(axis=1, keepdims=True)
        w /= total
        # resample the rows whose effective sample size fell below P/2
        degenerate = np.flatnonzero(_einsum("kp,kp->k", w, w) > 2.0 / p)
        if degenerate.size:
            idx = systematic_resample_rows(w[degenerate], self._rng.random(degenerate.size))
            cloud = pos[degenerate[:, None], idx]  # the resampled rows, worked on as one copy
            spread = ROUGHENING * spread_rows(cloud)  # (m, 2)
            jitter = self._rng.normal(0.0, 1.0, (degenerate.size, p, 2))
            jitter[..., 0] *= spread[:, 0:1]  # per axis, for the reason given above
            jitter[..., 1] *= spread[:, 1:2]
            cloud += jitter
            self._ring(rssi[degenerate], self._fresh, out=cloud[:, : self._fresh])
            pos[degenerate] = cloud
            w[degenerate] = 1.0 / p
        # bearing of the weighted mean position
        mean = _einsum("kp,kpi->ki", w, pos)
        return np.arctan2(mean[:, 1], mean[:, 0])

    def _step_compiled(self, odometry: tuple[float, float, float], rssi: np.ndarray) -> np.ndarray:
        """:meth:`step` through :mod:`agent.pf_numba`, with the same random draws in the same order.

        The draws stay here, on the robot's own generator, with the numpy step's calls and
        shapes: the compiled kernels only do the arithmetic between them.
        """
        kernel = self._kernel
        assert kernel is not None
        k, p = self.weights.shape
        pos = np.ascontiguousarray(self.positions)
        w = np.ascontiguousarray(self.weights)
        uniform = self._rng.random((k, p, 2))
        self._params[:3] = odometry
        degenerate = kernel.predict_weight(pos, w, uniform, rssi, self._params)
        rows = np.flatnonzero(degenerate)
        m = rows.size
        offsets = self._rng.random(m) if m else np.zeros(0)
        jitter = self._rng.normal(0.0, 1.0, (m, p, 2)) if m else np.zeros((0, p, 2))
        if m:  # _ring's draws, in its order
            d0 = np.asarray(self._radio.distance(rssi[rows]), dtype=float).reshape(-1, 1)
            radius = np.exp(self._rng.normal(0.0, self._log_spread, (m, self._fresh)))
            radius *= d0
            angle = self._rng.uniform(-np.pi, np.pi, (m, self._fresh))
        else:
            radius = angle = np.zeros((0, self._fresh))
        bearings = kernel.resample_bearings(
            pos, w, rows, offsets, jitter, ROUGHENING, radius, angle
        )
        self.positions, self.weights = pos, w
        return bearings

    def _membership(self, rssi: dict[int, float], present: Collection[int]) -> None:
        """Drop neighbours no longer present; start filters for new ones (which were just heard)."""
        current = set(present)
        if current == set(self.ids):
            return
        keep = [i for i, nid in enumerate(self.ids) if nid in current]
        ids = [self.ids[i] for i in keep]
        new = sorted(nid for nid in current - set(ids) if nid in rssi)
        ring = self._ring(np.array([rssi[n] for n in new], dtype=float), self._p)
        self.positions = np.concatenate([self.positions[keep], ring])
        self.weights = np.concatenate(
            [self.weights[keep], np.full((len(new), self._p), 1.0 / self._p)]
        )
        self.ids = ids + new

    def _ring(self, rssi: np.ndarray, n: int, out: np.ndarray | None = None) -> np.ndarray:
        """n particles per reading on a ring at its nominal distance, bearings uniform: (len, n, 2).

        The radius is spread log-normally by the assumed RSSI noise. ``out``: write them there.
        """
        d0 = np.asarray(self._radio.distance(rssi), dtype=float).reshape(-1, 1)
        radius = np.exp(self._rng.normal(0.0, self._log_spread, (d0.shape[0], n)))
        radius *= d0
        angle = self._rng.uniform(-np.pi, np.pi, (d0.shape[0], n))
        if out is None:
            out = np.empty((d0.shape[0], n, 2))
        np.multiply(radius, np.cos(angle), out=out[..., 0])
        np.multiply(radius, np.sin(angle), out=out[..., 1])
        return out
