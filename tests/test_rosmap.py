"""ROS map_server maps (YAML + PGM/PNG): occupancy grids -> walls in metres, and runs on them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
from PIL import Image

from tests.conftest import read_result, relayswarm
from worldserver.maps import MapError, load_map, load_rosmap
from worldserver.rosmap import to_geojson

FREE, OCCUPIED, UNKNOWN = 254, 0, 205  # what map_saver writes


def _write(
    tmp: Path,
    grid: np.ndarray,
    name: str = "m",
    suffix: str = ".pgm",
    sites: str | None = "base: [1.0, 1.0]\nspawn: [2.0, 1.5, 0.5]\n",
    **yaml: object,
) -> Path:
    """grid row 0 = the image's top row, as in the file."""
    Image.fromarray(grid.astype(np.uint8), mode="L").save(tmp / f"{name}{suffix}")
    keys = {
        "image": f"{name}{suffix}",
        "mode": "trinary",
        "resolution": 0.25,
        "origin": "[0.0, 0.0, 0.0]",
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.25,
        **yaml,
    }
    path = tmp / f"{name}.yaml"
    path.write_text("".join(f"{k}: {v}\n" for k, v in keys.items()))
    if sites is not None:
        (tmp / f"{name}.relayswarm.yaml").write_text(sites)
    return path


def _room(w: int = 40, h: int = 20) -> np.ndarray:
    """A room of w x h cells: a one-cell wall all round, an inner wall at x = 20 with a door."""
    g = np.full((h, w), FREE)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = OCCUPIED
    g[:, 20] = OCCUPIED
    g[8:12, 20] = FREE  # the door, rows 8..11 from the top
    return g


def _cell_centre(
    col: int, row_from_top: int, h: int, res: float, origin=(0.0, 0.0)
) -> shapely.Point:
    return shapely.Point(origin[0] + (col + 0.5) * res, origin[1] + (h - row_from_top - 0.5) * res)


def test_grid_made_here_loads_with_walls_where_the_occupied_cells_are(tmp_path: Path) -> None:
    g = _room()
    m = load_map(_write(tmp_path, g))
    h, w = g.shape
    assert m.boundary is not None and m.boundary.area == pytest.approx(w * h * 0.25**2)
    walls = shapely.union_all([s.footprint for s in m.solids if s.kind == "wall"])
    for row, col in zip(*np.nonzero(g == OCCUPIED), strict=True):  # within the 1-cell tolerance
        assert walls.distance(_cell_centre(col, row, h, 0.25)) <= 0.25
    for row, col in zip(*np.nonzero(g == FREE), strict=True):
        assert not walls.buffer(-0.25).contains(_cell_centre(col, row, h, 0.25))
    exact = shapely.union_all(
        [shapely.box(c * 0.25, (h - r - 1) * 0.25, (c + 1) * 0.25, (h - r) * 0.25)
         for r, c in zip(*np.nonzero(g == OCCUPIED), strict=True)]
    )  # fmt: skip
    assert walls.hausdorff_distance(exact) <= 0.25 + 1e-9  # simplified to one cell, no more
    door = _cell_centre(20, 10, h, 0.25)
    assert walls.distance(door) > 0.3
    # merged: the outer ring and the inner wall are a handful of polygons, not 150 cells
    assert len(m.solids) <= 3
    assert m.base == (1.0, 1.0) and m.spawn.area == pytest.approx(np.pi * 0.25, rel=0.02)
    assert m.name == "m"


def test_origin_resolution_and_negate(tmp_path: Path) -> None:
    g = _room()
    a = load_map(_write(tmp_path, g, "a"))
    b = load_map(
        _write(
            tmp_path, 255 - g, "b", negate=1, resolution=0.5, origin="[-3.0, 2.0, 0.0]",
            sites="base: [-1.0, 4.0]\nspawn: [1.0, 4.0, 0.5]\n",
        )
    )  # fmt: skip
    wa = shapely.union_all([s.footprint for s in a.solids])
    wb = shapely.union_all([s.footprint for s in b.solids])
    moved = shapely.affinity.translate(shapely.affinity.scale(wa, 2, 2, origin=(0, 0)), -3, 2)
    assert moved.symmetric_difference(wb).area == pytest.approx(0.0, abs=1e-9)


def test_yaw_rotates_the_map_about_its_origin(tmp_path: Path) -> None:
    g = _room()
    m = load_map(
        _write(tmp_path, g, origin="[0.0, 0.0, 1.5707963267948966]",
               sites="base: [-1.0, 1.0]\nspawn: [-1.5, 2.0, 0.4]\n")
    )  # fmt: skip
    minx, miny, maxx, maxy = m.boundary.bounds
    assert (minx, miny, maxx, maxy) == pytest.approx((-5.0, 0.0, 0.0, 10.0), abs=1e-9)


