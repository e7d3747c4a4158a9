"""Generated floor plans (`relayswarm maps generate`, DESIGN section 3): floors nobody tuned on.

Rules are tuned on one set of floors (seeds 1-20) and judged on another (101-120), so the
generator must make floors that look like buildings and differ from each other, and must never
make one a robot cannot use. Every floor is a rectangle of the asked area (boundary area =
``area_m2`` exactly) with an aspect ratio drawn per style, in map format (DESIGN section 5):

- ``office``: one or two corridors along the long side joined by cross corridors at both
  ends, rows of rooms (6-12 m wide) with a door each onto a corridor; some stretches of a row
  are open-plan halls instead of rooms.
- ``hospital``: two long corridors, rooms on the outer sides and a double row (back to back)
  between them, narrower rooms, longer floors.
- ``warehouse``: one open hall with rows of shelving (obstacles, aisles of 2.5-4 m) and a row
  of small offices with doors into the hall along one side.
- ``rubble``: the office layout with walls broken open at random and debris everywhere.

Every style adds debris (small obstacles) in rooms and corridors. The robots start in the
*entry room* (the first room of the first row, against the west cross corridor; in the
warehouse the first office): the base 1.5 m from its west wall, the spawn a 4 x 4 m square
beside it (room for 20 robots at the scenario's 0.6 m spacing). The entry room's rectangle is
written as the collection's ``entry_room`` member ([minx, miny, maxx, maxy]), so experiments can
count the robots still in it.

Guarantee: the free space a robot's centre can reach (the boundary shrunk by the robot radius
minus every solid grown by it) is one connected region containing the spawn and the base's
neighbourhood. Each piece of debris is added only if that still holds; a layout whose walls
break it (they never should: every room has a door) is an error, not a silent map. The same
seed, style and area always give the same file.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import shapely

Style = Literal["office", "hospital", "warehouse", "rubble"]
STYLES: tuple[str, ...] = ("office", "hospital", "warehouse", "rubble")
MIN_AREA_M2 = 600.0
MAX_AREA_M2 = 50_000.0
DEFAULT_AREA_M2 = (2_000.0, 5_000.0)  # drawn per seed when --area is not given
CORRIDOR_M = 3.0
DOOR_M = (1.6, 2.2)
ROBOT_CLEARANCE_M = 0.25  # robot radius (0.2 m) plus a little: what "reachable" means here
SPAWN_SIDE_M = 4.0
WALL_THICKNESS_M = 0.15

_ASPECT = {
    "office": (1.6, 3.0),
    "hospital": (2.6, 4.0),
    "warehouse": (1.2, 2.0),
    "rubble": (1.4, 2.6),
}


class MapGenError(ValueError):
    """Bad generator input (unknown style, area out of range)."""


@dataclass
class _Floor:
    width: float
    height: float
    walls: list[list[tuple[float, float]]] = field(default_factory=list)
    obstacles: list[shapely.Polygon] = field(default_factory=list)
    entry: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    base: tuple[float, float] = (0.0, 0.0)
    spawn: shapely.Polygon | None = None
    rooms: list[tuple[float, float, float, float]] = field(default_factory=list)
    corridors: list[tuple[float, float, float, float]] = field(default_factory=list)

    def wall(self, *points: tuple[float, float]) -> None:
        self.walls.append([(round(x, 3), round(y, 3)) for x, y in points])


def generate(seed: int, style: str = "office", area_m2: float | None = None) -> dict[str, Any]:
    """A GeoJSON FeatureCollection (as a dict) for this seed, style and floor area."""
    if style not in STYLES:
        raise MapGenError(f"--style {style!r}: use one of {', '.join(STYLES)}")
    rng = np.random.default_rng([seed, STYLES.index(style)])
    if area_m2 is None:
        area_m2 = float(rng.uniform(*DEFAULT_AREA_M2))
    if not (MIN_AREA_M2 <= area_m2 <= MAX_AREA_M2) or not math.isfinite(area_m2):
        raise MapGenError(f"--area {area_m2:g}: must be {MIN_AREA_M2:g} to {MAX_AREA_M2:g} m^2")
    aspect = float(rng.uniform(*_ASPECT[style]))
    width = math.sqrt(area_m2 * aspect)
    floor = _Floor(width, area_m2 / width)
    if style == "warehouse":
        _warehouse(floor, rng)
    else:
        _rooms_and_corridors(floor, rng, style)
    _place_entry(floor)
    _check_reachable(floor, f"{style} seed {seed}")
    _debris(floor, rng, {"office": 10, "hospital": 8, "warehouse": 14, "rubble": 45}[style])
    return _geojson(floor, seed, style, area_m2)


def generate_text(seed: int, style: str = "office", area_m2: float | None = None) -> str:
    """The map file's text: one feature per line, like the shipped maps."""
    doc = generate(seed, style, area_m2)
    features = ",\n  ".join(json.dumps(f, separators=(",", ":")) for f in doc["features"])
    head = {k: v for k, v in doc.items() if k != "features"}
    return json.dumps(head, separators=(",", ":"))[:-1] + ',"features":[\n  ' + features + "\n]}\n"


