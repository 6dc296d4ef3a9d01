"""The console's real-time loop (ConsoleSession), driven from Python as the server drives it:
its own process at 1 kHz on the wall clock, commands held, stale commands stopped, a lost
operator held, bad input refused and counted. No network."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from teleprim.data.synth import synth_rig
from teleprim.errors import TeleprimError
from teleprim.interfaces.console.runtime import (
    PUBLISH_EVERY,
    ConsoleSession,
    SteppedSession,
)
from teleprim.sharing.clocks import REAL_TIME

X, Y, Z = 0, 1, 2


@pytest.fixture(scope="module")
def rig():
    return synth_rig()


@pytest.fixture(scope="module")
def live(rig):
    """One human-only session for the module (its process takes seconds to start)."""
    session = ConsoleSession(rig)
    session.start()
    try:
        yield session
    finally:
        session.close()


@pytest.fixture(scope="module")
def shared(rig, rhythmic):
    """A session with a learned model, in human-sync (its clock runs at the learned pace)."""
    session = ConsoleSession(rig, rhythmic)
    session.start()
    try:
        session.handle({"type": "mode", "mode": "human-sync"})
        # The agent's start is built off the loop: its agent drives once it is switched to.
        wait_for(lambda: not session.state()["stats"]["agent_starts"]["pending"], timeout=60)
        yield session
    finally:
        session.close()


def hold(session: ConsoleSession, v, seconds: float, every: float = 0.02) -> None:
    """A browser holding a key: the same command every ``every`` s for ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        assert session.operator_command(v)
        time.sleep(every)


def wait_for(predicate, timeout: float = 5.0, every: float = 0.005):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    raise AssertionError("condition not met in time")


def trial(session: ConsoleSession, body) -> object:
    """Run ``body()`` inside a trial; the trial's record (SessionResult)."""
    session.handle({"type": "trial", "action": "reset"})
    session.handle({"type": "trial", "action": "start"})
    body()
    reply = session.handle({"type": "trial", "action": "stop"})
    assert reply["ok"] and reply["metrics"]["execution_time"] > 0
    return session.last_trial


def test_a_held_command_moves_the_peg_along_its_axis_at_the_commanded_speed(live):
    run = trial(live, lambda: hold(live, [40.0, 0.0, 0.0], 1.0))
    latency = wait_for(lambda: live.stats()["command_latency"]["p50"], timeout=2.0)
    assert latency < 0.005          # the server's receipt to the loop: its next cycle
    moving = (run.t > 0.1) & (run.v_operator[:, X] == 40.0)
    slope = np.polyfit(run.t[moving], run.X[moving, X], 1)[0]
    assert slope == pytest.approx(40.0, rel=0.02)            # the servo tracks it in free space
    assert np.ptp(run.X[:, Y]) < 0.01 and np.ptp(run.X[:, Z]) < 0.01   # and only that axis
    # The commands held between messages: no cycle of the second saw a stale command.
    assert moving.sum() >= 0.85 * run.t.size
    stats = live.stats()
    assert stats["real_time_factor"] == pytest.approx(1.0, abs=0.02)
    assert stats["errors"] == 0


def test_a_stale_command_stops_the_axis_within_the_timeout_and_a_cycle(live):
    def once() -> None:
        assert live.operator_command([50.0, 0.0, 0.0])
        time.sleep(0.4)

    time.sleep(0.15)       # an earlier test's last command is stale by now
    stale_before = live.stats()["stale_cycles"]
    run = trial(live, once)
    assert set(np.unique(run.v_operator[:, X])) == {0.0, 50.0}
    on = np.flatnonzero(run.v_operator[:, X] == 50.0)
    assert on.size > 0
    first, last = on[0], on[-1]
    # Held from its arrival for command_timeout (wall time), then zero: 100 ms + one 1 ms
    # cycle. Rows are on the loop's time, which lags the wall clock while the loop catches
    # up after a late cycle: by at most its largest lateness.
    held = run.t[last] - run.t[first] + 1e-3
    stats = live.stats()
    assert 0.098 <= held <= 0.1 + 1e-3 + stats["max_lateness"] + 1e-3, (held, stats)
    assert np.all(run.v_operator[last + 1:, X] == 0.0)
    after = run.t > run.t[last] + 0.02     # the servo has stopped the peg within 20 ms
    assert np.ptp(run.X[after, X]) < 0.01, np.ptp(run.X[after, X])
    assert live.stats()["stale_cycles"] > stale_before


