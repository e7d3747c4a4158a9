"""The `relayswarm` command line (DESIGN section 3, a contract).

Exit status: 0 for a finished run; 2 for a bad option, scenario or map (one line naming it);
1 for an internal failure.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import replace
from datetime import datetime
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from relayswarm.options import SCENARIOS_HELP, RunOptions, option, scenario_options

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Self-deploying robotic router swarms.",
)


class Transport(StrEnum):
    zenoh = "zenoh"
    inproc = "inproc"


MaxTimeOpt = option("max_time")
RadioOpt = option("radio")
PfKernelOpt = option("pf_kernel")
RunIdOpt = Annotated[str | None, typer.Option("--run-id", help="the <run> part of every key")]
ListenOpt = Annotated[
    list[str] | None,
    typer.Option("--listen", help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447"),
]
ConnectOpt = Annotated[
    list[str] | None, typer.Option("--connect", help="zenoh endpoint to connect to")
]
ZenohConfigOpt = Annotated[
    Path | None, typer.Option("--zenoh-config", help="a zenoh json5 config file to start from")
]
CertsOpt = Annotated[
    Path | None,
    typer.Option(
        "--certs",
        help="secure mode: a directory from `relayswarm certs`; connect over mutual TLS "
        "to the secure router with this party's certificate",
    ),
]
RecordOpt = Annotated[
    str | None,
    typer.Option(
        "--record", help="write an MCAP recording of the run (FILE.mcap; alone: DIR/run.mcap)"
    ),
]
RecordFieldOpt = Annotated[
    bool,
    typer.Option(
        "--record-field",
        help="with --record/--live: the RSSI heat map as a Grid on /field every 30 simulated s",
    ),
]
LiveOpt = Annotated[
    bool, typer.Option("--live", help="serve a Foxglove WebSocket live view of the run")
]
LivePortOpt = Annotated[
    int, typer.Option("--live-port", min=0, max=65535, help="the live view's port")
]
LiveHostOpt = Annotated[
    str, typer.Option("--live-host", help="the live view's address (0.0.0.0: every interface)")
]


def _usage(message: str) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


def _stop_event() -> threading.Event:
    from relayswarm.lifecycle import install_signal_handlers

    stop = threading.Event()
    install_signal_handlers(stop)
    return stop


def _default_out(scenario: str, seed: int) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    name = Path(scenario).stem
    base = Path("runs") / f"{stamp}-{name}-s{seed}"
    out, n = base, 1
    while out.exists():
        n += 1
        out = base.with_name(f"{base.name}-{n}")
    return out


@app.command()
@scenario_options()
def run(
    opts: RunOptions,
    transport: Annotated[
        Transport, typer.Option(help="zenoh: one OS process per robot; inproc: one process")
    ] = Transport.zenoh,
    run_id: RunIdOpt = None,
    listen: ListenOpt = None,
    connect: ConnectOpt = None,
    out: Annotated[
        Path | None, typer.Option(help="output folder (default: a new folder under ./runs/)")
    ] = None,
    secure: Annotated[
        bool,
        typer.Option("--secure", help="through a zenoh router with mutual TLS and access control"),
    ] = False,
    certs: Annotated[
        Path | None,
        typer.Option(
            "--certs", help="with --secure: certificates to use (default: new ones in OUT/certs)"
        ),
    ] = None,
    record: RecordOpt = None,
    record_field: RecordFieldOpt = False,
    live: LiveOpt = False,
    live_port: LivePortOpt = 8765,
    live_host: LiveHostOpt = "127.0.0.1",
) -> None:
    """Deploy a swarm: a world server and one OS process per robot -> result.json, final.png."""
    from relayswarm.report import print_summary
    from relayswarm.runconfig import resolve  # the scenario stack: not loaded for `agent`

    listen, connect = tuple(listen or ()), tuple(connect or ())
    try:
        sc, world_map, failures = resolve(opts)
        rid = _check_run(transport, sc, run_id, listen, connect, secure, certs)
        from relayswarm.worldproc import check_fit, prepare_out

        check_fit(sc, world_map, failures)  # before any process starts, on either transport
        out_dir = prepare_out(out or _default_out(opts.scenario, sc.seed))
    except ValueError as err:  # UsageError included
        raise _usage(str(err)) from None
    watch = _open_watch(sc, world_map, out_dir, record, record_field, live, live_host, live_port)
    if transport is Transport.inproc:
        result = _run_inproc(sc, world_map, failures, out_dir, watch)
    else:
        result = _run_zenoh(opts, sc, out_dir, rid, listen, connect, secure, certs, watch)
    print_summary(result, out_dir)
    if watch is not None and watch.record is not None:
        typer.echo(f"recording: {watch.record}")


def _check_run(
    transport: Transport,
    sc: Any,
    run_id: str | None,
    listen: tuple[str, ...],
    connect: tuple[str, ...],
    secure: bool,
    certs: Path | None,
) -> str:
    """`run`'s network options, checked before anything starts; the run id to use."""
    from common import keys
    from common.zenoh_config import check_endpoint

    rid = keys.check_run_id(run_id or f"run{os.getpid()}{int(time.time()) % 100000}")
    for e in (*listen, *connect):
        check_endpoint(e)
    if certs is not None and not secure:
        raise ValueError("--certs goes with --secure")
    if secure:
        from relayswarm.secure import check_run_options

        check_run_options(transport.value, listen, connect, certs, sc.robots)
    return rid


