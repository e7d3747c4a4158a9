"""Watching a run: world/state's new fields, recordings (MCAP), the live view (Foxglove
WebSocket protocol), `view` over zenoh, and `replay`."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import shutil
import struct
import subprocess
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from common.messages import (
    MapSolid,
    MapView,
    RobotState,
    WireError,
    WorldState,
    decode,
    encode,
)
from common.zenoh_config import free_tcp_port
from relayswarm.viewing.channels import TOPICS, telemetry_topic
from tests.conftest import CLI, read_result, relayswarm

SQUARE = ((0.0, 0.0), (10.0, 0.0), (10.0, 5.0), (0.0, 5.0), (0.0, 0.0))
VIEW = MapView(
    name="box",
    boundary=SQUARE,
    solids=(MapSolid("wall", (((4.0, 0.0), (4.2, 0.0), (4.2, 3.0), (4.0, 3.0), (4.0, 0.0)),)),),
    base=(1.0, 1.0),
    spawn=((1.0, 2.0), (2.0, 2.0), (2.0, 3.0), (1.0, 2.0)),
)


def _state(**kw: Any) -> WorldState:
    base = {
        "tick": 5,
        "t": 1.0,
        "robots": (RobotState(1, 1.5, 2.0, 0.3, True), RobotState(2, 3.0, 2.0, -1.0, False)),
        "coverage_m2": 12.5,
        "connected_fraction": 1.0,
    }
    return WorldState(**{**base, **kw})


# ---------------------------------------------------------------- the wire


def test_state_with_links_reach_and_map_round_trips() -> None:
    s = _state(links=((0, 1, -50.5),), reach=(0, 1), map=VIEW)
    back = decode(encode(s), WorldState)
    assert back == s


def test_state_without_new_fields_still_decodes_and_they_stay_none() -> None:
    import msgpack

    old = {
        "v": 1,
        "type": "state",
        "tick": 1,
        "t": 0.2,
        "robots": [[1, 0.0, 0.0, 0.0, True]],
        "coverage": 1.0,
        "connected": 1.0,
        "finished": False,
    }
    s = decode(msgpack.packb(old), WorldState)
    assert (s.links, s.reach, s.map) == (None, None, None)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("links", b"\x00" * 7),  # not whole entries
        ("links", struct.pack("<HHf", 2, 1, -50.0)),  # i >= j
        ("links", struct.pack("<HHf", 0, 1, math.nan)),
        ("reach", [0, -1]),
        ("map", {"name": "x", "solids": [["door", [b""]]], "base": [0, 0], "spawn": b""}),
        ("map", {"name": "x", "solids": [], "base": [0, 0], "spawn": b"\x00" * 15}),
    ],
)
def test_bad_new_state_fields_are_wire_errors(field: str, value: Any) -> None:
    import msgpack

    body = msgpack.unpackb(encode(_state()), raw=False)
    body[field] = value
    with pytest.raises(WireError):
        decode(msgpack.packb(body, use_bin_type=True), WorldState)


# ---------------------------------------------------------------- recordings


def _channels(path: Path) -> dict[str, int]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = summary.statistics.channel_message_counts
    return {c.topic: counts.get(c.id, 0) for c in summary.channels.values()}


def _decoded(path: Path, topic: str) -> list[tuple[int, Any]]:
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [
            (m.log_time, d)
            for _, c, m, d in reader.iter_decoded_messages(topics=[topic])
            if c.topic == topic
        ]


def _json(path: Path, topic: str) -> list[tuple[int, dict[str, Any]]]:
    with path.open("rb") as f:
        return [
            (m.log_time, json.loads(m.data))
            for _, _, m in make_reader(f).iter_messages(topics=[topic])
        ]


def _final_poses(path: Path) -> dict[int, tuple[float, float, float, bool]]:
    """Robot poses of the last /robots SceneUpdate (protobuf, decoded with its own schema)."""
    _, update = _decoded(path, "/robots")[-1]
    poses = {}
    for e in update.entities:
        rid = int(e.id.split("/")[1])
        pose = e.cylinders[0].pose
        theta = 2.0 * math.atan2(pose.orientation.z, pose.orientation.w)
        alive = {kv.key: kv.value for kv in e.metadata}["alive"] == "true"
        poses[rid] = (pose.position.x, pose.position.y, theta, alive)
    return poses


def _assert_poses_equal(poses: dict[int, Any], robots_final: list[dict[str, Any]]) -> None:
    assert sorted(poses) == sorted(r["id"] for r in robots_final)
    for r in robots_final:
        x, y, theta, alive = poses[r["id"]]
        assert (x, y) == pytest.approx((r["x"], r["y"]), abs=2e-6)
        d = math.atan2(math.sin(theta - r["theta"]), math.cos(theta - r["theta"]))
        assert abs(d) < 1e-5
        assert alive == r["alive"]


@pytest.mark.e2e
def test_run_record_has_every_channel_in_simulated_time_and_the_final_poses(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run"
    r = relayswarm(
        "run", "--robots", "5", "--max-time", "40", "--fail", "2@20", "--record", "--out", str(out)
    )
    assert r.returncode == 0, r.stderr[-3000:]
    rec = out / "run.mcap"
    result = read_result(out)
    channels = _channels(rec)
    expected = set(TOPICS) | {telemetry_topic(k) for k in range(1, 6)}
    assert set(channels) == expected
    assert all(n > 0 for n in channels.values()), channels
    assert channels["/map"] == 1 and channels["/world/map"] == 1
    # one state per simulated second, each stamped with its own simulated time
    states = _json(rec, "/world/state")
    assert len(states) == pytest.approx(40, abs=1)
    for log_time, s in states:
        assert log_time == round(s["t"] * 1e9)
    assert states[-1][1]["finished"] and states[-1][1]["t"] == pytest.approx(40.0)
    for log_time, m in _json(rec, "/metrics"):
        assert log_time == round(m["t"] * 1e9)
    for k in range(1, 6):
        for log_time, tel in _json(rec, telemetry_topic(k)):
            assert log_time == round(tel["t"] * 1e9) and tel["robot"] == k
            for b in tel["bearings"]:  # against the truth, once a state gave the poses
                if tel["t"] > states[0][1]["t"]:
                    assert 0.0 <= b["error_deg"] <= 180.0
    # the protobuf schemas decode
    (_, the_map), *_ = _decoded(rec, "/map")
    ids = {e.id for e in the_map.entities}
    assert {"boundary", "base", "spawn"} <= ids and any(i.startswith("wall/") for i in ids)
    links = _decoded(rec, "/links")
    assert links and len(links[-1][1].entities[0].lines[0].points) % 2 == 0
    _assert_poses_equal(_final_poses(rec), result["robots_final"])
    assert not _final_poses(rec)[2][3]  # --fail 2@20: dead in the recording too


@pytest.mark.e2e
def test_inproc_record_final_poses_equal_result(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = relayswarm(
        "run", "--transport", "inproc", "--robots", "4", "--max-time", "30", "--out", str(out),
        "--record", str(tmp_path / "x.mcap"),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    _assert_poses_equal(_final_poses(tmp_path / "x.mcap"), read_result(out)["robots_final"])


@pytest.mark.e2e
def test_record_must_be_mcap_and_bad_port_is_one_line(tmp_path: Path) -> None:
    import socket

    r = relayswarm("run", "--transport", "inproc", "--record", str(tmp_path / "x.bag"))
    assert r.returncode == 2 and "must be an .mcap file" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = str(taken.getsockname()[1])
        r = relayswarm("run", "--transport", "inproc", "--live", "--live-port", port)
    assert r.returncode == 2 and f"--live-port {port}" in r.stderr and "in use" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_watch_writes_what_it_is_fed_in_simulated_time(tmp_path: Path) -> None:
    """In process: a Watch fed two states and telemetry; read back with mcap."""
    from common.messages import Telemetry
    from relayswarm.viewing.recording import Watch

    rec = tmp_path / "w.mcap"
    w = Watch(rec)
    w.state(_state(t=0.0, links=((0, 1, -50.0),), reach=(0, 1), map=VIEW))
    w.telemetry(Telemetry(1, 5, 1.0, "BS2", "wall_following", 0.25, {0: 0.5, 2: 1.0}))
    w.telemetry(Telemetry(1, 6, 1.2, "BS2", "wall_following", 0.3))  # < 1 s later: dropped
    w.state(_state(t=1.0, tick=10, links=(), reach=(0,), finished=True))
    w.close()
    assert _channels(rec) == {
        "/map": 1, "/world/map": 1, "/robots": 2, "/links": 2, "/metrics": 2,
        "/world/state": 2, "/robot/1/telemetry": 1,
    }  # fmt: skip
    ((t, tel),) = _json(rec, "/robot/1/telemetry")
    assert t == 10**9 and tel["behaviour_set"] == "BS2"
    truth = math.atan2(1.0 - 2.0, 1.0 - 1.5) - 0.3  # to the base at (1, 1) from robot 1
    b0 = tel["bearings"][0]
    assert b0["neighbour"] == 0 and b0["truth_rad"] == pytest.approx(
        math.atan2(math.sin(truth), math.cos(truth)), abs=1e-6
    )
    metrics = [m for _, m in _json(rec, "/metrics")]
    assert [m["min_degree"] for m in metrics] == [1, 0] and metrics[0]["links"] == 1
    states = [s for _, s in _json(rec, "/world/state")]
    assert states[0]["robots"][0]["connected"] and not states[1]["robots"][0]["connected"]
    assert [r["behaviour_set"] for r in states[1]["robots"]] == ["BS2", "dead"]


def test_the_layout_file_in_the_repo_is_the_generated_one() -> None:
    from relayswarm.viewing.layout import layout_json

    path = Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json"
    assert path.read_text() == layout_json()


@pytest.mark.e2e
def test_default_run_without_viewing_options_is_unchanged(tmp_path: Path) -> None:
    """The same seed with and without --record: the same robots_final (viewing only reads)."""
    args = ["run", "--transport", "inproc", "--robots", "5", "--max-time", "30"]
    a = relayswarm(*args, "--out", str(tmp_path / "a"))
    b = relayswarm(*args, "--out", str(tmp_path / "b"), "--record")
    assert a.returncode == 0 and b.returncode == 0
    final = [read_result(tmp_path / d)["robots_final"] for d in ("a", "b")]
    assert final[0] == final[1]


# ---------------------------------------------------------------- the live view


def _message_class(schema_b64: str, name: str) -> Any:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


# foxglove-sdk 0.30's server speaks foxglove.sdk.v1, the renamed foxglove.websocket.v1 (the
# same JSON ops and binary frames); a client offers both, as Foxglove's app does
PROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


async def _watch_live(port: int, proc: subprocess.Popen[bytes], want: int) -> list[Any]:
    """A Foxglove WebSocket client: advertise -> subscribe /robots -> robot poses, while the
    run goes on (each message checked against the run's process still running)."""
    import websockets

    async def connect() -> Any:
        for _ in range(600):
            try:
                return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=PROTOCOLS)
            except OSError:
                assert proc.poll() is None, "the run ended before its live view came up"
                await asyncio.sleep(0.1)
        raise AssertionError("the live view never came up")

    ws = await connect()
    assert ws.subprotocol in PROTOCOLS
    channels: dict[str, dict[str, Any]] = {}
    got: list[Any] = []
    cls = None
    try:
        async with asyncio.timeout(240):
            while len(got) < want:
                frame = await ws.recv()
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "advertise":
                        for ch in msg["channels"]:
                            channels[ch["topic"]] = ch
                        if "/robots" in channels and cls is None:
                            ch = channels["/robots"]
                            assert ch["schemaName"] == "foxglove.SceneUpdate"
                            cls = _message_class(ch["schema"], ch["schemaName"])
                            sub = {"id": 7, "channelId": ch["id"]}
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
                    continue
                if frame[0] != 0x01:  # 0x02: the server's time
                    continue
                sub_id, stamp = struct.unpack_from("<IQ", frame, 1)
                assert sub_id == 7 and cls is not None
                assert proc.poll() is None, "poses must arrive while the run goes on"
                got.append((stamp, cls.FromString(frame[13:])))
    finally:
        await ws.close()
    return got


