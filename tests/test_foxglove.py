"""Runs that Foxglove opens (``teleprim.interfaces.foxglove``, ``teleprim simulate --mcap``).

The MCAP file is read back with the independent ``mcap`` reader (``mcap.reader.make_reader``),
not with foxglove-sdk that wrote it; the live server is read by a real WebSocket client
(``websockets``) on 127.0.0.1, speaking Foxglove's WebSocket protocol.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import re
import socket
import struct
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest
import websockets
from mcap.reader import make_reader

from teleprim import io as tio
from teleprim.cli import main
from teleprim.data.synth import synth_rig
from teleprim.errors import TeleprimError
from teleprim.interfaces.foxglove import VELOCITY_TOPICS, FoxgloveLive, write_mcap

#: What every channel must be: topic -> (schema name, schema encoding, message encoding).
CHANNELS = {
    "/teleprim/scene": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
    "/tf": ("foxglove.FrameTransform", "protobuf", "protobuf"),
    "/teleprim/peg_pose": ("foxglove.PoseInFrame", "protobuf", "protobuf"),
    "/teleprim/clock": ("teleprim.Clock", "jsonschema", "json"),
    "/teleprim/force": ("teleprim.ContactForce", "jsonschema", "json"),
    **{topic: ("teleprim.Velocity", "jsonschema", "json") for topic in VELOCITY_TOPICS.values()},
}


# --- a minimal protobuf reader -----------------------------------------------------------
# No protobuf runtime is installed here; the wire format is a few lines, and the field
# numbers are read from the FileDescriptorSet the MCAP file embeds, so nothing is assumed.


def _varint(data: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = data[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def fields(data: bytes) -> list[tuple[int, int | bytes]]:
    """The (field number, value) pairs of a protobuf message: ints, or bytes for length-delimited."""
    out: list[tuple[int, int | bytes]] = []
    i = 0
    while i < len(data):
        key, i = _varint(data, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(data, i)
            out.append((number, value))
        elif wire == 2:
            n, i = _varint(data, i)
            out.append((number, data[i:i + n]))
            i += n
        elif wire in (1, 5):
            size = 8 if wire == 1 else 4
            out.append((number, data[i:i + size]))
            i += size
        else:
            raise AssertionError(f"wire type {wire}")
    return out


def field_numbers(descriptor_set: bytes, message: str) -> dict[str, int]:
    """``{field name: number}`` of ``message`` (e.g. ``SceneUpdate``) in a FileDescriptorSet."""
    for _, file in fields(descriptor_set):  # FileDescriptorSet.file = 1
        for number, value in fields(file):
            if number != 4:  # FileDescriptorProto.message_type = 4
                continue
            parts = dict((n, v) for n, v in fields(value) if n == 1)
            if parts.get(1) == message.encode():
                return {dict(fields(f))[1].decode(): dict(fields(f))[3]
                        for n, f in fields(value) if n == 2}
    raise AssertionError(f"{message} not in the schema")


# --- simulate --mcap ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def short_run(tmp_path_factory, rhythmic, synth1):
    """``teleprim simulate --mcap`` on 1.5 s of the held-out operator (agent-sync, y)."""
    folder = tmp_path_factory.mktemp("run")
    rhythmic.save(folder / "model.json")
    op = synth1.demos[4]
    keep = op.t <= op.t[0] + 1.5
    tio.write_csv(folder / "op.csv", ["t", *op.names], [op.t[keep], *op.X[keep].T])
    rc = main(["simulate", str(folder / "model.json"), "--mode", "agent-sync", "--operator", str(folder / "op.csv"),
               "--operator-axes", "y", "-o", str(folder / "run.csv"), "--mcap", str(folder / "run.mcap")])
    assert rc == 0
    with open(folder / "run.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return folder, rows


def read_mcap(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages: dict[str, list] = {}
        for schema, channel, message in reader.iter_messages():
            messages.setdefault(channel.topic, []).append((schema, message))
    return summary, messages


def test_mcap_channels_schemas_and_counts(short_run):
    folder, rows = short_run
    summary, messages = read_mcap(folder / "run.mcap")
    assert 1000 < len(rows) < 2000
    found = {ch.topic: (summary.schemas[ch.schema_id].name, summary.schemas[ch.schema_id].encoding,
                        ch.message_encoding) for ch in summary.channels.values()}
    assert found == CHANNELS
    counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    assert counts == {topic: (1 if topic == "/teleprim/scene" else len(rows)) for topic in CHANNELS}
    assert {topic: len(m) for topic, m in messages.items()} == counts
    # Log time = publish time = the run's t, every row.
    t = np.array([float(r["t"]) for r in rows])
    for topic in ("/tf", "/teleprim/force", "/teleprim/velocity"):
        log = np.array([m.log_time for _, m in messages[topic]])
        assert np.array_equal(log, np.round(t * 1e9).astype(np.int64))
        assert np.array_equal(log, np.array([m.publish_time for _, m in messages[topic]]))


def test_mcap_values_are_the_runs(short_run):
    folder, rows = short_run
    _, messages = read_mcap(folder / "run.mcap")
    names = ("x", "y", "z")
    for k in (0, len(rows) // 2, len(rows) - 1):
        row = rows[k]
        v_op = json.loads(messages["/teleprim/v_operator"][k][1].data)
        v_ag = json.loads(messages["/teleprim/v_agent"][k][1].data)
        v = json.loads(messages["/teleprim/velocity"][k][1].data)
        assert v_op == pytest.approx({n: float(row[f"v_op_{n}"]) for n in names}, rel=1e-9, abs=1e-9)
        assert v_ag == pytest.approx({n: float(row[f"v_agent_{n}"]) for n in names}, rel=1e-9, abs=1e-9)
        # Eq. 3 with the operator on y: y is the operator's, x and z the agent's.
        assert v == pytest.approx({"x": v_ag["x"], "y": v_op["y"], "z": v_ag["z"]})
        assert json.loads(messages["/teleprim/force"][k][1].data)["force"] == pytest.approx(float(row["force"]))
        clock = json.loads(messages["/teleprim/clock"][k][1].data)
        assert clock["autonomous"] is False
        assert math.isclose(clock["s"] % (2 * math.pi), float(row["s"]), abs_tol=1e-9)
    assert any(abs(json.loads(m.data)["x"]) > 1.0 for _, m in messages["/teleprim/v_agent"])


def test_mcap_scene_and_pose_in_metres(short_run):
    folder, rows = short_run
    _, messages = read_mcap(folder / "run.mcap")
    ((schema, scene),) = messages["/teleprim/scene"]
    update = field_numbers(schema.data, "SceneUpdate")
    entity = field_numbers(schema.data, "SceneEntity")
    entities = [dict(fields(v)) for n, v in fields(scene.data) if n == update["entities"]]
    rig = synth_rig()
    ids = [e[entity["id"]].decode() for e in entities]
    assert ids == ["plate", *(f"hole_{i}" for i in range(rig.n_holes)), "peg"]
    assert len(entities) == rig.n_holes + 2
    # The peg's pose: world = (plane axes x, z; insertion y) in metres.
    schema, pose = messages["/teleprim/peg_pose"][len(rows) // 2]
    in_frame = field_numbers(schema.data, "PoseInFrame")
    msg = dict(fields(pose.data))
    assert msg[in_frame["frame_id"]] == b"world"
    position = dict(fields(dict(fields(msg[in_frame["pose"]]))[1]))  # Pose.position = 1
    xyz = [struct.unpack("<d", position.get(j, b"\0" * 8))[0] for j in (1, 2, 3)]
    row = rows[len(rows) // 2]
    assert xyz == pytest.approx([float(row["x"]) / 1000, float(row["z"]) / 1000, float(row["y"]) / 1000],
                                rel=1e-9)


def test_mcap_refused_over_an_input_or_output(short_run, capsys):
    folder, _ = short_run
    before = (folder / "model.json").read_bytes()
    for target in (folder / "model.json", folder / "run.csv"):
        capsys.readouterr()
        rc = main(["simulate", str(folder / "model.json"), "--operator", str(folder / "op.csv"),
                   "-o", str(folder / "run.csv"), "--mcap", str(target)])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and str(target) in err
    assert (folder / "model.json").read_bytes() == before
    assert not list(folder.glob(".*.tmp"))


#: ``teleprim simulate`` in a process whose files may not grow beyond argv[1] bytes
#: (RLIMIT_FSIZE: a write past it fails with EFBIG, as on a full disk; SIGXFSZ ignored so
#: the write returns the error instead of killing the process).
_LIMITED = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
from teleprim.cli import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("earlier", [None, b"an earlier run"])
def test_failed_mcap_write_leaves_nothing(short_run, tmp_path, earlier):
    """The MCAP file is streamed into a temporary file; a write that fails half-way (the
    file may grow past RUN.csv's size, not to the MCAP's) leaves no target, no temporary
    file and, all or none, no RUN.csv either; an earlier file at the target is kept."""
    folder, _ = short_run
    csv_size, mcap_size = (folder / "run.csv").stat().st_size, (folder / "run.mcap").stat().st_size
    limit = (csv_size + mcap_size) // 2
    assert csv_size < limit < mcap_size
    out = tmp_path / "out"
    out.mkdir()
    if earlier is not None:
        (out / "run.mcap").write_bytes(earlier)
    args = ["simulate", str(folder / "model.json"), "--mode", "agent-sync", "--operator", str(folder / "op.csv"),
            "--operator-axes", "y", "-o", str(out / "run.csv"), "--mcap", str(out / "run.mcap")]
    proc = subprocess.run([sys.executable, "-c", _LIMITED, str(limit), *args], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2, proc.stderr
    # The reason is the SDK's: "File too large" when a message's write fails, or its MCAP
    # error when the failure comes in the last chunk's flush, at close.
    assert re.fullmatch(rf"teleprim: error: {re.escape(str(out / 'run.mcap'))}: cannot write \((File too large|"
                        r"MCAP error: [^\n]+)\); nothing was changed\n", proc.stderr), proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ([] if earlier is None else ["run.mcap"])
    if earlier is not None:
        assert (out / "run.mcap").read_bytes() == earlier


# --- FoxgloveLive over a real WebSocket ----------------------------------------------------


async def _subscribe_and_read(port: int, topics: list[str], live: FoxgloveLive, expect: int):
    """Connect, subscribe to ``topics``, then log cycles until ``expect`` messages arrived."""
    async with websockets.connect(f"ws://127.0.0.1:{port}",
                                  subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
        assert ws.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        channels: dict[str, dict] = {}
        while not set(topics) <= set(channels):
            frame = await asyncio.wait_for(ws.recv(), 5)
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    channels.update({c["topic"]: c for c in op["channels"]})
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": k, "channelId": channels[topic]["id"]} for k, topic in enumerate(topics)]}))
        received: list[tuple[str, int, bytes]] = []
        cycle = 0
        while len(received) < expect:
            cycle += 1
            live.log(cycle * 1e-3, [1.0, -2.0, 3.0], 0.5, 4.25, [0, 10, 0], [7, 0, 8], [7, 10, 8])
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.05)
            except TimeoutError:
                continue
            if isinstance(frame, bytes) and frame[0] == 0x01:  # Message Data
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                received.append((topics[sub], log_time, frame[13:]))
        return channels, received


def test_foxglove_live_serves_the_channels():
    live = FoxgloveLive(synth_rig(), ("x", "y", "z"), port=0)
    try:
        port = live.port
        assert port > 0
        channels, received = asyncio.run(_subscribe_and_read(
            port, ["/teleprim/force", "/teleprim/velocity", "/teleprim/scene"], live, 8))
        assert {t: (c["schemaName"], c["encoding"]) for t, c in channels.items()} == {
            t: (name, enc) for t, (name, _, enc) in CHANNELS.items()}
        by_topic: dict[str, list] = {}
        for topic, log_time, payload in received:
            by_topic.setdefault(topic, []).append((log_time, payload))
        # The scene is sent again when a client subscribes to it: a late client sees the plate.
        assert "/teleprim/scene" in by_topic
        log_time, payload = by_topic["/teleprim/force"][0]
        assert json.loads(payload) == {"force": 4.25} and log_time % 1_000_000 == 0
        assert json.loads(by_topic["/teleprim/velocity"][0][1]) == {"x": 7.0, "y": 10.0, "z": 8.0}
    finally:
        live.close()
    live.close()  # idempotent
    assert _port_closes(port, within=5.0)  # the server is gone


def _port_closes(port: int, within: float) -> bool:
    """The port refuses connections within ``within`` seconds (the SDK stops its runtime
    asynchronously)."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) != 0:
                return True
        time.sleep(0.05)
    return False