# ------------------------------------------------------------------------------------ layouts


def _corridor_rows(height: float, style: str, rng: np.random.Generator) -> list[float]:
    """y of the lower edge of each horizontal corridor."""
    if style == "hospital" or height > 38.0:
        room_band = (height - 2 * CORRIDOR_M) / 4.0  # outer rows one band, the middle two
        return [room_band, height - room_band - CORRIDOR_M]
    depth = (height - CORRIDOR_M) / 2.0
    jitter = float(rng.uniform(-0.15, 0.15)) * depth
    return [depth + jitter]


def _rooms_and_corridors(floor: _Floor, rng: np.random.Generator, style: str) -> None:
    w, h = floor.width, floor.height
    cy = _corridor_rows(h, style, rng)
    x0, x1 = CORRIDOR_M, w - CORRIDOR_M  # cross corridors at both ends
    floor.corridors += [(0.0, 0.0, x0, h), (x1, 0.0, w, h)]
    floor.corridors += [(0.0, y, w, y + CORRIDOR_M) for y in cy]
    # the rows of rooms: (y_low, y_high, door side: -1 the corridor below, +1 above)
    rows: list[tuple[float, float, int]] = [(0.0, cy[0], +1)]
    for lo, hi in itertools.pairwise(cy):
        a, b = lo + CORRIDOR_M, hi
        mid = (a + b) / 2.0
        rows += [(a, mid, -1), (mid, b, +1)]
    rows.append((cy[-1] + CORRIDOR_M, h, -1))
    broken = style == "rubble"
    room_w = (4.5, 8.0) if style == "hospital" else (6.0, 12.0)
    # corridor walls run x0..x1 along each row's corridor side; rooms split them with doors
    for r, (ylo, yhi, side) in enumerate(rows):
        wall_y = yhi if side > 0 else ylo
        back_y = ylo if side > 0 else yhi
        xs = [x0, x0 + float(rng.uniform(9.0, 12.0))] if r == 0 else [x0]  # entry room: >= 9 m
        while xs[-1] < x1 - 0.5:
            xs.append(min(xs[-1] + float(rng.uniform(*room_w)), x1))
        if x1 - xs[-2] < room_w[0] and len(xs) > 2:
            xs.pop(-2)
        xs[-1] = x1
        # end walls of the row (against the cross corridors), each with a door
        for x in (x0, x1):
            _wall_with_doors(floor, (x, ylo), (x, yhi), rng, 1 if yhi - ylo > 5.0 else 0, broken)
        # a back-to-back row shares its back wall with its twin; draw it once (the lower row)
        if back_y not in (0.0, h) and side > 0:
            _wall_with_doors(floor, (x0, back_y), (x1, back_y), rng, 0, broken)
        hall = set()
        if style == "office" and len(xs) > 4 and rng.random() < 0.6:
            k = int(rng.integers(1 if r == 0 else 0, len(xs) - 2))  # never the entry room
            hall = {k, k + 1}  # two rooms become one open-plan hall (no wall between)
        for k, (a, b) in enumerate(itertools.pairwise(xs)):
            floor.rooms.append((a, min(ylo, yhi), b, max(ylo, yhi)))
            _wall_with_doors(floor, (a, wall_y), (b, wall_y), rng, 1, broken)
            if k > 0 and not (k in hall and k - 1 in hall):
                _wall_with_doors(floor, (a, ylo), (a, yhi), rng, 0, broken)
        if r == 0:
            floor.entry = (xs[0], ylo, xs[1], yhi)