def test_bad_commands_are_refused_and_counted_and_the_loop_goes_on(live):
    before = live.stats()
    bad = [[math.nan, 0.0, 0.0], [math.inf, 0.0, 0.0], [0.0, -math.inf, 0.0], [1.0, 2.0], [1.0, 2.0, 3.0, 4.0],
           ["a", 0.0, 0.0], None, {"x": 1.0}, [[1.0, 2.0, 3.0]]]
    assert [live.operator_command(v) for v in bad] == [False] * len(bad)
    after = wait_for(lambda: (s := live.stats())["cycles"] > before["cycles"] + 50 and s)
    assert after["refused_commands"] - before["refused_commands"] == len(bad)
    assert after["errors"] == 0
    # Alive and obeying: a good command still moves the peg.
    x0 = live.state()["position"]["x"]
    hold(live, [-30.0, 0.0, 0.0], 0.3)
    assert live.state()["position"]["x"] < x0 - 5.0
    # Handing the loop something it cannot do is answered with an error, not a crash.
    for message in ({"type": "mode", "mode": "agent-sync"}, {"type": "autonomy", "on": True},
                    {"type": "trial", "action": "stop"}, {"type": "trial", "action": "jump"},
                    {"type": "authority", "gamma": {"x": 0.5}}, {"type": "warp"}, {"type": "learn"},
                    {"type": "record", "action": "start"}, {"type": "study", "action": "next"}):
        with pytest.raises(TeleprimError):
            live.handle(message)
    # The pipe to the loop process: a message of no known kind is counted and dropped.
    live._link._send(("bogus", 1))
    live._link._send(("call", -1, "no-such-call", ()))
    assert wait_for(lambda: live.stats()["unknown_messages"] == 1)
    assert wait_for(lambda: live.stats()["cycles"] > after["cycles"] + 100)
    assert live.stats()["errors"] == 0 and live.state()["mode"] == "human-only"


def test_operator_lost_stops_every_axis_and_holds_the_clock_then_the_session_goes_on(shared):
    shared.handle({"type": "autonomy", "on": True})   # the agent drives, its clock at the learned pace
    hold(shared, [0.0, 0.0, 0.0], 0.3)
    s0 = shared.state()["clock"]["s"]
    hold(shared, [0.0, 0.0, 0.0], 0.3)
    moving = shared.state()
    assert moving["clock"]["s"] > s0
    assert moving["operator_connected"] and moving["autonomous"]

    shared.operator_lost()
    time.sleep(0.05)
    held = shared.state()
    samples = []
    for _ in range(20):
        time.sleep(0.015)
        samples.append(shared.state())
    assert not held["operator_connected"]
    assert {st["clock"]["s"] for st in samples} == {held["clock"]["s"]}      # the clock holds
    for st in samples:
        assert st["position"] == pytest.approx(held["position"], abs=1e-6)    # nothing moves
        assert st["velocity"] == {"x": 0.0, "y": 0.0, "z": 0.0}
        assert st["t"] >= held["t"]
    assert samples[-1]["t"] - held["t"] > 0.2                                 # the loop runs on
    assert samples[-1]["stats"]["absent_cycles"] > held["stats"]["absent_cycles"]

    # An operator connects (the server says so before any command): the agent goes on.
    shared.operator_present()
    present = wait_for(lambda: (s := shared.state())["operator_connected"] and s)
    assert wait_for(lambda: shared.state()["clock"]["s"] > present["clock"]["s"])
    shared.operator_lost()
    wait_for(lambda: not shared.state()["operator_connected"])
    held = shared.state()

    # Reconnected: the first command and the agent goes on from where it held (the rate is
    # the clock's slope over the last 0.5 s).
    hold(shared, [0.0, 0.0, 0.0], 0.7)
    back = shared.state()
    assert back["operator_connected"]
    assert back["clock"]["s"] > held["clock"]["s"]
    assert back["clock"]["rate"] == pytest.approx(back["clock"]["learned_rate"], rel=0.2)
    assert back["autonomous"] and back["stats"]["errors"] == 0
    shared.handle({"type": "autonomy", "on": False})


