"""A kinematic robot on ROS 2 topics: ``python -m teleprim.interfaces.ros2.kinematic_robot``.

It integrates the commanded twist (``TwistStamped``, m/s) at ``--rate`` (500 Hz), publishes
its end-effector pose (``PoseStamped``, m, stamped with the wall clock) every cycle, and
runs its own command timeout: a command older than ``--timeout`` (100 ms) counts as zero
velocity, so a robot whose controller dies stops. The robot of the loopback tests, and a
stand-in for users without one. ``--record RUN.csv`` writes its path at the end
(``t`` monotonic seconds, the position and the velocity applied in each cycle) and
``--summary S.json`` what it received (commands, and each command's stamp, the pose's it
was computed from, and its latency from that stamp to its arrival).
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from collections.abc import Sequence

import numpy as np
from cyclonedds.core import Policy, Qos

from teleprim import io as tio
from teleprim.interfaces.live import HeldCommand, Pacer
from teleprim.interfaces.ros2 import messages as msgs
from teleprim.interfaces.ros2.node import Ros2Node
from teleprim.interfaces.ros2.qos import SENSOR_DATA, SERVO
from teleprim.interfaces.ros2.tools import common_options, run_tool, vector

#: MoveIt Servo's twist subscription, deep enough to count every command between two cycles.
SERVO_HISTORY = SERVO + Qos(Policy.History.KeepLast(64))


class KinematicRobot:
    """Integrates the held command at ``rate`` and publishes its pose.

    Parameters
    ----------
    node : Ros2Node
    start : array, shape (3,)
        Start position (m).
    rate : float
        Cycles per second.
    timeout : float
        Seconds after which a command counts as zero.
    pose_topic, command_topic, frame : str
    """

    def __init__(self, node: Ros2Node, start: np.ndarray, rate: float = 500.0, timeout: float = 0.1,
                 pose_topic: str = "/teleprim/slave_pose", command_topic: str = "/teleprim/slave_twist",
                 frame: str = "base_link") -> None:
        self.node = node
        self.x = np.array(start, dtype=float)
        self.period = 1.0 / rate
        self.frame = frame
        self.command = HeldCommand(3, timeout, node.clock)
        self.latencies: list[float] = []
        self.stamps: list[float] = []
        self.received = 0
        self._pose = node.writer(pose_topic, msgs.PoseStamped_, SENSOR_DATA)
        self._commands = node.subscribe(command_topic, msgs.TwistStamped_, SERVO_HISTORY, self._on_command)
        self.rows: list[tuple[float, ...]] = []
        self.published = 0

    def _on_command(self, msg: msgs.TwistStamped_, received: float) -> None:
        # From the stamp of the pose the command was computed from (serve copies it) to now.
        stamp = msgs.seconds(msg.header.stamp)
        latency = time.time() - stamp
        self.command.put(msgs.linear(msg), received)
        self.received += 1
        self.latencies.append(latency)
        self.stamps.append(stamp)

    def _sleep(self, seconds: float) -> None:
        """Wait until the next cycle, taking each command as it arrives (its arrival time is
        then when it came, not when the next cycle looked)."""
        end = time.perf_counter() + seconds
        while (left := end - time.perf_counter()) > 0:
            if self._commands.wait(left):
                self._commands.poll()

    def publish(self) -> None:
        self._pose.write(msgs.pose_stamped(self.x, msgs.stamp(time.time()), self.frame))
        self.published += 1

    def run(self, stop: threading.Event, duration: float | None = None) -> None:
        """Cycle until ``stop`` is set (or ``duration`` s): integrate, publish, record."""
        # A late cycle re-anchors the schedule instead of catching up: a robot whose loop was
        # delayed does not then replay the missed cycles in a burst with a held command.
        pacer = Pacer(self.period, sleep=self._sleep, max_behind=0.0)
        pacer.start()
        clock = self.node.clock
        while not stop.is_set() and (duration is None or pacer.elapsed() < duration):
            self._commands.poll()
            now = clock()
            v = self.command.get(now)
            self.rows.append((now, *self.x, *v))
            self.x = self.x + v * self.period
            self.publish()
            pacer.wait()

    def write(self, record: str | None, summary: str | None) -> None:
        """Write the path (CSV) and what was received (JSON), atomically."""
        outputs: list[tuple[str, str]] = []
        if record:
            cols = np.array(self.rows, dtype=float).reshape(-1, 7)
            outputs.append((record, tio.csv_text(["t", "x", "y", "z", "vx", "vy", "vz"], list(cols.T))))
        if summary:
            data = {"commands_received": self.received, "poses_published": self.published,
                    "rejected": self.command.rejected, "latencies": list(self.latencies),
                    "stamps": list(self.stamps)}
            outputs.append((summary, json.dumps(data) + "\n"))
        if outputs:
            tio.write_all(outputs)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teleprim.interfaces.ros2.kinematic_robot",
                                description="A kinematic robot: integrates TwistStamped, publishes PoseStamped.")
    p.add_argument("--start", default="0,0,0", help="Start position X,Y,Z (m).")
    p.add_argument("--rate", type=float, default=500.0, help="Cycles per second.")
    p.add_argument("--timeout", type=float, default=0.1, help="Command timeout (s).")
    p.add_argument("--pose-topic", default="/teleprim/slave_pose")
    p.add_argument("--command-topic", default="/teleprim/slave_twist")
    p.add_argument("--duration", type=float, default=None, help="Stop after this many seconds.")
    p.add_argument("--record", default=None, help="Write the path here at the end (CSV).")
    p.add_argument("--summary", default=None, help="Write the commands' count and latencies here (JSON).")
    common_options(p)
    return p


def _main(args: argparse.Namespace, stop: threading.Event) -> int:
    from teleprim.errors import TeleprimError

    if not (1.0 <= args.rate <= 5000.0) or not (0.0 < args.timeout <= 10.0):
        raise TeleprimError(f"--rate must be in [1, 5000] and --timeout in (0, 10], got {args.rate}, {args.timeout}")
    if args.record or args.summary:
        tio.check_outputs([], [p for p in (args.record, args.summary) if p])
    start = vector(args.start, 3, "--start")
    robot = KinematicRobot(Ros2Node(args.domain_id), start, args.rate, args.timeout, args.pose_topic,
                           args.command_topic, args.frame)
    try:
        robot.run(stop, args.duration)
    finally:
        robot.write(args.record, args.summary)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_tool(_main, parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
