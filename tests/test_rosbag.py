"""Demos from ROS 2 bags (``teleprim.data.rosbag``, ``teleprim learn BAG --topic ...``).

Every bag here is written with rosbags' own writer (``rosbags.rosbag2.Writer``, both storage
plugins) and messages serialised by its typestore, as ``ros2 bag record`` would store them;
what the loader returns is compared with what was written, stamp by stamp.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

import teleprim
from teleprim.cli import main
from teleprim.data.rosbag import is_bag, load_bag

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
#: Unix time of the first stamp: stamps as a robot's clock gives them.
EPOCH_NS = 1_700_000_000 * 10**9
#: Keep the learning runs short.
FAST = ["--kind", "discrete", "--samples", "100", "--components", "10", "--quiet"]


def stamp(ns: int):
    return T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def header(ns: int, frame: str = "world"):
    return T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame)


def vector(x: Sequence[float], kind: str = "geometry_msgs/msg/Point"):
    return T[kind](x=float(x[0]), y=float(x[1]), z=float(x[2]))


def pose_stamped(ns: int, x: Sequence[float]):
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    return T["geometry_msgs/msg/PoseStamped"](
        header=header(ns), pose=T["geometry_msgs/msg/Pose"](position=vector(x), orientation=q))


def point_stamped(ns: int, x: Sequence[float]):
    return T["geometry_msgs/msg/PointStamped"](header=header(ns), point=vector(x))


def transform_stamped(ns: int, x: Sequence[float], parent: str = "world", child: str = "tool"):
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    tf = T["geometry_msgs/msg/Transform"](translation=vector(x, "geometry_msgs/msg/Vector3"), rotation=q)
    return T["geometry_msgs/msg/TransformStamped"](header=header(ns, parent), child_frame_id=child, transform=tf)


def joint_state(ns: int, names: Sequence[str], positions: Sequence[float]):
    n = len(names)
    return T["sensor_msgs/msg/JointState"](header=header(ns), name=list(names),
                                           position=np.asarray(positions, float),
                                           velocity=np.zeros(n), effort=np.zeros(n))


def write_bag(path: Path, storage: str, topics: dict[str, Iterable[tuple[int, object]]]) -> Path:
    """A rosbag2 folder: ``topics`` maps a topic to its (receive time ns, message) pairs."""
    with Writer(path, version=9, storage_plugin=STORAGES[storage]) as writer:
        rows = []
        for topic, messages in topics.items():
            messages = list(messages)
            msgtype = messages[0][1].__msgtype__
            conn = writer.add_connection(topic, msgtype, typestore=STORE)
            rows += [(ns, conn, STORE.serialize_cdr(msg, msgtype)) for ns, msg in messages]
        for ns, conn, raw in sorted(rows, key=lambda r: r[0]):
            writer.write(conn, ns, raw)
    return path


def reaching(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A 3-D point-to-point movement in metres: stamps (ns) at about 100 Hz, positions (n, 3)."""
    rng = np.random.default_rng(seed)
    steps = rng.integers(9_000_000, 11_000_000, n)  # jittered stamps, as a real clock gives
    ns = EPOCH_NS + seed * 10**10 + np.concatenate([[0], np.cumsum(steps[1:])])
    v = np.linspace(0.0, 1.0, n)
    w = v + 0.1 * seed * np.sin(np.pi * v) / np.pi
    mj = w**3 * (10 - 15 * w + 6 * w**2)
    X = np.stack([0.3 * mj, 0.05 * np.sin(np.pi * w) ** 2, 0.2 - 0.1 * mj], axis=1) + rng.normal(0, 1e-4, (n, 3))
    return ns.astype(np.int64), X


def seconds(ns: np.ndarray) -> np.ndarray:
    return np.asarray(ns, dtype=np.int64) / 1e9


def run(capsys, *args) -> tuple[int, str]:
    capsys.readouterr()
    rc = main([str(a) for a in args])
    return rc, capsys.readouterr().err


# --- learning from bags, both storages ------------------------------------------------


