"""Vectorised 2-D geometry for the world core: segment arrays, ray casting, swept-disc contacts.

Everything the hot path needs is a numpy function over *paired* arrays (row k of every
argument belongs together), so the world can build all (robot, edge) and (robot, robot)
candidate pairs once with a broadphase and then evaluate them in a handful of array
operations, with no Python loop over robots or pairs.

Walls, obstacles and the boundary all reduce to one ``(S, 4)`` array of segments
``[x1, y1, x2, y2]``: a disc robot stays in free space exactly when its centre path never
enters the *capsule* (segment inflated by the robot radius) of any edge, which is what
:func:`sweep_capsules` tests.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
import shapely

# A move whose direction is this close to parallel to a contact surface is "sliding", not
# "entering": without this, float noise would make a robot that slides along a wall stick to it.
PARALLEL_EPS = 1e-9
# Broadphase switch: below this many robot x edge cells a dense bounding-box mask is cheaper
# than a shapely STRtree query.
DENSE_BROADPHASE_LIMIT = 60_000


class SolidLike(Protocol):
    """What the world reads of a ``worldserver.maps.Solid``."""

    @property
    def footprint(self) -> shapely.Polygon: ...
    @property
    def kind(self) -> str: ...
    @property
    def attenuation_db(self) -> float | None: ...


class MapLike(Protocol):
    """What the world reads of a ``worldserver.maps.MapModel`` (tests may pass look-alikes)."""

    @property
    def name(self) -> str: ...
    @property
    def boundary(self) -> shapely.Polygon | None: ...
    @property
    def solids(self) -> Sequence[SolidLike]: ...
    @property
    def base(self) -> tuple[float, float]: ...
    @property
    def spawn(self) -> shapely.Polygon: ...


# --------------------------------------------------------------------------- segment arrays


def polygon_edges(geom: shapely.Geometry) -> np.ndarray:
    """All ring edges (exterior and holes) of a (Multi)Polygon as an ``(k, 4)`` float array."""
    rings = shapely.get_rings(shapely.get_parts(geom))
    out = []
    for ring in rings:
        xy = shapely.get_coordinates(ring)
        if len(xy) >= 2:
            out.append(np.hstack([xy[:-1], xy[1:]]))
    if not out:
        return np.zeros((0, 4))
    edges = np.vstack(out)
    keep = (edges[:, 0] != edges[:, 2]) | (edges[:, 1] != edges[:, 3])  # drop repeated vertices
    return np.ascontiguousarray(edges[keep], dtype=float)


def map_edges(world_map: MapLike) -> np.ndarray:
    """Every edge that blocks motion and proximity rays: solid footprints plus the boundary."""
    parts = [polygon_edges(s.footprint) for s in world_map.solids]
    if world_map.boundary is not None:
        parts.append(polygon_edges(world_map.boundary))
    return np.vstack(parts) if parts else np.zeros((0, 4))


def point_segment_distance(points: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance from ``points[k]`` (M, 2) to segment ``segs[k]`` (M, 4)."""
    ax, ay = segs[:, 0], segs[:, 1]
    ex, ey = segs[:, 2] - ax, segs[:, 3] - ay
    wx, wy = points[:, 0] - ax, points[:, 1] - ay
    ee = ex * ex + ey * ey
    s = np.clip((wx * ex + wy * ey) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    return np.hypot(wx - s * ex, wy - s * ey)


# --------------------------------------------------------------------------- ray casting


def ray_segment_t(
    origins: np.ndarray, dx: np.ndarray, dy: np.ndarray, segs: np.ndarray
) -> np.ndarray:
    """Ray parameter of the hits of rays ``origins[k] + t * (dx[k, r], dy[k, r])`` with ``segs[k]``.

    ``origins`` (M, 2), unit directions ``dx``, ``dy`` (M, R), ``segs`` (M, 4); returns (M, R)
    with ``inf`` where the ray misses (parallel rays count as misses).
    """
    ax, ay = segs[:, 0:1], segs[:, 1:2]
    ex, ey = segs[:, 2:3] - ax, segs[:, 3:4] - ay
    wx, wy = ax - origins[:, 0:1], ay - origins[:, 1:2]
    denom = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / denom
        t = (wx * ey - wy * ex) * inv
        s = (wx * dy - wy * dx) * inv
    hit = (t >= 0) & (s >= 0) & (s <= 1)  # NaN/inf from parallel rays fail these tests
    return np.where(hit, t, np.inf)


def ray_circle_t(
    origins: np.ndarray, dx: np.ndarray, dy: np.ndarray, centres: np.ndarray, radius: float
) -> np.ndarray:
    """Ray parameter of the first hit of rays (M, R) with circle ``centres[k]`` (``inf``: none).

    A ray starting inside the circle hits at 0 (the sensor is touching).
    """
    fx = origins[:, 0:1] - centres[:, 0:1]
    fy = origins[:, 1:2] - centres[:, 1:2]
    b = fx * dx + fy * dy
    c = fx * fx + fy * fy - radius * radius
    with np.errstate(invalid="ignore"):
        t = np.maximum(-b - np.sqrt(b * b - c), 0.0)  # NaN where the ray's line misses
    hit = (t >= 0) & ((b < 0) | (c <= 0))  # ahead of the ray, or already touching
    return np.where(hit, t, np.inf)


# --------------------------------------------------------------------------- swept discs


def sweep_discs(
    p: np.ndarray, d: np.ndarray, centres: np.ndarray, radius: float | np.ndarray
) -> np.ndarray:
    """Travel of points moving from ``p`` along unit ``d`` until they enter a disc of ``radius``.

    ``radius`` is a scalar or one per row. ``inf`` if the path never enters the disc, 0 if it
    starts at/inside it and moves inwards. Moving tangentially or outwards never counts, so a
    robot in contact can always back away or slide off.
    """
    fx = p[:, 0] - centres[:, 0]
    fy = p[:, 1] - centres[:, 1]
    fd = fx * d[:, 0] + fy * d[:, 1]
    c = fx * fx + fy * fy - radius * radius
    disc = fd * fd - c
    with np.errstate(invalid="ignore"):
        t = np.maximum(-fd - np.sqrt(disc), 0.0)  # NaN where the line misses; 0 when inside
    return np.where((fd < -PARALLEL_EPS) & ((c <= 0) | (disc >= 0)), t, np.inf)


def sweep_slabs(p: np.ndarray, d: np.ndarray, segs: np.ndarray, radius: float) -> np.ndarray:
    """Travel of a disc moving from ``p`` along unit ``d`` until it touches a segment's flat side.

    The flat part of the segment's capsule only; :func:`sweep_capsules` adds the end discs.
    """
    ax, ay = segs[:, 0], segs[:, 1]
    ex, ey = segs[:, 2] - ax, segs[:, 3] - ay
    length = np.hypot(ex, ey)
    with np.errstate(divide="ignore", invalid="ignore"):
        ux, uy = ex / length, ey / length
        wx, wy = p[:, 0] - ax, p[:, 1] - ay
        s0 = wy * ux - wx * uy  # signed distance to the segment's line
        dn = d[:, 1] * ux - d[:, 0] * uy  # its rate of change along d
        dn = np.where(s0 >= 0, dn, -dn)  # < 0: heading into the slab from the robot's side
        t = np.maximum((np.abs(s0) - radius) / -dn, 0.0)
        w_hit = wx * ux + wy * uy + t * (d[:, 0] * ux + d[:, 1] * uy)
    hit = (dn < -PARALLEL_EPS) & (w_hit >= 0) & (w_hit <= length)  # NaN (length 0) fails
    return np.where(hit, t, np.inf)


def sweep_capsules(p: np.ndarray, d: np.ndarray, segs: np.ndarray, radius: float) -> np.ndarray:
    """Travel of a disc of ``radius`` moving from ``p`` along unit ``d`` until it touches ``segs``.

    The disc touches the segment exactly when its centre enters the capsule (segment inflated
    by ``radius``) = a slab plus two end discs. Same convention as :func:`sweep_discs`.
    """
    return np.minimum(
        sweep_slabs(p, d, segs, radius),
        np.minimum(
            sweep_discs(p, d, segs[:, 0:2], radius), sweep_discs(p, d, segs[:, 2:4], radius)
        ),
    )


def closest_on_segment(points: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """The point of ``segs[k]`` closest to ``points[k]``."""
    a = segs[:, 0:2]
    e = segs[:, 2:4] - a
    ee = np.einsum("ij,ij->i", e, e)
    s = np.clip(np.einsum("ij,ij->i", points - a, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    return a + s[:, None] * e


# --------------------------------------------------------------------------- broadphase


class EdgeIndex:
    """Finds (point, edge) pairs within a reach: dense bbox mask when small, STRtree when large."""

    def __init__(self, edges: np.ndarray, dense_limit: int = DENSE_BROADPHASE_LIMIT) -> None:
        self.edges = edges
        self.dense_limit = dense_limit
        self._lo = np.minimum(edges[:, 0:2], edges[:, 2:4])
        self._hi = np.maximum(edges[:, 0:2], edges[:, 2:4])
        self._tree: shapely.STRtree | None = None

    def near(self, points: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
        """``(point_idx, edge_idx)`` of every edge whose bbox is within ``reach`` of a point.

        A superset of the edges within ``reach``; sorted by point index.
        """
        n_edges = len(self.edges)
        if n_edges == 0 or len(points) == 0:
            empty = np.zeros(0, dtype=np.intp)
            return empty, empty
        if len(points) * n_edges <= self.dense_limit:
            px = points[:, 0:1]
            py = points[:, 1:2]
            mask = (
                (px >= self._lo[:, 0] - reach)
                & (px <= self._hi[:, 0] + reach)
                & (py >= self._lo[:, 1] - reach)
                & (py <= self._hi[:, 1] + reach)
            )
            pi, ei = np.nonzero(mask)
            return pi, ei
        if self._tree is None:
            self._tree = shapely.STRtree(shapely.linestrings(self.edges.reshape(-1, 2, 2)))
        boxes = shapely.box(
            points[:, 0] - reach, points[:, 1] - reach, points[:, 0] + reach, points[:, 1] + reach
        )
        pi, ei = self._tree.query(boxes)
        order = np.lexsort((ei, pi))
        return pi[order].astype(np.intp), ei[order].astype(np.intp)


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to (-pi, pi], the convention of every bearing on the wire."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)
