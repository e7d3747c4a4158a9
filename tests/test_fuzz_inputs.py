"""Bad input, property-based (hypothesis): garbage on the wire, broken maps and scenarios.

- Every decoder raises only WireError, whatever the bytes.
- The world's message handler counts every malformed, spoofed or out-of-range message on the
  cmd and telemetry keys in `rejected_messages` and changes nothing else, both called directly
  (thousands of cases) and on a live WorldServer over zenoh during a lockstep run, whose
  `robots_final` then equals a clean run's for the same seed.
- Maps and scenarios: every failure of `parse_map`, `scenario.from_dict` and
  `runconfig.resolve` is a MapError / ScenarioError / UsageError with a one-line message; a
  sample through the CLI exits 2 with one line.
"""

from __future__ import annotations

import json
import math
import tempfile
import threading
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.drivers.sim import SimDriver
from agent.runner import run as run_agent
from common import scenario as scen
from common.messages import (
    MAX_PAYLOAD_BYTES,
    Claim,
    Command,
    Observation,
    Telemetry,
    WireError,
    WorldState,
    decode,
)
from common.scenario import ControllerConfig, RadioConfig, RobotConfig, Scenario, ScenarioError
from common.zenoh_config import ZenohSettings, free_tcp_port
from relayswarm.inproc import build_episode, run_inproc
from relayswarm.runconfig import RunOptions, UsageError, resolve
from tests.conftest import relayswarm, wait_for
from worldserver.maps import MapError, load_map, parse_map
from worldserver.server import WorldServer

RUN = "fuzz"
ROBOTS = 3
TWO_MB = 2 * 1024 * 1024

# ------------------------------------------------------------------ payload strategies

any_float = st.floats(allow_nan=True, allow_infinity=True)
weird_float = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 101.0])
scalar = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**64 - 1),
    any_float,
    st.text(max_size=20),
    st.binary(max_size=20),
)
value = st.recursive(
    scalar,
    lambda c: st.lists(c, max_size=6) | st.dictionaries(scalar, c, max_size=6),
    max_leaves=25,
)
# Scenario keys without control characters: a key with a newline (once a two-line message)
# is tested on its own by test_a_scenario_key_with_a_newline_gives_one_line.
key_text = st.text(st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp")), max_size=8)
scenario_value = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), any_float, st.text(max_size=20)),
    lambda c: st.lists(c, max_size=6) | st.dictionaries(key_text, c, max_size=6),
    max_leaves=25,
)


def _pack(body: Any) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


def _good_body(kind: str, rid: int) -> dict[str, Any]:
    if kind == "cmd":
        return {"v": 1, "type": "cmd", "robot": rid, "tick": 0, "lin": 0.1, "ang": 0.0}
    return {
        "v": 1, "type": "tel", "robot": rid, "tick": 0, "t": 0.0, "bs": "BS1",
        "beh": "dispersion", "acq": 0.0, "bearings": {}, "rejected": 0,
    }  # fmt: skip


@st.composite
def mutated(draw: st.DrawFn, kind: str) -> bytes:
    """A well-formed message of `kind` with one or more fields broken."""
    body = _good_body(kind, draw(st.integers(1, ROBOTS)))
    field = draw(st.sampled_from([*body, "extra"]))
    how = draw(st.sampled_from(["value", "weird", "drop", "version", "type", "id"]))
    if how == "value":
        body[field] = draw(value)
    elif how == "weird":
        body[field] = draw(weird_float)
    elif how == "drop":
        body.pop(field, None)
    elif how == "version":
        body["v"] = draw(st.one_of(st.integers(-(2**63), 2**63), st.text(max_size=4), st.none()))
    elif how == "type":
        body["type"] = draw(st.sampled_from(["obs", "state", "claim", "tel", "cmd", "", "x"]))
    else:
        body["robot"] = draw(st.sampled_from([0, -1, ROBOTS + 1, 70000, 2**40]))
    return _pack(body)