def _open_watch(
    sc: Any,
    world_map: Any,
    out_dir: Path,
    record: str | None,
    record_field: bool,
    live: bool,
    live_host: str,
    live_port: int,
) -> Any:
    """`--record` / `--live`: the viewer's Watch, or None without either."""
    if record_field and record is None and not live:
        raise _usage("--record-field goes with --record or --live")
    if record is None and not live:
        return None
    from relayswarm.viewing.commands import open_watch

    field = (sc, world_map) if record_field else None
    try:
        return open_watch(record, out_dir, live, live_host, live_port, field)
    except ValueError as err:
        raise _usage(str(err)) from None


def _run_zenoh(
    opts: RunOptions,
    sc: Any,
    out_dir: Path,
    rid: str,
    listen: tuple[str, ...],
    connect: tuple[str, ...],
    secure: bool,
    certs: Path | None,
    watch: Any,
) -> dict:
    """`run --transport zenoh`: the launcher, its failures as exit statuses."""
    from relayswarm.errors import RunFailed
    from relayswarm.launcher import run_zenoh

    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        return run_zenoh(
            opts, sc, out_dir, rid, listen, connect, secure=secure, certs_dir=certs, watch=watch
        )
    except RunFailed as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(err.status) from None
    except KeyboardInterrupt:
        typer.echo("interrupted: every child process was stopped", err=True)
        raise typer.Exit(130) from None


def _run_inproc(sc, world_map, failures, out_dir: Path, watch=None) -> dict:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from relayswarm.inproc import build_episode, run_inproc
    from relayswarm.report import finish, status_line
    from worldserver.world import SpawnError

    t_launch = time.monotonic()
    try:
        episode = build_episode(sc, world_map, failures)
    except SpawnError as err:
        raise _usage(str(err)) from None
    startup = time.monotonic() - t_launch
    console = Console(stderr=True)
    with Progress(
        TextColumn("[bold]deploying"),
        BarColumn(),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
        console=console,
        disable=not console.is_terminal,
    ) as progress:
        task = progress.add_task("run", total=sc.max_time_s, status="")

        def show(ep) -> None:
            if ep.world.tick % 50 == 0:
                s = ep.latest
                progress.update(
                    task,
                    completed=ep.world.t,
                    status=status_line(s.t, s.coverage_m2, s.connected_fraction),
                )

        feed = None
        if watch is not None:
            from relayswarm.viewing.feed import InprocFeed

            feed = InprocFeed(watch, episode)
        try:
            wall = run_inproc(episode, show, observer=feed)
        finally:
            if feed is not None:
                feed.close(episode)
    return finish(
        episode,
        out_dir,
        {
            "transport": "inproc",
            "startup_s": round(startup, 3),
            "wall_time_s": round(wall, 3),
            "processes": [],
        },
    )