def test_mode_authority_and_autonomy_change_between_cycles(shared):
    shared.handle({"type": "mode", "mode": "agent-sync"})
    shared.handle({"type": "authority", "gamma": {"x": 1.0, "y": 1.0}})
    state = wait_for(lambda: (s := shared.state())["operator_axes"] == ["x", "y"] and s)
    assert state["mode"] == "agent-sync" and state["gamma"] == {"x": 1.0, "y": 1.0, "z": 0.0}
    shared.handle({"type": "authority", "gamma": {"z": 0.5}})
    assert wait_for(lambda: shared.state()["gamma"]["z"] == 0.5)
    with pytest.raises(TeleprimError, match="operator axis"):
        shared.handle({"type": "authority", "gamma": {"x": 0.0, "y": 0.0}})
    with pytest.raises(TeleprimError):
        shared.handle({"type": "authority", "gamma": {"q": 1.0}})
    hold(shared, [0.0, 0.0, 0.0], 0.05)
    shared.handle({"type": "autonomy", "on": True})
    assert wait_for(lambda: shared.state()["autonomous"])
    shared.handle({"type": "autonomy", "on": False})
    assert wait_for(lambda: not shared.state()["autonomous"])
    shared.handle({"type": "mode", "mode": "human-sync"})
    state = wait_for(lambda: (s := shared.state())["mode"] == "human-sync" and s)
    assert state["stats"]["errors"] == 0


def test_state_and_scene_are_json_and_hold_the_protocol_fields(live, rig):
    state = json.loads(json.dumps(live.state()))
    for key in ("t", "trial_time", "position", "velocity", "v_operator", "v_agent", "force", "force_threshold",
                "mode", "gamma", "operator_axes", "autonomous", "clock", "holes_inserted", "n_holes",
                "collisions", "recording", "demos", "trial", "learn", "study", "operator_connected", "watchers",
                "stats"):
        assert key in state, key
    assert set(state["position"]) == {"x", "y", "z"} and state["n_holes"] == rig.n_holes
    assert state["learn"]["status"] == "idle" and state["study"] is None
    for key in ("cycles", "overruns", "real_time_factor", "max_lateness", "rejected_commands", "stale_cycles"):
        assert key in state["stats"], key
    scene = json.loads(json.dumps(live.scene()))
    assert scene["names"] == ["x", "y", "z"] and scene["units"] == "mm"
    assert [h["centre"] for h in scene["holes"]] == [[a, 0.0, b] for a, b in rig.holes.tolist()]
    assert scene["model"] is None and scene["velocity_limit"] == 250.0
    lo, hi = np.array(scene["workspace"]["lo"]), np.array(scene["workspace"]["hi"])
    assert np.all(lo < hi) and np.all((lo <= scene["start"]) & (scene["start"] <= hi))


def test_the_velocity_limit_bounds_what_the_slave_is_sent(rig):
    with SteppedSession(rig, velocity_limit=100.0) as session:
        session.operator_command([1e9, -1e9, 0.0])
        session.run(0.05)
        state = session.state()
        assert state["velocity"] == {"x": 100.0, "y": -100.0, "z": 0.0}


