"""The command-line ends of viewing: ``run --record/--live`` sinks and ``relayswarm view``."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

from relayswarm.viewing.recording import LiveOptions, Watch

DEFAULT_RECORDING = "run.mcap"


def optional_record_value(argv: list[str]) -> list[str]:
    """``run --record`` without a FILE: typer has no optional option values, so a bare
    ``--record`` (last, or before another option) becomes ``--record ""`` (DIR/run.mcap)."""
    if not argv or argv[0] != "run":
        return argv
    out: list[str] = []
    for k, arg in enumerate(argv):
        out.append(arg)
        if arg == "--record" and (k + 1 == len(argv) or argv[k + 1].startswith("-")):
            out.append("")
    return out


def _check_record(path: Path) -> Path:
    if path.suffix.lower() != ".mcap":
        raise ValueError(f"--record {path}: the recording must be an .mcap file")
    return path


def _start(
    record: Path | None, live: LiveOptions | None, field: tuple[Any, Any] | None = None
) -> Watch:
    try:
        return Watch(record, live, field=field)
    except (OSError, RuntimeError) as err:  # a taken port, an unwritable file
        what = f"--live-port {live.port}" if live is not None else f"--record {record}"
        raise ValueError(f"{what}: {err}") from None


def open_watch(
    record: str | None,
    out_dir: Path,
    live: bool,
    live_host: str,
    live_port: int,
    field: tuple[Any, Any] | None = None,
) -> Watch:
    """``run``'s sinks: ``record`` "" means DIR/run.mcap; ``field`` (scenario, map) adds the
    ``--record-field`` heat map; ValueError names a bad option."""
    path = None
    if record is not None:
        path = _check_record(Path(record) if record else out_dir / DEFAULT_RECORDING)
    return _start(path, LiveOptions(live_host, live_port) if live else None, field)


def view(
    connect: tuple[str, ...],
    run_id: str,
    live_port: int | None,
    live_host: str,
    record: Path | None,
    zenoh_config: Path | None,
    stop: threading.Event,
    connect_timeout_s: float = 30.0,
) -> int:
    """Join the run as a read-only zenoh client until its final state (or Ctrl-C)."""
    import zenoh

    from common import keys
    from common.zenoh_config import ZenohSettings, check_endpoint
    from relayswarm.viewing.feed import ZenohFeed, wait

    keys.check_run_id(run_id)
    if not connect:
        raise ValueError("--connect ENDPOINT is required")
    for e in connect:
        check_endpoint(e)
    if record is not None:
        _check_record(record)
    live = None
    if live_port is not None or record is None:
        live = LiveOptions(live_host, 8765 if live_port is None else live_port)
    settings = ZenohSettings(mode="client", connect=connect, config_file=zenoh_config)
    watch = _start(record, live)
    deadline = time.monotonic() + connect_timeout_s
    while True:  # the run may not be up yet
        try:
            session = zenoh.open(settings.to_config())
            break
        except zenoh.ZError as err:
            if stop.is_set() or time.monotonic() > deadline:
                watch.close()
                print(f"error: cannot connect to {', '.join(connect)}: {err}", flush=True)
                return 1
            time.sleep(0.2)
    with session:
        feed = ZenohFeed(session, run_id, watch)
        where = []
        if watch.port is not None:
            where.append(f"live view on ws://{live_host}:{watch.port}")
        if record is not None:
            where.append(f"recording to {record}")
        print(f"watching run {run_id!r} at {', '.join(connect)}: {'; '.join(where)}", flush=True)
        try:
            wait(feed, stop)
        finally:
            feed.close()
    last = watch.last
    end = f"t={last.t:.1f} s" if last is not None else "no state received"
    print(f"view done: {watch.states} states, {feed.rejected} rejected, {end}", flush=True)
    return 0