ExpectOpt = Annotated[
    int | None,
    typer.Option(
        min=1, help="robots to wait for before tick 0 (default: all, or all alive on --resume)"
    ),
]
WorldOutOpt = Annotated[
    Path | None,
    typer.Option(
        help="where result.json, final.png and checkpoint.json go (default: a new folder "
        "under ./runs/)"
    ),
]
CheckpointEveryOpt = Annotated[
    float,
    typer.Option(
        "--checkpoint-every",
        min=0.0,
        help="simulated seconds between checkpoints in OUT/checkpoint.json (0: none)",
    ),
]
ResumeOpt = Annotated[
    Path | None,
    typer.Option(
        "--resume",
        help="continue the run whose checkpoint.json is in DIR (scenario, map, run id and "
        "pending --fail from it; --out defaults to DIR)",
    ),
]


@app.command()
@scenario_options(
    scenario=(Annotated[str | None, typer.Option(help=f"{SCENARIOS_HELP} (default office)")], None)
)
def world(
    opts: RunOptions,
    run_id: Annotated[
        str | None, typer.Option("--run-id", help="default: 'default', or the checkpoint's")
    ] = None,
    listen: ListenOpt = None,
    connect: ConnectOpt = None,
    zenoh_config: ZenohConfigOpt = None,
    certs: CertsOpt = None,
    expect: ExpectOpt = None,
    wait_timeout: Annotated[float, typer.Option(help="seconds to wait for the robots")] = 120.0,
    out: WorldOutOpt = None,
    checkpoint_every: CheckpointEveryOpt = 5.0,
    resume: ResumeOpt = None,
) -> None:
    """Only the world server, for multi-host runs: robots join with `relayswarm agent`."""
    from relayswarm.lifecycle import die_with_parent

    die_with_parent()
    try:
        sc, world_map, failures, checkpoint = _world_inputs(opts, resume)
        settings = _world_settings(listen, connect, certs, zenoh_config)
        from common import keys

        run_id = keys.check_run_id(
            run_id or (checkpoint.run_id if checkpoint is not None else "default")
        )
        from relayswarm.worldproc import check_fit, prepare_out

        check_fit(sc, world_map, failures)
        out_dir = prepare_out(out or resume or _default_out(f"world-{sc.name}", sc.seed))
    except ValueError as err:  # UsageError included
        raise _usage(str(err)) from None
    from relayswarm.worldproc import serve

    stop = _stop_event()
    code = serve(
        sc,
        world_map,
        failures,
        run_id,
        settings,
        expect,
        wait_timeout,
        out_dir,
        stop,
        checkpoint_every_s=checkpoint_every,
        resume=checkpoint,
    )
    raise typer.Exit(code)


def _world_inputs(opts: RunOptions, resume: Path | None) -> tuple[Any, Any, list, Any]:
    """The scenario, map and failures: from the options, or all from a checkpoint (--resume)."""
    if resume is None:
        from relayswarm.runconfig import resolve  # the scenario stack: not loaded for `agent`

        return *resolve(replace(opts, scenario=opts.scenario or "office")), None
    if clash := opts.given():
        raise ValueError(
            f"--resume takes the scenario from its checkpoint: drop {', '.join(clash)}"
        )
    from relayswarm.worldproc import load_checkpoint

    checkpoint = load_checkpoint(resume)
    return checkpoint.scenario, checkpoint.world_map, [], checkpoint