huge = st.sampled_from(
    [
        _pack({"v": 1, "type": "tel", "robot": 1, "bearings": {i: 0.0 for i in range(5000)}}),
        _pack({"v": 1, "type": "cmd", "robot": 1, "tick": 0, "lin": [0.0] * 100_000}),
        _pack({"v": 1, "type": "cmd", "pad": b"\x00" * TWO_MB}),  # a 2 MB payload
        b"\x00" * TWO_MB,
        _pack([1] * 100_000),
        b"\xdd\xff\xff\xff\xff",  # an array header claiming 4 billion entries
        b"\xdf\xff\xff\xff\xff",  # a map header likewise
    ]
)


def payloads(kind: str) -> st.SearchStrategy[bytes]:
    return st.one_of(
        st.just(b""),
        st.binary(max_size=200),
        st.builds(_pack, value),
        mutated(kind),
        huge,
    )


def cmd_or_tel() -> st.SearchStrategy[tuple[str, int | str, bytes]]:
    """(kind, robot part of the key, payload): ids out of range on the key too."""
    rid = st.one_of(
        st.integers(1, ROBOTS),
        st.sampled_from([0, -1, ROBOTS + 1, 99999, "abc", "1.5", "٣"]),
    )
    return st.sampled_from(["cmd", "tel"]).flatmap(
        lambda kind: st.tuples(st.just(kind), rid, payloads(kind))
    )


def _key(kind: str, rid: int | str) -> str:
    return f"relayswarm/{RUN}/robot/{rid}/{'cmd' if kind == 'cmd' else 'telemetry'}"


def _acceptable(kind: str, rid: int | str, payload: bytes) -> bool:
    """True for the rare generated message the world would rightly accept (skipped)."""
    if not isinstance(rid, int) or not 1 <= rid <= ROBOTS:
        return False
    try:
        msg = decode(payload, Command if kind == "cmd" else Telemetry)
    except WireError:
        return False
    return msg.robot == rid


# ------------------------------------------------------------------ decoders


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(payload=st.one_of(payloads("cmd"), payloads("tel")))
def test_every_decoder_raises_only_wire_error(payload: bytes) -> None:
    for cls in (Observation, Command, Telemetry, WorldState, Claim):
        try:
            decode(payload, cls)
        except WireError as err:
            assert str(err) and "\n" not in str(err)


def test_payload_limit_is_below_the_two_megabyte_case() -> None:
    assert TWO_MB > MAX_PAYLOAD_BYTES
    with pytest.raises(WireError, match="exceeds"):
        decode(b"\x00" * TWO_MB, Command)


# ------------------------------------------------------------------ the world's handler


def _office(**over: Any) -> Scenario:
    return scen.load("office").with_overrides(robots=ROBOTS, seed=11, **over)


def _offline_server() -> WorldServer:
    sc = _office(max_time_s=10.0)
    return WorldServer(build_episode(sc, load_map(sc.map), []), RUN, ZenohSettings())


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=cmd_or_tel(), tick=st.one_of(st.none(), st.integers(0, 5)))
def test_the_world_handler_counts_and_drops_every_bad_message(
    case: tuple[str, int | str, bytes], tick: int | None
) -> None:
    kind, rid, payload = case
    if _acceptable(kind, rid, payload):
        return
    server = _offline_server()
    ep = server.episode
    before = ep.world.positions.copy()
    server._handle((kind, _key(kind, rid), payload), tick)
    assert ep.rejected_messages == 1
    assert server._commands == {} and ep.behaviour_sets == {}
    assert (ep.world.positions == before).all() and ep.world.alive.all()


# ------------------------------------------------------------------ a live world over zenoh


