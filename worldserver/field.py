"""The building's static shadowing: a seeded Gaussian random field over pairs of positions.

    S(p, q) = (G(p, q) + G(q, p)) / sqrt(2 + 2 exp(-2 |p - q| / L))

    G(p, q) = sqrt(2 / M) sum_m cos(w_m . p + v_m . q + phi_m)

``G`` is a 4-D Gaussian field with the separable kernel ``exp(-|dp| / L) exp(-|dq| / L)``,
drawn by M random Fourier features: by Bochner's theorem the frequencies of a kernel are
samples of its spectral density, which for ``exp(-|x| / L)`` in 2-D is the bivariate
Cauchy (Student t with one degree of freedom) scaled by 1 / L, so ``w = z / (L |g|)`` with
``z ~ N(0, I_2)``, ``g ~ N(0, 1)`` (and the same, independently, for ``v``); phases are
uniform. Symmetrising over (p, q) <-> (q, p) makes it reciprocal, and the denominator (the
standard deviation of the sum) brings its variance back to 1. Its properties, which
tests/test_radio_field.py checks over many positions:

- reciprocal: ``S(p, q) = S(q, p)`` exactly;
- unit variance, and correlation ``exp(-d / L)`` when *either* end moves by ``d`` (far
  pairs; both ends moving decorrelate faster), about 0 beyond a few L. A sum of endpoint
  fields ``A(p) + A(q)`` would keep half its variance when one end moves far: it never
  decorrelates, which is why the field lives on pairs;
- deterministic: the features come from a seed (the world uses the scenario seed and the
  map's name), so the field is the building's, the same over zenoh and in process.

The world scales it by ``static_sigma_db`` and clips it at :data:`STATIC_CLIP_SIGMAS` (so the
hearing prefilter stays exact). Cost: each position costs ``2 M`` complex exponentials (its
features, kept while it stays put); each pair, one ``M``-long dot product, or a share of one
matrix product when all pairs of a few nodes are wanted.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

N_FEATURES = 256
STATIC_CLIP_SIGMAS = 3.0
_CHUNK = 2048  # positions (or pairs) per block: bounds memory at about 2048 * M complex
# node pairs per block in node_pairs: 48 x 2M float32 = 96 KiB per gathered block, under
# glibc's 128 KiB mmap threshold, so the blocks reuse heap memory instead of fresh pages
_PAIR_BLOCK = 48
try:  # einsum without its Python wrapper (the same C function np.einsum ends in)
    from numpy._core.multiarray import c_einsum as _c_einsum
except ImportError:  # pragma: no cover - other numpy layouts
    _c_einsum = np.einsum


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products ``sum_m a[k, m] b[k, m]``, as ``np.einsum("km,km->k")``."""
    return _c_einsum("km,km->k", a, b)


class ShadowField:
    """Unit-variance, reciprocal, exponentially correlated field ``S(p, q)`` (see the module)."""

    def __init__(
        self, length_m: float, seed: int | Sequence[int], n_features: int = N_FEATURES
    ) -> None:
        if length_m <= 0:
            raise ValueError(f"decorrelation length must be positive, got {length_m}")
        rng = np.random.default_rng(seed)
        self.length_m = float(length_m)
        self.n_features = n_features

        def cauchy2() -> np.ndarray:
            z = rng.normal(size=(n_features, 2))
            g = np.abs(rng.normal(size=(n_features, 1)))
            return z / (g * self.length_m)

        self._w = cauchy2()  # (M, 2), frequencies of the first end
        self._v = cauchy2()  # of the second end
        self._phase = rng.uniform(0.0, 2.0 * np.pi, n_features)
        self._scale = np.sqrt(2.0 / n_features)

    def features(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Real features ``(F1, F2)``, (K, 2M) each, with ``G(p, q) = F1(p) . F2(q)``.

        cos(a + b) = cos a cos b - sin a sin b, with a = w . p + phi and b = v . q.
        """
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        # phases in float64 (positions of hundreds of metres times large frequencies), the
        # trigonometry in float32: twice as fast, and 1e-7 of a sigma is far below a dB
        a = (p @ self._w.T + self._phase).astype(np.float32)
        b = (p @ self._v.T).astype(np.float32)
        first = np.concatenate([np.cos(a), np.sin(a)], axis=1) * np.float32(self._scale)
        second = np.concatenate([np.cos(b), -np.sin(b)], axis=1)
        return first, second

    def norm(self, d: np.ndarray) -> np.ndarray:
        """Standard deviation of ``G(p, q) + G(q, p)`` for ends ``d`` apart."""
        return np.sqrt(2.0 + 2.0 * np.exp(-2.0 * np.asarray(d) / self.length_m))

    def cross(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """``S(p_k, q_l)`` for every k, l: (len(p), len(q)); q in blocks to bound memory."""
        p = np.asarray(p, dtype=float).reshape(-1, 2)
        q = np.asarray(q, dtype=float).reshape(-1, 2)
        p1, p2 = self.features(p)
        out = np.empty((len(p), len(q)))
        for s in range(0, len(q), _CHUNK):
            qs = q[s : s + _CHUNK]
            q1, q2 = self.features(qs)
            g = p1 @ q2.T + (q1 @ p2.T).T  # G(p, q) + G(q, p)
            d = np.hypot(p[:, None, 0] - qs[None, :, 0], p[:, None, 1] - qs[None, :, 1])
            out[:, s : s + _CHUNK] = g / self.norm(d)
        return out

    def pairs(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``S(a_k, b_k)`` for point pairs (K, 2) each."""
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        out = np.empty(len(a))
        for s in range(0, len(a), _CHUNK):
            a1, a2 = self.features(a[s : s + _CHUNK])
            b1, b2 = self.features(b[s : s + _CHUNK])
            out[s : s + _CHUNK] = np.einsum("km,km->k", a1, b2) + np.einsum("km,km->k", b1, a2)
        d = np.hypot(*(a - b).T)
        return out / self.norm(d)

    def node_pairs(
        self,
        positions: np.ndarray,
        i: np.ndarray,
        j: np.ndarray,
        feats: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """``S`` for node pairs (i[k], j[k]) given the nodes' features (computed if None).

        Row-wise dot products (einsum, no BLAS): a multi-threaded BLAS on matrices this small
        costs more in its threads than in the arithmetic, worse on a loaded machine. In blocks
        of :data:`_PAIR_BLOCK` pairs: the gathered rows of all pairs at once are megabytes,
        which glibc hands out as fresh mappings, and their page faults cost ~10 x the
        arithmetic on this VM (2.3 ms against 0.2 ms for the office's 210 pairs).
        """
        f1, f2 = self.features(positions) if feats is None else feats
        val = np.empty(len(i), dtype=np.result_type(f1, f2))
        for s in range(0, len(i), _PAIR_BLOCK):  # each row's own sum: the same bits in blocks
            bi, bj = i[s : s + _PAIR_BLOCK], j[s : s + _PAIR_BLOCK]
            val[s : s + _PAIR_BLOCK] = _rowdot(f1[bi], f2[bj]) + _rowdot(f1[bj], f2[bi])
        d = np.hypot(*(positions[i] - positions[j]).T)
        return val / self.norm(d)


def clipped(values: np.ndarray, sigma_db: float) -> np.ndarray:
    """The field in dB: ``sigma_db * S``, clipped at :data:`STATIC_CLIP_SIGMAS` sigmas."""
    return sigma_db * np.clip(values, -STATIC_CLIP_SIGMAS, STATIC_CLIP_SIGMAS)