def _world_settings(
    listen: list[str] | None,
    connect: list[str] | None,
    certs: Path | None,
    zenoh_config: Path | None,
) -> Any:
    """The world's zenoh session settings.

    Connected to a router and told nothing to listen on, the world is a client of it: no
    listening socket (a peer would listen on every interface, past the router's ACL).
    """
    from common.zenoh_config import ZenohSettings

    tls = {}
    if certs is not None:
        from relayswarm import secure

        tls = secure.tls_fields(secure.party_identity(certs, "world", listen, connect))
    return ZenohSettings(
        mode="client" if connect and not listen else "peer",
        listen=tuple(listen or (() if connect else ("tcp/127.0.0.1:7447",))),
        connect=tuple(connect or ()),
        config_file=zenoh_config,
        **tls,
    )


@app.command()
def agent(
    robot_id: Annotated[
        int | None, typer.Option("--robot-id", min=1, help="without it, claim a free id")
    ] = None,
    run_id: Annotated[str, typer.Option("--run-id")] = "default",
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    zenoh_config: ZenohConfigOpt = None,
    certs: CertsOpt = None,
    zenoh_mode: Annotated[
        str, typer.Option("--zenoh-mode", help="client (default) or peer")
    ] = "client",
    claim_timeout: Annotated[
        float, typer.Option(help="seconds to wait for the world server")
    ] = 60.0,
    name: Annotated[
        str | None,
        typer.Option(
            "--name",
            help="stable identity for the claim (default: the host name); a restart "
            "with the same name gets its old id back if free",
        ),
    ] = None,
    driver: Annotated[
        str, typer.Option("--driver", help="sim (default), ros2, or any installed driver")
    ] = "sim",
    driver_config: Annotated[
        Path | None,
        typer.Option("--driver-config", help="the driver's TOML config (every driver but sim)"),
    ] = None,
) -> None:
    """One robot: the agent program with the simulator driver, or a hardware one (--driver)."""
    from relayswarm.lifecycle import die_with_parent

    die_with_parent()
    if driver != "sim":
        _agent_hardware(driver, driver_config)
        return
    if driver_config is not None:
        raise _usage("--driver-config goes with --driver NAME (sim takes its settings as options)")
    try:
        robot_id, settings = _agent_settings(
            robot_id, run_id, connect, listen, zenoh_config, certs, zenoh_mode, name
        )
    except ValueError as err:
        raise _usage(str(err)) from None
    _agent_sim(settings, run_id, robot_id, claim_timeout, name)


def _agent_settings(
    robot_id: int | None,
    run_id: str,
    connect: list[str] | None,
    listen: list[str] | None,
    zenoh_config: Path | None,
    certs: Path | None,
    zenoh_mode: str,
    name: str | None,
) -> tuple[int | None, Any]:
    """The sim agent's options checked, and its zenoh settings (robot K's TLS identity)."""
    from common import keys
    from common.zenoh_config import ZenohSettings

    keys.check_run_id(run_id)
    if name is not None and not re.fullmatch(r"[A-Za-z0-9_.:-]{1,64}", name):
        raise ValueError(f"--name {name!r} must be 1-64 of letters, digits, '_.:-'")
    if zenoh_mode not in ("client", "peer"):
        raise ValueError(f"--zenoh-mode must be client or peer, got {zenoh_mode!r}")
    tls = {}
    if certs is not None:  # robot K's certificate; without --robot-id it decides K
        from relayswarm import secure

        robot_id, ident = secure.agent_identity(certs, robot_id)
        secure.party_identity(certs, ident.cert.stem, listen, connect, zenoh_mode)
        tls = secure.tls_fields(ident)
    settings = ZenohSettings(
        mode=zenoh_mode,  # type: ignore[arg-type]
        connect=tuple(connect or ("tcp/127.0.0.1:7447",)),
        listen=tuple(listen or ()),
        gossip=False,
        config_file=zenoh_config,
        **tls,
    )
    return robot_id, settings


