"""The pure world core: robots as discs on a unicycle, walls, collisions, sensors, radio.

No transport, no clock: ``observations()`` describes the current tick, ``step(commands)``
advances one ``dt``. Node 0 is the ground station (static, always alive, no agent), nodes
1..N are the robotic routers; every per-node array has N+1 rows.

Motion is collision-free by construction. Each sub-step (at most one radius long) every
moving robot sweeps its centre along the chord of its unicycle arc and stops at the first
contact with an edge capsule (solid footprints and boundary edges inflated by the radius) or
with another node's disc; the rest of the move is slid along the contact tangent (one slide,
itself swept). A final clearance check reverts any move that would still be wrong, and
simultaneous moves that end overlapping are reverted too: positions at the start of a step
are always valid, so a reverted robot is always safe. Rotation always applies. A blocked or
shortened move sets that robot's bumper. Dead robots and the base are discs like any other.

Proximity rays are cast from the robot's centre and report the free distance *from its
hull* (centre distance minus radius): a sensor ring on the body, 0 = touching. Rays that
hit nothing within range read exactly ``proximity_range_m``; the others get Gaussian noise
and are clipped to [0, range].

Cost: candidate (robot, edge) and (robot, node) pairs come from a broadphase with a skin (a
Verlet list, rebuilt only once some node has moved half the skin), and every sensor and
contact computation is one array operation over those pairs; the only Python loop over
robots builds the final Observation objects.

Randomness: one generator for the spawn (``default_rng(seed)``) and one for sensor noise,
both created here; observations are computed once per tick and cached, so calling
``observations()`` twice in a tick gives the same readings and does not shift the noise
stream. The same call sequence gives bit-identical results.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping
from typing import Any

import numpy as np
import shapely
import shapely.affinity
from scipy.spatial import cKDTree

from common.messages import Command, Observation, RobotState
from common.scenario import Scenario
from worldserver.geometry import (
    EdgeIndex,
    MapLike,
    closest_on_segment,
    map_edges,
    point_segment_distance,
    ray_circle_t,
    ray_segment_t,
    sweep_discs,
    sweep_slabs,
    wrap_angle,
)
from worldserver.radio import Channel, Links


class SpawnError(ValueError):
    """The robots do not fit the map's spawn area: bad input (fewer robots or a larger spawn)."""


CONTACT_TOL_M = 1e-9  # a final position this much inside a contact still counts as touching
NEIGHBOUR_SKIN_M = 0.5  # candidate pairs are rebuilt only after some node moved half of this
_SPAWN_BATCH = 64
_SPAWN_MAX_TRIES_PER_ROBOT = 400


def grown_spawn(spawn: shapely.Polygon, n: int, per_robot_m2: float | None) -> shapely.Polygon:
    """The spawn area, scaled about its centroid to ``n * per_robot_m2`` when it is smaller.

    So a scenario can take any number of robots (the open space: up to thousands) while a
    spawn that already holds them stays exactly as drawn, and so do the runs started from it.
    """
    if per_robot_m2 is None or spawn.area >= n * per_robot_m2:
        return spawn
    f = math.sqrt(n * per_robot_m2 / spawn.area)
    return shapely.affinity.scale(spawn, f, f, origin="centroid")


