"""Map contract (DESIGN section 5): the built-in buildings are usable, bad maps fail clearly."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import pytest
import shapely

from worldserver.maps import (
    BUILTIN_MAPS,
    DEFAULT_WALL_THICKNESS_M,
    MapError,
    MapModel,
    load_map,
    parse_map,
)

ROBOT_CLEARANCE_M = 0.25  # a disc a little larger than the office robots (radius 0.2 m)
DOOR_CLOSING_M = 1.1  # growing the solids by this shuts every door (<= 2.2 m) but no corridor

# ---------------------------------------------------------------------------------------------
# helpers


def free_space(model: MapModel, clearance: float) -> shapely.Geometry:
    """Where the centre of a disc of radius ``clearance`` may be."""
    assert model.boundary is not None
    grown = shapely.buffer([s.footprint for s in model.solids], clearance)
    return model.boundary.difference(shapely.union_all(grown))


def regions_with_doors_closed(model: MapModel) -> list[shapely.Polygon]:
    """The rooms (plus corridors and halls) you get when every door gap is shut."""
    return list(shapely.get_parts(free_space(model, DOOR_CLOSING_M)))


def feature(kind: str | None, geometry: dict[str, Any] | None, **props: Any) -> dict[str, Any]:
    properties: dict[str, Any] = dict(props)
    if kind is not None:
        properties["kind"] = kind
    return {"type": "Feature", "properties": properties, "geometry": geometry}


def point(x: float, y: float) -> dict[str, Any]:
    return {"type": "Point", "coordinates": [x, y]}


def line(*pts: tuple[float, float]) -> dict[str, Any]:
    return {"type": "LineString", "coordinates": [list(p) for p in pts]}


def polygon(*pts: tuple[float, float]) -> dict[str, Any]:
    ring = [list(p) for p in pts]
    return {"type": "Polygon", "coordinates": [[*ring, ring[0]]]}


def rect(x0: float, y0: float, x1: float, y1: float) -> dict[str, Any]:
    return polygon((x0, y0), (x1, y0), (x1, y1), (x0, y1))


def small_map() -> dict[str, Any]:
    """A valid 20 x 10 m two-room building: features 0 boundary, 1-3 walls, 4 obstacle, 5 base,
    6 spawn."""
    return {
        "type": "FeatureCollection",
        "features": [
            feature("boundary", rect(0, 0, 20, 10)),
            feature("wall", line((10, 0), (10, 4))),
            feature("wall", line((10, 5.5), (10, 10)), thickness=0.2, attenuation_db=6),
            feature("wall", rect(15, 6, 16, 10)),
            feature("obstacle", rect(17, 1, 18, 2), attenuation_db=1.5),
            feature("base", point(1, 5)),
            feature("spawn", rect(2, 3, 5, 7)),
        ],
    }


def with_feature(index: int, new: dict[str, Any] | None) -> dict[str, Any]:
    """small_map() with feature ``index`` replaced (or deleted when ``new`` is None)."""
    data = small_map()
    if new is None:
        del data["features"][index]
    else:
        data["features"][index] = new
    return data


def with_added(*new: dict[str, Any]) -> dict[str, Any]:
    data = small_map()
    data["features"].extend(new)
    return data


# ---------------------------------------------------------------------------------------------
# built-in maps


@pytest.fixture(scope="module", params=BUILTIN_MAPS)
def builtin(request: pytest.FixtureRequest) -> MapModel:
    return load_map(request.param)


def test_builtin_names() -> None:
    assert BUILTIN_MAPS[:2] == ("open", "office")
    assert {"corridor", "twocorridor", "lshape"} <= set(BUILTIN_MAPS)


def test_every_builtin_loads(builtin: MapModel) -> None:
    assert builtin.name in BUILTIN_MAPS
    assert builtin.spawn.is_valid and builtin.spawn.area > 0
    assert all(s.footprint.is_valid and s.footprint.area > 0 for s in builtin.solids)
    kinds = [s.kind for s in builtin.solids]
    assert kinds == sorted(kinds, key=lambda k: k != "wall"), "walls come before obstacles"
    with pytest.raises(dataclasses.FrozenInstanceError):
        builtin.name = "x"  # type: ignore[misc]


def test_builtin_base_and_spawn_are_inside_and_clear(builtin: MapModel) -> None:
    base = shapely.Point(builtin.base)
    footprints = [s.footprint for s in builtin.solids]
    # clear of walls by more than a robot radius, so every spawned robot starts free
    assert not shapely.intersects(footprints, builtin.spawn.buffer(ROBOT_CLEARANCE_M)).any()
    assert not shapely.intersects(footprints, base.buffer(ROBOT_CLEARANCE_M)).any()
    if builtin.boundary is not None:
        assert builtin.boundary.contains(builtin.spawn.buffer(ROBOT_CLEARANCE_M))
        assert builtin.boundary.contains(base.buffer(ROBOT_CLEARANCE_M))
        assert builtin.area_m2 == pytest.approx(builtin.boundary.area)
        assert builtin.bounds() == builtin.boundary.bounds


def test_builtin_free_space_is_one_piece(builtin: MapModel) -> None:
    """A robot can reach every room: the free space for a 0.25 m disc is connected and every
    room (a region left when the doors are shut) has room for the disc."""
    if builtin.boundary is None:
        pytest.skip("open space")
    free = free_space(builtin, ROBOT_CLEARANCE_M)
    assert free.geom_type == "Polygon", f"{builtin.name}: free space falls apart"
    assert free.contains(builtin.spawn)
    regions = regions_with_doors_closed(builtin)
    probes = [r.representative_point() for r in regions]
    assert shapely.contains(free, probes).all()


def test_open_map() -> None:
    m = load_map("open")
    assert m.boundary is None and m.area_m2 is None and m.solids == ()
    assert m.base == (0.0, 0.0)
    assert m.spawn.centroid.distance(shapely.Point(0, 0)) < 1e-9
    radius = math.sqrt(m.spawn.area / math.pi)
    assert 3.0 <= radius <= 4.0
    # 20 robots on a 1 m hexagonal grid, none closer than 1 m to the base, fit in the spawn disc
    sites = [
        shapely.Point(i + (j % 2) / 2, j * math.sqrt(3) / 2)
        for i in range(-5, 6)
        for j in range(-5, 6)
    ]
    fits = [p for p in sites if m.spawn.contains(p) and p.distance(shapely.Point(m.base)) >= 1.0]
    assert len(fits) >= 20
    minx, miny, maxx, maxy = m.bounds()
    assert minx < 0 < maxx and miny < 0 < maxy


def test_office_matches_the_paper() -> None:
    m = load_map("office")
    assert m.area_m2 == pytest.approx(3000.0)
    assert m.bounds() == (0.0, 0.0, 100.0, 30.0)
    regions = regions_with_doors_closed(m)
    # 14 rooms + the entry hall + the corridor
    assert len(regions) == 16
    rooms = [r for r in regions if r.area < 300]
    assert len(rooms) >= 8
    entry = next(r for r in regions if r.contains(shapely.Point(m.base)))
    assert entry.bounds[2] <= 12.0, "the entry hall is at the west end"
    assert entry.contains(m.spawn)
    assert m.spawn.area >= 16.0 - 1e-9  # 20 robots of radius 0.2 at 0.6 m spacing
    # the corridor is open end to end and a 0.25 m disc rolls along its axis
    free = free_space(m, ROBOT_CLEARANCE_M)
    assert free.contains(shapely.LineString([(12.5, 15.0), (99.5, 15.0)]))
    walls = [s for s in m.solids if s.kind == "wall"]
    assert walls and all(s.attenuation_db is None for s in walls)
    # interior walls are straight 0.15 m bars: perimeter 2 (L + t), area L t
    t = DEFAULT_WALL_THICKNESS_M
    assert all(s.footprint.area == pytest.approx((s.footprint.length / 2 - t) * t) for s in walls)


@pytest.mark.parametrize(
    ("name", "size", "rooms"),
    [("corridor", (120, 12), 25), ("twocorridor", (80, 50), 26), ("lshape", None, 19)],
)
def test_other_buildings(name: str, size: tuple[int, int] | None, rooms: int) -> None:
    m = load_map(name)
    assert m.boundary is not None
    if size is not None:
        assert m.bounds() == (0.0, 0.0, float(size[0]), float(size[1]))
        assert m.area_m2 == pytest.approx(size[0] * size[1])
    # rooms (the entry room included) plus at least one corridor
    assert len(regions_with_doors_closed(m)) >= rooms + 1


def test_lshape_is_not_a_rectangle_and_has_debris() -> None:
    m = load_map("lshape")
    assert m.boundary is not None
    assert m.boundary.area < m.boundary.envelope.area * 0.9
    obstacles = [s for s in m.solids if s.kind == "obstacle"]
    assert len(obstacles) >= 3
    assert any(s.attenuation_db is not None and s.attenuation_db > 0 for s in obstacles)


# ---------------------------------------------------------------------------------------------
# parsing details of a valid map


def test_small_map_model() -> None:
    m = parse_map(small_map(), "small")
    assert m.name == "small"
    assert m.base == (1.0, 5.0)
    assert [(s.kind, s.feature) for s in m.solids] == [
        ("wall", 1),
        ("wall", 2),
        ("wall", 3),
        ("obstacle", 4),
    ]
    w1, w2, w3, obstacle = m.solids
    # LineString wall: default thickness, flat caps (no overhang past the end points)
    assert w1.footprint.bounds == pytest.approx((9.925, 0.0, 10.075, 4.0))
    assert w1.attenuation_db is None
    assert w2.footprint.bounds == pytest.approx((9.9, 5.5, 10.1, 10.0))
    assert w2.attenuation_db == 6.0
    assert w3.footprint.equals(shapely.box(15, 6, 16, 10))
    assert obstacle.attenuation_db == 1.5
    assert m.spawn.equals(shapely.box(2, 3, 5, 7))
    assert m.area_m2 == 200.0


def test_mitre_joins_and_point_spawn_and_z_and_name() -> None:
    data = {
        "type": "FeatureCollection",
        "name": "corner",
        "features": [
            feature("wall", line((0, 0), (4, 0), (4, 4)), thickness=0.2),
            feature("base", {"type": "Point", "coordinates": [10, 10, 1.5]}),
            feature("spawn", point(10, 5), radius=2),
        ],
    }
    m = parse_map(data, "corner.geojson")
    assert m.name == "corner"
    (wall,) = m.solids
    # a mitred corner is square: the footprint is exactly the L of two 0.2 m bars
    expected = shapely.union_all([shapely.box(0, -0.1, 4.1, 0.1), shapely.box(3.9, -0.1, 4.1, 4)])
    assert wall.footprint.symmetric_difference(expected).area < 1e-9
    assert m.base == (10.0, 10.0)
    assert m.spawn.area == pytest.approx(math.pi * 4, rel=0.01)
    assert m.boundary is None and m.area_m2 is None
    minx, miny, maxx, maxy = m.bounds()
    assert (minx, miny) == pytest.approx((0.0, -0.1))
    assert (maxx, maxy) == pytest.approx((12.0, 10.0))


def test_load_map_from_a_path(tmp_path: Path) -> None:
    path = tmp_path / "building.geojson"
    path.write_text("\ufeff" + json.dumps(small_map()), encoding="utf-8")
    m = load_map(str(path))
    assert m.name == "building"
    assert load_map(path) == m


def test_parse_map_does_not_mutate_its_input() -> None:
    data = small_map()
    before = copy.deepcopy(data)
    parse_map(data, "x")
    assert data == before


# ---------------------------------------------------------------------------------------------
# bad maps: each a MapError with one line naming the problem and the feature


def raises(data: object, *fragments: str) -> str:
    with pytest.raises(MapError) as info:
        parse_map(data, "bad.geojson")
    message = str(info.value)
    assert message.startswith("bad.geojson: ")
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.geojson"
    with pytest.raises(MapError, match=r"nope\.geojson: map file does not exist"):
        load_map(str(path))
    with pytest.raises(MapError, match="not a file"):
        load_map(str(tmp_path))


def test_unknown_builtin_name() -> None:
    with pytest.raises(MapError, match=r"unknown map 'offfice'.*open, office"):
        load_map("offfice")


def test_not_json(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text('{"type": "FeatureCollection", "features": [', encoding="utf-8")
    with pytest.raises(MapError, match=r"broken\.json: not valid JSON: .* line 1 column"):
        load_map(str(path))
    binary = tmp_path / "binary.geojson"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(MapError, match="not valid JSON"):
        load_map(str(binary))


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        ([], "top level is an array"),
        ("text", "top level is a string"),
        ({"type": "Feature", "properties": {"kind": "base"}}, "type is 'Feature'"),
        ({"features": []}, "no 'type' member"),
        ({"type": "FeatureCollection"}, "'features' must be a list"),
        ({"type": "FeatureCollection", "features": {}}, "'features' must be a list"),
    ],
)
def test_not_a_feature_collection(data: object, fragment: str) -> None:
    raises(data, fragment)


def test_feature_that_is_not_a_feature() -> None:
    raises(with_feature(3, [1, 2]), "feature 3: not a GeoJSON Feature")  # type: ignore[arg-type]
    raises(with_feature(3, {"properties": {"kind": "wall"}}), "feature 3: not a GeoJSON Feature")


@pytest.mark.parametrize(
    "new",
    [
        feature(None, line((1, 1), (2, 2))),
        {"type": "Feature", "properties": None, "geometry": line((1, 1), (2, 2))},
        {"type": "Feature", "geometry": line((1, 1), (2, 2))},
    ],
)
def test_feature_without_kind(new: dict[str, Any]) -> None:
    raises(with_feature(2, new), "feature 2: has no properties.kind", "known kinds: boundary, wall")


@pytest.mark.parametrize("kind", ["door", "Wall", 3, None])
def test_unknown_kind(kind: object) -> None:
    new = {"type": "Feature", "properties": {"kind": kind}, "geometry": point(3, 3)}
    raises(
        with_feature(2, new),
        f"feature 2: unknown kind {kind!r}",
        "known kinds: boundary, wall, obstacle, base, spawn",
    )


@pytest.mark.parametrize(
    ("index", "new", "fragments"),
    [
        (
            5,
            feature("base", rect(1, 1, 2, 2)),
            ("feature 5 (base)", "must be Point, got 'Polygon'"),
        ),
        (
            1,
            feature("wall", point(3, 3)),
            ("feature 1 (wall)", "LineString or Polygon, got 'Point'"),
        ),
        (4, feature("obstacle", line((1, 1), (3, 1))), ("feature 4 (obstacle)", "must be Polygon")),
        (0, feature("boundary", point(0, 0)), ("feature 0 (boundary)", "must be Polygon")),
        (6, feature("spawn", line((3, 3), (4, 4))), ("feature 6 (spawn)", "Polygon or Point")),
        (4, feature("obstacle", None), ("feature 4 (obstacle)", "has no geometry")),
        (
            4,
            feature("obstacle", {"type": "MultiPolygon", "coordinates": []}),
            ("feature 4 (obstacle)", "got 'MultiPolygon'"),
        ),
    ],
)
def test_wrong_geometry_type(index: int, new: dict[str, Any], fragments: tuple[str, ...]) -> None:
    raises(with_feature(index, new), *fragments)


def test_self_intersecting_polygon() -> None:
    bowtie = polygon((16, 1), (18, 3), (18, 1), (16, 3))
    raises(
        with_feature(4, feature("obstacle", bowtie)), "feature 4 (obstacle)", "Self-intersection"
    )
    raises(
        with_feature(0, feature("boundary", polygon((0, 0), (20, 10), (20, 0), (0, 10)))),
        "feature 0 (boundary)",
        "invalid polygon",
    )


def test_malformed_polygon_rings() -> None:
    unclosed = {"type": "Polygon", "coordinates": [[[16, 1], [18, 1], [18, 3], [16, 3]]]}
    raises(with_feature(4, feature("obstacle", unclosed)), "feature 4 (obstacle)", "not closed")
    short = {"type": "Polygon", "coordinates": [[[16, 1], [18, 1], [16, 1]]]}
    raises(with_feature(4, feature("obstacle", short)), "feature 4 (obstacle)", "at least 4")
    empty = {"type": "Polygon", "coordinates": []}
    raises(with_feature(4, feature("obstacle", empty)), "feature 4 (obstacle)", "list of rings")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_coordinates(bad: float) -> None:
    raises(
        with_feature(1, feature("wall", line((10, 0), (10, bad)))), "feature 1 (wall)", "non-finite"
    )
    raises(with_feature(5, feature("base", point(bad, 5))), "feature 5 (base)", "non-finite")


def test_non_finite_coordinates_from_a_file(tmp_path: Path) -> None:
    text = json.dumps(small_map()).replace("[1, 5]", "[1, Infinity]")
    assert "Infinity" in text
    path = tmp_path / "inf.geojson"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(MapError, match=r"feature 5 \(base\).*non-finite"):
        load_map(str(path))


@pytest.mark.parametrize("coords", [["1", 5], [1], [1, 2, 3, 4], [True, 5], "1,5", None, [[1, 5]]])
def test_malformed_positions(coords: object) -> None:
    new = feature("base", {"type": "Point", "coordinates": coords})
    raises(with_feature(5, new), "feature 5 (base)", "coordinates")


def test_zero_length_wall() -> None:
    raises(
        with_feature(1, feature("wall", line((3, 3), (3, 3)))), "feature 1 (wall)", "zero length"
    )
    raises(
        with_feature(
            1,
            feature(
                "wall",
                line(
                    (3, 3),
                ),
            ),
        ),
        "feature 1 (wall)",
        "at least 2",
    )


@pytest.mark.parametrize(
    ("props", "fragment"),
    [
        ({"thickness": 0}, "thickness must be > 0"),
        ({"thickness": -0.1}, "thickness must be > 0"),
        ({"thickness": "thick"}, "thickness must be a number"),
        ({"thickness": True}, "thickness must be a number"),
        ({"thickness": math.nan}, "thickness must be finite"),
        ({"attenuation_db": -1}, "attenuation_db must be >= 0"),
        ({"attenuation_db": "loud"}, "attenuation_db must be a number"),
        ({"attenuation_db": [3]}, "attenuation_db must be a number"),
        ({"attenuation_db": math.inf}, "attenuation_db must be finite"),
    ],
)
def test_bad_wall_properties(props: dict[str, Any], fragment: str) -> None:
    raises(
        with_feature(1, feature("wall", line((10, 0), (10, 4)), **props)),
        "feature 1 (wall)",
        fragment,
    )


def test_bad_obstacle_attenuation() -> None:
    raises(
        with_feature(4, feature("obstacle", rect(17, 1, 18, 2), attenuation_db=-3)),
        "feature 4 (obstacle)",
        "attenuation_db must be >= 0",
    )


def test_base_and_spawn_counts() -> None:
    raises(with_feature(5, None), "no base feature", "exactly one")
    raises(with_feature(6, None), "no spawn feature", "exactly one")
    raises(with_added(feature("base", point(3, 5))), "feature 7 (base)", "second base", "feature 5")
    raises(with_added(feature("spawn", rect(2, 8, 3, 9))), "feature 7 (spawn)", "second spawn")
    raises(
        with_added(feature("boundary", rect(0, 0, 30, 30))), "feature 7 (boundary)", "at most one"
    )


@pytest.mark.parametrize(
    ("props", "fragment"),
    [
        ({}, "needs properties.radius"),
        ({"radius": 0}, "radius must be > 0"),
        ({"radius": -2}, "radius must be > 0"),
        ({"radius": "big"}, "radius must be a number"),
    ],
)
def test_point_spawn_needs_a_positive_radius(props: dict[str, Any], fragment: str) -> None:
    raises(with_feature(6, feature("spawn", point(4, 5), **props)), "feature 6 (spawn)", fragment)


@pytest.mark.parametrize(
    ("spawn", "fragments"),
    [
        (rect(8, 1, 12, 3), ("overlaps wall feature 1",)),
        (rect(16.5, 0.5, 17.5, 1.5), ("overlaps obstacle feature 4",)),
        (rect(14, 7, 15.5, 8), ("overlaps wall feature 3",)),  # a Polygon wall
        (rect(-1, 3, 2, 7), ("lies partly outside the boundary", "feature 0")),
        (rect(30, 3, 32, 7), ("lies outside the boundary",)),
    ],
)
def test_spawn_must_be_clear_and_inside(spawn: dict[str, Any], fragments: tuple[str, ...]) -> None:
    raises(with_feature(6, feature("spawn", spawn)), "feature 6 (spawn)", *fragments)


def test_point_spawn_disc_is_checked() -> None:
    raises(
        with_feature(6, feature("spawn", point(9, 2), radius=1.5)),
        "feature 6 (spawn)",
        "overlaps wall feature 1",
    )
    m = parse_map(with_feature(6, feature("spawn", point(5, 5), radius=1.5)), "ok")
    assert m.spawn.area == pytest.approx(math.pi * 1.5**2, rel=0.01)


def test_base_must_be_clear_and_inside() -> None:
    raises(
        with_feature(5, feature("base", point(10, 2))), "feature 5 (base)", "inside wall feature 1"
    )
    raises(
        with_feature(5, feature("base", point(17.5, 1.5))),
        "feature 5 (base)",
        "inside obstacle feature 4",
    )
    raises(
        with_feature(5, feature("base", point(-1, 5))), "feature 5 (base)", "outside the boundary"
    )


def test_first_error_wins_in_feature_order() -> None:
    data = with_feature(2, feature("wall", line((1, 1), (2, 2)), thickness=-1))
    data["features"][4] = feature("obstacle", rect(17, 1, 18, 2), attenuation_db=-1)
    raises(data, "feature 2 (wall)", "thickness")
