"""The lead's band where the model's mean path drifts over a travel (docs/held_out_clock.md
section 12): the hard generator's demos carry at heights that change from hole to hole, so the
mean of their carries slopes; an operator travelling at one height of its own shows a flat y
that the filter reads as a hesitation, and the lead is what carries the agent's clock on to
the next hole. With a band of 0.25 of the axis's spread the mean path left it within 0.015 of
a cycle and the agent's x stayed over the last hole; the default band (0.6) reaches past the
travel's middle.

The case is ``bench/sharing_quality.py --settings hard``'s seed 258, y at 1x (a tuning seed):
4 hard demos learned, the operator a fifth hard draw (seed 10258, no missed attempts) at its
own pace. Its recording lifts out of hole 2 to y = 25 mm at 9.6-10.0 s, rises on slowly to
42.4 mm while it travels (10.2-11.1 s), travels on at that height (11.2-12.15 s; the mean path
over the travel goes from 47.7 down to 31 mm) and lowers into hole 3 at (-40, 30) from 12.2 s,
at up to 170 mm/s."""

from __future__ import annotations

import numpy as np
import pytest

from teleprim.sharing.agents import AgentSynchronized
from teleprim.sharing.clock import ClockEstimator

#: The travel at the operator's own height, up to just before the descent (s).
TRAVEL = (11.2, 12.15)


@pytest.fixture(scope="module")
def hard258():
    import teleprim
    from teleprim.data import synth_hard

    ds = synth_hard.synthesize_hard(4, seed=258, rate=100.0)
    model = teleprim.learn(ds.demos, kind="rhythmic")
    old = synth_hard.P_MISS
    try:
        synth_hard.P_MISS = 0.0
        op = synth_hard.synthesize_hard(1, seed=10_258, rate=100.0).demos[0]
    finally:
        synth_hard.P_MISS = old
    return ds.rig, model, op


def _mean(model, u):
    """The model's mean path at progress ``u``, shape (n_dofs, len(u))."""
    S = np.broadcast_to(model.phase.from_progress(np.atleast_1d(u)).reshape(1, -1, 1), (model.n_dofs, np.size(u), 1))
    return model.envelope_regressor.predict(np.ascontiguousarray(S))[..., 0]


def _replay(op):
    """The recording's positions at 1 kHz up to the descent, and which of them are the travel."""
    t = np.arange(1, int(TRAVEL[1] * 1000) + 1) * 1e-3
    X = np.stack([np.interp(t, op.t - op.t[0], op.X[:, d]) for d in range(3)], axis=1)
    return X, (t >= TRAVEL[0]) & (t <= TRAVEL[1])


def _agent_clock(model, op, lead, **options):
    """The agent-synchronized default clock (lead ``lead``, and ``options``) on the replay; the
    agent's clock (cycles) over the travel."""
    clock = ClockEstimator(model, [1], **{**AgentSynchronized.CLOCK_DEFAULTS, "lead": lead, **options})
    X, travel = _replay(op)
    clock.start(X[0])
    out = np.array([clock.update(x, 1e-3) for x in X]) / (2 * np.pi)
    return out[travel]


def test_the_recording_travels_at_one_height_where_the_mean_path_slopes(hard258):
    """The premise: y flat within 2 mm over the travel, while the model's mean path on y
    between where the lift ends and the descent drops by more than the former band."""
    _, model, op = hard258
    X, travel = _replay(op)
    assert np.ptp(X[travel, 1]) < 2.0
    band = ClockEstimator(model, [1], lead=0.25)._lead_band[0]
    assert np.ptp(_mean(model, np.linspace(0.52, 0.62, 101))[1]) > 2 * band


def test_the_default_lead_carries_the_agent_on_towards_the_next_hole(hard258):
    """Over the travel, the agent's clock with the default band passes the phase where the
    model's x has crossed the plate's middle towards hole 3 (x < 0); with the former 0.25 (and
    the lead's pace then, at most 4 times the learned one) it stays where x is still within
    reach of hole 2 (x > 30 mm), and hole 3 is 70 mm on."""
    _, model, op = hard258
    assert AgentSynchronized.CLOCK_DEFAULTS["lead"] == 0.6
    now = _agent_clock(model, op, 0.6)
    before = _agent_clock(model, op, 0.25, lead_pace=4.0)
    assert _mean(model, now[-1])[0, 0] < 0.0
    assert _mean(model, before[-1])[0, 0] > 30.0
    assert np.all(np.diff(now) >= 0) and np.all(np.diff(before) >= 0)  # the lead never goes back


def test_the_session_inserts_hole_3_with_the_default_and_collides_with_the_former_band(hard258):
    """The same case closed-loop in the MuJoCo rig (bench/sharing_quality.py's run): all four
    holes and no collision with the default; with lead 0.25 the peg meets the plate short of
    hole 3 (the clock 0.16 cycle behind when the operator lowers)."""
    from teleprim.sim.operators import ReplayOperator
    from teleprim.sim.session import run_session

    rig, model, op = hard258
    recording = type(op)(t=op.t - op.t[0], X=op.X, names=op.names, source=op.source)
    now = run_session(model, "agent-sync", rig, ReplayOperator(recording, 1.0), ("y",)).metrics()
    before = run_session(model, "agent-sync", rig, ReplayOperator(recording, 1.0), ("y",),
                         agent_options={"lead": 0.25}).metrics()
    assert now["success"], (now["holes_inserted"], now["collisions"])
    assert not before["success"] and before["collisions"] >= 1
