"""The world's radio channel: log-distance path loss + multi-wall attenuation + shadowing.

    P_ij = p0 - 10 n log10(max(d, 0.1 m)) - sum(attenuation of solids crossed by i-j)
           + sigma_s clip(S(p_i, p_j), +-3) + X

``S`` is the building's static shadowing (:mod:`worldserver.field`): a unit-variance random
field over *pairs* of positions, reciprocal, correlated as ``exp(-d / L)`` when either end
moves by ``d``, fixed by the scenario seed and the map's name; a robot that stands still
reads a steady mean. ``X ~ N(0, sigma_t)`` is the temporal part, drawn per reading (per
ordered pair per tick) and truncated at :data:`SHADOWING_CLIP_SIGMAS` sigmas. Both
truncations are what make the distance prefilter exact instead of approximate: no pair
farther than :attr:`Channel.max_distance_m` can ever be heard, so the world only ever looks
at pairs within that distance (all pairs for a few nodes, a KD-tree beyond), which is what
keeps a 1000-robot open space cheap. A wall counts once however thick it is (one crossing =
one footprint intersected). Sensitivity is ``radio.receiver_sensitivity_dbm``, else the
nominal (free-space) RSSI at ``radio.range_m`` (DESIGN section 7).

The mean channel (``X = 0``, the static field included) is symmetric and defines links for the
metrics; the noisy readings define what each robot's observation contains. With
``static_sigma_db = 0`` (the ``kind`` preset) nothing of the field is built or drawn: the
channel is exactly the one before the field existed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.spatial import cKDTree

from common.scenario import RadioConfig
from worldserver.field import STATIC_CLIP_SIGMAS, ShadowField, clipped
from worldserver.geometry import SolidLike

SHADOWING_CLIP_SIGMAS = 3.0
MIN_DISTANCE_M = 0.1
_PREFILTER_MARGIN = 1.001  # float safety on the exact cut-off distance
DENSE_PAIRS_LIMIT = 96  # up to this many active nodes, all pairs are cheaper than a KD-tree


@dataclass(frozen=True)
class Links:
    """Candidate pairs ``i < j`` (node indices) within hearing distance, with their mean RSSI."""

    i: np.ndarray
    j: np.ndarray
    mean_dbm: np.ndarray

    def __len__(self) -> int:
        return len(self.i)


def solid_attenuations(solids: Sequence[SolidLike], default_wall_db: float) -> np.ndarray:
    """dB per crossing of each solid: its own value, else the default for walls, 0 for obstacles."""
    out = np.zeros(len(solids))
    for k, s in enumerate(solids):
        if s.attenuation_db is not None:
            out[k] = float(s.attenuation_db)
        elif s.kind == "wall":
            out[k] = default_wall_db
    return out


class Channel:
    """Mean and noisy RSSI between all pairs of nodes, with a wall-loss cache for settled pairs."""

    def __init__(
        self,
        radio: RadioConfig,
        solids: Sequence[SolidLike],
        field_seed: int | Sequence[int] = 0,
    ) -> None:
        self.radio = radio
        self.p0_dbm = radio.p0_dbm
        self.exponent = radio.path_loss_exponent
        self.sigma_db = radio.shadowing_sigma_db
        self.static_sigma_db = radio.static_sigma_db
        self.field = (
            ShadowField(radio.decorrelation_m, field_seed) if radio.static_sigma_db > 0 else None
        )
        self.sensitivity_dbm = radio.sensitivity_dbm
        atten = solid_attenuations(solids, radio.wall_attenuation_db)
        keep = np.flatnonzero(atten > 0)  # transparent solids cost nothing to test
        self._atten = atten[keep]
        self._footprints = np.array([solids[int(k)].footprint for k in keep], dtype=object)
        shapely.prepare(self._footprints)
        self._tree = shapely.STRtree(self._footprints) if keep.size else None
        # farthest distance at which free-space mean + the largest possible shadowing still
        # reaches sensitivity; walls only ever lower the power
        static = STATIC_CLIP_SIGMAS * self.static_sigma_db
        headroom = self.p0_dbm + SHADOWING_CLIP_SIGMAS * self.sigma_db - self.sensitivity_dbm
        self.max_distance_m = self._reach(headroom + static)
        # the same without the temporal part: no mean channel reaches past it (metrics, maps)
        self.max_mean_distance_m = self._reach(self.p0_dbm + static - self.sensitivity_dbm)
        # wall-loss cache: previous call's sorted pair keys, their losses and node positions
        self._cache_keys = np.zeros(0, dtype=np.int64)
        self._cache_loss = np.zeros(0)
        self._cache_pos: np.ndarray | None = None
        self._triu_cache: tuple[int, np.ndarray, np.ndarray] | None = None
        self._feat_pos: np.ndarray | None = None  # the nodes' field features, kept while still
        self._feats: tuple[np.ndarray, np.ndarray] | None = None

    def _reach(self, headroom_db: float) -> float:
        return float(10.0 ** (headroom_db / (10.0 * self.exponent))) * _PREFILTER_MARGIN

    # ------------------------------------------------------------------ pure pieces

    def path_loss_dbm(self, distance_m: np.ndarray | float) -> np.ndarray:
        """Mean received power in free space of walls (the log-distance part only)."""
        d = np.maximum(np.asarray(distance_m, dtype=float), MIN_DISTANCE_M)
        return self.p0_dbm - 10.0 * self.exponent * np.log10(d)

    def wall_loss_db(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Summed attenuation of the solids each segment ``a[k]-b[k]`` touches (each solid once).

        The tree gives bbox candidates; the exact test runs against the prepared footprints
        (about twice as fast as ``query(lines, predicate=...)``, which prepares every line).
        """
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        if self._tree is None or len(a) == 0:
            return np.zeros(len(a))
        lines = shapely.linestrings(np.stack([a, b], axis=1))
        line_idx, solid_idx = self._tree.query(lines)
        hit = shapely.intersects(self._footprints[solid_idx], lines[line_idx])
        return np.bincount(
            line_idx[hit], weights=self._atten[solid_idx[hit]], minlength=len(a)
        ).astype(float)

    def static_db(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The building's static shadowing between point pairs, in dB (0 without a field)."""
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        if self.field is None:
            return np.zeros(len(a))
        return clipped(self.field.pairs(a, b), self.static_sigma_db)

    def mean_dbm(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Mean RSSI between point pairs: walls and the static field, no temporal part."""
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        loss = self.wall_loss_db(a, b)
        return self.path_loss_dbm(np.hypot(*(a - b).T)) - loss + self.static_db(a, b)

    def mean_from(self, sources: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(len(sources), len(points)) mean RSSI from each source to each point (maps, metrics).

        Pairs farther than :attr:`max_mean_distance_m` cannot reach sensitivity and read -inf.
        """
        src = np.asarray(sources, dtype=float).reshape(-1, 2)
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.full((len(src), len(pts)), -np.inf)
        tree = cKDTree(pts)
        if self.field is not None:  # G(source, point) + G(point, source), all at once
            q1, q2 = self.field.features(pts)
            s1, s2 = self.field.features(src)
            g_all = s1 @ q2.T + s2 @ q1.T
        for k, p in enumerate(src):
            near = np.asarray(tree.query_ball_point(p, self.max_mean_distance_m), dtype=np.intp)
            if not len(near):
                continue
            q = pts[near]
            a = np.repeat(p[None, :], len(q), axis=0)
            val = self.path_loss_dbm(np.hypot(*(q - p).T)) - self.wall_loss_db(a, q)
            if self.field is not None:
                d = np.hypot(*(q - p).T)
                val += clipped(g_all[k, near] / self.field.norm(d), self.static_sigma_db)
            out[k, near] = val
        return out

    # ------------------------------------------------------------------ the world's calls

    def links(self, positions: np.ndarray, active: np.ndarray) -> Links:
        """Every pair of active nodes that could be heard, with the mean channel between them.

        Pairs come sorted by key ``i * n + j``. Wall losses of pairs whose two ends did not
        move since the previous call are reused (robots settle: this saves most of the cost).
        """
        nodes = np.flatnonzero(active)
        n_all = len(positions)
        if len(nodes) <= DENSE_PAIRS_LIMIT:
            # few nodes: all pairs, already in key order, from the upper triangle; no tree
            iu, ju = self._triu(len(nodes))
            i, j = nodes[iu], nodes[ju]
        else:
            found = cKDTree(positions[nodes]).query_pairs(
                self.max_distance_m, output_type="ndarray"
            )
            i, j = nodes[found[:, 0]], nodes[found[:, 1]]  # i < j since nodes is increasing
            order = np.argsort(i * n_all + j)
            i, j = i[order], j[order]
        gap = positions[i] - positions[j]
        dist = np.hypot(gap[:, 0], gap[:, 1])
        near = np.flatnonzero(dist <= self.max_distance_m)
        i, j, dist = i[near], j[near], dist[near]
        mean = self.path_loss_dbm(dist)
        if (self._tree is None and self.field is None) or not len(i):
            return Links(i, j, mean)

        # excess loss per pair (walls minus static field), reused for pairs that stood still
        keys = i * n_all + j
        loss = np.empty(len(keys))
        fresh = np.ones(len(keys), dtype=bool)
        old = self._cache_keys
        still = None
        if self._cache_pos is not None and self._cache_pos.shape == positions.shape:
            still = np.all(positions == self._cache_pos, axis=1)
            if len(old):
                at = np.minimum(np.searchsorted(old, keys), len(old) - 1)
                reuse = np.flatnonzero((old[at] == keys) & still[i] & still[j])
                loss[reuse] = self._cache_loss[at[reuse]]
                fresh[reuse] = False
        todo = np.flatnonzero(fresh)
        if len(todo):
            ti, tj = i[todo], j[todo]
            loss[todo] = (
                self.wall_loss_db(positions[ti], positions[tj]) if self._tree is not None else 0.0
            )
            if self.field is not None:
                feats = self._node_features(positions, still)
                s = self.field.node_pairs(positions, ti, tj, feats)
                loss[todo] -= clipped(s, self.static_sigma_db)
        self._cache_keys, self._cache_loss = keys, loss
        self._cache_pos = positions.copy()
        return Links(i, j, mean - loss)

    def _node_features(
        self, positions: np.ndarray, still: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The field's features of every node, recomputed only for the nodes that moved."""
        assert self.field is not None
        if self._feats is None or still is None or self._feat_pos is None:
            self._feats = self.field.features(positions)
        else:
            moved = np.flatnonzero(~np.all(positions == self._feat_pos, axis=1))
            if len(moved):
                f1, f2 = self.field.features(positions[moved])
                self._feats[0][moved] = f1
                self._feats[1][moved] = f2
        self._feat_pos = positions.copy()
        return self._feats

    def _triu(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        if self._triu_cache is None or self._triu_cache[0] != n:
            iu, ju = np.triu_indices(n, 1)
            self._triu_cache = (n, iu, ju)
        return self._triu_cache[1], self._triu_cache[2]

    def shadowing(self, n_pairs: int, rng: np.random.Generator) -> np.ndarray:
        """(n_pairs, 2) shadowing draws: column 0 for the reading at i of j, column 1 at j of i."""
        if self.sigma_db == 0:
            return np.zeros((n_pairs, 2))
        x = rng.normal(0.0, self.sigma_db, size=(n_pairs, 2))
        limit = SHADOWING_CLIP_SIGMAS * self.sigma_db
        return np.clip(x, -limit, limit)

    def link_matrix(self, links: Links, n_nodes: int) -> np.ndarray:
        """(n, n) bool: both ends hear each other on the mean channel."""
        out = np.zeros((n_nodes, n_nodes), dtype=bool)
        ok = links.mean_dbm >= self.sensitivity_dbm
        out[links.i[ok], links.j[ok]] = True
        out[links.j[ok], links.i[ok]] = True
        return out