class LiveRun:
    """A WorldServer over zenoh in a thread, ROBOTS agent runners in threads, a fuzzing session."""

    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        # never settles, never reaches max time: it ends when the fuzzing is done
        self.sc = _office(max_time_s=100_000.0, settle_window_s=1e6)
        ep = build_episode(self.sc, load_map(self.sc.map), [])
        self.done = threading.Event()
        self.server = WorldServer(
            ep, RUN, ZenohSettings(listen=(self.endpoint,)), stop_requested=self.done.is_set
        )
        self.stop_agents = threading.Event()
        self.threads: list[threading.Thread] = []
        self.error: list[BaseException] = []

    def start(self) -> None:
        self.server.open()
        client = ZenohSettings(mode="client", connect=(self.endpoint,), gossip=False)
        for rid in range(1, ROBOTS + 1):
            driver = SimDriver(client, RUN, rid, claim_timeout_s=30)
            t = threading.Thread(target=run_agent, args=(driver, self.stop_agents), daemon=True)
            t.start()
            self.threads.append(t)
        self.server.wait_for_robots(ROBOTS, 60)
        self.world_thread = threading.Thread(target=self._run, daemon=True)
        self.world_thread.start()
        self.fuzzer = zenoh.open(ZenohSettings(mode="client", connect=(self.endpoint,)).to_config())

    def _run(self) -> None:
        try:
            self.server.run()
        except BaseException as err:  # surfaced by the test
            self.error.append(err)

    def stop(self) -> None:
        self.done.set()
        self.world_thread.join(60)
        self.fuzzer.close()
        self.stop_agents.set()
        for t in self.threads:
            t.join(10)
        self.server.close()


@pytest.mark.e2e
def test_garbage_on_a_live_world_is_counted_and_changes_nothing() -> None:
    live = LiveRun()
    live.start()
    ep = live.server.episode
    sent = {"n": 0, "cmd": 0, "tel": 0, "bad_key": 0, "2mb": 0}
    try:
        wait_for(lambda: ep.world.tick >= 5, 60, "the run to get under way")

        @settings(
            max_examples=150,
            deadline=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
        )
        @given(case=cmd_or_tel())
        def fuzz(case: tuple[str, int | str, bytes]) -> None:
            kind, rid, payload = case
            if _acceptable(kind, rid, payload):
                return
            # BLOCK: a put's default (DROP) may lose a message queued behind a 2 MB one on a
            # busy machine, and the world cannot count what never reached it
            live.fuzzer.put(
                _key(kind, rid), payload, congestion_control=zenoh.CongestionControl.BLOCK
            )
            sent["n"] += 1
            sent[kind] += 1
            sent["bad_key"] += not (isinstance(rid, int) and 1 <= rid <= ROBOTS)
            sent["2mb"] += len(payload) >= TWO_MB
            n = sent["n"]
            wait_for(lambda: ep.rejected_messages >= n or live.error, 30, f"rejection {n}")
            assert not live.error, live.error
            assert ep.rejected_messages == n

        fuzz()
        ticks_during = ep.world.tick
    finally:
        live.stop()
    assert not live.error, live.error
    assert ep.rejected_messages == sent["n"] and sent["n"] >= 100
    assert ep.late_commands == 0 and ep.died == []
    result = ep.result()
    # the clean run: same seed, same number of ticks, no garbage (in-process, identical to a
    # clean zenoh run in lockstep: tests/test_e2e.py)
    ref = build_episode(live.sc, load_map(live.sc.map), [])
    run_inproc(ref, stop_requested=lambda: ref.world.tick >= ep.world.tick)
    assert ref.world.tick == ep.world.tick
    assert ref.result()["robots_final"] == result["robots_final"]
    print(
        f"\nFUZZ live world: {sent['n']} malformed messages ({sent['cmd']} cmd, {sent['tel']} "
        f"telemetry, {sent['bad_key']} on out-of-range keys, {sent['2mb']} of 2 MB) during "
        f"{ticks_during} ticks; rejected_messages={ep.rejected_messages}; "
        f"robots_final identical to the clean run over {ep.world.tick} ticks"
    )


# ------------------------------------------------------------------ maps and scenarios

