"""The paper's metrics (DESIGN section 4), as pure functions of positions, link matrices and series.

Coverage is the area of the union of radio-range discs clipped to the building. Each disc is
a 4*quad_segs-gon whose radius is enlarged so that its *area* equals the true disc's: the
paper's reference figure (31,416 m^2 for one 100 m disc) then comes out exact instead of
0.04 % short, and unions of overlapping discs are off only by second-order boundary terms.
Who reaches the base is one search (:func:`reach_from_base`); the graph questions beyond it
(articulation points, biconnectivity, betweenness) go to networkx.

The disc radius is the channel's own range without walls (``RadioConfig.mean_range_m``:
where ``p0 - 10 n log10(d)`` meets sensitivity), which is ``range_m`` for the paper's
free-space channel and much less than the free-space equivalent for an indoor exponent.
Signal coverage (:func:`signal_map`) is the figure that matters in a real building: the
floor's share where a client would hear a router through the world's own channel.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import networkx as nx
import numpy as np
import shapely
from shapely.geometry import Polygon

if TYPE_CHECKING:
    from worldserver.world import World

QUAD_SEGS = 32


def _area_true_radius(range_m: float, quad_segs: int = QUAD_SEGS) -> float:
    """Radius of the regular 4*quad_segs-gon whose area equals pi * range_m^2."""
    k = 4 * quad_segs
    return range_m * math.sqrt(2.0 * math.pi / (k * math.sin(2.0 * math.pi / k)))


@functools.lru_cache(maxsize=16)
def _disc_at_origin(range_m: float) -> np.ndarray:
    """The ring of ``shapely.buffer`` of the origin (the area-true radius), (4 quad_segs + 1, 2).

    GEOS buffers a point as ``(x + r cos a_k, y + r sin a_k)``, so a disc anywhere is this ring
    plus its centre, bit for bit (``tests/test_metrics.py`` checks it on random points), and
    adding is 3 x cheaper than buffering: the episode draws every router's disc each second.
    """
    disc = shapely.buffer(shapely.Point(0.0, 0.0), _area_true_radius(range_m), quad_segs=QUAD_SEGS)
    ring = shapely.get_coordinates(disc)
    ring.setflags(write=False)
    return ring


def coverage_geometry(
    points: np.ndarray, range_m: float, boundary: Polygon | None
) -> shapely.Geometry:
    """Union of the range discs around ``points`` (M, 2), clipped to ``boundary`` if given."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        return shapely.Polygon()
    discs = shapely.polygons(_disc_at_origin(range_m)[None, :, :] + pts[:, None, :])
    union = shapely.union_all(discs)
    return union if boundary is None else shapely.intersection(union, boundary)


def coverage_m2(points: np.ndarray, range_m: float, boundary: Polygon | None) -> float:
    """Covered area in m^2 (the paper's metric)."""
    return float(coverage_geometry(points, range_m, boundary).area)


def link_graph(link: np.ndarray, alive: np.ndarray) -> nx.Graph:
    """Graph of alive nodes; an edge wherever the (symmetric) link matrix says both ends hear."""
    alive = np.asarray(alive, dtype=bool)
    link = np.asarray(link, dtype=bool)
    g = nx.Graph()
    g.add_nodes_from(np.flatnonzero(alive).tolist())
    ok = np.triu(link & link.T & alive[:, None] & alive[None, :], 1)
    g.add_edges_from(np.argwhere(ok).tolist())
    return g


