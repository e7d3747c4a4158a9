"""A scenario asks for any number of robots: the open space's spawn grows with N.

``robot.spawn_area_per_robot_m2`` (set in the built-in open scenario) scales a spawn that is
too small for N about its centroid; a spawn that already holds N stays as drawn, so the runs
started from it (the default 20 robots) do not change. A floor whose spawn cannot hold N says
how many it can.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from scipy.spatial.distance import pdist

from common import scenario as scen
from worldserver.maps import load_map
from worldserver.world import SpawnError, World, grown_spawn


def test_grown_spawn_keeps_a_spawn_that_holds_n_and_scales_one_that_does_not() -> None:
    spawn = load_map("open").spawn
    assert grown_spawn(spawn, 20, 1.6) is spawn
    assert grown_spawn(spawn, 5000, None) is spawn
    big = grown_spawn(spawn, 1000, 1.6)
    assert big.area == pytest.approx(1600.0)
    assert big.centroid.distance(spawn.centroid) < 1e-9


def test_the_default_open_run_starts_where_it_did() -> None:
    sc = scen.load("open")
    assert sc.robot.spawn_area_per_robot_m2 is not None
    fixed = sc.with_overrides(**{"robot.spawn_area_per_robot_m2": None})
    world_map = load_map(sc.map)
    np.testing.assert_array_equal(World(sc, world_map).positions, World(fixed, world_map).positions)


@pytest.mark.parametrize("n", [100, 1000])
def test_the_open_scenario_takes_up_to_a_thousand_robots(n: int) -> None:
    sc = scen.load("open").with_overrides(robots=n)
    world = World(sc, load_map(sc.map))
    robots = world.positions[1:]
    assert len(robots) == n
    assert pdist(world.positions).min() >= sc.robot.spawn_spacing_m
    area = grown_spawn(load_map(sc.map).spawn, n, sc.robot.spawn_area_per_robot_m2)
    assert area.area > 38.5  # grown
    assert shapely.contains_xy(area, robots[:, 0], robots[:, 1]).all()
    assert len(world.observations()) == n


def test_a_floor_that_cannot_hold_n_names_the_most_it_can() -> None:
    sc = scen.load("office").with_overrides(robots=60)
    with pytest.raises(SpawnError, match=r"at most 36 fit \(--robots 36 or fewer"):
        World(sc, load_map(sc.map))
