"""`relayswarm run` over zenoh: one world-server process and one OS process per robot.

The launcher validates everything first (a bad option never starts a process), starts the
world, waits for it to listen, starts N agents that each open their own zenoh session after
they start, shows progress from the world-state stream, and collects result.json. Every
child is stopped on every way out.

The agents are forked by a pre-loaded spawner (:mod:`relayswarm.spawner`, started alongside
the world so that its imports overlap the world's start-up, and gone once the agents are up):
each is still its own OS process running the agent program and a child of the launcher, but
it skips the ~0.4 s of interpreter start and imports a fresh process costs, which is what
made 100 robots take ~45 s to reach tick 0 on 2 cores. ``RELAYSWARM_SPAWNER=0`` (or a system
where the launcher cannot adopt them: not Linux) starts each agent as a fresh
``python -m relayswarm agent`` instead.
"""

from __future__ import annotations

import os
import queue
import sys
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from common import keys
from common.messages import WireError, WorldState, decode
from common.scenario import Scenario
from common.zenoh_config import ZenohSettings, free_tcp_port
from relayswarm.errors import RunFailed
from relayswarm.lifecycle import LAUNCHED_AT_ENV
from relayswarm.options import RunOptions
from relayswarm.processes import ProcessGroup
from relayswarm.report import status_line
from relayswarm.spawner import PRELOAD_ENV, SpawnerFailed
from worldserver.episode import parse_fail

__all__ = ["SPAWNER_ENV", "run_zenoh"]
SPAWNER_ENV = "RELAYSWARM_SPAWNER"  # "0": one fresh interpreter per agent, no spawner


def use_spawner() -> bool:
    """Fork agents from the pre-loaded spawner unless turned off or unsupported here."""
    return os.environ.get(SPAWNER_ENV, "1") != "0" and sys.platform.startswith("linux")


def _world_exited(world_proc: Any, world_log: Path) -> RunFailed:
    code = world_proc.returncode
    return RunFailed(
        f"the world server exited with status {code}:\n{_tail(world_log)}", 2 if code == 2 else 1
    )


def _tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


def _open_client(
    settings: ZenohSettings, world_proc: Any, world_log: Path, timeout_s: float = 30.0
) -> Any:
    import zenoh

    endpoint = ", ".join(settings.connect)
    deadline = time.monotonic() + timeout_s
    while True:
        if world_proc.poll() is not None:
            raise _world_exited(world_proc, world_log)
        try:
            return zenoh.open(settings.to_config())
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise RunFailed(
                    f"the world server did not listen on {endpoint} within {timeout_s:.0f} s"
                ) from None
            time.sleep(0.1)