@pytest.mark.parametrize("storage", sorted(STORAGES))
def test_learn_from_pose_bags_in_mm(tmp_path, capsys, storage):
    bags, written = [], []
    for k in range(3):
        ns, X = reaching(180 + 20 * k, seed=k)
        bags.append(write_bag(tmp_path / f"demo{k}", storage,
                              {"/ee_pose": [(int(n) + 3000, pose_stamped(int(n), x)) for n, x in zip(ns, X)]}))
        written.append((ns, X))
    rc, err = run(capsys, "learn", *bags, "--topic", "/ee_pose", "--units", "mm", *FAST, "-o", tmp_path / "m.json")
    assert rc == 0, err
    model = teleprim.load_model(tmp_path / "m.json")
    assert model.units == "mm" and model.names == ("x", "y", "z")
    assert model.training.sources == [f"{b}:/ee_pose" for b in bags]
    # The learned goal is in mm: the demos' ends, converted.
    assert np.allclose(model.goal, np.mean([1000 * X[-1] for _, X in written], axis=0), atol=20.0)
    demos = teleprim.load_demos(bags, topic="/ee_pose", units="mm")
    for demo, (ns, X) in zip(demos, written):
        assert np.array_equal(demo.t, seconds(ns))  # to the stamp, not the receive time
        assert np.array_equal(demo.X, X * 1000.0) and demo.units == "mm"


@pytest.mark.parametrize("storage", sorted(STORAGES))
def test_bare_storage_file_and_metres(tmp_path, storage):
    ns, X = reaching(50, seed=1)
    bag = write_bag(tmp_path / "bag", storage, {"/p": [(int(n), point_stamped(int(n), x)) for n, x in zip(ns, X)]})
    (file,) = [f for f in bag.iterdir() if f.suffix in (".db3", ".mcap")]
    assert is_bag(bag) and is_bag(file) and not is_bag(tmp_path)
    for path in (bag, file):
        (demo,) = load_bag(path, topic="/p")
        assert demo.units == "m" and np.array_equal(demo.X, X) and np.array_equal(demo.t, seconds(ns))


def test_transform_stamped_and_tf_frames(tmp_path):
    ns, X = reaching(40, seed=2)
    tfs = [(int(n), transform_stamped(int(n), x)) for n, x in zip(ns, X)]
    bag = write_bag(tmp_path / "ts", "mcap", {"/tool": tfs})
    (demo,) = load_bag(bag, topic="/tool", frame="world/tool")
    assert np.array_equal(demo.X, X)
    tf_message = T["tf2_msgs/msg/TFMessage"]
    # Each TFMessage holds two transforms: the base in the world and the tool in the base.
    both = [(int(n), tf_message(transforms=[transform_stamped(int(n), x + 1.0, "world", "base"),
                                            transform_stamped(int(n), x, "base", "tool")]))
            for n, x in zip(ns, X)]
    bag = write_bag(tmp_path / "tf", "sqlite3", {"/tf": both})
    (tool,) = load_bag(bag, topic="/tf", frame="base/tool")
    (base,) = load_bag(bag, topic="/tf", frame="world/base")
    assert np.array_equal(tool.X, X) and np.array_equal(base.X, X + 1.0)
    assert np.array_equal(tool.t, seconds(ns))
    with pytest.raises(teleprim.InputFileError, match=r"several frames \(world/base, base/tool\).*PARENT/CHILD"):
        load_bag(bag, topic="/tf")
    with pytest.raises(teleprim.InputFileError, match="/tf has no message with frames world/tool"):
        load_bag(bag, topic="/tf", frame="world/tool")


