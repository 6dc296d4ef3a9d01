"""Agent-sync without a tracking halt while the operator shares control
(``AgentSynchronized(shared_halt=False)``, the default since stop 25;
docs/held_out_clock.md section 17).

The agent-synchronized clock is the operator's, estimated from the operator's axes. A tracking
halt (the slave more than the tracking threshold from the DMP's state on the agent's axes)
held it: at twice the recording's pace the lead moves the clock faster than the rig's
250 mm/s lets the agent's x follow, and the halt held the clock for 0.34 s while the
operator went 0.13 of a cycle on, so that x was 20 mm short of the hole when the operator
lowered. The case is ``bench/sharing_quality.py --settings default``'s seed 155 (bench seed
155), y at 2x: the generator's seed 155, 4 demos learned, the fifth retimed to the learned
cycle and replayed at 2x."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import teleprim
from teleprim.data.demos import Demo
from teleprim.errors import ArgumentError
from teleprim.sharing.agents import AgentSynchronized
from teleprim.sharing.loop import TRACKING_THRESHOLD, VELOCITY_LIMIT
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import run_session

DT = 1e-3


@pytest.fixture(scope="module")
def operator_y(synth1, rhythmic):
    """The held-out fifth demo retimed to the learned cycle."""
    d = synth1.demos[4]
    t = d.t - d.t[0]
    return Demo(t=t * rhythmic.phase.duration / t[-1], X=d.X, names=d.names, source="held-out")


def _drive(model, demo: Demo, speed: float, stuck: np.ndarray | None, seconds: float = 1.2, **options):
    """An agent-sync agent (operator on y, the rig's limits) over ``seconds``: y replays ``demo``
    at ``speed``; the agent's axes follow its commands, or stay at ``stuck`` (a slave that
    cannot follow). Returns the clock and the halt flag of every cycle."""
    agent = AgentSynchronized(model, ["y"], velocity_limit=VELOCITY_LIMIT, tracking_threshold=TRACKING_THRESHOLD,
                              **options)
    x = demo.X[0].copy()
    agent.reset(x)  # the start rule reads every axis: both start from the demo's start
    if stuck is not None:
        x[[0, 2]] = stuck
    clocks, halted = [], []
    for i in range(1, int(round(seconds / DT)) + 1):
        v = agent.step(x, DT)
        assert np.all(np.isfinite(v)) and np.all(np.abs(v) <= VELOCITY_LIMIT + 1e-9)
        if stuck is None:
            x = x + v * DT
        x[1] = np.interp(i * DT * speed, demo.t, demo.X[:, 1])
        clocks.append(agent.s)
        halted.append(agent.halted)
    return np.array(clocks), np.array(halted)


@settings(max_examples=6, deadline=None)
@given(offset=st.tuples(st.floats(-40.0, 40.0), st.floats(-40.0, 40.0)), speed=st.floats(0.7, 2.5))
def test_the_shared_clock_is_the_operators_alone(rhythmic, operator_y, offset, speed):
    """While shared, the agent's clock follows the operator's axes alone: after the start, a
    slave whose other axes cannot follow (stuck anywhere) gives the same clock, bit for bit,
    as one that follows, and no halt; with ``shared_halt`` the stuck slave halts the clock."""
    followed, h_followed = _drive(rhythmic, operator_y, speed, None)
    stuck = operator_y.X[0, [0, 2]] + np.array(offset) + np.where(np.array(offset) >= 0, 5.0, -5.0)
    blocked, h_blocked = _drive(rhythmic, operator_y, speed, stuck)
    assert not h_followed.any() and not h_blocked.any()
    assert followed.tobytes() == blocked.tobytes()
    held, h_held = _drive(rhythmic, operator_y, speed, stuck, shared_halt=True)
    assert h_held.mean() > 0.9  # the slave is always > 5 mm off: halted from the first steps
    assert abs(held[-1] - held[0]) < 0.5 * abs(blocked[-1] - blocked[0])


@pytest.mark.parametrize("shared_halt", [False, True])
def test_in_autonomy_a_halt_holds_the_clock_for_retry_seconds(rhythmic, shared_halt):
    """Full autonomy runs the agent's own clock: a slave that cannot follow halts it (with or
    without ``shared_halt``), for ``retry`` s; then it goes on at the learned pace while the
    slave stays blocked, and a slave that follows again can halt it anew."""
    retry = 0.3
    agent = AgentSynchronized(rhythmic, ["y"], tracking_threshold=1.0, retry=retry, shared_halt=shared_halt)
    stuck = np.array(rhythmic.start, dtype=float)
    agent.reset(stuck)
    agent.set_autonomous(True)
    clocks, halted = [], []
    for _ in range(1000):
        agent.step(stuck, DT)  # the slave never moves
        clocks.append(agent.s)
        halted.append(agent.halted)
    clocks, halted = np.array(clocks), np.array(halted)
    first = int(np.argmax(halted))
    assert first < 100  # the DMP leaves the stuck slave at once
    n = int(round(retry / DT))
    assert halted[first:first + n - 1].all() and np.ptp(clocks[first:first + n - 1]) == 0.0
    assert not halted[first + n + 1:].any()  # given up: the learned pace while blocked
    rate = np.diff(clocks[first + n + 1:]) / DT
    assert rate == pytest.approx(rhythmic.phase.omega, rel=1e-9)
    # The slave follows the DMP again (the block gone), then is stuck again: a new halt.
    x = stuck.copy()
    for _ in range(300):
        x = x + agent.step(x, DT) * DT
    assert not agent.halted
    for _ in range(100):
        agent.step(x, DT)
    assert agent.halted


def test_a_blocked_autonomy_goes_on_with_the_task(rhythmic):
    """In autonomy, a slave blocked for good (the peg held against an obstacle) holds the
    clock for ``retry`` s, not for ever: the run goes on to its end (held 105 y auto@0.5 of
    ``bench/sharing_quality.py`` pressed for 68 s into the block; docs/held_out_clock.md
    section 17.5)."""
    agent = AgentSynchronized(rhythmic, ["y"], velocity_limit=VELOCITY_LIMIT, tracking_threshold=TRACKING_THRESHOLD)
    x = np.array(rhythmic.start, dtype=float)
    agent.reset(x)
    agent.set_autonomous(True)
    floor = x[1] - 5.0  # the slave's y cannot go below this
    s0 = agent.s
    for _ in range(int(round(1.5 * rhythmic.phase.duration / DT))):
        v = agent.step(x, DT)
        assert np.all(np.isfinite(v)) and np.all(np.abs(v) <= VELOCITY_LIMIT + 1e-9)
        x = x + v * DT
        x[1] = max(x[1], floor)
    assert abs(agent.s - s0) > 2 * np.pi  # more than a whole cycle went by


@pytest.fixture(scope="module")
def default155():
    from teleprim.data.synth import synthesize

    ds = synthesize(5, seed=155, rate=100.0)
    model = teleprim.learn(ds.demos[:4], kind="rhythmic")
    op = ds.demos[4]
    t = op.t - op.t[0]
    return ds.rig, model, Demo(t=t * model.phase.duration / t[-1], X=op.X, names=op.names, source=op.source)


@pytest.mark.parametrize("axes", [("y",), ("y", "z")])
def test_a_fast_operator_is_not_left_behind_by_a_halt(default155, axes):
    """default 155 at 2x: every hole and no collision with the default; with the halt while
    shared (stops 1-24, with their lead pace and tracking gain), the agent's x is short of
    hole 1 when the operator lowers."""
    rig, model, op = default155
    ok = run_session(model, "agent-sync", rig, ReplayOperator(op, 2.0), axes).metrics()
    assert ok["success"] and ok["collisions"] == 0 and ok["holes_inserted"] == [0, 1, 2, 3]
    assert ok["clock"]["relative_slope"] == pytest.approx(2.0, rel=0.1)
    old = run_session(model, "agent-sync", rig, ReplayOperator(op, 2.0), axes,
                      agent_options={"shared_halt": True, "lead_pace": 8.0, "tracking_gain": 10.0}).metrics()
    assert not old["success"] and old["collisions"] >= 1


@pytest.mark.parametrize("bad", ["yes", 1, None, 0.0])
def test_shared_halt_refuses_what_is_not_a_bool(rhythmic, bad):
    with pytest.raises(ArgumentError, match="shared_halt must be true or false"):
        AgentSynchronized(rhythmic, ["y"], shared_halt=bad)
