"""Map files (DESIGN section 5, a contract): GeoJSON in, a frozen, typed model out.

A map is checked once, here, so the simulator can trust it. Every problem is a
:class:`MapError` whose one-line message names the source and the feature at fault
(its index in ``features`` and its kind). Coordinates are local metres, x east, y north.

| kind       | geometry                        | properties                                      |
|------------|---------------------------------|-------------------------------------------------|
| `boundary` | Polygon (optional, at most one) |                                                 |
| `wall`     | LineString or Polygon           | `thickness` (m, default 0.15), `attenuation_db` |
| `obstacle` | Polygon                         | `attenuation_db` (optional)                     |
| `base`     | Point (exactly one)             |                                                 |
| `spawn`    | Polygon, or Point (exactly one) | `radius` (m, required for a Point)              |
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import NoReturn, cast

import numpy as np
import shapely

from worldserver.maperror import MapError
from worldserver.rosmap import is_rosmap, to_geojson

BUILTIN_MAPS = ("open", "office", "corridor", "twocorridor", "lshape")
DEFAULT_WALL_THICKNESS_M = 0.15

# kind -> allowed GeoJSON geometry types; the order of the keys is the order named in errors
GEOMETRY_TYPES: dict[str, tuple[str, ...]] = {
    "boundary": ("Polygon",),
    "wall": ("LineString", "Polygon"),
    "obstacle": ("Polygon",),
    "base": ("Point",),
    "spawn": ("Polygon", "Point"),
}
_KNOWN_KINDS = ", ".join(GEOMETRY_TYPES)


@dataclass(frozen=True)
class Solid:
    """A wall or obstacle footprint: what blocks motion and proximity rays and attenuates radio.

    LineString walls arrive already buffered by thickness/2 (flat caps, mitre joins), so the
    world only ever deals with polygons. ``attenuation_db`` is ``None`` when the map does not
    say: the world then applies the scenario's per-crossing default (walls) or decides itself
    (obstacles). ``feature`` is the index in the FeatureCollection, for later error messages.
    """

    footprint: shapely.Polygon
    kind: str
    attenuation_db: float | None
    feature: int


@dataclass(frozen=True)
class MapModel:
    """A validated map: building outline (optional), solids, ground station and spawn area."""

    name: str
    boundary: shapely.Polygon | None
    solids: tuple[Solid, ...]
    base: tuple[float, float]
    spawn: shapely.Polygon

    def bounds(self) -> tuple[float, float, float, float]:
        """(minx, miny, maxx, maxy) of the boundary, or of everything when there is none."""
        if self.boundary is not None:
            minx, miny, maxx, maxy = self.boundary.bounds
        else:
            parts = [s.footprint for s in self.solids]
            parts += [shapely.Point(self.base), self.spawn]
            minx, miny, maxx, maxy = shapely.total_bounds(parts).tolist()
        return (float(minx), float(miny), float(maxx), float(maxy))

    @property
    def area_m2(self) -> float | None:
        """Boundary area (the coverage denominator), ``None`` for open space."""
        return None if self.boundary is None else float(self.boundary.area)


# ---------------------------------------------------------------------------------------------
# loading


def load_map(name_or_path: str | os.PathLike[str]) -> MapModel:
    """A built-in map by name (shipped in ``relayswarm/maps/``) or a GeoJSON file by path.

    A ``.yaml``/``.yml`` path is a ROS map_server map (:mod:`worldserver.rosmap`).
    """
    if is_rosmap(name_or_path):
        return load_rosmap(name_or_path)
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_MAPS:
        source = f"built-in map {name_or_path!r}"
        resource = resources.files("relayswarm.maps").joinpath(f"{name_or_path}.geojson")
        raw = resource.read_bytes()
    else:
        path = Path(name_or_path)
        source = str(path)
        if not path.exists():
            if isinstance(name_or_path, str) and path.suffix == "" and len(path.parts) == 1:
                raise MapError(
                    f"unknown map {name_or_path!r}: not a built-in map "
                    f"({', '.join(BUILTIN_MAPS)}) and no such file"
                )
            raise MapError(f"{source}: map file does not exist")
        if not path.is_file():
            raise MapError(f"{source}: not a file")
        try:
            raw = path.read_bytes()
        except OSError as err:
            raise MapError(f"{source}: cannot read map file: {err.strerror or err}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise MapError(f"{source}: not valid JSON (not UTF-8 text)") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise MapError(
            f"{source}: not valid JSON: {err.msg} at line {err.lineno} column {err.colno}"
        ) from None
    return parse_map(data, source)


def parse_map(data: object, source: str) -> MapModel:
    """Validate decoded GeoJSON (``source`` names it in errors) into a :class:`MapModel`."""
    if not isinstance(data, Mapping):
        raise MapError(f"{source}: not a GeoJSON FeatureCollection (top level is {_jtype(data)})")
    if data.get("type") != "FeatureCollection":
        got = data.get("type")
        raise MapError(
            f"{source}: not a GeoJSON FeatureCollection (type is {got!r})"
            if got is not None
            else f"{source}: not a GeoJSON FeatureCollection (no 'type' member)"
        )
    features = data.get("features")
    if not isinstance(features, list):
        raise MapError(f"{source}: 'features' must be a list, got {_jtype(features)}")
    parsed = [_parse_feature(source, i, f) for i, f in enumerate(features)]
    return _assemble(source, data, parsed)


# ---------------------------------------------------------------------------------------------
# one feature


@dataclass(frozen=True)
class _Feature:
    index: int
    kind: str
    geom_type: str
    geometry: shapely.Geometry  # Point, LineString or Polygon, not yet checked for validity
    thickness: float  # LineString walls only; a Polygon wall is its own footprint
    attenuation_db: float | None
    radius: float | None


class _Fail:
    """Builds the one-line error for one feature, so every message has the same shape."""

    def __init__(self, source: str, index: int, kind: str | None) -> None:
        self.where = f"{source}: feature {index}" + (f" ({kind})" if kind else "")

    def __call__(self, problem: str) -> NoReturn:
        raise MapError(f"{self.where}: {problem}")


def _parse_feature(source: str, index: int, feature: object) -> _Feature:
    fail = _Fail(source, index, None)
    if not isinstance(feature, Mapping) or feature.get("type") != "Feature":
        fail(f"not a GeoJSON Feature (got {_jtype(feature)})")
    props = feature.get("properties")
    if not isinstance(props, Mapping) or "kind" not in props:
        fail(f"has no properties.kind (known kinds: {_KNOWN_KINDS})")
    kind = props["kind"]
    if not isinstance(kind, str) or kind not in GEOMETRY_TYPES:
        fail(f"unknown kind {kind!r} (known kinds: {_KNOWN_KINDS})")
    fail = _Fail(source, index, kind)
    allowed = GEOMETRY_TYPES[kind]
    expected = " or ".join(allowed)
    geometry = feature.get("geometry")
    if not isinstance(geometry, Mapping):
        fail(f"has no geometry (expected {expected})")
    geom_type = geometry.get("type")
    if geom_type not in allowed:
        fail(f"geometry must be {expected}, got {geom_type!r}")
    coords = geometry.get("coordinates")
    if geom_type == "Point":
        geom: shapely.Geometry = shapely.Point(_position(fail, coords, "coordinates"))
    elif geom_type == "LineString":
        geom = shapely.LineString(_positions(fail, coords, "coordinates", minimum=2))
    else:
        if not isinstance(coords, list) or not coords:
            fail("Polygon coordinates must be a non-empty list of rings")
        rings = [_ring(fail, ring, f"ring {k}") for k, ring in enumerate(coords)]
        geom = shapely.Polygon(rings[0], rings[1:])

    thickness = DEFAULT_WALL_THICKNESS_M
    attenuation: float | None = None
    radius: float | None = None
    if kind == "wall" and "thickness" in props:
        thickness = _number(fail, props["thickness"], "thickness")
        if thickness <= 0:
            fail(f"thickness must be > 0 m, got {thickness:g}")
    if kind in ("wall", "obstacle") and props.get("attenuation_db") is not None:
        attenuation = _number(fail, props["attenuation_db"], "attenuation_db")
        if attenuation < 0:
            fail(f"attenuation_db must be >= 0, got {attenuation:g}")
    if kind == "spawn" and geom_type == "Point":
        if "radius" not in props:
            fail("a Point spawn needs properties.radius (m, > 0)")
        radius = _number(fail, props["radius"], "radius")
        if radius <= 0:
            fail(f"radius must be > 0 m, got {radius:g}")
    return _Feature(index, kind, geom_type, geom, thickness, attenuation, radius)


def _number(fail: _Fail, value: object, name: str) -> float:
    """A finite JSON number (bools are not numbers here, though Python thinks so)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        fail(f"{name} must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        fail(f"{name} must be finite, got {value!r}")
    return number


def _position(fail: _Fail, value: object, where: str) -> tuple[float, float]:
    """One GeoJSON position; an elevation, if any, is ignored (the world is planar)."""
    if not isinstance(value, list | tuple) or len(value) not in (2, 3):
        fail(f"{where}: a position must be [x, y], got {_short(value)}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float):
            fail(f"{where}: coordinates must be numbers, got {_short(value)}")
        if not math.isfinite(v):
            fail(f"{where}: non-finite coordinate in {_short(value)}")
    return (float(value[0]), float(value[1]))


def _positions(fail: _Fail, value: object, where: str, minimum: int) -> list[tuple[float, float]]:
    if not isinstance(value, list) or len(value) < minimum:
        fail(f"{where}: needs a list of at least {minimum} positions")
    return [_position(fail, p, f"{where}[{k}]") for k, p in enumerate(value)]


def _ring(fail: _Fail, value: object, where: str) -> list[tuple[float, float]]:
    ring = _positions(fail, value, where, minimum=4)
    if ring[0] != ring[-1]:
        fail(f"{where} is not closed (its first and last positions differ)")
    return ring


# ---------------------------------------------------------------------------------------------
# the whole map


def _assemble(source: str, data: Mapping[str, object], features: list[_Feature]) -> MapModel:
    by_kind: dict[str, list[_Feature]] = {kind: [] for kind in GEOMETRY_TYPES}
    for f in features:
        by_kind[f.kind].append(f)

    _check_polygons(source, [f for f in features if f.geom_type == "Polygon"])
    for kind in ("boundary", "base", "spawn"):
        found = by_kind[kind]
        if len(found) > 1:
            _Fail(source, found[1].index, kind)(
                f"a second {kind} (feature {found[0].index} is the first); "
                + ("at most one is allowed" if kind == "boundary" else "exactly one is required")
            )
    for kind in ("base", "spawn"):
        if not by_kind[kind]:
            raise MapError(f"{source}: no {kind} feature (exactly one is required)")

    boundary_f = by_kind["boundary"][0] if by_kind["boundary"] else None
    boundary = cast(shapely.Polygon, boundary_f.geometry) if boundary_f is not None else None
    solids = _solids(source, by_kind["wall"]) + _solids(source, by_kind["obstacle"])
    footprints = np.array([s.footprint for s in solids], dtype=object)

    base_f = by_kind["base"][0]
    base_pt = base_f.geometry
    base = (float(base_pt.x), float(base_pt.y))
    _check_placed(source, base_f, base_pt, boundary, boundary_f, solids, footprints)

    spawn_f = by_kind["spawn"][0]
    spawn = cast(
        shapely.Polygon,
        spawn_f.geometry
        if spawn_f.radius is None
        else shapely.buffer(spawn_f.geometry, spawn_f.radius),
    )
    _check_placed(source, spawn_f, spawn, boundary, boundary_f, solids, footprints)

    name = data.get("name")
    if not isinstance(name, str) or not name:
        name = Path(source).stem or source
    return MapModel(name=name, boundary=boundary, solids=solids, base=base, spawn=spawn)


def _check_polygons(source: str, features: list[_Feature]) -> None:
    """Vectorised validity check of every Polygon geometry; the first bad one is reported."""
    if not features:
        return
    geoms = np.array([f.geometry for f in features], dtype=object)
    bad = np.flatnonzero(~shapely.is_valid(geoms))
    if bad.size:
        f = features[int(bad[0])]
        reason = str(shapely.is_valid_reason(f.geometry))
        # GEOS says "Self-intersection[17 2]"; make the location read as a coordinate
        reason = re.sub(r"\[(\S+) (\S+)\]$", r" at (\1, \2)", reason)
        _Fail(source, f.index, f.kind)(f"invalid polygon: {reason}")


def _solids(source: str, features: list[_Feature]) -> tuple[Solid, ...]:
    """Footprints in file order; LineString walls are buffered in one vectorised call."""
    footprints: list[shapely.Geometry] = [f.geometry for f in features]
    lines = [k for k, f in enumerate(features) if f.geom_type == "LineString"]
    if lines:
        buffered = shapely.buffer(
            np.array([features[k].geometry for k in lines], dtype=object),
            np.array([features[k].thickness / 2.0 for k in lines]),
            cap_style="flat",
            join_style="mitre",
        )
        for k, poly in zip(lines, buffered, strict=True):
            if poly.is_empty or poly.geom_type != "Polygon":
                f = features[k]
                _Fail(source, f.index, f.kind)("LineString has zero length")
            footprints[k] = poly
    return tuple(
        Solid(
            footprint=cast(shapely.Polygon, fp),
            kind=f.kind,
            attenuation_db=f.attenuation_db,
            feature=f.index,
        )
        for f, fp in zip(features, footprints, strict=True)
    )


def _check_placed(
    source: str,
    feature: _Feature,
    geom: shapely.Geometry,
    boundary: shapely.Polygon | None,
    boundary_f: _Feature | None,
    solids: tuple[Solid, ...],
    footprints: np.ndarray,
) -> None:
    """The base / spawn must be clear of every solid and inside the boundary."""
    fail = _Fail(source, feature.index, feature.kind)
    what = "lies inside" if feature.kind == "base" else "overlaps"
    if footprints.size:
        hits = np.flatnonzero(shapely.intersects(footprints, geom))
        if hits.size:
            s = solids[int(hits[0])]
            fail(f"{what} {s.kind} feature {s.feature}")
    if boundary is not None and boundary_f is not None and not boundary.covers(geom):
        partly = "partly " if boundary.intersects(geom) else ""
        fail(f"lies {partly}outside the boundary (feature {boundary_f.index})")


def _jtype(value: object) -> str:
    """JSON-ish type name for error messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, Mapping):
        kind = value.get("type")
        return f"an object of type {kind!r}" if isinstance(kind, str) else "an object"
    if isinstance(value, list | tuple):
        return "an array"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, int | float):
        return "a number"
    return type(value).__name__


def _short(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


__all__ = [
    "BUILTIN_MAPS",
    "DEFAULT_WALL_THICKNESS_M",
    "GEOMETRY_TYPES",
    "MapError",
    "MapModel",
    "Solid",
    "load_map",
    "parse_map",
]


def load_rosmap(
    yaml_path: str | Path, base: str | None = None, spawn: str | None = None
) -> MapModel:
    """A map_server map (:mod:`worldserver.rosmap`) as the map model, checked like GeoJSON."""
    path = Path(yaml_path)
    if not is_rosmap(path):
        raise MapError(f"--base/--spawn go with a map_server YAML map, not {path}")
    return parse_map(to_geojson(path, base, spawn), str(path))