def _warehouse(floor: _Floor, rng: np.random.Generator) -> None:
    w, h = floor.width, floor.height
    depth = float(rng.uniform(6.0, 8.0))
    xs = [0.0, float(rng.uniform(9.0, 12.0))]  # the entry office holds the spawn
    while xs[-1] < w - 0.5:
        xs.append(min(xs[-1] + float(rng.uniform(6.0, 10.0)), w))
    if w - xs[-2] < 6.0 and len(xs) > 2:
        xs.pop(-2)
    xs[-1] = w
    for k, (a, b) in enumerate(itertools.pairwise(xs)):
        floor.rooms.append((a, 0.0, b, depth))
        _wall_with_doors(floor, (a, depth), (b, depth), rng, 1, False)
        if k > 0:
            floor.wall((a, 0.0), (a, depth))
    floor.entry = (xs[0], 0.0, xs[1], depth)
    # shelving: rows along x with aisles between, a clear band along every wall of the hall
    y = depth + float(rng.uniform(3.0, 4.5))
    while y + 1.2 < h - 3.0:
        x = float(rng.uniform(3.0, 6.0))
        while x < w - 4.0:
            length = min(float(rng.uniform(6.0, 14.0)), w - 3.0 - x)
            if length > 2.0:
                floor.obstacles.append(shapely.box(x, y, x + length, y + 1.2))
            x += length + float(rng.uniform(2.5, 4.0))
        y += 1.2 + float(rng.uniform(2.5, 4.0))
    floor.corridors.append((0.0, depth, w, h))


def _wall_with_doors(
    floor: _Floor,
    a: tuple[float, float],
    b: tuple[float, float],
    rng: np.random.Generator,
    doors: int,
    broken: bool,
) -> None:
    """A straight wall from a to b with ``doors`` door gaps (rubble: and random breaches)."""
    length = math.dist(a, b)
    gaps: list[tuple[float, float]] = []
    for _ in range(doors):
        d = float(rng.uniform(*DOOR_M))
        if length < d + 1.0:
            continue
        s = float(rng.uniform(0.5, length - d - 0.5))
        gaps.append((s, s + d))
    if broken and length > 3.0 and rng.random() < 0.5:
        d = float(rng.uniform(1.0, 3.0))
        s = float(rng.uniform(0.0, max(length - d, 0.0)))
        gaps.append((s, min(s + d, length)))
    gaps.sort()
    ux, uy = (b[0] - a[0]) / length, (b[1] - a[1]) / length
    start = 0.0
    for s, e in gaps:
        if s - start > 0.3:
            floor.wall((a[0] + ux * start, a[1] + uy * start), (a[0] + ux * s, a[1] + uy * s))
        start = max(start, e)
    if length - start > 0.3:
        floor.wall((a[0] + ux * start, a[1] + uy * start), b)


def _place_entry(floor: _Floor) -> None:
    ex0, ey0, _ex1, ey1 = floor.entry
    cy = (ey0 + ey1) / 2.0
    floor.base = (round(ex0 + 1.5, 3), round(cy, 3))
    sx = ex0 + 3.0
    floor.spawn = shapely.box(sx, cy - SPAWN_SIDE_M / 2, sx + SPAWN_SIDE_M, cy + SPAWN_SIDE_M / 2)


def _debris(floor: _Floor, rng: np.random.Generator, count: int) -> None:
    """Small obstacles in rooms and corridors, each kept only if the floor stays reachable."""
    areas = floor.rooms + floor.corridors
    keep_clear = shapely.union_all(
        [floor.spawn.buffer(1.0), shapely.Point(floor.base).buffer(1.5)]  # type: ignore[union-attr]
    )
    for _ in range(count):
        x0, y0, x1, y1 = areas[int(rng.integers(len(areas)))]
        sx, sy = float(rng.uniform(0.4, 1.6)), float(rng.uniform(0.4, 1.6))
        if x1 - x0 < sx + 1.0 or y1 - y0 < sy + 1.0:
            continue
        x = float(rng.uniform(x0 + 0.5, x1 - 0.5 - sx))
        y = float(rng.uniform(y0 + 0.5, y1 - 0.5 - sy))
        box = shapely.box(x, y, x + sx, y + sy)
        if box.intersects(keep_clear):
            continue
        floor.obstacles.append(box)
        if not _reachable(floor):
            floor.obstacles.pop()


