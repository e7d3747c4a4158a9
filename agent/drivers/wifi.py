"""Neighbour signal strength from a real Wi-Fi radio, for drivers of real robots.

The paper's robots sense only the RSSI of their neighbours. On Linux a mesh (802.11s) or
ad-hoc (IBSS) interface keeps one *station* per peer it hears, with the last frame's signal;
this module turns station dumps into ``{neighbour id: dBm}``:

- ``nl80211``: ``NL80211_CMD_GET_STATION`` dumps through pyroute2 (no subprocess, no root
  needed to read);
- ``iw``: the text of ``iw dev IF station dump``, for machines where netlink is not usable
  (containers without the netlink socket, or a vendor kernel whose attributes pyroute2
  misreads);
- ``static``: a fixed table, for tests and bench runs without a radio.

Peers are identified by MAC address through a table in the driver config; MACs not in it are
ignored (other people's laptops, the building's access points). Samples are averaged (in dBm)
over a short window to take the edge off fast fading; a station that has been silent longer
than ``max_inactive_ms`` is dropped, because the kernel keeps a departed mesh peer's last
signal for minutes. Malformed records are skipped and counted, never raised: a radio that
hiccups must not stop the robot.
"""

from __future__ import annotations

import math
import re
import subprocess
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

_MAC = re.compile(r"^[0-9a-f]{2}(:[0-9a-f]{2}){5}$")
_IFNAME = re.compile(r"^[A-Za-z0-9_.:-]{1,15}$")
SIGNAL_RANGE_DBM = (-150.0, 20.0)  # anything outside is a driver bug, not a measurement


def normalise_mac(mac: str) -> str:
    """Lower-case colon form; raises ValueError for anything that is not a MAC-48."""
    m = mac.strip().lower().replace("-", ":")
    if not _MAC.match(m):
        raise ValueError(f"{mac!r} is not a MAC address like 02:00:00:00:01:00")
    return m