def test_foxglove_live_port_in_use_is_one_line():
    live = FoxgloveLive(synth_rig(), ("x", "y", "z"), port=0)
    try:
        with pytest.raises(TeleprimError, match=rf"^foxglove port {live.port} on 127.0.0.1: .*in use"):
            FoxgloveLive(synth_rig(), ("x", "y", "z"), port=live.port)
    finally:
        live.close()


def test_write_mcap_from_python(tmp_path, rhythmic, synth1):
    from teleprim.sim.operators import ReplayOperator
    from teleprim.sim.session import run_session

    op = synth1.demos[4]
    keep = op.t <= op.t[0] + 0.3
    recording = type(op)(t=op.t[keep], X=op.X[keep], names=op.names, source="op")
    result = run_session(rhythmic, "human-only", synth_rig(), ReplayOperator(recording, 1.0), ("y",))
    write_mcap(tmp_path / "run.mcap", result, synth_rig(), rhythmic)
    summary, messages = read_mcap(tmp_path / "run.mcap")
    assert len(messages["/teleprim/clock"]) == result.t.size
    assert json.loads(messages["/teleprim/clock"][0][1].data) == {"s": None, "autonomous": False}
    assert not list(tmp_path.glob(".*.tmp"))
    (tmp_path / "link.mcap").symlink_to(tmp_path / "run.mcap")
    with pytest.raises(TeleprimError, match="link"):
        write_mcap(tmp_path / "link.mcap", result, synth_rig())
    other = SimpleNamespace(names=("a", "b", "c"))  # write_mcap reads only the model's names
    with pytest.raises(TeleprimError, match="the model's DOFs a, b, c are not the run's x, y, z"):
        write_mcap(tmp_path / "other.mcap", result, synth_rig(), other)
