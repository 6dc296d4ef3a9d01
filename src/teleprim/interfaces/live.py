"""What every live loop needs: a remote command held until it is stale, and wall-clock pacing.

A browser sends the operator's velocity at its own rate; a ROS 2 topic delivers poses and
twists when they come. The control loop runs at its own period and reads the latest value of
each: :class:`HeldCommand` holds it and answers zero once it is older than a timeout, as
MoveIt Servo's incoming-command timeout does (a command that stops arriving must stop the
robot). :class:`Pacer` keeps the loop's cycles on the wall clock.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


class HeldCommand:
    """The latest command of a remote source, held until it is stale.

    Thread-safe: :meth:`put` from the network thread, :meth:`get` from the control loop.

    Parameters
    ----------
    n : int
        Length of every command.
    timeout : float
        Seconds after which a held command counts as zero (stale).
    clock : callable() -> float
        The time base of ``received`` and ``now`` (seconds; default :func:`time.monotonic`).
    """

    def __init__(self, n: int, timeout: float = 0.1, clock: Callable[[], float] = time.monotonic) -> None:
        if not (isinstance(n, int) and n > 0):
            raise ValueError(f"n must be a positive int, got {n!r}")
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"timeout must be a positive number of seconds, got {timeout!r}")
        self.n = n
        self.timeout = float(timeout)
        self._clock = clock
        self._zero = np.zeros(n)
        # (values, stamp, tag), replaced whole: a reader never sees a half-written pair.
        self._held: tuple[np.ndarray, float, Any] | None = None
        self._lock = threading.Lock()
        self.accepted = 0
        self.rejected = 0

    def put(self, values: Sequence[float], received: float | None = None, tag: Any = None) -> bool:
        """Hold ``values`` (``n`` finite numbers) from ``received`` (default now).

        ``tag`` travels with them (the sender's own stamp of the command: see :meth:`get_tagged`).
        Returns False, and counts it in :attr:`rejected`, for anything else; the command held
        before stays.
        """
        try:
            v = np.array(values, dtype=float)
        except (TypeError, ValueError):
            v = None
        stamp = self._clock() if received is None else float(received)
        with self._lock:
            if v is None or v.shape != (self.n,) or not math.isfinite(float(v.sum())) or not math.isfinite(stamp):
                self.rejected += 1
                return False
            v.setflags(write=False)
            self._held = (v, stamp, tag)
            self.accepted += 1
        return True

    def get(self, now: float | None = None) -> np.ndarray:
        """The held command, array shape (n,); zeros if none, cleared, or stale."""
        return self.get_tagged(now)[0]

    def get_tagged(self, now: float | None = None) -> tuple[np.ndarray, Any]:
        """The held command and its ``tag``, from one snapshot (a :meth:`put` from another
        thread cannot pair one command's values with another's tag); ``(zeros, None)`` if
        none, cleared, or stale. A loop that reports which command it applied (the console's
        state echoes the page's stamp, so that the page can measure its command's delay)
        reads both here."""
        held = self._held
        if held is None:
            return self._zero.copy(), None
        values, stamp, tag = held
        if (self._clock() if now is None else now) - stamp > self.timeout:
            return self._zero.copy(), None
        return values.copy(), tag

    def age(self, now: float | None = None) -> float:
        """Seconds since the held command arrived; ``inf`` if none is held."""
        held = self._held
        if held is None:
            return math.inf
        return (self._clock() if now is None else now) - held[1]

    def fresh(self, now: float | None = None) -> bool:
        """A command is held and is not older than :attr:`timeout`."""
        return self.age(now) <= self.timeout

    def clear(self) -> None:
        """The source is gone (a lost connection): zero from now on, until the next :meth:`put`."""
        with self._lock:
            self._held = None


def real_time_priority(priority: int | None, *, reset_on_fork: bool = False) -> str:
    """Put the calling thread under ``SCHED_FIFO`` at ``priority`` where the OS and the
    process's rights allow it (Linux: root, CAP_SYS_NICE or an rtprio limit); returns the
    policy it runs under, ``"fifo"`` or ``"normal"`` (``priority`` None: left as it is,
    ``"normal"``).

    With ``reset_on_fork`` the threads and processes it starts from then on run under the
    normal policy (``SCHED_RESET_ON_FORK``): a server thread whose executor threads or spawned
    workers do long work must not hand them a real-time priority, under which a learn job
    would starve the server's own thread at the same priority.
    """
    if priority is None or not hasattr(os, "sched_setscheduler"):
        return "normal"
    policy = os.SCHED_FIFO | (getattr(os, "SCHED_RESET_ON_FORK", 0) if reset_on_fork else 0)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(int(priority)))
    except (OSError, ValueError):
        return "normal"
    return "fifo"


def normal_priority() -> str:
    """Back to the normal policy (a real-time loop that cannot keep up must not starve its
    core); returns ``"normal"``."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return "normal"


#: What an episode of overrun cycles is put down to (:attr:`Pacer.causes`).
OVERRUN_CAUSES = ("late_wake", "cpu", "off_cpu")


class Pacer:
    """Paces a loop to the wall clock: cycle ``k`` is due at ``start + k * period``.

    Call :meth:`wait` once per cycle, after its work. A cycle whose work ended after its
    deadline is an overrun, and the next cycle starts at once: the loop catches up, so that a
    simulation stepped once per cycle keeps up with the wall clock. A loop more than
    ``max_behind`` seconds late (a paused process) is re-anchored instead of replaying the
    missed cycles in a burst; the time skipped is counted in :attr:`skipped`.

    Every run of overrun cycles (an *episode*: the first late cycle after one on time, and the
    catch-up after it) is put down to the largest of the three parts of its first cycle's
    time, in :attr:`causes`: ``late_wake`` (the sleep before it ended late: the OS woke the
    loop late), ``cpu`` (its work's CPU time, on ``cpu_clock``: the loop's own cost) and
    ``off_cpu`` (its work's wall time beyond its CPU time: preempted, or blocked in a call).
    Only ``cpu`` episodes are the loop's to fix; the others are the host's (or a blocking call).

    Parameters
    ----------
    period : float
        Seconds per cycle.
    clock, sleep : callables
        The time base (default :func:`time.perf_counter`) and how to wait.
    max_behind : float
        Seconds behind schedule beyond which the schedule is re-anchored.
    cpu_clock : callable
        The calling thread's CPU time (default :func:`time.thread_time`).
    """

    def __init__(self, period: float, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep, max_behind: float = 0.25,
                 cpu_clock: Callable[[], float] = time.thread_time) -> None:
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period must be a positive number of seconds, got {period!r}")
        self.period = float(period)
        self.max_behind = float(max_behind)
        self._clock, self._sleep, self._cpu = clock, sleep, cpu_clock
        # The current cycle's work: when it began (wall, CPU) and how late its sleep ended.
        self._work = (0.0, 0.0, 0.0)
        self.causes = dict.fromkeys(OVERRUN_CAUSES, 0)
        self.max_work_cpu = 0.0
        self._t0: float | None = None
        self._anchor = 0.0  # start of the current schedule
        self._anchored = 0  # cycles completed when it began
        self.cycles = 0
        self.overruns = 0
        self.skipped = 0.0
        self._lateness = 0.0
        self.max_lateness = 0.0

    def start(self) -> None:
        """Begin the schedule now (cycle 0 is due now)."""
        self._t0 = self._anchor = self._clock()
        self._anchored = self.cycles = self.overruns = 0
        self.skipped = self._lateness = self.max_lateness = self.max_work_cpu = 0.0
        self.causes = dict.fromkeys(OVERRUN_CAUSES, 0)
        self._work = (self._t0, self._cpu(), 0.0)

    def wait(self) -> None:
        """End the current cycle: sleep until the next one is due (at once if it is late)."""
        if self._t0 is None:
            raise RuntimeError("call start() before wait()")
        self.cycles += 1
        deadline = self._anchor + (self.cycles - self._anchored) * self.period
        now, cpu = self._clock(), self._cpu()
        began, began_cpu, woke_late = self._work
        work_cpu = cpu - began_cpu
        self.max_work_cpu = max(self.max_work_cpu, work_cpu)
        late = now - deadline
        if late > 0:
            if self._lateness == 0.0:  # an episode begins: what made its first cycle late
                parts = {"late_wake": woke_late, "cpu": work_cpu, "off_cpu": (now - began) - work_cpu}
                self.causes[max(parts, key=parts.__getitem__)] += 1
            self.overruns += 1
            self._lateness = late
            self.max_lateness = max(self.max_lateness, late)
            if late > self.max_behind:
                self.skipped += late
                self._anchor, self._anchored = now, self.cycles
            self._work = (now, cpu, 0.0)
            return
        self._lateness = 0.0
        self._sleep(-late)
        woke = self._clock()
        self._work = (woke, self._cpu(), max(woke - deadline, 0.0))

    def elapsed(self) -> float:
        """Wall seconds since :meth:`start`."""
        return 0.0 if self._t0 is None else self._clock() - self._t0

    def real_time_factor(self) -> float:
        """Loop time (``cycles * period``) over wall time since :meth:`start`."""
        wall = self.elapsed()
        return self.cycles * self.period / wall if wall > 0 else math.nan

    def lateness(self) -> float:
        """Seconds the last cycle ended after its deadline (0 if on time)."""
        return self._lateness


__all__ = ["OVERRUN_CAUSES", "HeldCommand", "Pacer", "normal_priority", "real_time_priority"]