def _free_space(floor: _Floor) -> shapely.Geometry:
    r = ROBOT_CLEARANCE_M
    outline = shapely.box(0.0, 0.0, floor.width, floor.height).buffer(-r, join_style="mitre")
    solids = [
        shapely.LineString(w).buffer(WALL_THICKNESS_M / 2 + r, cap_style="flat")
        for w in floor.walls
    ]
    solids += [o.buffer(r) for o in floor.obstacles]
    return outline.difference(shapely.union_all(solids))


def _reachable(floor: _Floor) -> bool:
    free = _free_space(floor)
    if free.geom_type != "Polygon":
        parts = [g for g in free.geoms if g.area > 0.05]  # type: ignore[attr-defined]
        if len(parts) != 1:
            return False
        free = parts[0]
    return bool(free.contains(floor.spawn.centroid) and free.contains(shapely.Point(floor.base)))  # type: ignore[union-attr]


def _check_reachable(floor: _Floor, what: str) -> None:
    if not _reachable(floor):
        raise RuntimeError(f"map generator made a floor with unreachable free space ({what})")


# ------------------------------------------------------------------------------------ output


def _geojson(floor: _Floor, seed: int, style: str, area_m2: float) -> dict[str, Any]:
    def feature(kind: str, geometry: dict[str, Any]) -> dict[str, Any]:
        return {"type": "Feature", "properties": {"kind": kind}, "geometry": geometry}

    def ring(poly: shapely.Polygon) -> list[list[list[float]]]:
        return [[[round(x, 3), round(y, 3)] for x, y in poly.exterior.coords]]

    w, h = floor.width, floor.height
    boundary = [[[0.0, 0.0], [w, 0.0], [w, h], [0.0, h], [0.0, 0.0]]]
    features = [feature("boundary", {"type": "Polygon", "coordinates": boundary})]
    features += [
        feature("wall", {"type": "LineString", "coordinates": [list(p) for p in wall]})
        for wall in floor.walls
    ]
    features += [
        feature("obstacle", {"type": "Polygon", "coordinates": ring(o)}) for o in floor.obstacles
    ]
    features.append(feature("base", {"type": "Point", "coordinates": list(floor.base)}))
    features.append(feature("spawn", {"type": "Polygon", "coordinates": ring(floor.spawn)}))  # type: ignore[arg-type]
    return {
        "type": "FeatureCollection",
        "name": f"gen-{style}-{seed}",
        "description": f"generated {style} floor, seed {seed}, {area_m2:.0f} m^2 "
        f"({w:.1f} x {h:.1f} m), relayswarm maps generate",
        "entry_room": [round(v, 3) for v in floor.entry],
        "features": features,
    }


def draw(paths: list[Any], png: Any, columns: int = 2) -> None:
    """Draw map files side by side (walls grey, debris brown, entry room, base and spawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as MplPolygon
    from matplotlib.patches import Rectangle

    from worldserver.maps import load_map

    rows = math.ceil(len(paths) / columns)
    cols = min(columns, len(paths))
    fig, axes = plt.subplots(rows, cols, figsize=(6.5 * cols, 3.6 * rows), dpi=100, squeeze=False)
    for ax in axes.flat[len(paths) :]:
        ax.axis("off")
    for ax, path in zip(axes.flat, paths, strict=False):
        m = load_map(str(path))
        doc = json.loads(Path(path).read_text())
        assert m.boundary is not None
        ax.add_patch(MplPolygon(np.asarray(m.boundary.exterior.coords), fill=False, ec="black"))
        for s in m.solids:
            colour = "dimgray" if s.kind == "wall" else "saddlebrown"
            ax.add_patch(MplPolygon(np.asarray(s.footprint.exterior.coords), fc=colour, lw=0))
        if "entry_room" in doc:
            x0, y0, x1, y1 = doc["entry_room"]
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fc="tab:green", alpha=0.15))
        ax.add_patch(MplPolygon(np.asarray(m.spawn.exterior.coords), fc="tab:blue", alpha=0.4))
        ax.plot(*m.base, "ks", ms=6)
        minx, miny, maxx, maxy = m.boundary.bounds
        ax.set_xlim(minx - 1, maxx + 1)
        ax.set_ylim(miny - 1, maxy + 1)
        ax.set_aspect("equal")
        ax.set_title(f"{doc.get('name')}: {m.area_m2:,.0f} m²", fontsize=9)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