class RssiConfig(BaseModel):
    """The ``[rssi]`` table of a driver config."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    source: Literal["static", "nl80211", "iw"] = "static"
    interface: str | None = Field(None, description="the mesh/ad-hoc interface, e.g. mesh0")
    neighbours: dict[str, int] = Field(
        default_factory=dict, description="MAC address -> neighbour id (0 = ground station)"
    )
    static: dict[int, float] = Field(
        default_factory=dict, description="source = static: neighbour id -> dBm"
    )
    window_s: float = Field(2.0, gt=0, le=60, description="averaging window")
    poll_s: float = Field(0.5, gt=0, le=10, description="station dump period")
    max_inactive_ms: int = Field(
        2000, ge=1, le=600_000, description="ignore stations silent for longer than this"
    )
    iw_command: str = Field("iw", description="the iw binary, for source = iw")

    @field_validator("neighbours")
    @classmethod
    def _macs(cls, value: dict[str, int]) -> dict[str, int]:
        out: dict[str, int] = {}
        for mac, nid in value.items():
            if not 0 <= nid <= 65535:
                raise ValueError(f"neighbour id {nid} for {mac} is not in [0, 65535]")
            out[normalise_mac(mac)] = nid
        return out

    @field_validator("static")
    @classmethod
    def _static(cls, value: dict[int, float]) -> dict[int, float]:
        lo, hi = SIGNAL_RANGE_DBM
        for nid, dbm in value.items():
            if not 0 <= nid <= 65535 or not lo <= dbm <= hi:
                raise ValueError(f"static entry {nid} = {dbm} dBm is out of range")
        return value

    @model_validator(mode="after")
    def _interface_needed(self) -> RssiConfig:
        if self.source != "static":
            if self.interface is None or not _IFNAME.match(self.interface):
                raise ValueError(f"source = {self.source!r} needs interface = a network interface")
            if not self.neighbours:
                raise ValueError("a radio source needs a [rssi.neighbours] MAC table")
        return self


# ---------------------------------------------------------------- parsing


@dataclass(frozen=True, slots=True)
class StationSample:
    mac: str
    signal_dbm: float
    inactive_ms: int | None = None


@dataclass
class ParseResult:
    samples: list[StationSample] = field(default_factory=list)
    skipped: int = 0  # records that were malformed (bad MAC, no/garbled signal)
    reasons: list[str] = field(default_factory=list)

    def skip(self, why: str) -> None:
        self.skipped += 1
        if len(self.reasons) < 20:  # enough to debug, bounded for a flapping radio
            self.reasons.append(why)


def _signal_ok(value: float) -> bool:
    lo, hi = SIGNAL_RANGE_DBM
    return math.isfinite(value) and lo <= value <= hi


_STATION = re.compile(r"^Station\s+(\S+)(?:\s+\(on\s+(\S+)\))?\s*$")
_FIELD = re.compile(r"^\s+([^:]+):\s*(.*?)\s*$")
_DBM = re.compile(r"^(-?\d+(?:\.\d+)?)(?:\s*\[[^\]]*\])?\s*dBm$")
_MS = re.compile(r"^(\d+)\s*ms$")


def parse_iw_station_dump(text: str) -> ParseResult:
    """Parse ``iw dev IF station dump`` output: one sample per well-formed station block.

    Uses ``signal:`` (the last frame, ``[per-chain]`` values ignored), or ``signal avg:`` when
    a driver reports only that; our own window does the averaging.
    """
    result = ParseResult()
    block: dict[str, str] | None = None
    mac: str | None = None

    def flush() -> None:
        if block is None:
            return
        if mac is None:
            result.skip("station block with a malformed MAC")
            return
        raw = block.get("signal", block.get("signal avg"))
        if raw is None:
            result.skip(f"{mac}: no signal line")
            return
        m = _DBM.match(raw)
        if m is None or not _signal_ok(float(m.group(1))):
            result.skip(f"{mac}: unreadable signal {raw!r}")
            return
        inactive: int | None = None
        if "inactive time" in block:
            mi = _MS.match(block["inactive time"])
            if mi is None:
                result.skip(f"{mac}: unreadable inactive time {block['inactive time']!r}")
                return
            inactive = int(mi.group(1))
        result.samples.append(StationSample(mac, float(m.group(1)), inactive))

    for line in text.splitlines():
        if not line.strip():
            continue
        st = _STATION.match(line)
        if st is not None:
            flush()
            block = {}
            try:
                mac = normalise_mac(st.group(1))
            except ValueError:
                mac = None
            continue
        if line.startswith("Station"):  # a header line that does not parse
            flush()
            block, mac = {}, None
            continue
        if block is None:
            result.skip(f"text before any Station line: {line[:40]!r}")
            continue
        fm = _FIELD.match(line)
        if fm is None:
            continue  # an unknown continuation line inside a block: harmless
        block.setdefault(fm.group(1).strip(), fm.group(2))
    flush()
    return result


def parse_nl80211_stations(messages: Iterable[Any]) -> ParseResult:
    """Samples from pyroute2 ``nl80211cmd`` station messages (NL80211_CMD_NEW_STATION)."""
    result = ParseResult()
    for msg in messages:
        try:
            raw_mac = msg.get_attr("NL80211_ATTR_MAC")
            info = msg.get_attr("NL80211_ATTR_STA_INFO")
        except Exception as err:  # a message pyroute2 could not decode
            result.skip(f"undecodable message: {type(err).__name__}")
            continue
        try:
            mac = normalise_mac(str(raw_mac))
        except ValueError:
            result.skip(f"station with a malformed MAC {raw_mac!r}")
            continue
        if info is None:
            result.skip(f"{mac}: no NL80211_ATTR_STA_INFO")
            continue
        signal = info.get_attr("NL80211_STA_INFO_SIGNAL")
        if signal is None:
            signal = info.get_attr("NL80211_STA_INFO_SIGNAL_AVG")
        if type(signal) is not int or not _signal_ok(float(signal)):
            result.skip(f"{mac}: no usable signal ({signal!r})")
            continue
        inactive = info.get_attr("NL80211_STA_INFO_INACTIVE_TIME")
        result.samples.append(
            StationSample(mac, float(signal), inactive if type(inactive) is int else None)
        )
    return result


# ---------------------------------------------------------------- averaging


class RssiWindow:
    """Per-neighbour mean of the samples of the last ``window_s`` seconds."""

    def __init__(self, neighbours: Mapping[str, int], window_s: float, max_inactive_ms: int):
        self._ids = {normalise_mac(m): n for m, n in neighbours.items()}
        self._window = window_s
        self._max_inactive = max_inactive_ms
        self._samples: dict[int, deque[tuple[float, float]]] = {}
        self.ignored = 0  # samples from MACs not in the table, or from silent stations

    def add(self, samples: Iterable[StationSample], now: float) -> None:
        for s in samples:
            nid = self._ids.get(s.mac)
            if nid is None or (s.inactive_ms is not None and s.inactive_ms > self._max_inactive):
                self.ignored += 1
                continue
            self._samples.setdefault(nid, deque()).append((now, s.signal_dbm))

    def current(self, now: float) -> dict[int, float]:
        out: dict[int, float] = {}
        for nid, q in list(self._samples.items()):
            while q and q[0][0] < now - self._window:
                q.popleft()
            if q:
                out[nid] = sum(v for _, v in q) / len(q)
            else:
                del self._samples[nid]
        return out


# ---------------------------------------------------------------- sources


class RssiSource(Protocol):
    def start(self) -> None: ...

    def latest(self) -> dict[int, float]:
        """{neighbour id: dBm} now; never blocks on the radio."""
        ...

    @property
    def skipped(self) -> int: ...

    def close(self) -> None: ...


class StaticRssi:
    """A fixed table: tests and benches without a radio."""

    def __init__(self, table: Mapping[int, float]) -> None:
        self._table = dict(table)

    def start(self) -> None:
        return None

    def latest(self) -> dict[int, float]:
        return dict(self._table)

    @property
    def skipped(self) -> int:
        return 0

    def close(self) -> None:
        return None


class PollingRssi:
    """Polls a station dump in its own thread, so the control loop never waits on the radio."""

    def __init__(
        self,
        fetch: Callable[[], ParseResult],
        window: RssiWindow,
        poll_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._fetch = fetch
        self._window = window
        self._poll = poll_s
        self._clock = clock
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._skipped = 0
        self.errors = 0  # whole dumps that failed (netlink error, iw missing, timeout)
        self.last_error = ""

    def poll_once(self) -> None:
        try:
            result = self._fetch()
        except Exception as err:  # the radio is best-effort; the robot keeps running
            with self._lock:
                self.errors += 1
                self.last_error = f"{type(err).__name__}: {err}"
            return
        with self._lock:
            self._skipped += result.skipped
            self._window.add(result.samples, self._clock())

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.poll_once()
            self._stop.wait(self._poll)

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="rssi", daemon=True)
            self._thread.start()

    def latest(self) -> dict[int, float]:
        with self._lock:
            return self._window.current(self._clock())

    @property
    def skipped(self) -> int:
        return self._skipped

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None


def nl80211_fetch(interface: str) -> Callable[[], ParseResult]:
    """A station-dump function over nl80211 for one interface (socket opened per call)."""

    def fetch() -> ParseResult:
        from pyroute2 import IW, IPRoute

        with IPRoute() as ipr:
            found = ipr.link_lookup(ifname=interface)
        if not found:
            raise OSError(f"no network interface {interface!r}")
        iw = IW()
        try:
            return parse_nl80211_stations(iw.get_stations(found[0]))
        finally:
            iw.close()

    return fetch


def iw_fetch(
    interface: str, command: str = "iw", timeout_s: float = 2.0
) -> Callable[[], ParseResult]:
    """A station-dump function that runs ``iw dev IF station dump``."""

    def fetch() -> ParseResult:
        out = subprocess.run(
            [command, "dev", interface, "station", "dump"],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=True,
        )
        return parse_iw_station_dump(out.stdout)

    return fetch


def make_rssi_source(cfg: RssiConfig) -> RssiSource:
    """The source the config asks for (not started)."""
    if cfg.source == "static":
        return StaticRssi(cfg.static)
    assert cfg.interface is not None  # the validator guarantees it
    window = RssiWindow(cfg.neighbours, cfg.window_s, cfg.max_inactive_ms)
    fetch = (
        nl80211_fetch(cfg.interface)
        if cfg.source == "nl80211"
        else iw_fetch(cfg.interface, cfg.iw_command)
    )
    return PollingRssi(fetch, window, cfg.poll_s)