@pytest.mark.e2e
def test_live_view_serves_robot_poses_to_a_foxglove_client_during_a_run(
    tmp_path: Path, reaper: list[subprocess.Popen[bytes]]
) -> None:
    port = free_tcp_port()
    proc = subprocess.Popen(
        [*CLI, "run", "--robots", "4", "--max-time", "3000", "--live", "--live-port", str(port),
         "--out", str(tmp_path / "run")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    reaper.append(proc)
    got = asyncio.run(_watch_live(port, proc, want=5))
    stamps = [s for s, _ in got]
    assert stamps == sorted(stamps) and stamps[-1] > stamps[0]
    for stamp, update in got:
        ids = sorted(int(e.id.split("/")[1]) for e in update.entities)
        assert ids == [1, 2, 3, 4]
        for e in update.entities:
            assert e.timestamp.seconds * 10**9 + e.timestamp.nanos == stamp  # simulated time
            assert math.isfinite(e.cylinders[0].pose.position.x)


# ---------------------------------------------------------------- view over zenoh


@pytest.mark.e2e
def test_view_attached_over_zenoh_records_what_run_records(
    tmp_path: Path, reaper: list[subprocess.Popen[bytes]]
) -> None:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "run"
    run = subprocess.Popen(
        [*CLI, "run", "--robots", "4", "--max-time", "60", "--run-id", "viewed",
         "--listen", ep, "--record", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    reaper.append(run)
    seen = tmp_path / "view.mcap"
    view = subprocess.Popen(
        [*CLI, "view", "--connect", ep, "--run-id", "viewed", "--record", str(seen)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    reaper.append(view)
    _, err = run.communicate(timeout=300)
    assert run.returncode == 0, err[-3000:]
    vout, verr = view.communicate(timeout=60)
    assert view.returncode == 0, verr[-3000:]
    assert b"view done" in vout
    mine = {s["t"]: s for _, s in _json(out / "run.mcap", "/world/state")}
    theirs = {s["t"]: s for _, s in _json(seen, "/world/state")}
    assert theirs and set(theirs) <= set(mine)
    assert max(theirs) == max(mine) == pytest.approx(60.0)
    for t, s in theirs.items():
        assert [(r["id"], r["x"], r["y"], r["alive"]) for r in s["robots"]] == [
            (r["id"], r["x"], r["y"], r["alive"]) for r in mine[t]["robots"]
        ]
    assert _final_poses(seen) == _final_poses(out / "run.mcap")
    assert set(_channels(seen)) == set(_channels(out / "run.mcap"))


# ---------------------------------------------------------------- replay


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rec")
    r = relayswarm(
        "run", "--transport", "inproc", "--robots", "5", "--max-time", "50", "--record",
        "--out", str(out),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    return out / "run.mcap"


@pytest.mark.e2e
def test_replay_writes_a_gif_with_the_expected_number_of_frames(
    recording: Path, tmp_path: Path
) -> None:
    from PIL import Image

    gif = tmp_path / "a.gif"
    r = relayswarm("replay", str(recording), "--out", str(gif), "--speed", "10", "--from", "10")
    assert r.returncode == 0, r.stderr[-3000:]
    with Image.open(gif) as im:
        assert im.n_frames == 41  # (50 - 10) s * 10 fps / (10 s/s) + 1
        assert im.size[0] == 800


@pytest.mark.e2e
def test_replay_mp4_needs_ffmpeg(recording: Path, tmp_path: Path) -> None:
    mp4 = tmp_path / "a.mp4"
    r = relayswarm("replay", str(recording), "--out", str(mp4), "--speed", "10")
    if shutil.which("ffmpeg") is None:
        assert r.returncode == 2
        assert "ffmpeg" in r.stderr and len(r.stderr.strip().splitlines()) == 1
        assert not mp4.exists()
    else:
        assert r.returncode == 0, r.stderr[-3000:]
        assert mp4.stat().st_size > 0


@pytest.mark.e2e
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--out", "x.png"], "must be a .gif or an .mp4"),
        (["--out", "x.gif", "--from", "40", "--to", "20"], "is after --to"),
        (["--out", "x.gif", "--from", "900"], "the recording covers"),
        (["--out", "x.gif", "--speed", "0"], "--speed"),
    ],
)
def test_replay_bad_options_are_one_line(
    recording: Path, tmp_path: Path, args: list[str], message: str
) -> None:
    args = [str(tmp_path / a) if a.startswith("x.") else a for a in args]
    r = relayswarm("replay", str(recording), *args)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.e2e
def test_replay_of_a_file_that_is_not_a_recording(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    r = relayswarm("replay", str(bad), "--out", str(tmp_path / "a.gif"))
    assert r.returncode == 2 and "not a readable relayswarm recording" in r.stderr


def test_record_field_writes_the_rssi_heat_map_as_a_grid(tmp_path: Path) -> None:
    """--record-field: a foxglove Grid on /field, strongest at the nodes, silent far away."""
    import numpy as np

    from common.scenario import load
    from relayswarm.viewing.field import FIELD_EVERY_S
    from relayswarm.viewing.recording import Watch
    from worldserver.maps import load_map
    from worldserver.observe import map_view

    sc = load("office")
    world_map = load_map(sc.map)
    rec = tmp_path / "f.mcap"
    w = Watch(rec, field=(sc, world_map))
    robots = (RobotState(1, 5.0, 15.0, 0.0, True), RobotState(2, 50.0, 15.0, 0.0, False))
    for k in range(3):  # t = 0, 20, 40: grids at 0 and 40 (every 30 s), and the last
        last = k == 2
        w.state(_state(t=20.0 * k, robots=robots, map=map_view(world_map), finished=last))
    w.close()
    grids = _decoded(rec, "/field")
    assert [t for t, _ in grids] == [0, 40 * 10**9] and FIELD_EVERY_S == 30.0
    _, g = grids[-1]
    cell = np.dtype(
        [("rssi_dbm", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
    )
    assert [f.name for f in g.fields] == list(cell.names) and g.cell_stride == cell.itemsize
    data = np.frombuffer(g.data, dtype=cell).reshape(-1, g.column_count)
    size = g.cell_size.x

    def at(x: float, y: float) -> Any:
        col = int((x - g.pose.position.x) / size)
        row = int((y - g.pose.position.y) / size)
        return data[row, col]

    base = world_map.base
    near = at(base[0] + 1.0, base[1])
    assert near["rssi_dbm"] > -50.0 and near["alpha"] > 0
    far = at(95.0, 25.0)  # 90 m from every live node; robot 2 (nearer) is dead
    assert not far["alpha"]


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["run", "--record"], ["run", "--record", ""]),
        (["run", "--record", "--live"], ["run", "--record", "", "--live"]),
        (["run", "--record", "x.mcap"], ["run", "--record", "x.mcap"]),
        (["view", "--record", "--x"], ["view", "--record", "--x"]),  # view's FILE is required
    ],
)
def test_a_bare_run_record_means_the_default_file(argv: list[str], expected: list[str]) -> None:
    from relayswarm.viewing.commands import optional_record_value

    assert optional_record_value(argv) == expected