num = st.one_of(
    st.integers(-(10**6), 10**6), st.floats(-1e3, 1e3), weird_float, st.integers(-(2**70), 2**70)
)
coord = st.one_of(num, st.text(max_size=3), st.none(), st.booleans())
position = st.one_of(st.lists(num, min_size=2, max_size=2), st.lists(coord, max_size=4))
ring = st.one_of(
    # near-valid closed rings
    st.lists(st.tuples(st.floats(-60, 60), st.floats(-60, 60)), min_size=3, max_size=6).map(
        lambda pts: [list(p) for p in [*pts, pts[0]]]
    ),
    st.lists(position, max_size=6),
)
coordinates = st.one_of(position, st.lists(position, max_size=6), st.lists(ring, max_size=3), value)
kind = st.sampled_from(["boundary", "wall", "obstacle", "base", "spawn", "door", "", 3])
gtype = st.sampled_from(["Point", "LineString", "Polygon", "MultiPolygon", "point", None])
props = st.fixed_dictionaries(
    {"kind": kind},
    optional={
        "thickness": st.one_of(num, value),
        "attenuation_db": st.one_of(num, value),
        "radius": st.one_of(num, value),
    },
)
feature = st.one_of(
    st.fixed_dictionaries(
        {
            "type": st.sampled_from(["Feature", "Feature", "feature", 1]),
            "properties": st.one_of(props, value),
            "geometry": st.one_of(
                st.fixed_dictionaries({"type": gtype, "coordinates": coordinates}), value
            ),
        }
    ),
    value,
)
BASE = {"type": "Feature", "properties": {"kind": "base"},
        "geometry": {"type": "Point", "coordinates": [0.0, 0.0]}}  # fmt: skip
SPAWN = {"type": "Feature", "properties": {"kind": "spawn", "radius": 2.0},
         "geometry": {"type": "Point", "coordinates": [0.0, 0.0]}}  # fmt: skip
geojson = st.one_of(
    value,
    st.fixed_dictionaries(
        {
            "type": st.sampled_from(["FeatureCollection", "FeatureCollection", "Feature", 0]),
            "features": st.one_of(
                st.lists(feature, max_size=6),
                # a valid base and spawn plus fuzzed features: gets past the simple checks
                st.lists(feature, max_size=4).map(lambda fs: [BASE, SPAWN, *fs]),
                value,
            ),
        },
        optional={"name": value},
    ),
)


def _one_line(err: Exception) -> None:
    message = str(err)
    assert message and "\n" not in message, repr(message)


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=geojson)
def test_fuzzed_maps_fail_only_with_a_one_line_map_error(data: Any) -> None:
    try:
        parse_map(data, "fuzz.geojson")
    except MapError as err:
        _one_line(err)


def _table(model: type) -> st.SearchStrategy[dict[str, Any]]:
    fields = list(model.model_fields)
    return st.dictionaries(
        st.one_of(st.sampled_from(fields), key_text),
        st.one_of(
            num, scenario_value, st.sampled_from(["pf", "oracle", "lockstep", "office", True])
        ),
        max_size=5,
    )


scenario_dict = st.one_of(
    st.dictionaries(key_text, scenario_value, max_size=5),
    st.fixed_dictionaries(
        {},
        optional={
            "robots": st.one_of(num, scenario_value),
            "dt_s": st.one_of(num, scenario_value),
            "seed": st.one_of(num, scenario_value),
            "mode": st.sampled_from(["lockstep", "realtime", "batch", 1]),
            "map": st.sampled_from(["office", "open", "nowhere", "x.geojson", ""]),
            "max_time_s": num,
            "radio": st.one_of(_table(RadioConfig), scenario_value),
            "robot": st.one_of(_table(RobotConfig), scenario_value),
            "controller": st.one_of(_table(ControllerConfig), scenario_value),
            "bogus": scenario_value,
        },
    ),
)