def _agent_sim(
    settings: Any, run_id: str, robot_id: int | None, claim_timeout: float, name: str | None
) -> None:
    """The agent program over the simulator driver until the run ends; exits with its status."""
    from agent.drivers.sim import ClaimError, SimDriver, end_status
    from agent.runner import run as run_agent

    stop = _stop_event()
    try:
        driver = SimDriver(settings, run_id, robot_id, claim_timeout, stop=stop, name=name)
        stats = run_agent(driver, stop)
    except ClaimError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(1) from None
    typer.echo(
        f"agent done: {stats.steps} steps, {stats.repeats} repeats, "
        f"{stats.stale_stops} stale stops, "
        f"{stats.rejected} rejected, "
        f"{driver.world_losses} world losses, {driver.reclaims} claims again"
    )
    raise typer.Exit(end_status(driver.ended))


def _agent_hardware(name: str, config: Path | None) -> None:
    """`agent --driver NAME`: build the plugin from its config and run it with its lifecycle."""
    from agent.drivers import registry
    from agent.runner import run as run_agent

    if config is None:
        raise _usage(f"--driver {name} needs --driver-config FILE")
    try:
        hw = registry.from_config(name, config)
    except registry.UnknownDriver as err:
        raise _usage(str(err)) from None
    except (ValueError, RuntimeError) as err:  # a bad config: the driver's error names the key
        raise _usage(str(err)) from None
    stop = _stop_event()
    try:
        stats = run_agent(registry.Lifecycle(hw), stop)
    except RuntimeError as err:  # no sensors, another owner, ...: said by the driver
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(1) from None
    extra = getattr(hw, "stats", None)
    typer.echo(
        f"agent done ({name}): {stats.steps} steps, {stats.stale_stops} stale stops, "
        f"{stats.rejected} rejected" + (f"; {extra}" if extra is not None else "")
    )


@app.command()
def view(
    connect: Annotated[
        list[str], typer.Option("--connect", help="a zenoh endpoint of the run, e.g. the world's")
    ],
    run_id: Annotated[str, typer.Option("--run-id", help="the run to watch")],
    live_port: Annotated[
        int | None,
        typer.Option(
            "--live-port", min=0, max=65535, help="serve the live view here (default 8765)"
        ),
    ] = None,
    live_host: LiveHostOpt = "127.0.0.1",
    record: Annotated[
        Path | None, typer.Option("--record", help="write an MCAP recording (FILE.mcap)")
    ] = None,
    zenoh_config: ZenohConfigOpt = None,
) -> None:
    """Watch a running world over zenoh, read-only: a live Foxglove view and/or a recording."""
    from relayswarm.viewing.commands import view as run_view

    try:
        code = run_view(
            tuple(connect), run_id, live_port, live_host, record, zenoh_config, _stop_event()
        )
    except ValueError as err:
        raise _usage(str(err)) from None
    raise typer.Exit(code)


@app.command()
def replay(
    recording: Annotated[Path, typer.Argument(help="an MCAP file from --record or view")],
    out: Annotated[Path, typer.Option("--out", help="ANIM.gif or ANIM.mp4 (mp4 needs ffmpeg)")],
    speed: Annotated[
        float, typer.Option(min=1e-3, help="simulated seconds per second of animation")
    ] = 100.0,
    from_t: Annotated[float | None, typer.Option("--from", min=0.0, help="start, sim s")] = None,
    to_t: Annotated[float | None, typer.Option("--to", min=0.0, help="end, sim s")] = None,
    fps: Annotated[int, typer.Option(min=1, max=60, help="frames per second")] = 10,
    width: Annotated[float, typer.Option(min=2.0, max=30.0, help="inches at 100 dpi")] = 8.0,
) -> None:
    """An animation of a recorded deployment (walls, robots, links, time and coverage)."""
    from relayswarm.viewing.replay import ReplayError, render

    try:
        frames = render(recording, out, speed, from_t, to_t, fps, width)
    except ReplayError as err:
        raise _usage(str(err)) from None
    typer.echo(f"wrote {out} ({frames} frames at {fps} fps)")


@app.command()
def drivers() -> None:
    """The robot drivers installed (entry-point group relayswarm.drivers)."""
    from agent.drivers import registry

    for info in registry.available().values():
        typer.echo(f"{info.name:<10} {info.target:<40} {info.distribution}")