class World:
    """The simulated building with its robots; see the module docstring for the physics."""

    def __init__(self, scenario: Scenario, world_map: MapLike, *, oracle: bool = False) -> None:
        self.scenario = scenario
        self.map = world_map
        self.oracle = oracle
        self.n_robots = scenario.robots
        self.robot_ids = range(1, scenario.robots + 1)
        self.dt = scenario.dt_s
        self.tick = 0
        self.t = 0.0

        rc = scenario.robot
        self.radius = rc.radius_m
        self.n_rays = rc.proximity_rays
        self.proximity_max_m = rc.proximity_range_m
        self._ray_angles = 2.0 * np.pi * np.arange(self.n_rays) / self.n_rays
        self._max_step = rc.max_speed_mps * self.dt
        # broadphase reaches: cover the proximity rays and a whole step of motion, plus a skin
        # so that the lists stay valid (supersets) until some node has moved skin / 2
        self._skin = NEIGHBOUR_SKIN_M
        reach = max(self.proximity_max_m, 2 * self._max_step) + self._skin + 1e-6
        self._edge_reach = self.radius + reach
        self._disc_reach = 2 * self.radius + reach

        self.edges = map_edges(world_map)
        self._edge_index = EdgeIndex(self.edges)
        # the static shadowing field is the building's: fixed by the seed and the map's name
        self.channel_field_seed = [scenario.seed, 3, zlib.crc32(world_map.name.encode())]
        self.channel = Channel(scenario.radio, list(world_map.solids), self.channel_field_seed)

        n = self.n_robots + 1
        self._spawn_rng = np.random.default_rng(scenario.seed)
        self._noise_rng = np.random.default_rng([scenario.seed, 1])
        self.positions = np.zeros((n, 2))
        self.theta = np.zeros(n)
        self.positions[0] = world_map.base
        self.positions[1:] = self._sample_spawn()
        self.theta[1:] = self._spawn_rng.uniform(-np.pi, np.pi, self.n_robots)
        self.alive = np.ones(n, dtype=bool)
        self.distance_travelled = np.zeros(n)

        self._odometry = np.zeros((n, 3))  # true (dx, dy, dtheta) of the last step, robot frame
        self._odometry_noisy = np.zeros((n, 3))
        self._bumper = np.zeros(n, dtype=bool)
        self._version = 0  # bumped by step() and kill(): invalidates the per-tick caches
        self._pairs_cache: tuple[int, np.ndarray, tuple[np.ndarray, ...]] | None = None
        self._links_cache: tuple[int, Links] | None = None
        self._obs_cache: tuple[int, dict[int, Observation]] | None = None

    # ------------------------------------------------------------------ spawn

    def _sample_spawn(self) -> np.ndarray:
        """Sample N clear, spaced points in the spawn area (one generator, fixed order)."""
        m = self.map
        r = self.radius
        spacing = max(self.scenario.robot.spawn_spacing_m, 2 * r + 1e-6)
        spawn = grown_spawn(m.spawn, self.n_robots, self.scenario.robot.spawn_area_per_robot_m2)
        shapely.prepare(spawn)
        solids = shapely.union_all([s.footprint for s in m.solids]) if m.solids else None
        minx, miny, maxx, maxy = spawn.bounds
        base = np.asarray(m.base, dtype=float)
        accepted: list[tuple[float, float]] = []
        grid: dict[tuple[int, int], list[tuple[float, float]]] = {}
        tries = 0
        limit = _SPAWN_MAX_TRIES_PER_ROBOT * self.n_robots + 1000
        while len(accepted) < self.n_robots and tries < limit:
            batch = self._spawn_rng.uniform(
                (minx, miny), (maxx, maxy), size=(_SPAWN_BATCH * self.n_robots, 2)
            )
            tries += len(batch)
            ok = shapely.contains_xy(spawn, batch[:, 0], batch[:, 1])
            ok &= np.hypot(*(batch - base).T) >= spacing
            if m.boundary is not None:
                ok &= shapely.contains_xy(m.boundary, batch[:, 0], batch[:, 1])
            if solids is not None:
                ok &= ~shapely.contains_xy(solids, batch[:, 0], batch[:, 1])
            cand = batch[ok]
            if len(self.edges) and len(cand):
                pi, ei = self._edge_index.near(cand, r)
                close = point_segment_distance(cand[pi], self.edges[ei]) < r
                clear = np.ones(len(cand), dtype=bool)
                clear[pi[close]] = False
                cand = cand[clear]
            for x, y in cand.tolist():
                cx, cy = math.floor(x / spacing), math.floor(y / spacing)
                if any(
                    (x - qx) ** 2 + (y - qy) ** 2 < spacing * spacing
                    for gx in (cx - 1, cx, cx + 1)
                    for gy in (cy - 1, cy, cy + 1)
                    for qx, qy in grid.get((gx, gy), ())
                ):
                    continue
                accepted.append((x, y))
                grid.setdefault((cx, cy), []).append((x, y))
                if len(accepted) == self.n_robots:
                    break
        if len(accepted) < self.n_robots:
            raise SpawnError(
                f"cannot place {self.n_robots} robots in the spawn area of map {m.name!r} "
                f"({spawn.area:.1f} m^2) at least {spacing:g} m apart, {r:g} m clear of walls and "
                f"away from the base: at most {len(accepted)} fit (--robots {len(accepted)} or "
                "fewer, or a larger spawn: robot.spawn_area_per_robot_m2 grows it with N)"
            )
        return np.array(accepted)

    # ------------------------------------------------------------------ per-tick caches

    def _pairs(self) -> tuple[np.ndarray, ...]:
        """Candidate pairs ``(edge_robot, edge_idx, disc_i, disc_j)`` for the current positions.

        Edge pairs for robot rows; disc pairs ordered (i, j), i a robot, j any other node (the
        base and dead robots included). Supersets of what the rays and one step of motion can
        reach, rebuilt only when some node has moved more than half the skin since the last
        build (a Verlet list: settled swarms then skip the broadphase entirely).
        """
        p = self.positions
        if self._pairs_cache is not None:
            version, at, pairs = self._pairs_cache
            if version == self._version:
                return pairs
            moved = (p[:, 0] - at[:, 0]) ** 2 + (p[:, 1] - at[:, 1]) ** 2
            if moved.max() <= (0.5 * self._skin) ** 2:
                self._pairs_cache = (self._version, at, pairs)
                return pairs
        er, ee = self._edge_index.near(p[1:], self._edge_reach)
        er = er + 1
        ij = cKDTree(p).query_pairs(self._disc_reach, output_type="ndarray")
        di = np.concatenate([ij[:, 0], ij[:, 1]])
        dj = np.concatenate([ij[:, 1], ij[:, 0]])
        keep = di != 0  # the base does not move and has no sensors
        out = (er, ee, di[keep], dj[keep])
        self._pairs_cache = (self._version, p.copy(), out)
        return out

    def _links(self) -> Links:
        if self._links_cache is not None and self._links_cache[0] == self._version:
            return self._links_cache[1]
        links = self.channel.links(self.positions, self.alive)
        self._links_cache = (self._version, links)
        return links

    # ------------------------------------------------------------------ sensors

    def observations(self) -> dict[int, Observation]:
        """Each alive robot's sensor reading for the current tick (computed once per tick)."""
        if self._obs_cache is not None and self._obs_cache[0] == self._version:
            return dict(self._obs_cache[1])
        rng = self._noise_rng
        sigma = self.scenario.robot.proximity_noise_m
        top = self.proximity_max_m
        ids = np.flatnonzero(self.alive[1:]) + 1
        prox = self._proximity(ids)
        if sigma > 0:
            noisy = np.clip(prox + rng.normal(0.0, sigma, size=prox.shape), 0.0, top)
            prox = np.where(prox >= top, top, noisy)

        links = self._links()
        n_links = len(links)
        shadow = self.channel.shadowing(n_links, rng)
        rx = np.concatenate([links.i, links.j])
        tx = np.concatenate([links.j, links.i])
        val = np.concatenate([links.mean_dbm, links.mean_dbm]) + shadow.T.ravel()
        heard = np.flatnonzero((val >= self.channel.sensitivity_dbm) & (rx != 0))
        order = heard[np.argsort(rx[heard] * len(self.positions) + tx[heard])]
        rx, tx, val = rx[order], tx[order], val[order]
        starts = np.searchsorted(rx, ids, side="left").tolist()
        ends = np.searchsorted(rx, ids, side="right").tolist()
        tx_l, val_l = tx.tolist(), val.tolist()
        bear_l: list[float] = []
        if self.oracle:
            d = self.positions[tx] - self.positions[rx]
            bear_l = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - self.theta[rx]).tolist()

        odo = self._odometry_noisy[ids].tolist()
        bump = self._bumper[ids].tolist()
        prox_l = prox.tolist()
        tick, t, oracle = self.tick, self.t, self.oracle
        out: dict[int, Observation] = {}
        for k, rid in enumerate(ids.tolist()):
            a, b = starts[k], ends[k]
            o = odo[k]
            out[rid] = Observation(
                tick=tick,
                t=t,
                odometry=(o[0], o[1], o[2]),
                proximity=tuple(prox_l[k]),
                proximity_max_m=top,
                bumper=bump[k],
                rssi=dict(zip(tx_l[a:b], val_l[a:b], strict=True)),
                bearing_truth=dict(zip(tx_l[a:b], bear_l[a:b], strict=True)) if oracle else None,
            )
        self._obs_cache = (self._version, out)
        return dict(out)

    def _proximity(self, ids: np.ndarray) -> np.ndarray:
        """True hull-to-obstacle ranges (len(ids), rays), capped at the sensor range."""
        if len(ids) == 0:
            return np.zeros((0, self.n_rays))
        r = self.radius
        p = self.positions
        angles = self.theta[:, None] + self._ray_angles
        cx, cy = np.cos(angles), np.sin(angles)
        nearest = np.full((len(p), self.n_rays), np.inf)
        er, ee, di, dj = self._pairs()
        if not self.alive.all():
            keep = self.alive[er]
            er, ee = er[keep], ee[keep]
            keep = self.alive[di]
            di, dj = di[keep], dj[keep]
        if len(er):
            np.minimum.at(nearest, er, ray_segment_t(p[er], cx[er], cy[er], self.edges[ee]))
        if len(di):
            np.minimum.at(nearest, di, ray_circle_t(p[di], cx[di], cy[di], p[dj], r))
        return np.clip(nearest[ids] - r, 0.0, self.proximity_max_m)

    # ------------------------------------------------------------------ motion

    def step(self, commands: Mapping[int, Command]) -> None:
        """Advance one dt. A missing command or a dead robot means zero velocity; speeds clip."""
        n = len(self.positions)
        rc = self.scenario.robot
        v = np.zeros(n)
        w = np.zeros(n)
        for rid, cmd in commands.items():
            if not 1 <= rid <= self.n_robots:
                raise ValueError(
                    f"command for robot {rid}, which does not exist (robots are 1..{self.n_robots})"
                )
            v[rid] = cmd.linear
            w[rid] = cmd.angular
        ok = self.alive & np.isfinite(v) & np.isfinite(w)
        ok[0] = False
        v = np.where(ok, np.clip(v, -rc.max_speed_mps, rc.max_speed_mps), 0.0)
        w = np.where(ok, np.clip(w, -rc.max_turn_rps, rc.max_turn_rps), 0.0)

        pos0 = self.positions
        theta0 = self.theta
        pairs = self._pairs()
        blocked = np.zeros(n, dtype=bool)
        travelled = np.zeros(n)
        # sub-step so that no single sweep is longer than a radius (robot-robot safety)
        n_sub = max(1, math.ceil(float(np.abs(v).max()) * self.dt / self.radius - 1e-12))
        h = self.dt / n_sub
        theta = theta0
        pos = pos0
        for _ in range(n_sub):
            half = 0.5 * w * h
            length = np.abs(v) * h * np.sinc(half / np.pi)  # exact chord of the unicycle arc
            heading = theta + half
            sign = np.where(v < 0, -1.0, 1.0)
            d = np.column_stack([sign * np.cos(heading), sign * np.sin(heading)])
            new, hit = self._move(pos, d, length, pairs)
            travelled += np.hypot(new[:, 0] - pos[:, 0], new[:, 1] - pos[:, 1])
            blocked |= hit
            pos = new
            theta = theta + w * h
        self.positions = pos
        self.theta = wrap_angle(theta)

        dx = pos[:, 0] - pos0[:, 0]
        dy = pos[:, 1] - pos0[:, 1]
        c, s = np.cos(theta0), np.sin(theta0)
        odo = np.empty((n, 3))
        odo[:, 0] = c * dx + s * dy
        odo[:, 1] = c * dy - s * dx
        odo[:, 2] = w * self.dt
        scale = np.empty((n, 3))
        scale[:, 0] = np.hypot(dx, dy)
        scale[:, 1] = scale[:, 0]
        scale[:, 2] = np.abs(odo[:, 2])
        noise = self._noise_rng.normal(0.0, 1.0, size=(n, 3))
        self._odometry = odo
        self._odometry_noisy = odo + noise * (scale * rc.odometry_noise)
        self._bumper = blocked
        self.distance_travelled += travelled
        self.tick += 1
        self.t = self.tick * self.dt
        self._version += 1

    def _move(
        self, p: np.ndarray, d: np.ndarray, length: np.ndarray, pairs: tuple[np.ndarray, ...]
    ) -> tuple[np.ndarray, np.ndarray]:
        """One swept sub-step from ``p``: new positions and which robots were blocked."""
        n = len(p)
        r = self.radius
        movers = length > 0
        if not movers.any():
            return p, np.zeros(n, dtype=bool)
        er, ee, di, dj = pairs
        if not movers[1:].all():
            keep = movers[er]
            er, ee = er[keep], ee[keep]
            keep = movers[di]
            di, dj = di[keep], dj[keep]

        t, win = self._first_contact(p, d, er, ee, di, dj, p)
        contact = t < length
        go = np.where(contact, t, length)
        new = p + d * go[:, None]
        if contact.any():
            # slide what is left along the contact tangent, once, itself swept
            c = np.flatnonzero(contact)
            normal = self._contact_normals(new[c], win[c], p)
            rem = (length[c] - go[c])[:, None] * d[c]
            into = np.minimum(np.einsum("ij,ij->i", rem, normal), 0.0)
            slide = rem - into[:, None] * normal
            s_len = np.hypot(slide[:, 0], slide[:, 1])
            ok = s_len > 1e-12
            c, slide, s_len = c[ok], slide[ok], s_len[ok]
            if len(c):
                sliders = np.zeros(n, dtype=bool)
                sliders[c] = True
                d2 = np.zeros((n, 2))
                d2[c] = slide / s_len[:, None]
                ke, kd = sliders[er], sliders[di]
                t2, _ = self._first_contact(new, d2, er[ke], ee[ke], di[kd], dj[kd], p)
                new[c] += d2[c] * np.minimum(t2[c], s_len)[:, None]

        # safety net: anything still too close goes back to where it was (always a valid
        # place). Clearance at both ends is enough: a path of length <= r (sub-steps) cannot
        # jump over a capsule, which is 2r wide, so no edge can have been crossed.
        bad = np.zeros(n, dtype=bool)
        if len(er):
            wrong = point_segment_distance(new[er], self.edges[ee]) < r - CONTACT_TOL_M
            bad[er[wrong]] = True
        if len(di):
            gap = np.hypot(new[di, 0] - p[dj, 0], new[di, 1] - p[dj, 1])
            bad[di[gap < 2 * r - CONTACT_TOL_M]] = True
        # simultaneous moves that end overlapping: revert both until none is left (the base,
        # row 0, never moves and was covered above)
        upper = di < dj
        ai, aj = di[upper], dj[upper]
        while True:
            new[bad] = p[bad]
            contact |= bad
            if not len(ai):
                break
            gap = np.hypot(new[ai, 0] - new[aj, 0], new[ai, 1] - new[aj, 1])
            clash = gap < 2 * r - CONTACT_TOL_M
            if not clash.any():
                break
            bad = np.zeros(n, dtype=bool)
            bad[ai[clash]] = True
            bad[aj[clash]] = True
            bad &= movers
        return new, contact & movers

    def _first_contact(
        self,
        p: np.ndarray,
        d: np.ndarray,
        er: np.ndarray,
        ee: np.ndarray,
        di: np.ndarray,
        dj: np.ndarray,
        others: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per node: travel along d to the first edge capsule or disc of ``others``, and its id.

        Edge capsules = flat sides (one slab sweep) + end caps of radius r; other nodes are
        discs of radius 2r; all the round parts go through one disc sweep. The hit is coded as
        an edge index, or ``len(edges) + node``; -1 for none.
        """
        n = len(p)
        t = np.full(n, np.inf)
        win = np.full(n, -1, dtype=np.intp)
        r = self.radius
        segs = self.edges[ee]
        rows = np.concatenate([er, er, er, di])
        centres = np.concatenate([segs[:, 0:2], segs[:, 2:4], others[dj]])
        radii = np.full(len(centres), r)
        radii[2 * len(er) :] = 2 * r
        ts = np.concatenate(
            [
                sweep_slabs(p[er], d[er], segs, r),
                sweep_discs(p[rows[len(er) :]], d[rows[len(er) :]], centres, radii),
            ]
        )
        hit = np.flatnonzero(ts < np.inf)
        if not len(hit):
            return t, win
        what = np.concatenate([ee, ee, ee, dj + len(self.edges)])
        rows, ts, what = rows[hit], ts[hit], what[hit]
        order = np.lexsort((ts, rows))  # per row, the smallest t first
        rows_o = rows[order]
        first = order[np.concatenate([[True], rows_o[1:] != rows_o[:-1]])]
        t[rows[first]] = ts[first]
        win[rows[first]] = what[first]
        return t, win

    def _contact_normals(self, q: np.ndarray, win: np.ndarray, others: np.ndarray) -> np.ndarray:
        """Unit normals at contact points ``q`` pointing away from what each one touches."""
        n_edges = len(self.edges)
        on_edge = win < n_edges
        away = np.empty_like(q)
        if on_edge.any():
            away[on_edge] = q[on_edge] - closest_on_segment(q[on_edge], self.edges[win[on_edge]])
        if not on_edge.all():
            away[~on_edge] = q[~on_edge] - others[win[~on_edge] - n_edges]
        norm = np.hypot(away[:, 0], away[:, 1])
        return away / np.where(norm > 0, norm, 1.0)[:, None]

    # ------------------------------------------------------------------ the rest

    def kill(self, robot_id: int) -> None:
        """A dead robot stops and falls silent but stays where it is, as an obstacle."""
        if not 1 <= robot_id <= self.n_robots:
            raise ValueError(f"cannot kill robot {robot_id}: robots are 1..{self.n_robots}")
        if self.alive[robot_id]:
            self.alive[robot_id] = False
            self._version += 1

    def revive(self, robot_id: int) -> None:
        """A robot whose process restarted carries on from where it stopped."""
        if not 1 <= robot_id <= self.n_robots:
            raise ValueError(f"cannot revive robot {robot_id}: robots are 1..{self.n_robots}")
        if not self.alive[robot_id]:
            self.alive[robot_id] = True
            self._version += 1

    # what changes as the world runs (the rest follows from the scenario and the map)
    _STATE = (
        "positions",
        "theta",
        "alive",
        "distance_travelled",
        "_odometry",
        "_odometry_noisy",
        "_bumper",
    )

    def snapshot(self) -> dict[str, Any]:
        """The dynamic state as JSON-safe data (a checkpoint): restore() continues exactly."""
        state: dict[str, Any] = {a.lstrip("_"): getattr(self, a).tolist() for a in self._STATE}
        state["tick"] = self.tick
        state["noise_rng"] = self._noise_rng.bit_generator.state
        return state

    def restore(self, state: dict[str, Any]) -> None:
        """Load a snapshot() of a world built from the same scenario and map."""
        for a in self._STATE:
            old = getattr(self, a)
            new = np.array(state[a.lstrip("_")], dtype=old.dtype)
            if new.shape != old.shape:
                raise ValueError(f"checkpoint {a.lstrip('_')}: shape {new.shape}, not {old.shape}")
            setattr(self, a, new)
        self.tick = int(state["tick"])
        self.t = self.tick * self.dt
        self._noise_rng.bit_generator.state = state["noise_rng"]
        self._pairs_cache = self._links_cache = self._obs_cache = None
        self._version += 1

    def place(self, robot_id: int, xy: tuple[float, float], theta: float | None = None) -> None:
        """Teleport a robot (tests, tools); refuses a pose that overlaps anything.

        Goes through here rather than writing ``positions`` directly so the per-tick caches
        are invalidated and the no-overlap invariant holds.
        """
        if not 1 <= robot_id <= self.n_robots:
            raise ValueError(f"cannot place robot {robot_id}: robots are 1..{self.n_robots}")
        x, y = float(xy[0]), float(xy[1])
        r = self.radius
        pt = np.array([[x, y]])
        problem = None
        if self.map.boundary is not None and not shapely.contains_xy(self.map.boundary, x, y):
            problem = "outside the boundary"
        elif any(shapely.contains_xy(s.footprint, x, y) for s in self.map.solids):
            problem = "inside a solid"
        elif (
            len(self.edges)
            and point_segment_distance(np.repeat(pt, len(self.edges), axis=0), self.edges).min()
            < r - CONTACT_TOL_M
        ):
            problem = f"closer than {r:g} m to a wall or the boundary"
        else:
            others = np.delete(self.positions, robot_id, axis=0)
            if len(others) and np.hypot(*(others - pt).T).min() < 2 * r - CONTACT_TOL_M:
                problem = "overlapping another robot or the base"
        if problem:
            raise ValueError(f"cannot place robot {robot_id} at ({x:g}, {y:g}): {problem}")
        self.positions = self.positions.copy()
        self.positions[robot_id] = (x, y)
        if theta is not None:
            self.theta = self.theta.copy()
            self.theta[robot_id] = float(wrap_angle(theta))
        self._version += 1

    def link_matrix(self) -> np.ndarray:
        """(N+1, N+1) bool: both ends hear each other on the mean channel; alive nodes only."""
        return self.channel.link_matrix(self._links(), len(self.positions))

    def robot_states(self) -> list[RobotState]:
        """Pose and liveness of every robot (not the ground station)."""
        xy = self.positions.tolist()
        th = self.theta.tolist()
        al = self.alive.tolist()
        return [RobotState(i, xy[i][0], xy[i][1], th[i], al[i]) for i in self.robot_ids]
