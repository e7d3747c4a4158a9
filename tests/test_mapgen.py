"""The building generator (`relayswarm maps generate`, worldserver/mapgen.py): usable floors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import shapely

from common.scenario import load
from worldserver.mapgen import STYLES, MapGenError, generate, generate_text
from worldserver.maps import MapModel, load_map, parse_map
from worldserver.world import World

SEEDS = (1, 2, 3, 7, 101, 120)
CLEARANCE_M = 0.21  # a robot (radius 0.2 m) and a hair


def free_space(model: MapModel) -> shapely.Geometry:
    """Where a robot's centre may be, from the loaded map (not the generator's own view)."""
    assert model.boundary is not None
    inner = model.boundary.buffer(-CLEARANCE_M, join_style="mitre")
    grown = shapely.buffer([s.footprint for s in model.solids], CLEARANCE_M)
    return inner.difference(shapely.union_all(grown))


@pytest.mark.parametrize("style", STYLES)
@pytest.mark.parametrize("seed", SEEDS)
def test_every_floor_loads_is_one_region_and_holds_20_robots(style: str, seed: int) -> None:
    doc = generate(seed, style)
    model = parse_map(doc, f"{style}-{seed}")
    assert model.boundary is not None and 2_000.0 <= model.area_m2 <= 5_000.0  # type: ignore[operator]
    parts = [p for p in shapely.get_parts(free_space(model)) if p.area > 0.05]
    assert len(parts) == 1, f"{len(parts)} separate free regions"
    assert parts[0].contains(model.spawn.centroid)
    assert parts[0].contains(shapely.Point(model.base))
    # the world places 20 robots in the spawn, 0.6 m apart and clear of walls (else it raises)
    World(load("office").with_overrides(robots=20, seed=seed), model)
    x0, y0, x1, y1 = doc["entry_room"]
    assert shapely.box(x0, y0, x1, y1).contains(model.spawn)
    assert shapely.box(x0, y0, x1, y1).contains(shapely.Point(model.base))
    kinds = [f["properties"]["kind"] for f in doc["features"]]
    assert kinds.count("wall") >= 10 and kinds.count("obstacle") >= 3


@pytest.mark.parametrize("style", STYLES)
def test_same_seed_same_file_other_seed_other_floor(style: str) -> None:
    assert generate_text(5, style) == generate_text(5, style)
    assert generate_text(5, style) != generate_text(6, style)


@pytest.mark.parametrize("area", [1_000.0, 2_500.0, 8_000.0])
def test_area_is_as_asked(area: float) -> None:
    model = parse_map(generate(3, "office", area), "x")
    assert model.area_m2 == pytest.approx(area, rel=1e-6)


def test_bad_input_names_the_option() -> None:
    with pytest.raises(MapGenError, match="--style 'castle'"):
        generate(1, "castle")
    with pytest.raises(MapGenError, match="--area"):
        generate(1, "office", 10.0)


@pytest.mark.e2e
def test_cli_writes_a_map_run_accepts(tmp_path: Path) -> None:
    out = tmp_path / "floor.geojson"
    cmd = [sys.executable, "-m", "relayswarm", "maps", "generate", "--seed", "4"]
    done = subprocess.run(
        [*cmd, "--style", "hospital", "--area", "3000", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert load_map(str(out)).area_m2 == pytest.approx(3000.0)
    assert json.loads(out.read_text())["name"] == "gen-hospital-4"
    bad = subprocess.run(
        [*cmd, "--style", "castle", "--out", str(out)], capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2 and "castle" in bad.stderr.strip().splitlines()[-1]
