"""A delaying TCP proxy: `tc netem delay` for kernels without netem (a test helper).

    python tests/netem_proxy.py --listen 127.0.0.1:7447 --upstream 10.231.8.1:7447 \
        --delay-ms 50 --jitter-ms 20 --seed 1

Every chunk read from either side is held for a delay drawn uniformly in
[delay - jitter, delay + jitter] ms before it is written to the other side, but a stream is
never reordered: a chunk's release time is max(previous chunk's release, arrival + delay),
as a real link's queue would do it. Each direction of each connection is delayed on its own.

What it is not: it terminates TCP, so the kernel's own round-trip (and so TCP's
retransmission timers) stays that of the real link underneath; only the application sees
the delay. Loss is injected below it with iptables, on the real link. It prints one
`listening on HOST:PORT` line once it accepts, and a `stats ...` line when it stops
(SIGTERM/SIGINT), so a test can wait for the first and record the second.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import random
import signal
import sys
import time
from dataclasses import dataclass, field


@dataclass
class Stats:
    """What went through, so a test can report the delay it really applied."""

    connections: int = 0
    chunks: int = 0
    bytes: int = 0
    delays_s: list[float] = field(default_factory=list)  # release - arrival, per chunk

    def line(self) -> str:
        d = sorted(self.delays_s) or [0.0]
        mean = sum(d) / len(d)
        return (
            f"stats connections={self.connections} chunks={self.chunks} bytes={self.bytes} "
            f"delay_ms_mean={mean * 1e3:.1f} delay_ms_min={d[0] * 1e3:.1f} "
            f"delay_ms_max={d[-1] * 1e3:.1f}"
        )


@dataclass
class DelayLink:
    """The delay model: uniform per-chunk delay, release times never going backwards."""

    delay_s: float
    jitter_s: float
    rng: random.Random

    def __post_init__(self) -> None:
        if not 0 <= self.jitter_s <= self.delay_s:
            raise ValueError("need 0 <= jitter <= delay")

    def draw(self) -> float:
        return self.rng.uniform(self.delay_s - self.jitter_s, self.delay_s + self.jitter_s)


async def _pump(
    reader: asyncio.StreamReader,
    writer: asyncio.StreamWriter,
    link: DelayLink,
    stats: Stats,
) -> None:
    """Copy one direction: a reader stamps release times, a writer honours them in order."""
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue[tuple[float, float, bytes]] = asyncio.Queue()

    async def read_side() -> None:
        last_release = 0.0
        while chunk := await reader.read(65536):
            arrival = loop.time()
            last_release = max(last_release, arrival + link.draw())
            await queue.put((arrival, last_release, chunk))
        await queue.put((0.0, 0.0, b""))  # EOF, after everything already queued

    async def write_side() -> None:
        while True:
            arrival, release, chunk = await queue.get()
            if not chunk:
                if writer.can_write_eof():
                    writer.write_eof()
                return
            wait = release - loop.time()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(chunk)
            await writer.drain()
            stats.chunks += 1
            stats.bytes += len(chunk)
            stats.delays_s.append(loop.time() - arrival)

    await asyncio.gather(read_side(), write_side())


async def _handle(
    client_r: asyncio.StreamReader,
    client_w: asyncio.StreamWriter,
    upstream: tuple[str, int],
    link: DelayLink,
    stats: Stats,
) -> None:
    """One client connection: dial upstream, pump both ways, close both when either ends."""
    try:
        up_r, up_w = await asyncio.open_connection(*upstream)
    except OSError:
        client_w.close()  # upstream not listening (yet): the client sees a refused session
        return
    stats.connections += 1
    pumps = [
        asyncio.ensure_future(_pump(client_r, up_w, link, stats)),
        asyncio.ensure_future(_pump(up_r, client_w, link, stats)),
    ]
    try:  # both directions end at EOF; a reset on either side ends the other at once
        done, _ = await asyncio.wait(pumps, return_when=asyncio.FIRST_EXCEPTION)
        for task in done:
            with contextlib.suppress(ConnectionError, OSError):
                task.result()
    finally:
        for task in pumps:
            task.cancel()
        await asyncio.gather(*pumps, return_exceptions=True)
        for w in (client_w, up_w):
            w.close()
            with contextlib.suppress(ConnectionError, OSError):
                await w.wait_closed()


def _addr(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


async def serve(listen: tuple[str, int], upstream: tuple[str, int], link: DelayLink) -> Stats:
    """Proxy until SIGTERM/SIGINT; return what went through."""
    stats = Stats()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    conns: set[asyncio.Task[None]] = set()

    def accept(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        task = asyncio.ensure_future(_handle(r, w, upstream, link, stats))
        conns.add(task)
        task.add_done_callback(conns.discard)

    server = await asyncio.start_server(accept, *listen, reuse_address=True)
    print(f"listening on {listen[0]}:{listen[1]} -> {upstream[0]}:{upstream[1]}", flush=True)
    await stop.wait()
    server.close()
    for task in list(conns):  # drop live connections: nothing waits for their peers
        task.cancel()
    await asyncio.gather(*conns, return_exceptions=True)
    return stats


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--listen", required=True, help="HOST:PORT to accept on")
    p.add_argument("--upstream", required=True, help="HOST:PORT to forward to")
    p.add_argument("--delay-ms", type=float, default=50.0)
    p.add_argument("--jitter-ms", type=float, default=20.0)
    p.add_argument("--seed", type=int, default=None)
    a = p.parse_args(argv)
    link = DelayLink(a.delay_ms / 1e3, a.jitter_ms / 1e3, random.Random(a.seed))
    t0 = time.monotonic()
    stats = asyncio.run(serve(_addr(a.listen), _addr(a.upstream), link))
    print(stats.line() + f" uptime_s={time.monotonic() - t0:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
