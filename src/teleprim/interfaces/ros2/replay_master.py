"""A master that replays a recording on ROS 2: ``python -m teleprim.interfaces.ros2.replay_master OP.csv --axes y``.

It plays the recorded axes ``--axes`` as ``TwistStamped`` (m/s) on the operator's topic at
``--rate``, as :class:`~teleprim.sim.operators.ReplayOperator` replays them in simulation:
the recorded velocity at ``--speed`` times its pace plus a correction toward the recorded
position, seen through the robot's pose topic. It starts once the first pose has arrived and
a subscriber listens to its topic, and ends when the recording does (the last message is a
zero twist).
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Sequence

import numpy as np

from teleprim.errors import TeleprimError
from teleprim.interfaces.live import Pacer
from teleprim.interfaces.ros2 import messages as msgs
from teleprim.interfaces.ros2.node import PoseInput, Ros2Node
from teleprim.interfaces.ros2.qos import ANY_WRITER as LATEST
from teleprim.interfaces.ros2.qos import SERVO
from teleprim.interfaces.ros2.tools import common_options, run_tool

#: A pose older than this (s) is not used for the replay's correction.
POSE_TIMEOUT = 0.05


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teleprim.interfaces.ros2.replay_master",
                                description="Replay a recording's axes as TwistStamped commands.")
    p.add_argument("recording", help="Operator recording (CSV/NPZ, the model's DOFs and units).")
    p.add_argument("--axes", default="y", help="Axes to replay, e.g. y or x,y; the others are zero.")
    p.add_argument("--speed", type=float, default=1.0, help="Replay speed factor, 0.05 to 20.")
    p.add_argument("--rate", type=float, default=200.0, help="Messages per second.")
    p.add_argument("--units", choices=sorted(msgs.UNITS), default="mm", help="The recording's unit.")
    p.add_argument("--operator-topic", default="/teleprim/operator_twist")
    p.add_argument("--pose-topic", default="/teleprim/slave_pose")
    p.add_argument("--wait-pose", type=float, default=60.0, help="Seconds to wait for the robot's first pose.")
    common_options(p)
    return p


def _main(args: argparse.Namespace, stop: threading.Event) -> int:
    from teleprim.sim.operators import SPEED_RANGE, ReplayOperator, load_operator

    if not (SPEED_RANGE[0] <= args.speed <= SPEED_RANGE[1]):
        raise TeleprimError(f"--speed must be in [{SPEED_RANGE[0]:g}, {SPEED_RANGE[1]:g}], got {args.speed}")
    if not (1.0 <= args.rate <= 5000.0):
        raise TeleprimError(f"--rate must be in [1, 5000], got {args.rate}")
    recording = load_operator(args.recording)
    axes = [a.strip() for a in args.axes.split(",") if a.strip()]
    unknown = [a for a in axes if a not in recording.names]
    if not axes or unknown or len(recording.names) != 3:
        raise TeleprimError(f"--axes {args.axes!r} must name axes of the recording's 3 DOFs "
                            f"({', '.join(recording.names)})")
    mask = np.array([n in axes for n in recording.names], dtype=float)
    scale = msgs.UNITS[args.units]
    operator = ReplayOperator(recording, args.speed)
    node = Ros2Node(args.domain_id)
    pose = PoseInput(scale, POSE_TIMEOUT, node.clock)
    # Keep-last 1, taken once per cycle: only the pose the replay uses is deserialised.
    poll = node.subscribe(args.pose_topic, msgs.PoseStamped_, LATEST, pose.on_message).poll
    writer = node.writer(args.operator_topic, msgs.TwistStamped_, SERVO)
    # The replay's clock starts once the robot's pose has arrived and someone listens to the
    # commands: its first commands are not lost to discovery.
    end = time.monotonic() + args.wait_pose
    while not (poll() or pose.stamp is not None) or not writer.get_matched_subscriptions():
        if time.monotonic() > end or stop.is_set():
            raise TeleprimError(f"no pose on {args.pose_topic} or no subscriber of {args.operator_topic} "
                                f"within {args.wait_pose:g} s")
        time.sleep(0.01)
    pacer = Pacer(1.0 / args.rate)
    pacer.start()
    while not stop.is_set():
        t = pacer.elapsed()
        if operator.done(t):
            break
        poll()
        # Without a fresh pose the replay goes on open loop (no correction toward the record).
        seen = pose.held.get() if pose.held.fresh() else operator.target(t)
        v = mask * operator.command(t, seen)
        writer.write(msgs.twist_stamped(v / scale, msgs.stamp(time.time()), args.frame))
        pacer.wait()
    writer.write(msgs.twist_stamped(np.zeros(3), msgs.stamp(time.time()), args.frame))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_tool(_main, parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
