"""What the ROS 2 helper programs share: option parsing, one-line errors, a stop on signals."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Callable, Sequence

import numpy as np

from teleprim.errors import TeleprimError
from teleprim.interfaces.live import real_time_priority
from teleprim.interfaces.ros2.dds import use_loopback


def vector(text: str, n: int, what: str) -> np.ndarray:
    """``n`` comma-separated finite numbers (:class:`TeleprimError` naming ``what`` else)."""
    try:
        v = np.array([float(p) for p in text.split(",")], dtype=float)
    except ValueError:
        v = np.zeros(0)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise TeleprimError(f"{what} must be {n} comma-separated finite numbers, got {text!r}")
    return v


#: SCHED_FIFO priorities accepted (Linux's range).
PRIORITIES = range(1, 100)


def realtime(priority: int) -> None:
    """Run this process (and the threads it starts from now on: create the DDS participant
    after) under SCHED_FIFO at ``priority``, as a robot's control loop runs (MoveIt Servo does
    on a real-time kernel): a loop that must answer every 2 ms is not then queued behind the
    machine's other work.

    Raises
    ------
    TeleprimError
        If ``priority`` is not in 1..99 or the system refuses (it needs CAP_SYS_NICE).
    """
    if priority not in PRIORITIES:
        raise TeleprimError(f"--priority must be in [1, 99], got {priority}")
    if real_time_priority(priority) != "fifo":
        raise TeleprimError(f"--priority {priority}: real-time scheduling refused; it needs CAP_SYS_NICE")


def common_options(parser: argparse.ArgumentParser) -> None:
    """The options every ROS 2 helper has: the domain, the loopback configuration, priority."""
    parser.add_argument("--domain-id", type=int, default=0, help="ROS_DOMAIN_ID (0 to 232).")
    parser.add_argument("--priority", type=int, default=None,
                        help="Run under SCHED_FIFO at this priority (1 to 99; needs CAP_SYS_NICE).")
    parser.add_argument("--loopback", action="store_true",
                        help="Keep DDS on 127.0.0.1 (unicast discovery), for one machine.")
    parser.add_argument("--frame", default="base_link", help="frame_id of the messages sent.")


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (the loop ends and writes what it must)."""
    stop = threading.Event()

    def handler(signum: int, frame: object) -> None:
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, handler)
    return stop


def run_tool(main: Callable[[argparse.Namespace, threading.Event], int], parser: argparse.ArgumentParser,
             argv: Sequence[str] | None = None) -> int:
    """Parse, configure DDS, run ``main(args, stop)``; a :class:`TeleprimError` is one line, exit 2."""
    args = parser.parse_args(argv)
    stop = stop_on_signals()
    try:
        if args.loopback:
            use_loopback()
        if args.priority is not None:
            realtime(args.priority)
        with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
            return main(args, stop)
    except TeleprimError as exc:
        print(f"{parser.prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


__all__ = ["PRIORITIES", "common_options", "realtime", "run_tool", "stop_on_signals", "vector"]