def test_joint_state_named_joints(tmp_path, capsys):
    names = ["shoulder", "elbow", "wrist", "gripper"]
    bags, values = [], []
    for k in range(2):
        ns, X = reaching(120, seed=k)
        Q = np.column_stack([X, 0.01 * np.ones(len(X))])
        values.append((ns, Q))
        bags.append(write_bag(tmp_path / f"js{k}", "mcap",
                              {"/joint_states": [(int(n), joint_state(int(n), names, q)) for n, q in zip(ns, Q)]}))
    (demo,) = load_bag(bags[0], topic="/joint_states")
    assert demo.names == tuple(names) and np.array_equal(demo.X, values[0][1]) and demo.units is None
    (subset,) = load_bag(bags[0], topic="/joint_states", joints=["wrist", "shoulder"])
    assert subset.names == ("wrist", "shoulder")
    assert np.array_equal(subset.X, values[0][1][:, [2, 0]])
    with pytest.raises(teleprim.InputFileError, match="message 1: a JointState without joint.s. hand"):
        load_bag(bags[0], topic="/joint_states", joints=["hand"])
    with pytest.raises(teleprim.InputFileError, match="joint positions.*give units 'm'"):
        load_bag(bags[0], topic="/joint_states", units="mm")
    rc, err = run(capsys, "learn", *bags, "--topic", "/joint_states", "--joints", "shoulder,elbow,wrist", *FAST,
                  "-o", tmp_path / "joints.json")
    assert rc == 0, err
    model = teleprim.load_model(tmp_path / "joints.json")
    assert model.names == ("shoulder", "elbow", "wrist") and model.units == "as recorded"


# --- time: header stamps, receive time, duplicates and disorder ----------------------------


def test_duplicate_and_out_of_order_stamps(tmp_path, capsys):
    ns, X = reaching(30, seed=0)
    received = ns + 500_000  # the bag's receive times, strictly increasing
    stamps = ns.copy()
    stamps[10] = stamps[9]  # a duplicate header stamp
    bag = write_bag(tmp_path / "dup", "mcap",
                    {"/ee": [(int(r), pose_stamped(int(s), x)) for r, s, x in zip(received, stamps, X)]})
    with pytest.raises(teleprim.InputFileError,
                       match=r"dup:/ee: time is not strictly increasing at message 11 .*time=receive"):
        load_bag(bag, topic="/ee")
    (demo,) = load_bag(bag, topic="/ee", time="receive")
    assert np.array_equal(demo.t, seconds(received))
    stamps = ns.copy()
    stamps[[5, 6]] = stamps[[6, 5]]  # two stamps swapped: out of order
    bag = write_bag(tmp_path / "swap", "sqlite3",
                    {"/ee": [(int(r), pose_stamped(int(s), x)) for r, s, x in zip(received, stamps, X)]})
    rc, err = run(capsys, "learn", bag, bag, "--topic", "/ee", *FAST, "-o", tmp_path / "m.json")
    assert rc == 2 and "swap:/ee: time is not strictly increasing at message 7" in err
    assert err.count("\n") == 1 and "Traceback" not in err and not (tmp_path / "m.json").exists()


# --- one bag, several demos ------------------------------------------------------------


def _three_stretches() -> list[tuple[np.ndarray, np.ndarray]]:
    parts, start = [], EPOCH_NS
    for k in range(3):
        ns, X = reaching(60 + 10 * k, seed=k)
        ns = ns - ns[0] + start
        parts.append((ns, X))
        start = int(ns[-1]) + 2 * 10**9  # 2 s between the demos
    return parts


def test_split_at_gaps(tmp_path, capsys):
    parts = _three_stretches()
    bag = write_bag(tmp_path / "session", "mcap",
                    {"/ee": [(int(n), pose_stamped(int(n), x)) for ns, X in parts for n, x in zip(ns, X)]})
    demos = load_bag(bag, topic="/ee", split_gap=1.0)
    assert [d.source for d in demos] == [f"{bag}:/ee#{k}" for k in range(3)]
    for demo, (ns, X) in zip(demos, parts):
        assert np.array_equal(demo.t, seconds(ns)) and np.array_equal(demo.X, X)
    assert len(load_bag(bag, topic="/ee", split_gap=3.0)) == 1
    rc, err = run(capsys, "learn", bag, "--topic", "/ee", "--split-gap", "1", *FAST, "-o", tmp_path / "m.json")
    assert rc == 0, err
    assert teleprim.load_model(tmp_path / "m.json").training.sources == [d.source for d in demos]


