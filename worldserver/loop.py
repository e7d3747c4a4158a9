"""The tick loop that the in-process transport and the world server share.

One tick: ``before`` (failures due, checkpoints, ...), the world's observations handed to
``exchange``, which returns every robot's command for this tick (the controllers called in
process, or the observations published and the commands collected over zenoh), then
``World.step`` and ``Episode.after_step`` (the sample, the settle check), then ``after``
(progress, claims, the state stream). It ends when the episode finishes or a stop is asked.
No transport and no clock here: the callers bring both.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from common.messages import Command, Observation
from worldserver.episode import Episode

Exchange = Callable[[Mapping[int, Observation]], Mapping[int, Command]]


def _nothing() -> None:
    return None


def run_ticks(
    episode: Episode,
    exchange: Exchange,
    before: Callable[[], None] = _nothing,
    after: Callable[[], None] = _nothing,
    stop_requested: Callable[[], bool] = lambda: False,
) -> None:
    """Step ``episode`` tick by tick until it finishes or ``stop_requested()``."""
    while not episode.finished() and not stop_requested():
        before()
        world = episode.world
        world.step(exchange(world.observations()))
        episode.after_step()
        after()
