"""The sinks of a watched run: an MCAP file (``--record``), a Foxglove WebSocket server
(``--live``), or both, fed the same channels through one foxglove Context.

:class:`Watch` is what the transports call: ``state(WorldState)`` once per published state and
``telemetry(Telemetry)`` per robot message. A live client that subscribes to ``/map`` after
the map went out gets it again (Foxglove's protocol has no latched topics), at the next call.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove

from common.messages import Telemetry, WorldState
from relayswarm.viewing.channels import Scene, ns


@dataclass(frozen=True)
class LiveOptions:
    host: str = "127.0.0.1"
    port: int = 8765


class _Listener(foxglove.ServerListener):
    def __init__(self) -> None:
        self.want_map = threading.Event()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if channel.topic in ("/map", "/world/map"):
            self.want_map.set()


class Watch:
    """One run's recording and/or live view; ``close()`` finishes the file and stops the server."""

    def __init__(
        self,
        record: Path | None = None,
        live: LiveOptions | None = None,
        name: str = "relayswarm",
        field: tuple[Any, Any] | None = None,
    ) -> None:
        """``field``: (scenario, map) of the run, for ``--record-field``'s heat map."""
        if record is None and live is None:
            raise ValueError("nothing to do: neither a recording nor a live view")
        self.context = foxglove.Context()
        self.record = record
        self._writer = None
        self.server: Any = None
        self._listener = _Listener()
        if record is not None:
            record.parent.mkdir(parents=True, exist_ok=True)
            self._writer = foxglove.open_mcap(record, allow_overwrite=True, context=self.context)
        if live is not None:
            self.server = foxglove.start_server(
                name=name,
                host=live.host,
                port=live.port,
                context=self.context,
                capabilities=[foxglove.Capability.Time],
                server_listener=self._listener,
            )
        self.scene = Scene(self.context)
        self._field = None
        if field is not None:
            from relayswarm.viewing.field import FieldRecorder

            self._field = FieldRecorder(*field, self.context)
        self.last: WorldState | None = None
        self.states = 0

    @property
    def port(self) -> int | None:
        return None if self.server is None else self.server.port

    def _resend_map(self) -> None:
        if self._listener.want_map.is_set() and self.scene.map_view is not None:
            self._listener.want_map.clear()
            t = self.last.t if self.last is not None else 0.0
            self.scene.log_map(self.scene.map_view, t)

    def telemetry(self, tel: Telemetry) -> None:
        self.scene.log_telemetry(tel)

    def state(self, state: WorldState) -> None:
        self.scene.log_state(state)
        if self._field is not None:
            self._field(state)
        self.last = state
        self.states += 1
        if self.server is not None:
            self.server.broadcast_time(ns(state.t))
        self._resend_map()

    def poll(self) -> None:
        """Between states (a run that is waiting or over): serve late subscribers the map."""
        self._resend_map()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self.server is not None:
            self.server.stop()
            self.server = None