@app.command()
def router(
    listen: Annotated[
        list[str] | None,
        typer.Option("--listen", help="endpoint to listen on (default tcp/0.0.0.0:7447)"),
    ] = None,
    connect: ConnectOpt = None,
    zenoh_config: ZenohConfigOpt = None,
) -> None:
    """A zenoh router, for machines without zenohd: worlds and agents connect to it."""
    from common.zenoh_config import ZenohSettings
    from relayswarm.lifecycle import die_with_parent
    from relayswarm.router import serve

    die_with_parent()
    try:
        settings = ZenohSettings(
            mode="router",
            listen=tuple(listen or ("tcp/0.0.0.0:7447",)),
            connect=tuple(connect or ()),
            config_file=zenoh_config,
        )
    except ValueError as err:
        raise _usage(str(err)) from None
    raise typer.Exit(serve(settings, _stop_event()))


@app.command(name="certs")
def make_certs(
    directory: Annotated[Path, typer.Argument(help="where to write the CA and certificates")],
    robots: Annotated[int, typer.Option(min=1, max=5000, help="robot-1 .. robot-N")] = 20,
    host: Annotated[
        list[str] | None,
        typer.Option(
            "--host", help="the router's host name or IP (repeatable; default 127.0.0.1, localhost)"
        ),
    ] = None,
    days: Annotated[int, typer.Option(min=1, max=3650, help="validity in days")] = 365,
    force: Annotated[bool, typer.Option(help="replace an existing CA in DIRECTORY")] = False,
    run_id: Annotated[
        str | None,
        typer.Option("--run-id", help="also write DIRECTORY/router.json5 with this run's ACL"),
    ] = None,
    listen: Annotated[
        list[str] | None,
        typer.Option("--listen", help="with --run-id: the router's endpoints (tls/0.0.0.0:7447)"),
    ] = None,
) -> None:
    """A CA and one certificate per robot (CN robot-K), the world, the operator and the router."""
    from common import keys
    from relayswarm import certs as rcerts
    from relayswarm import secure

    if (directory / f"{rcerts.CA}.pem").exists() and not force:
        raise _usage(
            f"{directory} already holds a CA: certificates signed by it would stop working "
            "(--force to replace it)"
        )
    try:
        if run_id is not None:
            keys.check_run_id(run_id)
            for e in listen or ():
                if not e.startswith("tls/"):
                    raise ValueError(f"--listen: the secure router listens on tls/ only, not {e!r}")
        elif listen:
            raise ValueError("--listen goes with --run-id (it is the router's)")
        names = rcerts.make_all(directory, robots, tuple(host or rcerts.DEFAULT_HOSTS), days)
        if run_id is not None:
            conf = secure.router_config(
                directory.resolve(), listen or ["tls/0.0.0.0:7447"], run_id, robots
            )
            secure.write_router_config(directory / "router.json5", conf)
    except (ValueError, OSError) as err:
        raise _usage(str(err)) from None
    typer.echo(
        f"wrote a CA and {len(names)} certificates to {directory} "
        f"(router, world, operator, robot-1..robot-{robots}); keep ca.key off the robots"
        + (f"; router.json5 for run {run_id!r}" if run_id is not None else "")
    )


from relayswarm.radiotools import radio_app  # noqa: E402  (radio fit / radio show)

app.add_typer(radio_app, name="radio")

experiment_app = typer.Typer(
    help="Reproduce the paper's results, its ablations and more buildings.", no_args_is_help=True
)
app.add_typer(experiment_app, name="experiment")