def test_a_scenario_key_with_a_newline_gives_one_line() -> None:
    with pytest.raises(ScenarioError) as err:
        scen.from_dict({"robots": 3, "bad\nkey": 1})
    _one_line(err.value)


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=scenario_dict)
def test_fuzzed_scenarios_fail_only_with_a_one_line_scenario_error(data: dict[str, Any]) -> None:
    try:
        scen.from_dict(data)
    except ScenarioError as err:
        _one_line(err)


# ---- through files: TOML and GeoJSON text, runconfig.resolve, the CLI


def _toml_value(v: Any) -> str | None:
    if v is None or isinstance(v, bytes):
        return None
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return "nan" if math.isnan(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        items = [s for s in map(_toml_value, v) if s is not None]
        return "[" + ", ".join(items) + "]"
    if isinstance(v, dict):
        items = [f"{json.dumps(str(k))} = {s}" for k, x in v.items() if (s := _toml_value(x))]
        return "{" + ", ".join(items) + "}"
    return None


def to_toml(data: dict[Any, Any]) -> str:
    """A small TOML writer for fuzzed dicts: scalars first, then one [table] per dict."""
    lines = [f"{json.dumps(str(k))} = {s}" for k, v in data.items()
             if not isinstance(v, dict) and (s := _toml_value(v)) is not None]  # fmt: skip
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"[{json.dumps(str(k))}]")
            lines += [f"{json.dumps(str(kk))} = {s}" for kk, vv in v.items()
                      if (s := _toml_value(vv)) is not None]  # fmt: skip
    return "\n".join(lines) + "\n"


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {k if isinstance(k, str) else repr(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_jsonable(x) for x in v]
    return repr(v) if isinstance(v, bytes) else v


def _write(folder: Path, data: dict[str, Any], world_map: Any) -> tuple[Path, Path | None]:
    sc_path = folder / "fuzz.toml"
    sc_path.write_text(to_toml(data), encoding="utf-8", errors="surrogatepass")
    map_path = None
    if world_map is not None:
        map_path = folder / "fuzz.geojson"
        map_path.write_text(json.dumps(_jsonable(world_map)), encoding="utf-8")
    return sc_path, map_path


def _resolve(sc_path: Path, map_path: Path | None) -> UsageError | None:
    try:
        resolve(RunOptions(scenario=str(sc_path), map=None if map_path is None else str(map_path)))
    except UsageError as err:
        _one_line(err)
        return err
    return None


files = st.tuples(scenario_dict, st.one_of(st.none(), geojson))


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=files)
def test_fuzzed_files_through_resolve_fail_only_with_a_one_line_usage_error(
    case: tuple[dict[str, Any], Any],
) -> None:
    data, world_map = case
    with tempfile.TemporaryDirectory() as d:
        _resolve(*_write(Path(d), data, world_map))


@pytest.mark.e2e
def test_a_sample_of_bad_files_through_the_cli_exits_2_with_one_line(tmp_path: Path) -> None:
    tried: list[str] = []

    @settings(
        max_examples=6,
        derandomize=True,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
    )
    @given(case=files)
    def through_cli(case: tuple[dict[str, Any], Any]) -> None:
        data, world_map = case
        with tempfile.TemporaryDirectory() as d:
            sc_path, map_path = _write(Path(d), data, world_map)
            expected = _resolve(sc_path, map_path)
            if expected is None:
                return  # a valid combination: not for this test (it would start a run)
            args = ["run", "--scenario", str(sc_path), "--transport", "inproc"]
            args += [] if map_path is None else ["--map", str(map_path)]
            r = relayswarm(*args, "--out", str(tmp_path / "never"), timeout=60)
            lines = r.stderr.strip().splitlines()
            assert r.returncode == 2, r.stderr[-2000:]
            assert lines == [f"error: {expected}"], r.stderr[-2000:]
            tried.append(lines[0])

    through_cli()
    assert len(tried) >= 3
    assert not (tmp_path / "never").exists()
    print("\nCLI sample:\n  " + "\n  ".join(t[:150] for t in tried))
