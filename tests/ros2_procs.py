"""What the ROS 2 tests share: DDS on loopback, a fresh domain per test, processes that are
always cleaned up, and a test-side participant that reads and writes teleprim's topics."""

from __future__ import annotations

import fcntl
import functools
import itertools
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence

from teleprim.interfaces.ros2.dds import URI_VARIABLE, loopback_config

# Domain ids per test process, spread by pid; each id is also locked for the process's life, so
# that two test runs on the machine never share one (two concurrent runs once met in one, and a
# three-process test saw the other run's commands: stop 27's CI).
_DOMAINS = itertools.count((os.getpid() % 40) * 5)
_FIRST, _IDS = 20, 213  # ids 20-232: clear of a ROS 2 system's usual 0 and the low ids
_HELD: list = []  # the lock files, open until this process exits


def new_domain() -> int:
    """A domain id no other test of this run uses, nor a test of another run on this machine
    (an exclusive lock on a file per id in the temporary directory, held until exit)."""
    for _ in range(_IDS):
        domain = _FIRST + next(_DOMAINS) % _IDS
        f = open(os.path.join(tempfile.gettempdir(), f"teleprim-test-dds-domain-{domain}.lock"), "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # another run holds it
            f.close()
            continue
        _HELD.append(f)
        return domain
    raise RuntimeError("every DDS domain id 20-232 is held by another test run")


def dds_env() -> dict[str, str]:
    """The environment of a child process: DDS on 127.0.0.1 only, unbuffered output."""
    env = dict(os.environ)
    env[URI_VARIABLE] = loopback_config()
    env["PYTHONUNBUFFERED"] = "1"
    return env


def use_loopback_here() -> None:
    """This (test) process's participants on 127.0.0.1 only (before the first is created)."""
    os.environ[URI_VARIABLE] = loopback_config()


class Processes:
    """Child processes in their own sessions, killed with their groups at the end.

    ``start(args)`` returns the Popen; ``kill(p, sig)`` signals its whole group; ``close()``
    (the fixture's finalizer) kills what is left, even when the test failed.
    """

    def __init__(self, logdir) -> None:
        self.logdir = logdir
        self.procs: list[subprocess.Popen] = []
        self._n = 0

    def start(self, args: Sequence[str], name: str) -> subprocess.Popen:
        self._n += 1
        log = open(self.logdir / f"{self._n:02d}_{name}.log", "wb")
        p = subprocess.Popen(list(args), stdout=log, stderr=subprocess.STDOUT, env=dds_env(),
                             start_new_session=True)
        log.close()
        p.log_path = self.logdir / f"{self._n:02d}_{name}.log"  # type: ignore[attr-defined]
        self.procs.append(p)
        return p

    def kill(self, p: subprocess.Popen, sig: int = signal.SIGKILL) -> None:
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            pass

    def log(self, p: subprocess.Popen) -> str:
        return p.log_path.read_text(errors="replace")  # type: ignore[attr-defined]

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                self.kill(p, signal.SIGKILL)
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass


@functools.cache
def realtime_args() -> list[str]:
    """``--priority 10`` where this machine lets a process run under SCHED_FIFO, else nothing.

    The loops must answer every 2 ms; on this shared 2-core machine at a load of 10, plain
    processes were measured to miss their cycles by up to a second, as a robot's controller
    (real-time) would not.
    """
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))"
    ok = subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0
    return ["--priority", "10"] if ok else []


def teleprim_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "teleprim", *args]


def module_cmd(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


class StatusWatch:
    """The latest status of ``teleprim serve`` (the JSON of its status topic).

    DDS is read from one thread per process: :meth:`poll` from the thread that owns the
    node, or :meth:`start` a thread that polls (when nothing else in the process uses DDS).
    """

    def __init__(self, node, topic: str = "/teleprim/status") -> None:
        import json

        from teleprim.interfaces.ros2 import messages as msgs
        from teleprim.interfaces.ros2.qos import SERVO

        self.latest: dict | None = None
        self.count = 0
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

        def on_status(msg, received):
            with self._cond:
                self.latest = json.loads(msg.data)
                self.count += 1
                self._cond.notify_all()

        self._sub = node.subscribe(topic, msgs.String_, SERVO, on_status)

    def poll(self) -> None:
        self._sub.poll()

    def start(self) -> StatusWatch:
        def run():
            while not self._stop.is_set():
                self._sub.wait(0.05)
                self._sub.poll()

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def wait_for(self, predicate, timeout: float) -> dict:
        """The first status for which ``predicate(status)`` holds; AssertionError after ``timeout``."""
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                if self.latest is not None and predicate(self.latest):
                    return self.latest
                left = end - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no such status within {timeout} s; last: {self.latest}")
                self._cond.wait(left)