def reach_from_base(link: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """Bool mask of the nodes with a path to the base (node 0) over links between alive nodes.

    The one connectivity search of the project, a breadth-first search one level per numpy
    call: the episode runs it every simulated second, where building a networkx graph took
    4.6 ms at 100 bunched robots and scipy's csgraph search 0.36 ms at 21 nodes and 17 ms at
    1,001 (mostly validating and converting the dense matrix), this 0.04 / 1.4 ms; the world
    state and the summary use it too.
    """
    alive = np.asarray(alive, dtype=bool)
    link = np.asarray(link, dtype=bool)
    reach = np.zeros(len(alive), dtype=bool)
    if len(alive) and alive[0]:
        ok = link & link.T & alive[:, None] & alive[None, :]
        reach[0] = True
        frontier = reach.copy()
        while frontier.any():
            frontier = ok[frontier].any(axis=0) & ~reach
            reach |= frontier
    return reach


def connected_to_base(graph: nx.Graph) -> set[int]:
    """Nodes with a path to the ground station (node 0 itself included); empty without a base.

    The graph's nodes and edges handed to :func:`reach_from_base`.
    """
    if 0 not in graph:
        return set()
    n = int(max(graph)) + 1
    link = np.zeros((n, n), dtype=bool)
    edges = np.array(list(graph.edges), dtype=int).reshape(-1, 2)
    link[edges[:, 0], edges[:, 1]] = link[edges[:, 1], edges[:, 0]] = True
    alive = np.zeros(n, dtype=bool)
    alive[list(graph.nodes)] = True
    return {int(k) for k in np.flatnonzero(reach_from_base(link, alive))}


def connected_to_base_fraction(graph: nx.Graph, robot_ids_alive: Iterable[int]) -> float:
    """Routers (not node 0) with a path to the base over routers alive; 0 if none is alive."""
    robots = [r for r in robot_ids_alive if r != 0]
    if not robots:
        return 0.0
    reach = connected_to_base(graph)
    return sum(1 for r in robots if r in reach) / len(robots)


def connected_fraction(link: np.ndarray, alive: np.ndarray) -> float:
    """``connected_to_base_fraction(link_graph(link, alive), alive routers)``, without the graph.

    The episode samples this every simulated second (see :func:`reach_from_base`).
    """
    alive = np.asarray(alive, dtype=bool)
    routers = np.flatnonzero(alive[1:]) + 1
    if not len(routers):
        return 0.0
    return int(reach_from_base(link, alive)[routers].sum()) / len(routers)


def degrees(graph: nx.Graph, robot_ids_alive: Iterable[int]) -> tuple[int, float]:
    """(min, mean) number of links per router (a link to the base counts); (0, 0.0) if none."""
    deg = [int(graph.degree(r)) if r in graph else 0 for r in robot_ids_alive if r != 0]
    if not deg:
        return 0, 0.0
    return min(deg), float(np.mean(deg))


def biconnected(graph: nx.Graph) -> bool:
    """Connected, no articulation point, as networkx defines it (K2 counts, one node does not)."""
    return bool(nx.is_biconnected(graph)) if graph.number_of_nodes() else False


def articulation_routers(graph: nx.Graph) -> list[int]:
    """Routers whose loss would cut others off from the base: articulation points of its component.

    In the base's connected component, removing an articulation point splits it, and the part
    without the base is then cut off; a router outside that component is cut off already.
    """
    reach = connected_to_base(graph)
    if len(reach) < 3:
        return []
    return sorted(int(n) for n in nx.articulation_points(graph.subgraph(reach)) if n != 0)


def most_central_router(graph: nx.Graph) -> int | None:
    """The live router whose loss cuts the most others off from the base (`--fail central@T`).

    Ties (every router redundant, say) go to the highest betweenness centrality, then the
    lower id; None when no router is alive.
    """
    routers = sorted(int(n) for n in graph if n != 0)
    if not routers:
        return None
    reach = connected_to_base(graph)
    between = nx.betweenness_centrality(graph)

    def cut_off(r: int) -> int:
        if r not in reach:
            return 0
        without = graph.copy()
        without.remove_node(r)
        return len(reach) - 1 - len(connected_to_base(without))

    return max(routers, key=lambda r: (cut_off(r), between.get(r, 0.0), -r))


def connected_time(
    times: Sequence[float] | np.ndarray,
    fractions: Sequence[float] | np.ndarray,
    routers_alive: Sequence[int] | np.ndarray,
) -> tuple[float, float]:
    """(share of simulated time with every live router connected, router-seconds cut off).

    Samples are a step function: sample i holds from its time to the next sample's, so the
    last sample closes the run and carries no time of its own (one sample alone: its state).
    """
    t = np.asarray(times, dtype=float)
    frac = np.asarray(fractions, dtype=float)
    alive = np.asarray(routers_alive, dtype=float)
    if len(t) == 0 or not len(t) == len(frac) == len(alive):
        raise ValueError("connected_time needs equal, non-empty series")
    full = frac >= 1.0 - 1e-9
    if len(t) == 1:
        return float(full[0]), 0.0
    dt = np.diff(t)
    total = float(dt.sum())
    share = float(dt[full[:-1]].sum() / total) if total > 0 else float(full[0])
    cut = float(np.sum(dt * np.rint((1.0 - frac[:-1]) * alive[:-1])))
    return share, cut


def deploy_time_s(
    times: Sequence[float] | np.ndarray,
    coverages: Sequence[float] | np.ndarray,
    fraction: float = 0.95,
) -> float:
    """First time coverage reached ``fraction`` of its final value (the paper's deployment time)."""
    t = np.asarray(times, dtype=float)
    c = np.asarray(coverages, dtype=float)
    if len(t) == 0 or len(t) != len(c):
        raise ValueError(
            f"deploy_time_s needs equal, non-empty series (got {len(t)} times, {len(c)} coverages)"
        )
    reached = np.flatnonzero(c >= fraction * c[-1])
    return float(t[reached[0]])


def summary(world: World, boundary: Polygon | None, range_m: float | None = None) -> dict[str, Any]:
    """The result.json metrics of the world's current state (range defaults to the scenario's)."""
    rng = world.scenario.radio.mean_range_m if range_m is None else range_m
    alive_idx = np.flatnonzero(world.alive)
    robots_alive = [int(i) for i in alive_idx if i != 0]
    link = world.link_matrix()
    graph = link_graph(link, world.alive)
    reach = np.flatnonzero(reach_from_base(link, world.alive))
    coverage = coverage_m2(world.positions[alive_idx], rng, boundary)
    connected = coverage_m2(world.positions[reach], rng, boundary) if len(reach) else 0.0
    min_deg, mean_deg = degrees(graph, robots_alive)
    return {
        "articulation_routers": articulation_routers(graph),
        "coverage_m2": coverage,
        "connected_coverage_m2": connected,
        "coverage_fraction": None if boundary is None else coverage / float(boundary.area),
        "min_degree": min_deg,
        "mean_degree": mean_deg,
        "connected_to_base_fraction": connected_to_base_fraction(graph, robots_alive),
        "biconnected": biconnected(graph),
    }


# ------------------------------------------------------------------ signal coverage (issue 12)


@dataclass(frozen=True)
class SignalMap:
    """The best mean RSSI a client would read at each cell centre of a grid over the floor.

    ``best_dbm`` / ``best_connected_dbm``: (ny, nx), over every alive node / over the nodes
    connected to the base (the ground station included); NaN outside the boundary; -inf
    where nothing reaches. ``x``, ``y``: the cell centres' coordinates.
    """

    x: np.ndarray
    y: np.ndarray
    inside: np.ndarray
    best_dbm: np.ndarray
    best_connected_dbm: np.ndarray
    sensitivity_dbm: float
    cell_m2: float
    floor_m2: float | None

    def covered_m2(self, connected: bool = False) -> float:
        best = self.best_connected_dbm if connected else self.best_dbm
        return float(np.count_nonzero(self.inside & (best >= self.sensitivity_dbm))) * self.cell_m2

    def fraction(self, connected: bool = False) -> float | None:
        cells = int(np.count_nonzero(self.inside))
        if self.floor_m2 is None or not cells:
            return None
        return self.covered_m2(connected) / (cells * self.cell_m2)


def grid_points(
    boundary: Polygon | None, around: np.ndarray, reach_m: float, step_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell centres (x, y) of a ``step_m`` grid over the boundary (else around the points,
    as far as ``reach_m``), and which of them lie inside the boundary."""
    if boundary is not None:
        xmin, ymin, xmax, ymax = boundary.bounds
    else:
        pts = np.asarray(around, dtype=float).reshape(-1, 2)
        (xmin, ymin), (xmax, ymax) = pts.min(axis=0) - reach_m, pts.max(axis=0) + reach_m
    x = np.arange(xmin + step_m / 2, xmax, step_m)
    y = np.arange(ymin + step_m / 2, ymax, step_m)
    gx, gy = np.meshgrid(x, y)
    inside = (
        np.ones(gx.shape, dtype=bool) if boundary is None else shapely.contains_xy(boundary, gx, gy)
    )
    return x, y, inside


def signal_map(world: World, boundary: Polygon | None, step_m: float | None = None) -> SignalMap:
    """The world's own channel (walls, exponent, static field; no temporal part) from each
    alive node to a client at every cell centre, reduced to the best node per cell."""
    ch = world.channel
    step = world.scenario.radio.coverage_grid_m if step_m is None else step_m
    alive = np.flatnonzero(world.alive)
    graph = link_graph(world.link_matrix(), world.alive)
    reach = connected_to_base(graph)
    x, y, inside = grid_points(boundary, world.positions[alive], ch.max_mean_distance_m, step)
    gx, gy = np.meshgrid(x, y)
    cells = np.flatnonzero(inside.ravel())
    pts = np.column_stack([gx.ravel()[cells], gy.ravel()[cells]])
    rssi = ch.mean_from(world.positions[alive], pts)  # (alive nodes, cells)
    best = np.full(inside.size, np.nan)
    best_conn = np.full(inside.size, np.nan)
    if len(alive):
        best[cells] = rssi.max(axis=0)
        conn = np.isin(alive, sorted(reach))
        best_conn[cells] = rssi[conn].max(axis=0) if conn.any() else -np.inf
    return SignalMap(
        x,
        y,
        inside,
        best.reshape(inside.shape),
        best_conn.reshape(inside.shape),
        ch.sensitivity_dbm,
        step * step,
        None if boundary is None else float(boundary.area),
    )