def test_split_at_marker_topic(tmp_path, capsys):
    parts = _three_stretches()
    poses = [(int(n), pose_stamped(int(n), x)) for ns, X in parts for n, x in zip(ns, X)]
    empty = T["std_msgs/msg/Empty"]
    # A marker before the first pose (cuts nothing), one between each two demos, one after.
    marks = [int(parts[0][0][0]) - 10**8] + [int(ns[0]) - 10**9 for ns, _ in parts[1:]] + [int(parts[-1][0][-1]) + 1]
    bag = write_bag(tmp_path / "marked", "sqlite3", {"/ee": poses, "/next": [(m, empty()) for m in marks]})
    demos = load_bag(bag, topic="/ee", split_topic="/next")
    assert len(demos) == 3
    for demo, (ns, X) in zip(demos, parts):
        assert np.array_equal(demo.t, seconds(ns)) and np.array_equal(demo.X, X)
    rc, err = run(capsys, "learn", bag, "--topic", "/ee", "--split-topic", "/missing", *FAST, "-o", tmp_path / "m.json")
    assert rc == 2 and "no marker topic /missing; the bag has /ee (geometry_msgs/msg/PoseStamped), /next" in err
    rc, err = run(capsys, "learn", bag, "--topic", "/ee", "--split-gap", "1", "--split-topic", "/next", *FAST,
                  "-o", tmp_path / "m.json")
    assert rc == 2 and "--split-gap: a bag is split at gaps or at a marker topic (split_topic), not both" in err


# --- refusals: one line naming the bag ---------------------------------------------------


def test_bag_without_the_topic_names_its_topics(tmp_path, capsys):
    ns, X = reaching(20, seed=0)
    bag = write_bag(tmp_path / "other", "mcap", {
        "/camera_pose": [(int(n), pose_stamped(int(n), x)) for n, x in zip(ns, X)],
        "/joint_states": [(int(n), joint_state(int(n), ["a"], x[:1])) for n, x in zip(ns, X)],
    })
    rc, err = run(capsys, "learn", bag, bag, "--topic", "/ee_pose", *FAST, "-o", tmp_path / "m.json")
    assert rc == 2
    assert err == (f"teleprim: error: {bag}: no topic /ee_pose; the bag has /camera_pose "
                   f"(geometry_msgs/msg/PoseStamped), /joint_states (sensor_msgs/msg/JointState)\n")
    rc, err = run(capsys, "learn", bag, bag, *FAST, "-o", tmp_path / "m.json")
    assert rc == 2 and err.startswith("teleprim: error: --topic: a ROS 2 bag needs the topic")


