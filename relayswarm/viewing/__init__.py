"""Watching a run: the Foxglove channels (live and recorded), the zenoh observer and replay.

``channels`` turns what the world publishes (``world/state`` and robot telemetry) into
Foxglove messages, the one place used by ``run --record``, ``run --live``, ``view`` and
``replay``; ``recording`` owns the sinks (an MCAP file, a Foxglove WebSocket server);
``feed`` reads a run over zenoh; ``replay`` draws a recording with matplotlib.
"""
