"""What the world tells observers each simulated second: the ``world/state`` message.

Built in one place for both transports (the zenoh server publishes it; the in-process run
hands it to a recorder), so a viewer joined over zenoh sees exactly what ``--record`` writes.
Reads the world (poses, alive flags, the mean-channel links it already computed this tick)
and the episode's latest sample; changes nothing, draws no random numbers, so publishing it
does not change a run.
"""

from __future__ import annotations

import numpy as np
import shapely

from common.messages import MapSolid, MapView, Ring, WorldState
from worldserver.episode import Episode
from worldserver.maps import MapModel
from worldserver.metrics import reach_from_base

MAP_EVERY = 10  # states between two copies of the map (and the first and the last state)


def _ring(coords: object) -> Ring:
    return tuple((float(x), float(y)) for x, y, *_ in np.asarray(coords).tolist())


def _rings(poly: shapely.Polygon) -> tuple[Ring, ...]:
    return (_ring(poly.exterior.coords), *(_ring(h.coords) for h in poly.interiors))


def map_view(world_map: MapModel) -> MapView:
    """The map's outlines as observers draw them."""
    boundary = None if world_map.boundary is None else _ring(world_map.boundary.exterior.coords)
    return MapView(
        name=world_map.name,
        boundary=boundary,
        solids=tuple(MapSolid(s.kind, _rings(s.footprint)) for s in world_map.solids),
        base=world_map.base,
        spawn=_ring(world_map.spawn.exterior.coords),
    )


def world_state(
    episode: Episode, finished: bool = False, map_view: MapView | None = None
) -> WorldState:
    """The state after the last step; ``map_view`` goes along when given."""
    world = episode.world
    links = world._links()
    ok = links.mean_dbm >= world.channel.sensitivity_dbm
    li, lj, dbm = links.i[ok].tolist(), links.j[ok].tolist(), links.mean_dbm[ok].tolist()
    reach = tuple(int(k) for k in np.flatnonzero(reach_from_base(world.link_matrix(), world.alive)))
    s = episode.latest
    return WorldState(
        world.tick,
        world.t,
        tuple(world.robot_states()),
        s.coverage_m2,
        s.connected_fraction,
        finished,
        links=tuple(zip(li, lj, dbm, strict=True)),
        reach=reach,
        map=map_view,
    )


class StateStream:
    """Numbers the states and decides which ones carry the map."""

    def __init__(self, world_map: MapModel) -> None:
        self._map = map_view(world_map)
        self._count = 0

    def next(self, episode: Episode, finished: bool = False) -> WorldState:
        with_map = finished or self._count % MAP_EVERY == 0
        self._count += 1
        return world_state(episode, finished, self._map if with_map else None)
