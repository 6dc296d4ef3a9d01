"""Interrupts that cannot break a write: deferred SIGINT/SIGTERM and the "outputs are in
place" flag.

Standard library only, so that the command line's signal handler can use it while anything
else is still being imported. :mod:`teleprim.io` uses :func:`shielded` around the moments
that must not be cut short (creating and removing temporary files, the final renames).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator
from typing import Any

#: The signals a command treats as "stop now".
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM received (raised in the main thread by the CLI's handler).

    A subclass of :class:`KeyboardInterrupt`, so ``except Exception`` does not swallow it.
    """

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        super().__init__(signal.Signals(self.signum).name)


# "nest": staged folders being filled; a write inside one is not yet the command's output.
_state = {"committed": False, "nest": 0}


def outputs_committed() -> bool:
    """Whether outputs have been moved into place since :func:`reset_committed`."""
    return bool(_state["committed"])


def reset_committed() -> None:
    """Start a new command: no output is in place yet."""
    _state["committed"] = False


def _redeliver(signum: int, handler: Any) -> None:
    if callable(handler):
        handler(signum, None)
    elif handler == signal.SIG_DFL:
        os.kill(os.getpid(), signum)


@contextlib.contextmanager
def shielded(commit: bool = False) -> Iterator[None]:
    """Defer SIGINT and SIGTERM for the duration of the block.

    A signal received inside is handed to the previous handler when the block ends normally
    (so an interrupted command still stops, just not half-way through a rename); if the
    block raises, the signal is dropped, the command is failing anyway. With ``commit``, a
    normal end marks the outputs as in place (:func:`outputs_committed`) before the deferred
    signal is delivered. Outside the main thread this does nothing (signals are only
    delivered there).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        if commit and not _state["nest"]:
            _state["committed"] = True
        return
    pending: list[int] = []
    previous: dict[int, Any] = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    for s in STOP_SIGNALS:
        signal.signal(s, lambda signum, frame: pending.append(signum))
    ok = False
    try:
        yield
        ok = True
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
        if ok and commit and not _state["nest"]:
            _state["committed"] = True
    if pending:
        _redeliver(pending[0], previous[pending[0]])


def worker_signals() -> None:
    """Signals of a worker process that its parent manages (pools, the console's loop and
    learner, serve's agent starter).

    Ctrl-C at the terminal reaches the whole process group; the parent handles it and ends
    its workers, so a worker ignores SIGINT and just dies on SIGTERM (a forked worker would
    otherwise inherit the command's handler). On Linux the kernel also sends it SIGTERM when
    the parent dies (``PR_SET_PDEATHSIG``), so that a killed command leaves no orphans.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    with contextlib.suppress(Exception):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        if os.getppid() == 1:  # the parent already died before prctl took effect
            os._exit(1)
