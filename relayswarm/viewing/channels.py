"""World state and telemetry -> Foxglove messages: every channel a recording or live view has.

Topics (docs/viewing.md says what each one shows): ``/map``, ``/robots``, ``/links``
(foxglove.SceneUpdate), ``/metrics``, ``/world/state``, ``/world/map`` and
``/robot/K/telemetry`` (JSON).

Every message's time is the simulated time (nanoseconds of simulated seconds from tick 0), so a
recording plays at any speed. Decimation: the world publishes its state once per simulated
second (`worldserver.server.STATE_EVERY_S`), and so poses, links and metrics are recorded at
1 Hz of simulated time; a robot's telemetry is kept at most once per simulated second (a
change of behaviour set always). The map goes once (and again to a live client that subscribes).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import foxglove
import shapely
from foxglove.channels import SceneUpdateChannel
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)

from common.messages import MapView, Ring, Telemetry, WorldState

FRAME = "map"
SET_COLOURS = {
    "BS0": (0.84, 0.15, 0.16),
    "BS1": (0.12, 0.47, 0.71),
    "BS2": (1.0, 0.5, 0.05),
    "dead": (0.0, 0.0, 0.0),
}
RSSI_WEAK_DBM, RSSI_STRONG_DBM = -80.0, -40.0
ROBOT_DIAMETER_M = 0.8  # drawn larger than a 0.4 m robot, to be seen on a 100 m map
TELEMETRY_EVERY_S = 1.0

TOPICS = ("/map", "/robots", "/links", "/metrics", "/world/state", "/world/map")


def telemetry_topic(robot: int) -> str:
    return f"/robot/{robot}/telemetry"


def ns(t: float) -> int:
    """Simulated seconds as the message time in nanoseconds."""
    return round(t * 1e9)


def _stamp(t: float) -> Timestamp:
    whole = math.floor(t)
    return Timestamp(sec=int(whole), nsec=min(round((t - whole) * 1e9), 999_999_999))


def _yaw(theta: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))


def _colour(rgb: tuple[float, float, float], a: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def rssi_rgb(dbm: float) -> tuple[float, float, float]:
    """Red (weak) through yellow to green (strong), linear in dBm along the scale."""
    u = min(max((dbm - RSSI_WEAK_DBM) / (RSSI_STRONG_DBM - RSSI_WEAK_DBM), 0.0), 1.0)
    if u < 0.5:
        return (0.9, 0.15 + 1.4 * u, 0.1)
    return (0.9 - 1.6 * (u - 0.5), 0.85 - 0.3 * (u - 0.5), 0.1)


def _p(x: float, y: float, z: float = 0.0) -> Point3:
    return Point3(x=float(x), y=float(y), z=z)


def _pose(x: float, y: float, z: float = 0.0, theta: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=float(x), y=float(y), z=z), orientation=_yaw(theta))


def _loop(ring: Ring, rgb: tuple[float, float, float], z: float, width: float) -> LinePrimitive:
    return LinePrimitive(
        type=LinePrimitiveLineType.LineLoop,
        pose=_pose(0.0, 0.0),
        thickness=width,
        scale_invariant=False,
        points=[_p(x, y, z) for x, y in ring[:-1]],
        color=_colour(rgb),
    )


def _fill(rings: tuple[Ring, ...], rgb: tuple[float, float, float], z: float) -> Any:
    """A polygon (exterior + holes) as a triangle list, for a filled wall."""
    poly = shapely.Polygon(rings[0], rings[1:])
    tris = shapely.constrained_delaunay_triangles(poly)
    points = [_p(x, y, z) for tri in shapely.get_parts(tris) for x, y in tri.exterior.coords[:3]]
    return TriangleListPrimitive(pose=_pose(0.0, 0.0), points=points, color=_colour(rgb))


def map_update(view: MapView, t: float) -> SceneUpdate:
    stamp = _stamp(t)

    def entity(name: str, **parts: Any) -> SceneEntity:
        return SceneEntity(timestamp=stamp, frame_id=FRAME, id=name, **parts)

    entities = []
    if view.boundary is not None:
        entities.append(
            entity("boundary", lines=[_loop(view.boundary, (0.1, 0.1, 0.1), 0.0, 0.15)])
        )
    for k, solid in enumerate(view.solids):
        rgb = (0.45, 0.45, 0.45) if solid.kind == "wall" else (0.55, 0.35, 0.2)
        kind = foxglove.messages.KeyValuePair(key="kind", value=solid.kind)
        fill = _fill(solid.rings, rgb, 0.01)
        entities.append(entity(f"{solid.kind}/{k}", triangles=[fill], metadata=[kind]))
    entities.append(entity("spawn", lines=[_loop(view.spawn, (0.2, 0.6, 0.2), 0.02, 0.08)]))
    cube = CubePrimitive(
        pose=_pose(*view.base, z=0.25),
        size=Vector3(x=0.8, y=0.8, z=0.5),
        color=_colour((0.0, 0.0, 0.0)),
    )
    label = TextPrimitive(
        pose=_pose(*view.base, z=1.0),
        billboard=True,
        font_size=14.0,
        scale_invariant=True,
        color=_colour((0.0, 0.0, 0.0)),
        text="base",
    )
    entities.append(entity("base", cubes=[cube], texts=[label]))
    return SceneUpdate(entities=entities)


def map_json(view: MapView) -> dict[str, Any]:
    return {
        "name": view.name,
        "boundary": None if view.boundary is None else [list(p) for p in view.boundary],
        "solids": [
            {"kind": s.kind, "rings": [[list(p) for p in r] for r in s.rings]} for s in view.solids
        ],
        "base": list(view.base),
        "spawn": [list(p) for p in view.spawn],
    }


def degrees(state: WorldState) -> dict[int, int]:
    """Links per alive router (a link to the base counts)."""
    alive = {r.id for r in state.robots if r.alive}
    deg = dict.fromkeys(alive, 0)
    for i, j, _ in state.links or ():
        for k in (i, j):
            if k in deg:
                deg[k] += 1
    return deg


@dataclass
class Scene:
    """The Foxglove channels of one run, in one foxglove Context (its sinks get everything)."""

    context: foxglove.Context
    base: tuple[float, float] | None = None
    behaviour_sets: dict[int, str] = field(default_factory=dict)
    _tel_channels: dict[int, foxglove.Channel] = field(default_factory=dict)
    _tel_last: dict[int, tuple[float, str]] = field(default_factory=dict)
    _positions: dict[int, tuple[float, float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        ctx = self.context
        self.map = SceneUpdateChannel("/map", context=ctx)
        self.robots = SceneUpdateChannel("/robots", context=ctx)
        self.links = SceneUpdateChannel("/links", context=ctx)
        self.metrics = foxglove.Channel("/metrics", context=ctx, message_encoding="json")
        self.state_json = foxglove.Channel("/world/state", context=ctx, message_encoding="json")
        self.map_json = foxglove.Channel("/world/map", context=ctx, message_encoding="json")
        self.map_view: MapView | None = None

    # ------------------------------------------------------------ the map

    def log_map(self, view: MapView, t: float) -> None:
        self.map_view = view
        self.base = view.base
        self.map.log(map_update(view, t), log_time=ns(t))
        self.map_json.log(map_json(view), log_time=ns(t))

    # ------------------------------------------------------------ telemetry

    def log_telemetry(self, tel: Telemetry) -> None:
        """Robot K's telemetry (at most once per simulated second unless its set changed)."""
        last = self._tel_last.get(tel.robot)
        recent = last is not None and tel.t < last[0] + TELEMETRY_EVERY_S - 1e-9
        if recent and last[1] == tel.behaviour_set:
            return
        self._tel_last[tel.robot] = (tel.t, tel.behaviour_set)
        self.behaviour_sets[tel.robot] = tel.behaviour_set
        channel = self._tel_channels.get(tel.robot)
        if channel is None:
            channel = foxglove.Channel(
                telemetry_topic(tel.robot), context=self.context, message_encoding="json"
            )
            self._tel_channels[tel.robot] = channel
        bearings = []
        me = self._positions.get(tel.robot)
        for n, est in sorted(tel.bearings.items()):
            entry: dict[str, Any] = {"neighbour": n, "estimate_rad": est}
            other = self.base if n == 0 else self._positions.get(n)
            if me is not None and other is not None:
                truth = math.atan2(other[1] - me[1], other[0] - me[0]) - me[2]
                err = (est - truth + math.pi) % (2.0 * math.pi) - math.pi
                entry["truth_rad"] = round(math.atan2(math.sin(truth), math.cos(truth)), 6)
                entry["error_deg"] = round(math.degrees(abs(err)), 3)
            bearings.append(entry)
        channel.log(
            {
                "robot": tel.robot,
                "tick": tel.tick,
                "t": tel.t,
                "behaviour_set": tel.behaviour_set,
                "behaviour": tel.behaviour,
                "acquiescence": tel.acquiescence,
                "bearings": bearings,
                "rejected": tel.rejected,
            },
            log_time=ns(tel.t),
        )

    # ------------------------------------------------------------ the state

    def set_of(self, robot: int, alive: bool) -> str:
        return self.behaviour_sets.get(robot, "BS1") if alive else "dead"

    def log_state(self, state: WorldState) -> None:
        if state.map is not None and self.map_view is None:
            self.log_map(state.map, state.t)
        stamp, when = _stamp(state.t), ns(state.t)
        self._positions = {r.id: (r.x, r.y, r.theta) for r in state.robots}
        reach = set(state.reach or ())
        known = state.reach is not None
        entities = [
            self._robot_entity(r, stamp, r.alive and (r.id in reach or not known))
            for r in state.robots
        ]
        self.robots.log(SceneUpdate(entities=entities), log_time=when)
        self._log_links(state, stamp, when)
        deg = list(degrees(state).values())
        alive = sum(r.alive for r in state.robots)
        self.metrics.log(
            {
                "t": state.t,
                "tick": state.tick,
                "coverage_m2": state.coverage_m2,
                "connected_fraction": state.connected_fraction,
                "min_degree": min(deg) if deg else 0,
                "mean_degree": round(sum(deg) / len(deg), 4) if deg else 0.0,
                "links": len(state.links or ()),
                "alive": alive,
            },
            log_time=when,
        )
        self.state_json.log(state_json(state, self.behaviour_sets), log_time=when)

    def _robot_entity(self, r: Any, stamp: Any, connected: bool) -> SceneEntity:
        """One robot: a cylinder in its set's colour (a red ring when cut off), heading, id."""
        bs = self.set_of(r.id, r.alive)
        cyl = [
            CylinderPrimitive(
                pose=_pose(r.x, r.y, 0.1, r.theta),
                size=Vector3(x=ROBOT_DIAMETER_M, y=ROBOT_DIAMETER_M, z=0.2),
                color=_colour(SET_COLOURS[bs]),
            )
        ]
        if r.alive and not connected:
            ring = ROBOT_DIAMETER_M * 1.6
            cyl.append(
                CylinderPrimitive(
                    pose=_pose(r.x, r.y, 0.05),
                    size=Vector3(x=ring, y=ring, z=0.1),
                    color=_colour((1.0, 0.0, 0.0), 0.5),
                )
            )
        return SceneEntity(
            timestamp=stamp,
            frame_id=FRAME,
            id=f"robot/{r.id}",
            cylinders=cyl,
            arrows=[
                ArrowPrimitive(
                    pose=_pose(r.x, r.y, 0.25, r.theta),
                    shaft_length=0.6,
                    shaft_diameter=0.1,
                    head_length=0.3,
                    head_diameter=0.25,
                    color=_colour((1.0, 1.0, 1.0)),
                )
            ],
            texts=[
                TextPrimitive(
                    pose=_pose(r.x, r.y, 0.8),
                    billboard=True,
                    font_size=12.0,
                    scale_invariant=True,
                    color=_colour((0.0, 0.0, 0.0)),
                    text=str(r.id),
                )
            ],
            metadata=[
                foxglove.messages.KeyValuePair(key="alive", value=str(r.alive).lower()),
                foxglove.messages.KeyValuePair(key="behaviour_set", value=bs),
                foxglove.messages.KeyValuePair(key="connected", value=str(connected).lower()),
            ],
        )

    def _log_links(self, state: WorldState, stamp: Any, when: int) -> None:
        """Every link as a line coloured by its RSSI."""
        nodes = {r.id: (r.x, r.y) for r in state.robots}
        if self.base is not None:
            nodes[0] = self.base
        points, colours = [], []
        for i, j, dbm in state.links or ():
            if i in nodes and j in nodes:
                c = _colour(rssi_rgb(dbm))
                points += [_p(*nodes[i], 0.15), _p(*nodes[j], 0.15)]
                colours += [c, c]
        line = LinePrimitive(
            type=LinePrimitiveLineType.LineList,
            pose=_pose(0.0, 0.0),
            thickness=0.08,
            scale_invariant=False,
            points=points,
            colors=colours,
        )
        self.links.log(
            SceneUpdate(
                entities=[SceneEntity(timestamp=stamp, frame_id=FRAME, id="links", lines=[line])]
            ),
            log_time=when,
        )


def state_json(state: WorldState, behaviour_sets: Mapping[int, str]) -> dict[str, Any]:
    reach = set(state.reach or ())
    return {
        "tick": state.tick,
        "t": state.t,
        "finished": state.finished,
        "coverage_m2": state.coverage_m2,
        "connected_fraction": state.connected_fraction,
        "robots": [
            {
                "id": r.id,
                "x": r.x,
                "y": r.y,
                "theta": r.theta,
                "alive": r.alive,
                "behaviour_set": behaviour_sets.get(r.id, "BS1") if r.alive else "dead",
                "connected": r.alive and r.id in reach,
            }
            for r in state.robots
        ],
        "links": [[i, j, round(dbm, 2)] for i, j, dbm in state.links or ()],
    }
