"""A run watched over zenoh: ``world/state`` and every robot's telemetry into a :class:`Watch`.

Used by ``run --record/--live`` (in the launcher, an observer of its own run, so the world
process does no viewing work) and by ``view`` (any run one can connect to). It reads only
what the world and the robots publish for observers. Zenoh callbacks only enqueue bytes; one
thread of ours decodes and logs. Malformed payloads are counted and dropped.
"""

from __future__ import annotations

import queue
import threading
from typing import Any

from common import keys
from common.messages import Telemetry, WireError, WorldState, decode
from relayswarm.viewing.recording import Watch


class ZenohFeed:
    def __init__(self, session: Any, run_id: str, watch: Watch) -> None:
        self.watch = watch
        self.rejected = 0
        self.finished = threading.Event()
        self._inbox: queue.SimpleQueue[tuple[str, bytes] | None] = queue.SimpleQueue()
        put = self._inbox.put
        self._subs = [
            session.declare_subscriber(
                keys.world_state(run_id), lambda s: put(("state", s.payload.to_bytes()))
            ),
            session.declare_subscriber(
                keys.all_telemetry(run_id), lambda s: put(("tel", s.payload.to_bytes()))
            ),
        ]
        self._thread = threading.Thread(target=self._loop, name="relayswarm-view", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while True:
            try:
                item = self._inbox.get(timeout=0.2)
            except queue.Empty:
                self.watch.poll()
                continue
            if item is None:
                return
            kind, payload = item
            try:
                if kind == "state":
                    state = decode(payload, WorldState)
                    self.watch.state(state)
                    if state.finished:
                        self.finished.set()
                else:
                    self.watch.telemetry(decode(payload, Telemetry))
            except WireError:
                self.rejected += 1

    def close(self, wait_finished_s: float = 0.0) -> None:
        """Stop listening (after waiting up to ``wait_finished_s`` for the final state)."""
        self.finished.wait(wait_finished_s)
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._inbox.put(None)
        self._thread.join(timeout=30.0)
        self.watch.close()


def wait(feed: ZenohFeed, stop: threading.Event, poll_s: float = 0.2) -> None:
    """Until the run's final state arrives or a stop is asked (Ctrl-C)."""
    while not stop.is_set() and not feed.finished.wait(poll_s):
        pass


class InprocFeed:
    """The in-process transport's observer (``run_inproc(observer=...)``): the same states and
    telemetry a zenoh run publishes, built by the same function, once per simulated second."""

    def __init__(self, watch: Watch, episode: Any) -> None:
        from worldserver.observe import StateStream
        from worldserver.server import STATE_EVERY_S

        self.watch = watch
        self._states = StateStream(episode.map)
        self._every = STATE_EVERY_S
        self._next_t = episode.world.t

    def __call__(self, episode: Any, controllers: Any) -> None:
        if episode.world.t < self._next_t:
            return
        self._next_t = episode.world.t + self._every - 1e-9
        for ctl in controllers.values():
            self.watch.telemetry(ctl.telemetry())
        self.watch.state(self._states.next(episode))

    def close(self, episode: Any) -> None:
        self.watch.state(self._states.next(episode, finished=True))
        self.watch.close()
