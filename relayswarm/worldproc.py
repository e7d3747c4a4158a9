"""`relayswarm world`: the world server process, from tick 0 (or a checkpoint) to result.json.

Every few simulated seconds the world writes its whole state to ``OUT/checkpoint.json``
(atomically: a kill mid-write leaves the previous one). ``relayswarm world --resume OUT``
continues that run from there: same scenario, map, run id and pending ``--fail``s, the
robots where they were, the metrics so far. The agents, still running, see the world's
liveliness token come back and claim their ids again. A run that finishes removes its
checkpoint (result.json has everything); one stopped early keeps it, written at the stop.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common import keys
from common.scenario import Scenario, ScenarioError, from_dict
from common.zenoh_config import ZenohSettings
from relayswarm.inproc import build_episode
from relayswarm.report import finish
from worldserver.episode import FailSpec
from worldserver.maps import BUILTIN_MAPS, MapError, MapModel, load_map
from worldserver.server import StartupError, WorldServer
from worldserver.world import SpawnError

CHECKPOINT = "checkpoint.json"
CHECKPOINT_VERSION = 1


@dataclass(frozen=True)
class Checkpoint:
    """A run to resume: what ran (scenario, map, run id) and where it was (the state)."""

    path: Path
    scenario: Scenario
    world_map: MapModel
    run_id: str
    state: dict[str, Any]
    tick: int
    alive: int  # robots alive at the checkpoint: the agents a resumed world waits for


def write_checkpoint(path: Path, sc: Scenario, run_id: str, server: WorldServer) -> None:
    """The server's snapshot plus what is needed to rebuild its world, written atomically."""
    scenario = sc.model_dump(mode="json")
    if sc.map not in BUILTIN_MAPS:  # a map file: found again from any working directory
        scenario["map"] = str(Path(sc.map).resolve())
    data = {
        "version": CHECKPOINT_VERSION,
        "run_id": run_id,
        "written_at": time.time(),
        "scenario": scenario,
        "state": server.snapshot(),
    }
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data))
    tmp.replace(path)


def load_checkpoint(directory: Path) -> Checkpoint:
    """DIR/checkpoint.json, checked; ValueError with one line saying what is wrong."""
    path = directory / CHECKPOINT
    if not path.is_file():
        raise ValueError(f"--resume: {path} does not exist (a finished run removes it)")
    try:
        data = json.loads(path.read_text())
        if data.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"version {data.get('version')!r}, this build reads 1")
        sc = from_dict(data["scenario"], str(path))
        world_map = load_map(sc.map)
        run_id = keys.check_run_id(data["run_id"])
        state = data["state"]
        world = state["episode"]["world"]
        tick, alive = int(world["tick"]), sum(bool(a) for a in world["alive"][1:])
    except KeyError as err:
        raise ValueError(f"--resume: {path} is not a usable checkpoint: no {err}") from None
    except (OSError, json.JSONDecodeError, TypeError, ScenarioError, MapError) as err:
        raise ValueError(f"--resume: {path} is not a usable checkpoint: {err}") from None
    except ValueError as err:
        raise ValueError(f"--resume: {path} is not a usable checkpoint: {err}") from None
    return Checkpoint(path, sc, world_map, run_id, state, tick, alive)


def check_fit(sc: Scenario, world_map: MapModel, failures: list[FailSpec]) -> None:
    """The robots fit the map's spawn area (SpawnError, bad input), before any process starts."""
    build_episode(sc, world_map, failures)


def prepare_out(path: Path) -> Path:
    """Make the output folder now, before any process starts; ValueError naming what is wrong."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".write-test-{os.getpid()}"
        probe.touch()
        probe.unlink()
    except OSError as err:
        raise ValueError(f"--out {str(path)!r}: {err.strerror or err}") from None
    return path


def _process_start() -> float:
    """This process's own start (time.time() clock): startup_s when no launcher says better.

    Linux's /proc (start in clock ticks after boot, plus the boot time); elsewhere, now.
    """
    try:
        with open("/proc/self/stat") as fh:  # pid (comm) state ppid ... field 22: starttime
            start_ticks = int(fh.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/stat") as fh:
            boot = next(int(line.split()[1]) for line in fh if line.startswith("btime "))
        return boot + start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return time.time()


def _run_and_finish(
    server: WorldServer, startup: float, out_dir: Path, interrupted: Callable[[], bool]
) -> None:
    """Run from tick 0 to the end, write result.json; a finished run drops its checkpoint."""
    episode = server.episode
    t0 = time.monotonic()
    server.run()
    wall = time.monotonic() - t0
    result = finish(
        episode,
        out_dir,
        {
            "transport": "zenoh",
            "startup_s": round(startup, 3),
            "wall_time_s": round(wall, 3),
            "processes": server.processes(),
            "interrupted": interrupted(),
        },
    )
    if episode.finished():
        (out_dir / CHECKPOINT).unlink(missing_ok=True)
    print(
        f"finished at t={result['sim_time_s']} s, coverage {result['coverage_m2']} m²",
        flush=True,
    )
    if episode.finished():  # the agents end with the run (not with a stop: it may resume)
        server.announce_end()


def serve(
    sc: Scenario,
    world_map: MapModel,
    failures: list[FailSpec],
    run_id: str,
    settings: ZenohSettings,
    expect: int | None,
    wait_timeout_s: float,
    out_dir: Path,
    stop: threading.Event,
    checkpoint_every_s: float = 5.0,
    resume: Checkpoint | None = None,
) -> int:
    """Run the world (from `resume` if given) and write result.json; the exit status."""
    from relayswarm.lifecycle import launched_at as launcher_time

    launched_at = launcher_time() or _process_start()
    started = time.monotonic()

    def say(message: str) -> None:
        print(f"[{time.monotonic() - started:7.2f} s] {message}", flush=True)

    try:
        episode = build_episode(sc, world_map, failures)
    except SpawnError as err:
        print(f"error: {err}", flush=True)
        return 2
    server = WorldServer(
        episode, run_id, settings, stop.is_set, checkpoint_every_s=checkpoint_every_s, log=say
    )
    if resume is not None:
        server.restore(resume.state)
        expect = expect or resume.alive
    expect = expect or sc.robots
    out_dir.mkdir(parents=True, exist_ok=True)
    checkpoint = out_dir / CHECKPOINT
    server.checkpoint = lambda: write_checkpoint(checkpoint, sc, run_id, server)
    server.open()
    token = server.declare_alive()
    try:
        if resume is not None:
            say(f"resuming {resume.path} at t={episode.world.t:.1f} s (tick {resume.tick})")
        where = (f"listening on {', '.join(settings.listen)}" if settings.listen else "") + (
            f" connected to {', '.join(settings.connect)}" if settings.connect else ""
        )
        print(f"world {run_id!r} {where}; waiting for {expect} robots", flush=True)
        try:
            server.wait_for_robots(expect, wait_timeout_s)
        except StartupError as err:
            print(f"error: {err}", flush=True)
            return 1
        except KeyboardInterrupt:
            return 130
        say(f"{expect} robots present: running from t={episode.world.t:.1f} s")
        _run_and_finish(server, time.time() - launched_at, out_dir, stop.is_set)
        return 0
    finally:
        token.undeclare()
        server.close()