def test_no_command_carries_the_peg_out_of_the_box_the_page_draws(rig):
    with SteppedSession(rig) as session:
        box = session.scene()["workspace"]
        for _ in range(20):          # +x at the limit for 1 s: far past the face (the start is 129 mm short)
            session.operator_command([1e9, 0.0, 0.0])
            session.run(0.05)
        x = session.state()["position"]["x"]
        assert box["hi"][X] - 1.0 < x <= box["hi"][X] + 0.5, (x, box)
        assert session.stats()["workspace_clips"] > 0
        session.operator_command([-50.0, 0.0, 0.0])   # back in: never held at the face
        session.run(0.05)
        assert session.state()["position"]["x"] < x - 1.0


def test_a_stepped_session_stops_a_stale_command_after_exactly_the_timeout(rig):
    with SteppedSession(rig) as session:
        session.handle({"type": "trial", "action": "start"})
        session.operator_command([20.0, 0.0, 0.0])
        session.run(0.3)
        session.handle({"type": "trial", "action": "stop"})
        run = session.last_trial
        on = np.flatnonzero(run.v_operator[:, X] != 0.0)
        assert on.size == 101        # held from its arrival to 100 ms later, inclusive
        assert session.stats()["real_time_factor"] is None       # no wall clock here


def test_close_ends_the_loop_process_and_is_idempotent(rig):
    session = ConsoleSession(rig)
    session.start()
    process = session._link._process
    assert process.is_alive() and session.state()["stats"]["scheduling"] in ("fifo", "normal")
    assert session.stats()["loop_alive"]
    session.close()
    session.close()
    assert not process.is_alive() and not session.stats()["loop_alive"]
    assert not session.operator_command([1.0, 0.0, 0.0])
    with pytest.raises(TeleprimError, match="closed"):
        session.handle({"type": "trial", "action": "start"})
    with pytest.raises(TeleprimError, match="closed"):
        session.start()


def test_bad_arguments_are_refused_before_anything_starts(rig):
    for kwargs in ({"dt": 0.0}, {"dt": 0.5}, {"velocity_limit": math.nan}, {"command_timeout": -1.0},
                   {"slave": "nope"}, {"start": [0.0, 1.0]}, {"start": [math.nan, 0.0, 0.0]}):
        with pytest.raises(TeleprimError):
            ConsoleSession(rig, **kwargs)
    assert PUBLISH_EVERY * 1e-3 <= 1 / 60     # snapshots faster than the page's 60 Hz


# --- what a trial counts and keeps -------------------------------------------------------------

def drive(session: SteppedSession, target, seconds: float = 1.5, gain: float = 10.0) -> None:
    """A scripted operator at 100 Hz toward ``target`` (x, y, z), within 60 mm/s."""
    target = np.asarray(target, float)
    for _ in range(int(seconds / 0.01)):
        p = session.state()["position"]
        v = np.clip(gain * (target - np.array([p["x"], p["y"], p["z"]])), -60.0, 60.0)
        assert session.operator_command(v.tolist())
        session.run(0.01)


def into_hole_and_out(session: SteppedSession, hole, collide: bool = False) -> None:
    """Down into ``hole`` (x, z) and back up; with ``collide`` first onto the plate beside it."""
    x, z = hole
    if collide:
        drive(session, [x + 15.0, 20.0, z], 1.0)
        drive(session, [x + 15.0, -3.0, z], 1.0)     # the plate's top is at 0: a collision
        drive(session, [x + 15.0, 20.0, z], 1.0)
    drive(session, [x, 20.0, z], 1.0)
    drive(session, [x, -12.0, z], 1.5)
    drive(session, [x, 20.0, z], 1.5)


