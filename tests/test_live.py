"""The live loop's pieces (interfaces/live.py): a held command goes stale; pacing on a clock.

Both take their clock as an argument, so these tests run on a fake one: exact, and
independent of how loaded the machine is (real-time behaviour is measured by bench/console.py
and bench/ros2.py, and tested end to end by the console's and the ROS 2 link's tests).
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from teleprim.interfaces.live import HeldCommand, Pacer, real_time_priority


class FakeClock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0
        self.sleeps.append(seconds)
        self.t += seconds


def test_a_command_is_held_until_it_is_older_than_the_timeout():
    clock = FakeClock()
    held = HeldCommand(3, timeout=0.1, clock=clock)
    assert held.get().tolist() == [0.0, 0.0, 0.0] and not held.fresh() and held.age() == np.inf
    assert held.put([1.0, -2.0, 3.0])
    clock.t += 0.1
    assert held.get().tolist() == [1.0, -2.0, 3.0] and held.fresh()
    clock.t += 1e-6
    assert held.get().tolist() == [0.0, 0.0, 0.0] and not held.fresh()
    assert held.age() == pytest.approx(0.100001)
    assert held.put([4.0, 5.0, 6.0], received=clock.t - 0.05)  # a stamp in the past
    assert held.get(now=clock.t + 0.05).tolist() == [4.0, 5.0, 6.0]
    assert held.get(now=clock.t + 0.0501).tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("bad", [[1.0, float("nan"), 0.0], [float("inf"), 0, 0], [1.0, 2.0], [1, 2, 3, 4],
                                 "abc", None, [[1, 2, 3]], ["1", "x", "3"], {"x": 1}])
def test_bad_commands_are_refused_counted_and_the_held_one_stays(bad):
    held = HeldCommand(3, clock=FakeClock())
    held.put([1.0, 2.0, 3.0])
    assert held.put(bad) is False
    assert (held.accepted, held.rejected) == (1, 1)
    assert held.get().tolist() == [1.0, 2.0, 3.0]


def test_a_non_finite_stamp_is_refused():
    held = HeldCommand(1, clock=FakeClock())
    assert held.put([1.0], received=float("nan")) is False and held.rejected == 1


def test_clear_stops_at_once_and_the_next_command_resumes():
    clock = FakeClock()
    held = HeldCommand(2, clock=clock)
    held.put([1.0, 1.0])
    held.clear()
    assert held.get().tolist() == [0.0, 0.0] and not held.fresh()
    held.put([2.0, 3.0])
    assert held.get().tolist() == [2.0, 3.0]


def test_what_get_returns_is_the_callers_own():
    held = HeldCommand(2, clock=FakeClock())
    held.put([1.0, 2.0])
    v = held.get()
    v[:] = 99
    assert held.get().tolist() == [1.0, 2.0]


def test_a_reader_never_sees_half_of_one_command_and_half_of_another():
    held = HeldCommand(64, timeout=1e9)
    stop = threading.Event()

    def write():
        k = 0
        while not stop.is_set():
            held.put(np.full(64, float(k)))
            k += 1

    writer = threading.Thread(target=write)
    writer.start()
    try:
        torn = 0
        for _ in range(20000):
            v = held.get()
            torn += int(v.min() != v.max())
    finally:
        stop.set()
        writer.join()
    assert torn == 0 and held.accepted > 0


def test_a_command_and_its_tag_come_back_together_and_only_while_fresh():
    clock = FakeClock()
    held = HeldCommand(2, timeout=0.1, clock=clock)
    assert held.get_tagged()[1] is None
    held.put([1.0, 2.0], tag={"seq": 1})
    v, tag = held.get_tagged()
    assert v.tolist() == [1.0, 2.0] and tag == {"seq": 1}
    held.put([3.0, 4.0])  # untagged: the previous command's tag goes with it
    assert held.get_tagged()[1] is None
    held.put([5.0, 6.0], tag=7)
    assert held.put([float("nan"), 0.0], tag=8) is False  # refused: the held pair stays
    assert held.get_tagged()[1] == 7
    clock.t += 0.1001
    v, tag = held.get_tagged()
    assert v.tolist() == [0.0, 0.0] and tag is None  # stale
    held.put([1.0, 1.0], tag=9)
    held.clear()
    assert held.get_tagged()[1] is None


def test_a_reader_never_pairs_one_commands_values_with_anothers_tag():
    held = HeldCommand(8, timeout=1e9)
    stop = threading.Event()

    def write():
        k = 0
        while not stop.is_set():
            held.put(np.full(8, float(k)), tag=k)
            k += 1

    writer = threading.Thread(target=write)
    writer.start()
    try:
        mismatched = 0
        for _ in range(20000):
            v, tag = held.get_tagged()
            mismatched += int(tag is not None and v[0] != tag)
    finally:
        stop.set()
        writer.join()
    assert mismatched == 0 and held.accepted > 0


@pytest.mark.parametrize("n", [0, -1, 1.5, "3"])
def test_bad_lengths_are_refused(n):
    with pytest.raises(ValueError):
        HeldCommand(n)


@pytest.mark.parametrize("timeout", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_timeouts_are_refused(timeout):
    with pytest.raises(ValueError):
        HeldCommand(3, timeout=timeout)


def test_the_pacer_sleeps_to_each_deadline():
    clock = FakeClock(10.0)
    pacer = Pacer(0.001, clock=clock, sleep=clock.sleep)
    pacer.start()
    for work in (0.0002, 0.0005, 0.0009):
        clock.t += work
        pacer.wait()
    assert clock.sleeps == pytest.approx([0.0008, 0.0005, 0.0001])
    assert clock.t == pytest.approx(10.003)
    assert (pacer.cycles, pacer.overruns) == (3, 0)
    assert pacer.real_time_factor() == pytest.approx(1.0)


def test_a_late_cycle_is_an_overrun_and_the_loop_catches_up():
    clock = FakeClock(0.0)
    pacer = Pacer(0.001, clock=clock, sleep=clock.sleep)
    pacer.start()
    clock.t += 0.0035  # the first cycle took 3.5 periods
    pacer.wait()
    assert pacer.overruns == 1 and pacer.lateness() == pytest.approx(0.0025) and clock.sleeps == []
    for _ in range(2):  # cycles 2 and 3 are already due: no sleep, each an overrun
        clock.t += 0.0001
        pacer.wait()
    assert pacer.overruns == 3 and clock.sleeps == []
    clock.t += 0.0001  # cycle 4 ends at 3.8 ms, due at 4 ms: back on time
    pacer.wait()
    assert pacer.overruns == 3 and clock.sleeps == pytest.approx([0.0002])
    assert pacer.lateness() == 0.0 and pacer.max_lateness == pytest.approx(0.0025)
    assert pacer.real_time_factor() == pytest.approx(1.0)


def test_each_episode_of_overruns_is_put_down_to_a_late_wake_its_cpu_or_time_off_the_cpu():
    clock = FakeClock(0.0)
    cpu = {"t": 0.0}
    oversleep = {"s": 0.0}

    def sleep(seconds: float) -> None:  # the OS may wake the loop late
        clock.sleep(seconds + oversleep["s"])
        oversleep["s"] = 0.0

    pacer = Pacer(0.001, clock=clock, sleep=sleep, cpu_clock=lambda: cpu["t"])
    pacer.start()

    def cycle(wall: float, on_cpu: float) -> None:
        clock.t += wall
        cpu["t"] += on_cpu
        pacer.wait()

    def settle() -> None:  # short cycles until the loop is back on time
        while True:
            cycle(0.0001, 0.0001)
            if pacer.lateness() == 0.0:
                return

    oversleep["s"] = 0.0015
    cycle(0.0002, 0.0002)  # on time, but its sleep ends 1.5 ms late
    cycle(0.0001, 0.0001)  # so this one ends late: the OS's
    settle()
    cycle(0.0023, 0.0022)  # the loop's own work overran: CPU
    settle()
    cycle(0.0030, 0.0002)  # most of its wall time off the CPU (preempted or blocked)
    settle()
    assert pacer.causes == {"late_wake": 1, "cpu": 1, "off_cpu": 1}
    assert pacer.overruns > 3  # the catch-up cycles are overruns, not new episodes
    assert pacer.max_work_cpu == pytest.approx(0.0022)


def test_a_loop_far_behind_is_re_anchored_not_replayed_in_a_burst():
    clock = FakeClock(0.0)
    pacer = Pacer(0.001, clock=clock, sleep=clock.sleep, max_behind=0.25)
    pacer.start()
    clock.t += 2.0  # the process was paused for two seconds
    pacer.wait()
    assert pacer.skipped == pytest.approx(1.999)
    clock.t += 0.0002
    pacer.wait()  # the next cycle is due one period after the pause, not 2 s ago
    assert clock.sleeps == pytest.approx([0.0008]) and pacer.overruns == 1


def test_wait_before_start_is_an_error_and_the_period_must_be_positive():
    with pytest.raises(RuntimeError):
        Pacer(0.001).wait()
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            Pacer(bad)


# A thread under SCHED_FIFO with reset-on-fork: what it starts runs under the normal policy.
# In a child process, so that no thread of the test run is left real-time.
_PRIORITY_PROBE = """
import json, multiprocessing, os, threading
from teleprim.interfaces.live import normal_priority, real_time_priority

