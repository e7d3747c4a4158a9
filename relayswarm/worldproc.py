"""`relayswarm world`: the world server process, from tick 0 to result.json."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

from common import keys
from common.scenario import Scenario
from common.zenoh_config import ZenohSettings
from relayswarm.inproc import build_episode
from relayswarm.report import finish
from worldserver.episode import FailSpec
from worldserver.maps import MapModel
from worldserver.server import StartupError, WorldServer


def serve(
    sc: Scenario,
    world_map: MapModel,
    failures: list[FailSpec],
    run_id: str,
    settings: ZenohSettings,
    expect: int,
    wait_timeout_s: float,
    out_dir: Path,
    stop: threading.Event,
) -> int:
    from relayswarm.launcher import LAUNCHED_AT_ENV

    launched_at = float(os.environ.get(LAUNCHED_AT_ENV, time.time()))
    episode = build_episode(sc, world_map, failures)
    server = WorldServer(episode, run_id, settings, stop_requested=stop.is_set)
    server.open()
    token = server._session.liveliness().declare_token(keys.world_alive(run_id))
    try:
        print(
            f"world {run_id!r} "
            + (f"listening on {', '.join(settings.listen)}" if settings.listen else "")
            + (f" connected to {', '.join(settings.connect)}" if settings.connect else "")
            + "; "
            f"waiting for {expect} robots",
            flush=True,
        )
        try:
            server.wait_for_robots(expect, wait_timeout_s)
        except StartupError as err:
            print(f"error: {err}", flush=True)
            return 1
        except KeyboardInterrupt:
            return 130
        startup = time.time() - launched_at
        t0 = time.monotonic()
        server.run()
        wall = time.monotonic() - t0
        processes = [{"role": "world", "robot_id": None, "pid": os.getpid()}] + [
            {"role": "agent", "robot_id": rid, "pid": r.pid}
            for rid, r in sorted(server.robots.items())
        ]
        result = finish(
            episode,
            out_dir,
            {
                "transport": "zenoh",
                "startup_s": round(startup, 3),
                "wall_time_s": round(wall, 3),
                "processes": processes,
                "interrupted": stop.is_set(),
            },
        )
        print(
            f"finished at t={result['sim_time_s']} s, coverage {result['coverage_m2']} m²",
            flush=True,
        )
        return 0
    finally:
        token.undeclare()
        server.close()