def test_holes_and_collisions_are_the_running_trials_not_the_recordings(rig, tmp_path):
    hole0 = rig.holes[0].tolist()
    with SteppedSession(rig, data_dir=tmp_path / "data") as session:
        session.handle({"type": "record", "action": "start"})
        assert session.state()["counts_of"] == "recording"
        into_hole_and_out(session, hole0, collide=True)
        recorded = session.state()
        assert recorded["holes_inserted"] == [0] and recorded["collisions"] >= 1
        reply = session.handle({"type": "record", "action": "stop"})
        assert reply["holes_inserted"] == [0] and reply["collisions"] == recorded["collisions"]
        # No trial yet: nothing of the recording is shown as a trial's.
        state = session.state()
        assert (state["holes_inserted"], state["collisions"], state["counts_of"]) == ([], 0, None)

        session.handle({"type": "trial", "action": "start"})
        session.run(0.02)
        state = session.state()
        assert (state["holes_inserted"], state["collisions"], state["counts_of"]) == ([], 0, "trial")
        into_hole_and_out(session, hole0)
        assert session.state()["holes_inserted"] == [0] and session.state()["collisions"] == 0
        reply = session.handle({"type": "trial", "action": "stop"})
        assert reply["metrics"]["holes_inserted"] == [0] and reply["metrics"]["collisions"] == 0
        # Ended: the trial's counts stay on show until the next trial, reset or recording.
        state = session.state()
        assert (state["holes_inserted"], state["collisions"], state["counts_of"]) == ([0], 0, "last trial")

        # A recording after the trial counts its own: the same hole again, from zero.
        session.handle({"type": "record", "action": "start"})
        session.run(0.02)
        assert session.state()["holes_inserted"] == [] and session.state()["counts_of"] == "recording"
        into_hole_and_out(session, hole0)
        assert session.state()["holes_inserted"] == [0]
        session.handle({"type": "record", "action": "stop"})
        assert session.state()["counts_of"] == "last trial"
        session.handle({"type": "trial", "action": "reset"})
        session.run(0.02)
        state = session.state()
        assert (state["holes_inserted"], state["collisions"], state["counts_of"]) == ([], 0, None)


def test_a_finished_trial_is_saved_as_run_csv_and_mcap(rig, tmp_path):
    from mcap.reader import make_reader

    data = tmp_path / "data"
    (data / "trials").mkdir(parents=True)
    (data / "trials" / "trial_007.csv").write_text("an earlier session's trial\n")
    with SteppedSession(rig, data_dir=data) as session:
        session.handle({"type": "trial", "action": "start"})
        drive(session, [-40.0, 20.0, -30.0], 0.8)
        session.handle({"type": "trial", "action": "stop"})
        run = session.last_trial
        files = session.state()["trial"]["last"]["files"]
    csv_path, mcap_path = data / "trials" / "trial_008.csv", data / "trials" / "trial_008.mcap"
    assert files == [str(csv_path), str(mcap_path)]          # after the earlier one, not over it
    assert (data / "trials" / "trial_007.csv").read_text() == "an earlier session's trial\n"
    assert sorted(p.name for p in (data / "trials").iterdir()) == ["trial_007.csv", "trial_008.csv",
                                                                  "trial_008.mcap"]   # no temporary left
    header, columns = run.columns()
    lines = csv_path.read_text().splitlines()
    assert lines[0].split(",") == header and len(lines) == 1 + run.t.size
    rows = np.array([line.split(",")[:5] for line in lines[1:]], float)   # t, s, x, y, z
    assert np.allclose(rows[:, 2:], run.X, atol=1e-6) and np.allclose(rows[:, 0], run.t)
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        clock = [json.loads(m.data) for _, ch, m in reader.iter_messages(topics=["/teleprim/clock"])]
    assert {"/teleprim/scene", "/tf", "/teleprim/peg_pose", "/teleprim/clock", "/teleprim/force",
            "/teleprim/v_operator", "/teleprim/v_agent", "/teleprim/velocity"} == set(counts)
    assert counts["/teleprim/clock"] == run.t.size == len(lines) - 1 and run.t.size > 700
    assert counts["/teleprim/scene"] == 1 and counts["/tf"] == run.t.size
    assert all(c["s"] is None for c in clock)     # human-only: no agent's clock


