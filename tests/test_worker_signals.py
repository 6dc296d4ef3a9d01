"""Worker processes (pools, the console's loop and learner, serve's agent starter) call
:func:`teleprim.interrupts.worker_signals`: Ctrl-C is the parent's to handle, SIGTERM ends
them, and a parent killed outright (SIGKILL: no chance to end its workers) takes them along.
Real processes and real signals."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")

# The parent prints its worker's pid, then waits; the worker installs the signals and sleeps.
PARENT = textwrap.dedent("""
    import multiprocessing, sys, time

    def work():
        from teleprim.interrupts import worker_signals
        worker_signals()
        print("ready", flush=True)
        time.sleep(60)

    if __name__ == "__main__":
        ctx = multiprocessing.get_context(sys.argv[1])
        p = ctx.Process(target=work)
        p.start()
        print(p.pid, flush=True)
        time.sleep(60)
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (dead, not yet reaped by init) counts as gone.
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0] != "Z"


def _wait_gone(pid: int, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if not _alive(pid):
            return True
        time.sleep(0.02)
    return not _alive(pid)


@pytest.fixture(params=["spawn", "fork"])
def parent_and_worker(request, tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script), request.param], stdout=subprocess.PIPE, text=True)
    worker = -1
    try:
        assert parent.stdout is not None
        worker = int(parent.stdout.readline())
        assert parent.stdout.readline().strip() == "ready"  # the worker's signals are in place
        yield parent, worker
    finally:
        parent.kill()
        parent.wait()
        if worker > 0 and _alive(worker):
            os.kill(worker, signal.SIGKILL)


def test_a_worker_dies_with_its_killed_parent(parent_and_worker):
    parent, worker = parent_and_worker
    assert _alive(worker)
    parent.kill()  # SIGKILL: the parent cannot end its worker itself
    parent.wait()
    assert _wait_gone(worker, 5.0), "the worker outlived its killed parent"


def test_a_worker_ignores_sigint_and_ends_on_sigterm(parent_and_worker):
    _, worker = parent_and_worker
    os.kill(worker, signal.SIGINT)
    time.sleep(0.3)
    assert _alive(worker), "SIGINT is the parent's to handle; the worker must not die of it"
    os.kill(worker, signal.SIGTERM)
    assert _wait_gone(worker, 5.0)
