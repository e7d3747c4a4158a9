"""ROS map_server maps: a YAML file and its PGM/PNG occupancy image -> the map model.

The YAML keys are map_server's (``image``, ``resolution`` m/cell, ``origin`` [x, y, yaw] of the
lower-left pixel, ``negate``, ``occupied_thresh``, ``free_thresh``, optional ``mode``). A
pixel's occupancy is ``p = (255 - v) / 255`` (``v / 255`` with ``negate: 1``), ``v`` its grey
level (colour images: the mean of the channels); ``p > occupied_thresh`` is occupied,
``p < free_thresh`` free, anything between unknown (map_server's trinary reading; ``scale``
maps read the same way here, ``raw`` ones are refused).

What the world gets (then checked by :func:`worldserver.maps.parse_map` like any GeoJSON map):

- walls: the occupied cells, merged into polygons (holes kept) and simplified to a tolerance
  of one cell;
- the boundary: the outline of the known cells (free or occupied), its largest part without
  holes; the whole image when nothing is unknown. Unknown pockets inside it become obstacles;
- base and spawn: ``--base X,Y`` and ``--spawn X,Y,R`` (metres, map frame), else the side file
  ``NAME.relayswarm.yaml`` beside ``NAME.yaml`` with ``base: [x, y]`` and ``spawn: [x, y, r]``.

Every problem is a :class:`MapError` with one line naming the file and what is wrong.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely import affinity

from worldserver.maperror import MapError

SUFFIXES = (".yaml", ".yml")
MAX_CELLS = 25_000_000


def is_rosmap(name_or_path: object) -> bool:
    return str(name_or_path).lower().endswith(SUFFIXES)


def side_file(yaml_path: Path) -> Path:
    return yaml_path.with_name(yaml_path.stem + ".relayswarm.yaml")


def _numbers(value: object, n: int, what: str, source: str) -> tuple[float, ...]:
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",")]
    if not isinstance(value, list | tuple) or len(value) != n:
        raise MapError(f"{source}: {what} must be {n} numbers, got {value!r}")
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise MapError(f"{source}: {what} must be {n} numbers, got {value!r}") from None
    if not all(math.isfinite(v) for v in out):
        raise MapError(f"{source}: {what} must be finite, got {value!r}")
    return out


def _read_yaml(path: Path, source: str) -> dict[str, Any]:
    import yaml

    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise MapError(f"{source}: cannot read: {err.strerror or err}") from None
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise MapError(f"{source}: not valid YAML: {first}") from None
    if not isinstance(data, dict):
        raise MapError(f"{source}: must be a YAML mapping of map_server keys")
    return data


def _number(data: dict[str, Any], key: str, source: str, default: float | None = None) -> float:
    if key not in data:
        if default is None:
            raise MapError(f"{source}: missing key {key!r}")
        return default
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MapError(f"{source}: {key} must be a number, got {value!r}")
    return float(value)


def occupancy(yaml_path: Path) -> tuple[np.ndarray, np.ndarray, float, tuple[float, ...], str]:
    """(occupied, free) boolean grids with row 0 at the bottom, resolution, origin, name."""
    from PIL import Image, UnidentifiedImageError

    source = str(yaml_path)
    if not yaml_path.is_file():
        raise MapError(f"{source}: map file does not exist")
    data = _read_yaml(yaml_path, source)
    image = data.get("image")
    if not isinstance(image, str) or not image:
        raise MapError(f"{source}: missing key 'image' (the PGM/PNG file)")
    resolution = _number(data, "resolution", source)
    if resolution <= 0:
        raise MapError(f"{source}: resolution must be > 0 m per cell, got {resolution:g}")
    origin = _numbers(data.get("origin", [0.0, 0.0, 0.0]), 3, "origin [x, y, yaw]", source)
    negate = data.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise MapError(f"{source}: negate must be 0 or 1, got {negate!r}")
    occ_t = _number(data, "occupied_thresh", source, 0.65)
    free_t = _number(data, "free_thresh", source, 0.25)
    if not 0.0 <= free_t < occ_t <= 1.0:
        raise MapError(
            f"{source}: need 0 <= free_thresh < occupied_thresh <= 1, "
            f"got free_thresh={free_t:g}, occupied_thresh={occ_t:g}"
        )
    mode = data.get("mode", "trinary")
    if mode not in ("trinary", "scale"):
        raise MapError(f"{source}: mode {mode!r} is not supported (trinary or scale)")
    img_path = (yaml_path.parent / image) if not Path(image).is_absolute() else Path(image)
    if not img_path.is_file():
        raise MapError(f"{source}: image {image!r} does not exist ({img_path})")
    try:
        with Image.open(img_path) as im:
            im.load()
            if im.width * im.height > MAX_CELLS:
                raise MapError(f"{source}: image {image!r} has more than {MAX_CELLS:,} cells")
            if im.mode in ("L", "I", "I;16", "F", "P", "1"):
                grey = np.asarray(im.convert("L"), dtype=np.float64)
            else:
                rgb = np.asarray(im.convert("RGB"), dtype=np.float64)
                grey = rgb.mean(axis=2)
    except MapError:
        raise
    except (UnidentifiedImageError, OSError, ValueError) as err:
        raise MapError(f"{source}: image {image!r} cannot be read: {err}") from None
    if grey.ndim != 2 or grey.shape[0] < 2 or grey.shape[1] < 2:
        raise MapError(f"{source}: image {image!r} must be at least 2 x 2 cells")
    p = grey / 255.0 if negate else (255.0 - grey) / 255.0
    occupied = np.flipud(p > occ_t)
    free = np.flipud(p < free_t)
    if not free.any():
        raise MapError(f"{source}: image {image!r} has no free cells")
    return occupied, free, resolution, origin, yaml_path.stem


def cells_to_polygons(mask: np.ndarray) -> shapely.Geometry:
    """The union of the True cells (unit squares, row r at y in [r, r+1]) as one geometry."""
    boxes = []
    for r in np.flatnonzero(mask.any(axis=1)):
        row = np.concatenate([[False], mask[r], [False]]).astype(np.int8)
        edges = np.flatnonzero(np.diff(row))
        for a, b in zip(edges[0::2], edges[1::2], strict=True):
            boxes.append(shapely.box(a, r, b, r + 1))
    if not boxes:
        return shapely.Polygon()
    return shapely.union_all(boxes)


def _simplify(geom: shapely.Geometry) -> shapely.Geometry:
    """To a tolerance of one cell; first without the collinear vertices the cell edges leave,
    which would otherwise anchor chords that cut a corner off."""
    return shapely.simplify(shapely.simplify(geom, 0.0), 1.0, preserve_topology=True)


def _parts(geom: shapely.Geometry) -> list[shapely.Polygon]:
    return [g for g in shapely.get_parts(geom) if isinstance(g, shapely.Polygon) and g.area > 0]


def _to_metres(geom: shapely.Geometry, resolution: float, origin: tuple[float, ...]) -> Any:
    x0, y0, yaw = origin
    g = affinity.scale(geom, resolution, resolution, origin=(0, 0))
    if yaw:
        g = affinity.rotate(g, yaw, origin=(0, 0), use_radians=True)
    return affinity.translate(g, x0, y0)


def _polygon_json(poly: shapely.Polygon) -> list[list[list[float]]]:
    rings = [poly.exterior, *poly.interiors]
    return [[[round(x, 6), round(y, 6)] for x, y in r.coords] for r in rings]


def _sites(
    yaml_path: Path, base: str | None, spawn: str | None
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    side = side_file(yaml_path)
    sdata: dict[str, Any] = {}
    if (base is None or spawn is None) and side.is_file():
        sdata = _read_yaml(side, str(side))
    if (base is None and "base" not in sdata) or (spawn is None and "spawn" not in sdata):
        raise MapError(
            f"{yaml_path}: a map_server map needs the base and the spawn: give --base X,Y and "
            f"--spawn X,Y,R, or write them in {side.name} (base: [x, y], spawn: [x, y, r])"
        )
    b = _numbers(base, 2, "--base X,Y", "--base") if base is not None else None
    s = _numbers(spawn, 3, "--spawn X,Y,R", "--spawn") if spawn is not None else None
    b = b or _numbers(sdata["base"], 2, "base [x, y]", str(side))
    s = s or _numbers(sdata["spawn"], 3, "spawn [x, y, r]", str(side))
    return b, s


def to_geojson(
    yaml_path: str | Path, base: str | None = None, spawn: str | None = None
) -> dict[str, Any]:
    """The map_server map as a relayswarm GeoJSON FeatureCollection (DESIGN section 5)."""
    path = Path(yaml_path)
    occupied, free, res, origin, name = occupancy(path)
    b, s = _sites(path, base, spawn)
    walls = _simplify(cells_to_polygons(occupied))
    known_mask = occupied | free
    if known_mask.all():
        h, w = known_mask.shape
        outline: shapely.Polygon = shapely.box(0, 0, w, h)
        pockets: list[shapely.Polygon] = []
    else:
        known = _parts(cells_to_polygons(known_mask))
        biggest = max(known, key=lambda g: g.area)
        outline = shapely.Polygon(biggest.exterior)
        unknown = shapely.difference(outline, biggest)  # the holes of the known area
        pockets = [g for g in _parts(_simplify(unknown)) if g.area >= 1]
    outline = _simplify(outline)
    features: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "properties": {"kind": "boundary"},
            "geometry": {
                "type": "Polygon",
                "coordinates": _polygon_json(_to_metres(outline, res, origin)),
            },
        }
    ]
    for kind, parts in (("wall", _parts(walls)), ("obstacle", pockets)):
        for poly in parts:
            poly = shapely.make_valid(_to_metres(poly, res, origin))
            for piece in _parts(poly):
                features.append(
                    {
                        "type": "Feature",
                        "properties": {"kind": kind},
                        "geometry": {"type": "Polygon", "coordinates": _polygon_json(piece)},
                    }
                )
    features.append(
        {
            "type": "Feature",
            "properties": {"kind": "base"},
            "geometry": {"type": "Point", "coordinates": [b[0], b[1]]},
        }
    )
    features.append(
        {
            "type": "Feature",
            "properties": {"kind": "spawn", "radius": s[2]},
            "geometry": {"type": "Point", "coordinates": [s[0], s[1]]},
        }
    )
    return {"type": "FeatureCollection", "name": name, "features": features}