@pytest.mark.parametrize("storage", sorted(STORAGES))
def test_truncated_bag(tmp_path, capsys, storage):
    ns, X = reaching(400, seed=0)
    bag = write_bag(tmp_path / "cut", storage, {"/ee": [(int(n), pose_stamped(int(n), x)) for n, x in zip(ns, X)]})
    (file,) = [f for f in bag.iterdir() if f.suffix in (".db3", ".mcap")]
    data = file.read_bytes()
    file.write_bytes(data[: len(data) * 3 // 4])
    for path in (bag, file):
        rc, err = run(capsys, "learn", path, path, "--topic", "/ee", *FAST, "-o", tmp_path / "m.json")
        assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err
        assert err.startswith(f"teleprim: error: {path}: not a readable ROS 2 bag, truncated or damaged (")
    assert not (tmp_path / "m.json").exists()


def test_unknown_type_and_too_few_messages(tmp_path):
    ns, X = reaching(20, seed=0)
    string = T["std_msgs/msg/String"]
    bag = write_bag(tmp_path / "mixed", "mcap", {
        "/note": [(int(n), string(data="hello")) for n in ns],
        "/short": [(int(n), pose_stamped(int(n), x)) for n, x in zip(ns[:5], X[:5])],
    })
    with pytest.raises(teleprim.InputFileError, match=r"/note has type std_msgs/msg/String, not one a demo is read"):
        load_bag(bag, topic="/note")
    with pytest.raises(teleprim.InputFileError, match=r"mixed:/short: 5 messages, at least 8 are needed"):
        load_bag(bag, topic="/short")


@pytest.mark.parametrize("payload", [b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\xff" * 60])
def test_malformed_message(tmp_path, capsys, payload):
    ns, X = reaching(20, seed=0)
    good = [STORE.serialize_cdr(pose_stamped(int(n), x), "geometry_msgs/msg/PoseStamped") for n, x in zip(ns, X)]
    with Writer(tmp_path / "bad", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/ee", "geometry_msgs/msg/PoseStamped", typestore=STORE)
        for i, (n, raw) in enumerate(zip(ns, good)):
            writer.write(conn, int(n), payload if i == 7 else raw)
    bag = tmp_path / "bad"
    rc, err = run(capsys, "learn", bag, bag, "--topic", "/ee", *FAST, "-o", tmp_path / "m.json")
    assert rc == 2 and err.count("\n") == 1
    assert err.startswith(f"teleprim: error: {bag}: /ee message 8: not a valid geometry_msgs/msg/PoseStamped (")


def test_nan_size_and_message_limits(tmp_path, monkeypatch):
    ns, X = reaching(30, seed=0)
    X[12, 1] = np.nan
    bag = write_bag(tmp_path / "nan", "mcap", {"/ee": [(int(n), pose_stamped(int(n), x)) for n, x in zip(ns, X)]})
    with pytest.raises(teleprim.InputFileError, match=r"nan:/ee: non-finite value \(NaN or inf\) at message 13"):
        load_bag(bag, topic="/ee")
    (file,) = bag.glob("*.mcap")
    monkeypatch.setenv("TELEPRIM_MAX_INPUT_BYTES", "1000")
    with pytest.raises(teleprim.InputFileError, match=rf"{file}: \d+ bytes, more than the 1000-byte limit for a bag"):
        load_bag(bag, topic="/ee")
    monkeypatch.delenv("TELEPRIM_MAX_INPUT_BYTES")
    metadata = (bag / "metadata.yaml").read_bytes()
    with open(bag / "metadata.yaml", "a") as f:
        f.truncate(17 * 1024**2)  # a sparse file: rosbags would parse all of it
    with pytest.raises(teleprim.InputFileError, match=r"metadata.yaml: \d+ bytes, more than the \d+-byte limit for a "
                                                       r"bag metadata file"):
        load_bag(bag, topic="/ee")
    (bag / "metadata.yaml").write_bytes(metadata)
    monkeypatch.setattr("teleprim.data.rosbag.MAX_MESSAGES", 20)
    with pytest.raises(teleprim.InputFileError, match=r"/ee has 30 messages, more than 20"):
        load_bag(bag, topic="/ee")


def test_options_and_outputs(tmp_path, capsys):
    ns, X = reaching(30, seed=0)
    bag = write_bag(tmp_path / "b", "mcap", {"/ee": [(int(n), pose_stamped(int(n), x)) for n, x in zip(ns, X)]})
    before = (bag / "metadata.yaml").read_bytes()
    rc, err = run(capsys, "learn", bag, bag, "--topic", "/ee", *FAST, "-o", bag / "metadata.yaml")
    assert rc == 2 and "refusing to write over an input" in err
    assert (bag / "metadata.yaml").read_bytes() == before
    rc, err = run(capsys, "learn", bag, bag, "--topic", "/ee", "--frame", "world", *FAST, "-o", tmp_path / "m.json")
    assert rc == 2 and "--frame must be PARENT/CHILD" in err
    csv = tmp_path / "d.csv"
    csv.write_text("t,x\n" + "".join(f"{i / 10},{i}\n" for i in range(10)))
    with pytest.raises(teleprim.ArgumentError, match="topic: apply to ROS 2 bags, and no path is one"):
        teleprim.load_demos([csv, csv], topic="/ee")
    # Demos that say different units are not learned together.
    with pytest.raises(teleprim.InputFileError, match="units 'mm' differ from 'm'"):
        teleprim.learn([*load_bag(bag, topic="/ee"), *load_bag(bag, topic="/ee", units="mm")])