def _real_layout(tmp: Path, suffix: str = ".pgm") -> Path:
    """Like ROS map_saver's output (free 254, occupied 0, unknown 205 and free_thresh 0.196, so
    that 205 reads as unknown): 0.05 m cells, origin at (-10, -10), unknown (205) all round a
    building with 3-cell walls, three rooms off a corridor, doors; a small table inside."""
    g = np.full((300, 400), UNKNOWN)
    g[20:281, 20:381] = OCCUPIED
    g[23:278, 23:378] = FREE
    g[150:153, 23:378] = OCCUPIED  # corridor wall
    g[150:153, 60:80] = g[150:153, 200:220] = FREE  # doors
    for x in (140, 260):
        g[153:278, x : x + 3] = OCCUPIED
        g[200:220, x : x + 3] = FREE
    g[60:80, 300:330] = OCCUPIED  # a table
    g[100:104, 100:104] = UNKNOWN  # a pocket the scan never saw
    text = (
        f"image: building{suffix}\nmode: trinary\nresolution: 0.05\n"
        "origin: [-10, -10, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    Image.fromarray(g.astype(np.uint8), mode="L").save(tmp / f"building{suffix}")
    (tmp / "building.yaml").write_text(text)
    (tmp / "building.relayswarm.yaml").write_text("base: [-7.5, 2.0]\nspawn: [-5.5, 2.0, 1.2]\n")
    return tmp / "building.yaml"


@pytest.mark.parametrize("suffix", [".pgm", ".png"])
def test_a_real_map_server_layout_loads(tmp_path: Path, suffix: str) -> None:
    m = load_map(_real_layout(tmp_path, suffix))
    assert m.boundary is not None
    # the known area: 361 x 261 cells of 5 cm
    assert m.boundary.area == pytest.approx(361 * 261 * 0.05**2, rel=0.01)
    kinds = sorted(s.kind for s in m.solids)
    assert kinds.count("obstacle") == 1  # the unseen pocket
    walls = shapely.union_all([s.footprint for s in m.solids if s.kind == "wall"])
    table = shapely.box(
        -10 + 300 * 0.05, -10 + (300 - 80) * 0.05, -10 + 330 * 0.05, -10 + 240 * 0.05
    )
    assert walls.covers(table.buffer(-0.01))
    door = shapely.Point(-10 + 70 * 0.05, -10 + (300 - 151.5) * 0.05)
    assert not walls.contains(door)


@pytest.mark.e2e
def test_a_short_run_on_a_map_server_map_covers_it(tmp_path: Path) -> None:
    path = _real_layout(tmp_path)
    out = tmp_path / "run"
    r = relayswarm(
        "run", "--transport", "inproc", "--map", str(path), "--robots", "5", "--max-time", "120",
        "--out", str(out),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    res = read_result(out)
    assert res["map"] == "building"
    assert res["coverage_fraction"] > 0.95  # an 18 x 13 m building, 20 m radio range
    assert res["distance_travelled_m"] > 5.0
    m = load_map(path)
    for robot in res["robots_final"]:
        assert m.boundary.covers(shapely.Point(robot["x"], robot["y"]))


@pytest.mark.e2e
def test_base_and_spawn_options_reach_the_world_process(tmp_path: Path) -> None:
    path = _real_layout(tmp_path)
    (tmp_path / "building.relayswarm.yaml").unlink()
    out = tmp_path / "run"
    r = relayswarm(
        "run", "--map", str(path), "--base", "-7.5,2", "--spawn", "-5.5,2,1.2", "--robots", "3",
        "--max-time", "1", "--out", str(out),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    for robot in read_result(out)["robots_final"]:
        assert (robot["x"] + 5.5) ** 2 + (robot["y"] - 2.0) ** 2 < (1.2 + 0.5) ** 2


def _cli_error(tmp: Path, path: Path, *extra: str) -> str:
    r = relayswarm("run", "--transport", "inproc", "--map", str(path), "--max-time", "1", *extra)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.mark.e2e
def test_bad_map_server_files_exit_2_with_one_line(tmp_path: Path) -> None:
    good = _write(tmp_path, _room(), "good")
    assert "no such" in _cli_error(tmp_path, tmp_path / "nope.yaml") or "does not exist" in (
        _cli_error(tmp_path, tmp_path / "nope.yaml")
    )
    # the image is missing
    (tmp_path / "good.pgm").rename(tmp_path / "gone.pgm")
    assert "image 'good.pgm' does not exist" in _cli_error(tmp_path, good)
    # a truncated image: the header says 40 x 20, the data is short
    (tmp_path / "good.pgm").write_bytes(b"P5\n40 20\n255\n" + bytes(100))
    assert "cannot be read" in _cli_error(tmp_path, good)
    # no free cells
    nofree = _write(tmp_path, np.full((20, 40), OCCUPIED), "nofree")
    assert "no free cells" in _cli_error(tmp_path, nofree)
    # thresholds the wrong way round, a bad resolution, an unknown mode
    assert "free_thresh <" in _cli_error(tmp_path, _write(tmp_path, _room(), "t", free_thresh=0.9))
    assert "resolution" in _cli_error(tmp_path, _write(tmp_path, _room(), "r", resolution=-1))
    assert "mode 'raw'" in _cli_error(tmp_path, _write(tmp_path, _room(), "raw", mode="raw"))
    # not YAML, not a mapping
    (tmp_path / "junk.yaml").write_text("image: [unclosed\n")
    assert "not valid YAML" in _cli_error(tmp_path, tmp_path / "junk.yaml")
    # no base/spawn anywhere; a base inside a wall (checked like any map)
    nosites = _write(tmp_path, _room(), "nosites", sites=None)
    assert "--base X,Y" in _cli_error(tmp_path, nosites)
    assert "lies inside wall" in _cli_error(
        tmp_path, nosites, "--base", "0.1,0.1", "--spawn", "2,1.5,0.5"
    )
    assert "--base X,Y must be 2 numbers" in _cli_error(
        tmp_path, nosites, "--base", "1", "--spawn", "2,1.5,0.5"
    )


def test_base_option_needs_a_map_server_map() -> None:
    with pytest.raises(MapError, match="go with a map_server YAML map"):
        load_rosmap("office.geojson", "1,1", "2,2,1")


def test_to_geojson_is_a_valid_relayswarm_map(tmp_path: Path) -> None:
    data = to_geojson(_write(tmp_path, _room()))
    kinds = [f["properties"]["kind"] for f in data["features"]]
    assert kinds.count("boundary") == kinds.count("base") == kinds.count("spawn") == 1