def policy():
    return os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)

def child(q):
    q.put(policy())

if __name__ == "__main__":
    out = {}
    def serve(reset):
        out["got"] = real_time_priority(9, reset_on_fork=reset)
        out["self"] = policy() == os.SCHED_FIFO
        seen = []
        t = threading.Thread(target=lambda: seen.append(policy()))
        t.start(); t.join()
        out["thread"] = seen[0] == os.SCHED_FIFO
        q = multiprocessing.get_context("spawn").Queue()
        p = multiprocessing.get_context("spawn").Process(target=child, args=(q,))
        p.start(); out["process"] = q.get(timeout=60) == os.SCHED_FIFO; p.join()
        out["back"] = normal_priority() == "normal" and policy() == os.SCHED_OTHER
    res = {}
    for reset in (True, False):
        t = threading.Thread(target=serve, args=(reset,)); t.start(); t.join()
        res[str(reset)] = dict(out)
    print(json.dumps(res))
"""


def test_a_real_time_thread_with_reset_on_fork_starts_normal_threads_and_processes(tmp_path):
    import json
    import subprocess
    import sys

    script = tmp_path / "probe.py"
    script.write_text(_PRIORITY_PROBE)
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    res = json.loads(run.stdout)
    if res["True"]["got"] != "fifo":
        pytest.skip("SCHED_FIFO is not allowed here (needs root, CAP_SYS_NICE or an rtprio limit)")
    assert res["True"] == {"got": "fifo", "self": True, "thread": False, "process": False, "back": True}
    # Without the flag both inherit it (what serve's --priority wants for its DDS threads).
    assert res["False"] == {"got": "fifo", "self": True, "thread": True, "process": True, "back": True}


def test_no_priority_leaves_the_thread_as_it_is():
    import os

    before = os.sched_getscheduler(0)
    assert real_time_priority(None) == "normal" and os.sched_getscheduler(0) == before
