"""The particle filter's step compiled with numba: ``controller.pf_kernel = "numba"`` (opt-in).

Implements the same cycle as :meth:`agent.bearing.ParticleBearings.step` (predict, RSSI
weight, normalise, systematic resampling of the rows whose effective sample size fell below
P/2, roughening, fresh particles on the ring, bearing of the weighted mean), as two compiled
loops over the particles instead of ~40 numpy calls on (K, P) arrays:

- :func:`predict_weight`: the predict and weight steps, in place; returns the degenerate rows;
- :func:`resample_bearings`: resampling, roughening and the ring for those rows, in place, and
  every row's bearing.

The random draws are *not* made here: the caller draws them between the two calls from the
robot's own ``Generator``, with the same calls, shapes and order as the numpy filter, so a
robot's random stream is exactly what it is with ``pf_kernel = "numpy"``. The arithmetic is
not: numba's ``exp``/``log10`` are the C library's, not numpy's SIMD loops, and its sums
run in a different order, so values agree to about 1e-12 relative and whole runs diverge
over time (``tests/test_bearing.py`` checks one step against the numpy filter for the same
draws, and the bearing errors on the recorded streams). The resampling indices use the same
comparisons as :func:`agent.bearing.systematic_resample_rows`, so for the same weights they
are the same indices.

Compiled code is cached (``cache=True``): numba writes it next to this file, or, when that
directory is not writable (a pip install into a system site-packages), under
``NUMBA_CACHE_DIR`` or the user's cache directory. Importing this module imports numba
(~0.3 s) and loads or compiles the kernels (compiling: a few seconds, once per machine), so
:func:`warm_up` exists for a parent that forks many agents (the spawner) to do it once.

Reads: the filter's arrays (positions (K, P, 2), weights (K, P)) and the step's inputs.
Parameters: those of :class:`agent.bearing.ParticleBearings`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# the scalars of predict_weight, one float64 array (each argument costs the dispatcher ~1 us)
PARAMS = ("dx", "dy", "dtheta", "q", "slope", "p0_dbm", "sigma_db", "min_d2", "max_sq")
_LN10 = math.log(10.0)


@njit(cache=True, nogil=True)
def predict_weight(
    pos: np.ndarray, w: np.ndarray, uniform: np.ndarray, rssi: np.ndarray, params: np.ndarray
) -> np.ndarray:
    """Predict and weight every particle in place; return the rows to resample (bool, K).

    ``pos`` (K, P, 2) and ``w`` (K, P) are updated; ``uniform`` (K, P, 2) are the predict
    step's uniform draws in [0, 1); ``rssi`` (K,) the readings, NaN where a neighbour was
    not heard (its particles are only predicted); ``params`` as :data:`PARAMS` names them.
    """
    dx, dy, dth, q, slope, p0, sigma, min_d2, max_sq = params[:9]
    c = math.cos(dth)
    s = math.sin(dth)
    # p' = R(-dtheta) (p - d) + uniform(-q, q): as row vectors p @ R(dtheta) - d @ R(dtheta)
    shift_x = -(dx * c + dy * s) - q
    shift_y = -(dy * c - dx * s) - q
    two_q = 2.0 * q
    k, p = w.shape
    r = np.empty(p)
    degenerate = np.zeros(k, dtype=np.bool_)
    for row in range(k):
        z = rssi[row]
        heard = not math.isnan(z)
        # residual / sigma = (z - p0 + slope log10(d^2)) / sigma; log10 as ln / ln 10 (faster)
        sc = slope / sigma / _LN10 if heard else 0.0
        off = (z - p0) / sigma if heard else 0.0
        low = np.inf
        for j in range(p):
            x = pos[row, j, 0]
            y = pos[row, j, 1]
            nx = x * c + y * s + (uniform[row, j, 0] * two_q + shift_x)
            ny = y * c - x * s + (uniform[row, j, 1] * two_q + shift_y)
            pos[row, j, 0] = nx
            pos[row, j, 1] = ny
            v = math.log(max(nx * nx + ny * ny, min_d2)) * sc + off
            v = v * v
            r[j] = v
            low = min(low, v)
        total = 0.0
        for j in range(p):
            wj = w[row, j] * math.exp(-0.5 * min(r[j] - low, max_sq))
            w[row, j] = wj
            total += wj
        if not total > 0.0:  # every particle implausible: keep the cloud, reset the weights
            for j in range(p):
                w[row, j] = 1.0
            total = float(p)
        ess = 0.0
        for j in range(p):
            wj = w[row, j] / total
            w[row, j] = wj
            ess += wj * wj
        degenerate[row] = ess > 2.0 / p
    return degenerate


@njit(cache=True, nogil=True)
def resample_bearings(
    pos: np.ndarray,
    w: np.ndarray,
    rows: np.ndarray,
    offsets: np.ndarray,
    jitter: np.ndarray,
    roughening: float,
    ring_radius: np.ndarray,
    ring_angle: np.ndarray,
) -> np.ndarray:
    """Resample ``rows`` in place (systematic, roughened, ring), then every row's bearing (K,).

    ``offsets`` (m,), ``jitter`` (m, P, 2) standard normals, ``ring_radius``/``ring_angle``
    (m, F): the fresh particles' radii (already times the nominal distance) and angles,
    written over the first F particles of each resampled cloud.
    """
    k, p = w.shape
    cumulative = np.empty(p)
    cloud = np.empty((p, 2))
    for m in range(rows.shape[0]):
        row = rows[m]
        acc = 0.0
        for j in range(p):
            acc += w[row, j]
            cumulative[j] = acc
        last = cumulative[p - 1]
        # systematic_resample_rows' comparisons: index = #{j: cum_j / last + m <= pos + m}
        i = 0
        for j in range(p):
            target = (offsets[m] + j) / p + m
            while i < p and cumulative[i] / last + m <= target:
                i += 1
            src = min(i, p - 1)
            cloud[j, 0] = pos[row, src, 0]
            cloud[j, 1] = pos[row, src, 1]
        for axis in range(2):  # np.std's two passes, per axis
            mean = 0.0
            for j in range(p):
                mean += cloud[j, axis]
            mean /= p
            var = 0.0
            for j in range(p):
                dev = cloud[j, axis] - mean
                var += dev * dev
            spread = roughening * math.sqrt(var / p)
            for j in range(p):
                pos[row, j, axis] = cloud[j, axis] + jitter[m, j, axis] * spread
        for j in range(ring_radius.shape[1]):
            pos[row, j, 0] = ring_radius[m, j] * math.cos(ring_angle[m, j])
            pos[row, j, 1] = ring_radius[m, j] * math.sin(ring_angle[m, j])
        for j in range(p):
            w[row, j] = 1.0 / p
    bearings = np.empty(k)
    for row in range(k):
        mx = 0.0
        my = 0.0
        for j in range(p):
            mx += w[row, j] * pos[row, j, 0]
            my += w[row, j] * pos[row, j, 1]
        bearings[row] = math.atan2(my, mx)
    return bearings


def warm_up() -> None:
    """Load (or compile, the first time on a machine) both kernels, on tiny arrays."""
    pos = np.zeros((1, 8, 2))
    w = np.full((1, 8), 1.0 / 8)
    params = np.array([0.0, 0.0, 0.0, 0.1, 20.0, -40.0, 3.0, 0.01, 1400.0])
    predict_weight(pos, w, np.zeros((1, 8, 2)), np.full(1, -50.0), params)
    rows = np.zeros(1, dtype=np.intp)
    resample_bearings(
        pos, w, rows, np.zeros(1), np.zeros((1, 8, 2)), 0.1, np.ones((1, 1)), np.zeros((1, 1))
    )
