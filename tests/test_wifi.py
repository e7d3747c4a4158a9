"""The Wi-Fi RSSI source: nl80211 station records (pyroute2's own classes), `iw` text dumps
(fixtures in the documented format, malformed ones included), the MAC table and the window."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError
from pyroute2.netlink.nl80211 import NL80211_NAMES, nl80211cmd

from agent.drivers.wifi import (
    ParseResult,
    PollingRssi,
    RssiConfig,
    RssiWindow,
    StationSample,
    make_rssi_source,
    parse_iw_station_dump,
    parse_nl80211_stations,
)

FIXTURES = Path(__file__).parent / "fixtures" / "iw"
TABLE = {"02:00:00:00:01:00": 1, "02:00:00:00:02:00": 2, "02:00:00:00:03:00": 0}


def iw(name: str) -> ParseResult:
    return parse_iw_station_dump((FIXTURES / name).read_text())


# ---------------------------------------------------------------- iw text


def test_iw_mesh_dump_reads_every_station() -> None:
    r = iw("mesh_three_peers.txt")
    assert r.skipped == 0
    assert [(s.mac, s.signal_dbm, s.inactive_ms) for s in r.samples] == [
        ("02:00:00:00:01:00", -52.0, 304),
        ("02:00:00:00:02:00", -67.0, 88),
        ("5c:e9:31:aa:bb:cc", -44.0, 12),
    ]


def test_iw_old_format_without_chains() -> None:
    r = iw("ibss_old_format.txt")
    assert r.skipped == 0 and r.samples == [StationSample("02:00:00:00:03:00", -61.0, 1500)]


def test_iw_falls_back_to_signal_avg() -> None:
    assert iw("signal_avg_only.txt").samples == [StationSample("02:00:00:00:04:00", -73.0, 20)]


def test_iw_malformed_records_are_skipped_and_counted() -> None:
    r = iw("malformed_mixed.txt")
    # junk before any station, bad MAC, no signal, "dBm" alone, bad inactive time, -999 dBm,
    # a bare "Station" header, a truncated last block: 8 skipped; one good station kept
    assert r.skipped == 8, r.reasons
    assert r.samples == [StationSample("02:00:00:00:05:00", -63.0, 10)]
    assert len(r.reasons) == 8


def test_iw_empty_dump() -> None:
    r = iw("empty.txt")
    assert r.samples == [] and r.skipped == 0


@pytest.mark.parametrize(
    "text",
    [
        "\x00\xff garbage",
        "Station",
        "\tsignal: -40 dBm",
        "Station 02:00:00:00:01:00\n\t:\n",
        "é" * 50,
    ],
)
def test_iw_garbage_never_raises(text: str) -> None:
    r = parse_iw_station_dump(text)
    assert isinstance(r, ParseResult) and r.samples == []


# ---------------------------------------------------------------- nl80211 records


def station(mac: str, **info: int) -> nl80211cmd:
    """A station record as the kernel sends it: encoded, then decoded by pyroute2."""
    msg = nl80211cmd()
    msg["cmd"] = NL80211_NAMES["NL80211_CMD_NEW_STATION"]
    attrs = [[f"NL80211_STA_INFO_{k.upper()}", v] for k, v in info.items()]
    msg["attrs"] = [
        ["NL80211_ATTR_IFINDEX", 3],
        ["NL80211_ATTR_MAC", mac],
        ["NL80211_ATTR_STA_INFO", {"attrs": attrs}],
    ]
    msg.encode()
    wire = nl80211cmd(bytes(msg.data))
    wire.decode()
    return wire


def test_nl80211_station_records() -> None:
    msgs = [
        station("02:00:00:00:01:00", inactive_time=120, signal=-52, signal_avg=-50),
        station("02:00:00:00:02:00", signal_avg=-71),  # only the average: used
    ]
    r = parse_nl80211_stations(msgs)
    assert r.skipped == 0
    assert r.samples == [
        StationSample("02:00:00:00:01:00", -52.0, 120),
        StationSample("02:00:00:00:02:00", -71.0, None),
    ]


def test_nl80211_malformed_records_are_skipped_and_counted() -> None:
    no_signal = station("02:00:00:00:01:00", inactive_time=5)
    no_info = nl80211cmd()
    no_info["attrs"] = [["NL80211_ATTR_MAC", "02:00:00:00:02:00"]]
    no_info.encode()
    no_info = nl80211cmd(bytes(no_info.data))
    no_info.decode()
    truncated = nl80211cmd(bytes(station("02:00:00:00:03:00", signal=-40).data)[:30])
    try:
        truncated.decode()
    except Exception:
        pass  # pyroute2 may or may not manage a partial decode; either way we must cope
    r = parse_nl80211_stations([no_signal, no_info, truncated, object()])
    assert r.samples == []
    assert r.skipped == 4, r.reasons


# ---------------------------------------------------------------- table and window


def test_window_averages_known_macs_and_ignores_the_rest() -> None:
    w = RssiWindow(TABLE, window_s=2.0, max_inactive_ms=2000)
    w.add(iw("mesh_three_peers.txt").samples, now=10.0)  # 5c:e9:... is not in the table
    w.add([StationSample("02:00:00:00:01:00", -56.0, 10)], now=11.0)
    assert w.current(11.5) == {1: -54.0, 2: -67.0}
    assert w.ignored == 1
    assert w.current(12.5) == {1: -56.0}  # the t=10 samples left the window
    assert w.current(20.0) == {}


def test_window_drops_stations_silent_too_long() -> None:
    w = RssiWindow(TABLE, window_s=2.0, max_inactive_ms=2000)
    w.add(iw("stale_peer.txt").samples, now=0.0)
    assert w.current(0.0) == {2: -70.0}  # peer 1 last heard 45 s ago: its -50 dBm is history
    assert w.ignored == 1


def test_polling_source_survives_a_failing_radio() -> None:
    calls = iter([RuntimeError("netlink went away"), iw("mesh_three_peers.txt"), iw("empty.txt")])
    clock = iter(float(t) for t in range(100))

    def fetch() -> ParseResult:
        item = next(calls)
        if isinstance(item, Exception):
            raise item
        return item

    src = PollingRssi(fetch, RssiWindow(TABLE, 5.0, 2000), poll_s=0.1, clock=lambda: next(clock))
    src.poll_once()
    assert src.errors == 1 and "netlink" in src.last_error
    src.poll_once()
    src.poll_once()
    assert src.latest() == {1: -52.0, 2: -67.0}
    assert src.skipped == 0


def test_config_normalises_macs_and_rejects_bad_ones() -> None:
    cfg = RssiConfig(source="iw", interface="mesh0", neighbours={"02-00-00-00-01-AA": 4})
    assert cfg.neighbours == {"02:00:00:00:01:aa": 4}
    with pytest.raises(ValidationError, match="not a MAC"):
        RssiConfig(source="iw", interface="mesh0", neighbours={"02:00:00:00:01": 4})
    with pytest.raises(ValidationError, match="needs interface"):
        RssiConfig(source="nl80211", neighbours={"02:00:00:00:01:00": 1})
    with pytest.raises(ValidationError, match="MAC table"):
        RssiConfig(source="iw", interface="mesh0")
    with pytest.raises(ValidationError, match="Extra inputs"):
        RssiConfig(sourse="iw")  # type: ignore[call-arg]


def test_static_source_and_factory() -> None:
    src = make_rssi_source(RssiConfig(static={0: -48.0}))
    src.start()
    assert src.latest() == {0: -48.0}
    src.close()
    assert isinstance(
        make_rssi_source(RssiConfig(source="iw", interface="mesh0", neighbours=TABLE)),
        PollingRssi,
    )


def test_iw_source_counts_a_missing_binary() -> None:
    cfg = RssiConfig(source="iw", interface="mesh0", neighbours=TABLE, iw_command="/nonexistent/iw")
    src = make_rssi_source(cfg)
    assert isinstance(src, PollingRssi)
    src.poll_once()
    assert src.errors == 1 and src.latest() == {}
