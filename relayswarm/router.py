"""`relayswarm router`: a zenoh router in a Python session, for machines without zenohd.

A session opened with mode "router" is a full zenoh router (the same routing code zenohd
runs): worlds and agents connect to it as clients, and it forwards every key between them.
It exists because zenohd is not on PyPI: a laptop, a robot's computer or a network-namespace
test host gets a router with nothing but `pip install relayswarm`. Where zenohd exists (the
official `eclipse/zenoh` image in docker-compose.yml), use it with deploy/zenoh-router.json5.
"""

from __future__ import annotations

import threading

from common.zenoh_config import ZenohSettings


def serve(settings: ZenohSettings, stop: threading.Event) -> int:
    """Route until stop is set; 0 then, 1 if the router cannot start (e.g. the port is taken)."""
    import zenoh  # opened here, after any fork, never at import

    if settings.mode != "router":
        raise ValueError(f"a router session needs mode 'router', got {settings.mode!r}")
    try:
        session = zenoh.open(settings.to_config())
    except zenoh.ZError as err:
        print(f"error: the router could not start: {err}", flush=True)
        return 1
    try:
        # Tests and scripts wait for this line: once it is printed the endpoints accept links.
        print(
            f"router {session.info.zid()} listening on {', '.join(settings.listen) or '(config)'}",
            flush=True,
        )
        stop.wait()
        return 0
    finally:
        session.close()