def _wait_world_token(
    session: Any, run_id: str, world_proc: Any, world_log: Path, timeout_s: float = 30.0
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if world_proc.poll() is not None:
            raise _world_exited(world_proc, world_log)
        if any(
            r.ok is not None
            for r in session.liveliness().get(keys.world_alive(run_id), timeout=1.0)
        ):
            return
        time.sleep(0.05)
    raise RunFailed(
        f"the world server did not come up within {timeout_s:.0f} s:\n{_tail(world_log)}"
    )


def run_zenoh(
    opts: RunOptions,
    scenario: Scenario,
    out_dir: Path,
    run_id: str,
    listen: tuple[str, ...] = (),
    connect: tuple[str, ...] = (),
    console: Console | None = None,
    secure: bool = False,
    certs_dir: Path | None = None,
    watch: Any = None,
) -> dict[str, Any]:
    """The whole run; `secure`: every session a mutual-TLS client of an ACL router instead;
    `watch`: a relayswarm.viewing Watch (--record/--live) fed from this observer's session."""
    console = console or Console(stderr=True)
    group = ProcessGroup(out_dir / "logs")
    session = None
    feed = None
    launched_at = time.time()
    try:
        if secure:  # nobody listens but the router (a listening peer bypasses its ACL)
            from relayswarm.secure import prepare

            sec = prepare(group, out_dir, run_id, scenario.robots, certs_dir, listen)
            world_net, agent_net, observer = sec.party_args(), sec.party_args(), sec.observer
        else:
            sec, world_ep = None, f"tcp/127.0.0.1:{free_tcp_port()}"
            world_net = ["--listen", world_ep, *_flags("--listen", listen)]
            world_net += _flags("--connect", connect)
            agent_net = ["--connect", world_ep]
            observer = ZenohSettings(mode="client", connect=(world_ep,))
        world = _spawn_world(group, opts, run_id, world_net, scenario, out_dir, launched_at)
        session = _open_client(observer, world.proc, world.log)
        _wait_world_token(session, run_id, world.proc, world.log)
        if watch is not None:
            from relayswarm.viewing.feed import ZenohFeed

            feed = ZenohFeed(session, run_id, watch)
        _spawn_agents(group, run_id, agent_net, scenario.robots)
        states: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        sub = session.declare_subscriber(
            keys.world_state(run_id), lambda s: states.put(s.payload.to_bytes())
        )
        failed = frozenset(parse_fail(f, scenario.robots).robot_id for f in opts.fail)
        _follow(world, group, states, scenario, console, failed)
        sub.undeclare()
        if feed is not None:
            feed.close(wait_finished_s=5.0 if world.proc.returncode == 0 else 0.0)
            feed = None
        if world.proc.returncode != 0:
            raise _world_exited(world.proc, world.log)
        return _collect(out_dir, group, sec)
    finally:
        if feed is not None:
            feed.close()
        if session is not None:
            session.close()
        group.stop_all()


def _spawn_world(
    group: ProcessGroup,
    opts: RunOptions,
    run_id: str,
    world_net: list[str],
    scenario: Scenario,
    out_dir: Path,
    launched_at: float,
) -> Any:
    """`relayswarm world` with the run's options; the spawner starts loading meanwhile."""
    args = ["world", *opts.as_args(), "--run-id", run_id, *world_net]
    args += ["--expect", str(scenario.robots), "--out", str(out_dir)]
    world = group.spawn("world", None, args, env={LAUNCHED_AT_ENV: repr(launched_at)})
    if use_spawner():  # loads while the world starts; the compiled filter too, if asked for
        numba = scenario.controller.pf_kernel == "numba"
        group.start_spawner({PRELOAD_ENV: "agent.pf_numba"} if numba else None)
    return world


def _spawn_agents(group: ProcessGroup, run_id: str, agent_net: list[str], robots: int) -> None:
    """`relayswarm agent --robot-id K` for K = 1..robots, forked by the spawner if it runs."""
    jobs = [
        (rid, ["agent", "--run-id", run_id, *agent_net, "--robot-id", str(rid)])
        for rid in range(1, robots + 1)
    ]
    try:
        group.spawn_agents(jobs)
    except SpawnerFailed as err:
        raise RunFailed(str(err)) from None
    group.close_spawner()  # the agents are ours: it has nothing left to do


def _flags(flag: str, values: tuple[str, ...]) -> list[str]:
    return [a for v in values for a in (flag, v)]


def _collect(out_dir: Path, group: ProcessGroup, sec: Any) -> dict[str, Any]:
    """The world's result.json with the processes we started (and the secure summary)."""
    import json

    from relayswarm.report import write_result

    result = json.loads((out_dir / "result.json").read_text())
    result["processes"] = group.records()
    if sec is not None:
        result["secure"] = sec.summary()
    write_result(out_dir, result)
    return result


def _latest_state(states: queue.SimpleQueue[bytes]) -> WorldState | None:
    """The newest world state within 0.2 s (older ones skipped), or None."""
    try:
        payload = states.get(timeout=0.2)
        while True:
            try:
                payload = states.get_nowait()
            except queue.Empty:
                break
        return decode(payload, WorldState)
    except (queue.Empty, WireError):
        return None


def _follow(
    world: Any,
    group: ProcessGroup,
    states: queue.SimpleQueue[bytes],
    sc: Scenario,
    console: Console,
    failed: frozenset[int] = frozenset(),
) -> None:
    """Show progress until the world process exits; note agents that die on their own.

    A robot in ``failed`` (a ``--fail``) that the world reports dead is hardware gone: the
    world has told its agent to exit, and its process, our own child, is SIGKILLed here too
    by the pid we hold (never a pid from the wire).
    """
    reported_dead: set[int] = set()
    started = ended = False  # ended: the world said the run finished; agents now end with it
    interactive = console.is_terminal
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
    )
    last_print = 0.0
    with Progress(*columns, console=console, disable=not interactive) as progress:
        task = progress.add_task("waiting for robots", total=sc.max_time_s, status="")
        while world.proc.poll() is None:
            state = _latest_state(states)
            if state is not None:
                status = status_line(state.t, state.coverage_m2, state.connected_fraction)
                progress.update(task, completed=state.t, description="deploying", status=status)
                if not interactive and time.monotonic() - last_print > 10.0:
                    console.print(status)
                    last_print = time.monotonic()
                started = True
                ended = ended or state.finished
                dead = {r.id for r in state.robots if not r.alive} & failed
                for c in group.children:
                    if c.role == "agent" and c.robot_id in dead and c.proc.poll() is None:
                        c.proc.kill()
            _check_agents(group, started, ended, reported_dead, console)
    sys.stderr.flush()


def _check_agents(
    group: ProcessGroup, started: bool, ended: bool, reported_dead: set[int], console: Console
) -> None:
    """An agent gone before tick 0 fails the run; one gone later is said once (unless it
    ended cleanly with the run)."""
    for c in group.children:
        if c.role != "agent" or c.proc.poll() is None:
            continue
        if not started:
            raise RunFailed(
                f"robot {c.robot_id}'s process exited before the run began "
                f"(status {c.proc.returncode}):\n{_tail(c.log)}"
            )
        if c.robot_id not in reported_dead:
            reported_dead.add(c.robot_id or 0)
            if not (ended and c.proc.returncode == 0):
                console.print(f"robot {c.robot_id}'s process exited (status {c.proc.returncode})")