SUITE_HELP = {
    "paper": "Obstacle-free c = 2..5 and the office with and without BS2, K seeds each, "
    "vs the paper.",
    "ablations": "Closest-rule readings, pf vs oracle (with bearing error), radio, thresholds.",
    "buildings": "20 robots with BS2 on corridor, twocorridor and lshape (office settings).",
    "beyond": "The office and the buildings: the paper's exploration vs controller.exploration "
    "= tether.",
    "radio": "The office with BS1 and BS2 (oracle bearings) in the kind and measured-office "
    "channels (issue 12); --radio puts every condition in one preset.",
    "connectivity": "Issue 13: paper, tether and anchored exploration on the office (10 seeds), "
    "the buildings (3), generated floors 101-120 and a central router killed mid-run.",
    "tuning": "Issue 13's modes on generated floors 1-20, to tune on (connectivity judges on "
    "floors 101-120).",
}


def _experiment_command(suite: str, default_runs: int) -> None:
    """Register `relayswarm experiment SUITE`: the same options and outputs for every suite."""

    def command(
        runs: Annotated[
            int, typer.Option(min=1, max=1000, help="seeds per condition")
        ] = default_runs,
        jobs: Annotated[
            int, typer.Option(min=0, max=64, help="runs in parallel (0: the cores)")
        ] = 0,
        transport: Annotated[
            Transport, typer.Option(help="inproc (default) or zenoh processes")
        ] = Transport.inproc,
        max_time: MaxTimeOpt = None,
        out: Annotated[
            Path | None, typer.Option(help="output folder (default: runs/experiment-...)")
        ] = None,
        only: Annotated[
            list[str] | None,
            typer.Option("--only", help="run only the conditions whose name contains this"),
        ] = None,
        resume: Annotated[
            bool,
            typer.Option(
                "--resume",
                help="reuse the finished runs in --out; tabulate every condition found there",
            ),
        ] = False,
        radio: RadioOpt = None,
        pf_kernel: PfKernelOpt = None,
        set_: Annotated[
            list[str] | None,
            typer.Option(
                "--set",
                help="KEY=VALUE: a scenario key set in every run, on top of each condition's "
                "own (e.g. controller.anchor_detour_s=30; repeatable)",
            ),
        ] = None,
    ) -> None:
        kernel = None if pf_kernel is None else pf_kernel.value
        extra = _parse_sets(set_ or ())
        _run_suite(
            suite,
            runs,
            jobs,
            transport,
            max_time,
            out,
            tuple(only or ()),
            resume,
            radio,
            kernel,
            extra,
        )

    command.__doc__ = SUITE_HELP[suite]
    experiment_app.command(suite)(command)