def _loop_copy(model):
    """The model as the loop process rebuilds it (from its file dict)."""
    from teleprim.io import json_ready
    from teleprim.learning.model import Primitive

    return Primitive.from_dict(json_ready(model.to_dict()))


def test_an_agents_start_runs_off_the_loop_and_switches_between_two_cycles(rig, rhythmic):
    """A mode change during a running session: the agent-synchronized start (its start-phase
    inference, a few hundred ms) is built outside the loop, whose cycles stay on time; the
    agent's axes wait at zero meanwhile; after the switch the loop commands, to the bit, what
    a controller configured directly (its clock started where the start was asked for, its
    DMP state at rest where the slave is at the switch) commands from the same positions."""
    from teleprim.sharing.controller import SharedController

    session = ConsoleSession(rig, rhythmic)
    session.start()
    try:
        session.operator_present()  # no command: zero on the operator's axis, the agent steps
        started = lambda: not session.state()["stats"]["agent_starts"]["pending"]  # noqa: E731
        session.handle({"type": "mode", "mode": "human-sync"})
        wait_for(started, timeout=60)
        session.handle({"type": "trial", "action": "start"})
        wait_for(started, timeout=60)
        time.sleep(0.3)  # the human-sync agent moves the peg
        session.handle({"type": "mode", "mode": "agent-sync"})
        time.sleep(0.05)
        wait_for(started, timeout=60)
        time.sleep(0.3)
        stats = session.state()["stats"]
        session.handle({"type": "trial", "action": "stop"})
        run = session.last_trial
    finally:
        session.close()
    assert stats["agent_starts"]["failed"] == 0 and stats["errors"] == 0
    # Two waits for an agent: the trial's start (its human-sync agent anew), the mode change.
    waiting = np.flatnonzero(np.isnan(run.s))
    runs = np.split(waiting, np.flatnonzero(np.diff(waiting) > 1) + 1)
    assert len(runs) == 2 and runs[0][0] == 0, [(int(r[0]), int(r[-1])) for r in runs]
    first, k = int(runs[1][0]), int(runs[1][-1]) + 1
    # The loop cycled on while the start was built (inline, the start-phase inference stalled
    # one cycle for 75-350 ms and no cycle waited): tens of cycles, each its own time. How late
    # a cycle may be on a shared host is bench/console.py's to measure, not this test's.
    assert k - first >= 10 and np.all(np.diff(run.t[first:k + 1]) > 0)
    assert k < run.s.size - 100  # agent-sync after the switch
    assert not np.any(run.v_agent[first:k]) and not np.any(run.v_operator[first:k])
    direct = SharedController(_loop_copy(rhythmic), "agent-sync", ("y",), clock_settings=REAL_TIME)
    direct.reset(run.X[first])
    direct.resume(run.X[k])
    zero = np.zeros(3)
    for i in range(k, run.s.size):
        step = direct.step(run.X[i], zero, session.dt)
        assert step.s == run.s[i] and np.array_equal(step.v_agent, run.v_agent[i]), i


def test_a_stepped_session_runs_no_cycle_without_its_agent(rig, rhythmic):
    """A stepped session builds each start at once: the clock is never NaN across a mode
    change, and the run equals a controller configured directly at the change."""
    from teleprim.sharing.controller import SharedController

    session = SteppedSession(rig, rhythmic)
    session.operator_present()
    session.handle({"type": "trial", "action": "start"})
    session.run(0.2)
    session.handle({"type": "mode", "mode": "human-sync"})
    session.run(0.2)
    session.handle({"type": "trial", "action": "stop"})
    run = session.last_trial
    assert not np.isnan(run.s).any()
    k = int(round(0.2 / session.dt))
    direct = SharedController(_loop_copy(rhythmic), "human-sync", ("y",))
    direct.reset(run.X[k])
    for i in range(k, run.s.size):
        step = direct.step(run.X[i], np.zeros(3), session.dt)
        assert step.s == run.s[i] and np.array_equal(step.v_agent, run.v_agent[i]), i
