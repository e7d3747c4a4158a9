"""tools/planned_placement.py, the greedy planner docs/results.md holds the swarm against."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

from common import scenario as scen
from worldserver import metrics
from worldserver.maps import MapModel, Solid, load_map
from worldserver.world import World

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "planned_placement.py"


def _tool():
    spec = importlib.util.spec_from_file_location("planned_placement", TOOL)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


def _corridor() -> tuple[object, object, scen.Scenario]:
    sc = scen.load("office").model_copy(update={"map": "corridor"})
    world_map = load_map("corridor")
    return world_map, World(sc, world_map).channel, sc


@pytest.mark.parametrize("metric", ["disc", "signal"])
def test_every_router_links_to_one_placed_before_and_coverage_only_grows(metric: str) -> None:
    tool = _tool()
    world_map, channel, sc = _corridor()
    level = sc.controller.thresholds_dbm()[0]  # S_a
    plan = tool.place(world_map, channel, 6, level, sc.radio.mean_range_m, metric)
    assert len(plan.positions) == 6
    nodes = np.vstack([np.asarray(world_map.base, dtype=float)[None, :], plan.positions])
    for k, parent in enumerate(plan.parents, start=1):
        assert 0 <= parent < k  # the anchored mode's invariant: a link to one placed before
        rssi = channel.mean_dbm(nodes[parent][None, :], nodes[k][None, :])[0]
        assert rssi >= level - 1e-9
        assert rssi == pytest.approx(plan.link_dbm[k - 1])
    assert all(b >= a for a, b in zip(plan.coverage, plan.coverage[1:], strict=False))
    if metric == "disc":  # the suite's own metric (polygons) agrees with the planner's grid
        exact = metrics.coverage_m2(nodes, sc.radio.mean_range_m, world_map.boundary)
        assert plan.coverage[-1] == pytest.approx(exact / world_map.area_m2, abs=0.02)


def test_a_link_level_binds_the_placement() -> None:
    tool = _tool()
    world_map, channel, sc = _corridor()
    # -50 dBm: about 3.2 m of free space at p0 = -40 dBm, n = 2 (a router per step of that)
    level, exponent = -50.0, sc.radio.path_loss_exponent
    hop = 10 ** ((sc.radio.p0_dbm - level) / (10 * exponent))
    plan = tool.place(world_map, channel, 4, level, sc.radio.mean_range_m)
    base = np.asarray(world_map.base, dtype=float)
    far = max(math.dist(base, p) for p in plan.positions)
    assert far <= 4 * hop + 1e-6
    loose = tool.place(world_map, channel, 4, -64.0, sc.radio.mean_range_m)
    assert loose.coverage[-1] > plan.coverage[-1]


def test_no_router_stands_where_no_robot_can_drive() -> None:
    """A wall across a 100 m hall seals its far half: nothing is placed there, although the
    links through the wall are strong enough and the sealed half is what is left to cover."""
    tool = _tool()
    sc = scen.load("office").model_copy(update={"robots": 8})
    s_a = sc.controller.thresholds_dbm()[0]

    def plan(*walls: tuple[float, float]) -> object:
        """Eight routers in a 100 x 10 m hall with walls at x = 50 over the y spans given."""
        solids = tuple(
            Solid(shapely.box(49.9, y0, 50.1, y1), "wall", None, k)
            for k, (y0, y1) in enumerate(walls)
        )
        hall = MapModel(
            "hall", shapely.box(0, 0, 100, 10), solids, (1.0, 5.0), shapely.box(1, 3, 4, 7)
        )
        return tool.place(hall, World(sc, hall).channel, 8, s_a, sc.radio.mean_range_m)

    sealed = plan((0.0, 10.0))
    assert len(sealed.positions) == 8 and (sealed.positions[:, 0] < 49.9).all()
    assert sealed.coverage[-1] < 0.75  # discs from the near half reach 20 m past the wall
    door = plan((0.0, 4.0), (6.0, 10.0))  # a 2 m door: the far half is reached, and covered
    assert (door.positions[:, 0] > 50.1).any() and door.coverage[-1] > 0.95


@pytest.mark.e2e
def test_the_command_line_writes_its_table_and_names_a_bad_option(tmp_path: Path) -> None:
    out = tmp_path / "p.json"
    args = [sys.executable, str(TOOL), "--map", "corridor", "--robots", "3", "--json", str(out)]
    r = subprocess.run(args, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    data = json.loads(out.read_text())
    assert data["robots"] == 3 and data["metric"] == "disc"
    (row,) = data["floors"]
    assert row["name"] == "corridor" and 0.0 < row["sa"] <= row["floor"] <= 1.0
    bad = subprocess.run(
        [*args[:2], "--map", "corridor", "--link", "strong"], capture_output=True, text=True
    )
    assert bad.returncode != 0 and "--link 'strong'" in bad.stderr
    for wrong, named in ((["--map", "nosuch"], "'nosuch'"), (["--generated", "x"], "--generated")):
        r = subprocess.run([*args[:2], *wrong], capture_output=True, text=True, timeout=300)
        assert r.returncode != 0 and named in r.stderr and "Traceback" not in r.stderr