def _parse_sets(pairs: Sequence[str]) -> dict[str, Any]:
    """`--set KEY=VALUE` pairs; VALUE is read as TOML (30, true, "x"), else as a bare string."""
    import tomllib

    parsed: dict[str, Any] = {}
    for pair in pairs:
        key, eq, value = pair.partition("=")
        if not eq or not key.strip():
            raise _usage(f"--set {pair!r}: expected KEY=VALUE, e.g. controller.c=3")
        try:
            parsed[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            parsed[key.strip()] = value.strip()
    return parsed


def _run_suite(
    suite: str,
    runs: int,
    jobs: int,
    transport: Transport,
    max_time: float | None,
    out: Path | None,
    only: tuple[str, ...],
    resume: bool,
    radio: str | None,
    pf_kernel: str | None = None,
    sets: dict[str, Any] | None = None,
) -> None:
    """`relayswarm experiment SUITE`: check, run with a progress line per run, print the table."""
    from relayswarm import experiment as ex

    extra = {**(sets or {}), **({} if pf_kernel is None else {"controller.pf_kernel": pf_kernel})}
    suite_conditions = ex.with_overrides(ex.SUITES[suite], extra)
    try:
        if radio is not None:
            from common.scenario import radio_preset

            radio_preset(radio)  # an unknown name: one line listing the known ones
            # named for the channel they run in; `--only "... kind"` still picks them
            suite_conditions = ex.in_channel(suite_conditions, radio)
            only = tuple(ex.channel_label(w, radio) for w in only)
        conditions = ex.select(suite_conditions, only)
        if sets:  # an unknown key or a bad value fails here, not in every run
            ex.check_scenarios(conditions)
    except ValueError as err:
        raise _usage(str(err)) from None
    label = "experiment" if suite == "paper" else f"experiment-{suite}"
    out_dir = out or _default_out(label, runs)
    jobs = jobs or (os.cpu_count() or 1)
    total, start = ex.planned_runs(conditions, runs), time.monotonic()

    def wall() -> str:  # what the suite cost, printed at its end even when runs failed
        return f"{label}: {total} runs, {jobs} jobs, wall time {time.monotonic() - start:,.1f} s"

    with _progress_lines(label, total) as tick:
        try:
            ex.run_experiment(
                runs,
                jobs,
                transport.value,
                out_dir,
                max_time,
                conditions,
                progress=tick,
                resume=resume,
                tabulate=suite_conditions,
                radio=radio,
            )
        except BaseException:
            typer.echo(wall(), err=True)
            raise
    typer.echo((out_dir / "results.md").read_text())
    typer.echo(f"wrote {out_dir}/results.json, results.md and figures")
    typer.echo(wall())


@contextmanager
def _progress_lines(label: str, total: int) -> Iterator[Callable[[str], None]]:
    """A progress bar on a terminal, else one line per finished run: `[k/N T s] line`."""
    from rich.console import Console
    from rich.progress import Progress

    console = Console(stderr=True)
    start = time.monotonic()
    with Progress(console=console, disable=not console.is_terminal) as progress:
        task = progress.add_task(label, total=total)

        def tick(line: str) -> None:
            progress.advance(task)
            if not console.is_terminal:
                done = int(progress.tasks[0].completed)
                console.print(
                    f"[{done}/{total} {time.monotonic() - start:,.0f} s] " + line,
                    soft_wrap=True,
                    markup=False,
                )

        yield tick


for _suite, _runs in (
    ("paper", 10),
    ("ablations", 3),
    ("buildings", 3),
    ("beyond", 3),
    ("radio", 10),
    ("connectivity", 20),
    ("tuning", 20),
):
    _experiment_command(_suite, _runs)


maps_app = typer.Typer(
    help="Floor plans: generate buildings nobody tuned on.", no_args_is_help=True
)
app.add_typer(maps_app, name="maps")


@maps_app.command("generate")
def maps_generate(
    seed: Annotated[int, typer.Option(min=0, max=2**32 - 1, help="the floor's seed")],
    out: Annotated[Path, typer.Option(help="the GeoJSON file to write")],
    style: Annotated[str, typer.Option(help="office, hospital, warehouse or rubble")] = "office",
    area: Annotated[
        float | None, typer.Option(help="floor area in m^2 (default: 2,000-5,000 by seed)")
    ] = None,
    png: Annotated[Path | None, typer.Option(help="also draw the floor to this PNG")] = None,
) -> None:
    """Write a generated floor plan (worldserver/mapgen.py) that `run --map` takes."""
    from worldserver import mapgen

    try:
        text = mapgen.generate_text(seed, style, area)
    except mapgen.MapGenError as err:
        raise _usage(str(err)) from None
    out.write_text(text)
    if png is not None:
        mapgen.draw([out], png)
    typer.echo(f"wrote {out}")


def main() -> None:
    from relayswarm.viewing.commands import optional_record_value

    sys.argv[1:] = optional_record_value(sys.argv[1:])
    try:
        code = app(standalone_mode=False)  # returns a typer.Exit's code instead of raising it
    except typer.TyperException as err:  # typer's bad-option errors: a UsageError exits 2
        # (typer 0.29 vendors click as typer._click: click.UsageError is not their base)
        typer.echo(f"error: {err.format_message()}", err=True)
        sys.exit(err.exit_code)
    except typer.Abort:
        sys.exit(130)
    except typer.Exit as err:
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        sys.exit(130)
    except Exception as err:  # an internal failure: say what, keep the traceback for the bug report
        import traceback

        traceback.print_exc()
        typer.echo(f"internal error: {type(err).__name__}: {err}", err=True)
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)
