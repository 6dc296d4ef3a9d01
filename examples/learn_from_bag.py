"""Learn a primitive from a ROS 2 bag and reproduce it (no ROS installation needed).

Usage: python examples/learn_from_bag.py                 (writes a small bag first)
       python examples/learn_from_bag.py BAG [--topic /ee_pose] [--split-topic /demo_start]

The bag written here is what ``ros2 bag record /ee_pose /demo_start`` would store while an
operator shows a reaching movement three times: ``geometry_msgs/msg/PoseStamped`` on
``/ee_pose`` at 100 Hz, in metres (ROS's unit, REP 103), and a ``std_msgs/msg/Empty`` on
``/demo_start`` before each demonstration, so that one recording is split into three demos.
It is written with rosbags' own writer and typestore; the loader converts it to mm, the
unit of teleprim's simulated rig, and the model records that unit. Orientation is not a DOF
of teleprim's models: the positions x, y, z are.

Then, in the shell, the same: ``teleprim learn BAG --topic /ee_pose --split-topic
/demo_start --units mm --kind discrete -o model.json``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

import teleprim

#: Unix time of the recording's first message, in nanoseconds.
EPOCH_NS = 1_700_000_000 * 10**9


def write_example_bag(path: Path) -> Path:
    """A rosbag2 folder (MCAP storage) with three reaching demos on /ee_pose and a marker on
    /demo_start before each; the operator pauses 1 s between demos, holding still."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    rng = np.random.default_rng(0)
    start, goal = np.array([0.30, -0.10, 0.25]), np.array([0.45, 0.12, 0.10])  # metres, in base_link

    def stamp(ns: int):
        return T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)

    def pose(ns: int, x: np.ndarray):
        return T["geometry_msgs/msg/PoseStamped"](
            header=T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id="base_link"),
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=float(x[0]), y=float(x[1]), z=float(x[2])),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))

    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        poses = writer.add_connection("/ee_pose", "geometry_msgs/msg/PoseStamped", typestore=store)
        marker = writer.add_connection("/demo_start", "std_msgs/msg/Empty", typestore=store)
        ns = EPOCH_NS
        for duration in (2.0, 2.6, 2.3):  # each demo at its own pace: asynchronous demos
            writer.write(marker, ns, store.serialize_cdr(T["std_msgs/msg/Empty"](), "std_msgs/msg/Empty"))
            ns += 10_000_000
            a, b = start + rng.normal(0, 0.003, 3), goal + rng.normal(0, 0.003, 3)
            for v in np.linspace(0.0, 1.0, round(duration * 100) + 1):
                s = v**3 * (10 - 15 * v + 6 * v**2)  # minimum jerk
                x = a + (b - a) * s + np.array([0.0, 0.0, 0.05 * np.sin(np.pi * v)])  # lifted over the way
                writer.write(poses, ns, store.serialize_cdr(pose(ns, x), "geometry_msgs/msg/PoseStamped"))
                ns += 10_000_000
            ns += 1_000_000_000
    return path


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description="Learn a primitive from a ROS 2 bag.")
    parser.add_argument("bag", nargs="?", help="a rosbag2 folder, or a .mcap / .db3 file")
    parser.add_argument("--topic", default="/ee_pose")
    parser.add_argument("--split-topic", default="/demo_start")
    args = parser.parse_args(argv)
    bag = args.bag
    if bag is None:
        bag = write_example_bag(Path(tempfile.mkdtemp(prefix="teleprim-example-")) / "reaching")
        print(f"no bag given: wrote {bag}")
    demos = teleprim.load_demos([bag], topic=args.topic, split_topic=args.split_topic, units="mm")
    for d in demos:
        print(f"  {d.source}: {d.n_samples} poses, {d.t[-1] - d.t[0]:.2f} s, in {d.units}")
    model = teleprim.learn(demos, kind="discrete", n_samples=200)
    tr = model.training
    print(f"learned from {len(demos)} demos: DOFs {model.names}, units {model.units}, K={tr.components}, "
          f"reference demo {tr.reference}, {tr.iterations} EM iterations")
    traj = model.reproduce(dt=0.01)
    print(f"reproduced {traj.t[-1]:.2f} s: start {np.round(traj.X[0], 1)} mm, end {np.round(traj.X[-1], 1)} mm")
    model.save("model.json")
    print("saved model.json")


if __name__ == "__main__":
    try:
        main(sys.argv[1:])
    except teleprim.TeleprimError as exc:
        sys.exit(f"error: {exc}")
