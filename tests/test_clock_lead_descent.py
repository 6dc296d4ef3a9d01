"""The lead through a descent into a hole (``ClockEstimator(lead_descent=)``, the
agent-synchronized default since stop 24; docs/held_out_clock.md section 16).

The hard generator's demos carry at heights that change from hole to hole, so their mean path
already sinks over a travel, before the agent's axes reach the next hole; the lead (which runs
only while the mean path on the operator's axes stays within its band of its value at the
estimate) then stopped where the path first sank, with the model's x short of the hole. An
operator that carries at its own height above that mean shows a flat y, which the filter reads
as a hesitation, and when it lowers, the clock (still there) sends the peg down short of the
hole. With ``lead_descent`` the lead goes on through the descent to the hole's gated bottom,
where the turn gate holds it until the operator has risen.

The case is ``bench/sharing_quality.py --settings hard``'s seed 343 (bench seed 143, y at 1x):
4 hard demos learned, the operator a fifth hard draw (seed 10343, no missed attempts) at its
own pace. Its recording lifts out of hole 0, rises to y = 38 mm and carries there (3.8-5.2 s)
while the mean path sinks from 38 to 22 mm, then lowers into hole 1 at x = 40 mm. The filter's
estimate stays at progress 0.126 over the carry (the trace in section 16)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleprim.errors import ArgumentError
from teleprim.sharing.agents import AgentSynchronized
from teleprim.sharing.clock import ClockEstimator

#: The filter's estimate over the carry (progress; the trace).
CARRY = 0.126


def _hard_case(seed: int):
    """``bench/sharing_quality.py``'s hard case of generator seed ``seed``: the rig, the model
    of 4 hard demos and the operator's own hard draw (seed + 10000, no missed attempts)."""
    import teleprim
    from teleprim.data import synth_hard
    from teleprim.data.demos import Demo

    ds = synth_hard.synthesize_hard(4, seed=seed, rate=100.0)
    model = teleprim.learn(ds.demos, kind="rhythmic")
    old = synth_hard.P_MISS
    try:
        synth_hard.P_MISS = 0.0
        op = synth_hard.synthesize_hard(1, seed=seed + 10_000, rate=100.0).demos[0]
    finally:
        synth_hard.P_MISS = old
    op = Demo(t=op.t - op.t[0], X=op.X, names=op.names, source=op.source)
    return ds.rig, model, op


@pytest.fixture(scope="module")
def hard343():
    return _hard_case(343)


@pytest.fixture(scope="module")
def hard363():
    return _hard_case(363)


def _clock(model, **options) -> ClockEstimator:
    return ClockEstimator(model, [1], **{**AgentSynchronized.CLOCK_DEFAULTS, **options})


def _mean(model, u):
    """The model's mean path at progress ``u``, shape (n_dofs, len(u))."""
    S = np.broadcast_to(model.phase.from_progress(np.atleast_1d(u) % 1.0).reshape(1, -1, 1),
                        (model.n_dofs, np.size(u), 1))
    return model.envelope_regressor.predict(np.ascontiguousarray(S))[..., 0]


def _target(clock: ClockEstimator, u: float) -> float:
    """The lead's target (progress, unwrapped) from an estimate at progress ``u``."""
    return clock._still_until(2 * np.pi * u) / (2 * np.pi)


def test_the_default_leads_through_the_descent_to_the_hole(hard343):
    """From the carry, the lead's target is hole 1's gated bottom, where the model's x is over
    the hole; without ``lead_descent`` it is where the sinking mean path first left its band,
    with x more than the hole's clearance (4 mm) short of it."""
    _, model, op = hard343
    assert AgentSynchronized.CLOCK_DEFAULTS["lead_descent"] == 0.25
    now, before = _clock(model), _clock(model, lead_descent=None)
    bottom = now.filter.gate.next_bottom(0, CARRY, 0.5)
    assert bottom is not None and 0.3 < bottom < 0.4
    assert _target(now, CARRY) == pytest.approx(bottom)
    u_before = _target(before, CARRY)
    assert u_before < 0.2
    x_hole = _mean(model, bottom)[0, 0]
    assert abs(_mean(model, u_before)[0, 0] - x_hole) > 4.0
    # the operator carries well above the mean path there: the premise of the case
    t = np.linspace(3.8, 5.2, 50)
    y = np.interp(t, op.t, op.X[:, 1])
    assert y.min() > _mean(model, np.linspace(u_before, bottom, 50))[1].max() - 1.0


def test_the_lead_does_not_go_on_through_a_lift(hard343):
    """At a hole's bottom the mean path departs upwards (the withdrawal): the target is the
    same with and without ``lead_descent``, before the lift."""
    _, model, _ = hard343
    now, before = _clock(model), _clock(model, lead_descent=None)
    bottom = now.filter.gate.next_bottom(0, CARRY, 0.5)
    assert _target(now, bottom) == _target(before, bottom)
    assert _target(now, bottom) < bottom + 0.05


@settings(max_examples=60, deadline=None)
@given(u=st.floats(0.0, 1.0, exclude_max=True))
def test_the_target_ends_at_a_gated_bottom_reached_by_a_descent(hard343, u):
    """From any estimate the target is the former one or later; where later, it is a gated
    bottom, within half a cycle, and the mean path from the former target down to it rises
    above its running lowest by at most 0.25 of the lead's band (the allowance)."""
    _, model, _ = hard343
    now, before = _clock(model), _clock(model, lead_descent=None)
    t_now, t_before = _target(now, u), _target(before, u)
    assert t_now >= t_before
    if t_now > t_before:
        assert now.filter.gate.next_bottom(0, t_before, 0.5) == pytest.approx(t_now)
        assert t_now - u <= 0.5 + 1e-9
        path = _mean(model, np.linspace(t_before, t_now, 400))[1]
        assert np.max(path - np.minimum.accumulate(path)) <= 0.25 * now._lead_band[0] + 0.5


def test_the_session_inserts_every_hole_with_the_default_and_collides_without(hard343):
    """The case closed-loop in the MuJoCo rig (bench/sharing_quality.py's run): all four holes
    and no collision with the default; without ``lead_descent`` the peg meets the plate short
    of hole 1 (the clock 0.08 cycle behind when the operator lowers)."""
    from teleprim.sim.operators import ReplayOperator
    from teleprim.sim.session import run_session

    rig, model, op = hard343
    now = run_session(model, "agent-sync", rig, ReplayOperator(op, 1.0), ("y",)).metrics()
    before = run_session(model, "agent-sync", rig, ReplayOperator(op, 1.0), ("y",),
                         agent_options={"lead_descent": None}).metrics()
    assert now["success"], (now["holes_inserted"], now["collisions"])
    assert not before["success"] and before["collisions"] >= 1


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), "0.25", True])
def test_a_bad_lead_descent_is_refused(hard343, bad):
    _, model, _ = hard343
    with pytest.raises(ArgumentError, match="lead_descent"):
        _clock(model, lead_descent=bad)


def test_into_autonomy_the_clock_goes_back_to_the_start_of_the_descent(hard343):
    """An agent switched to full autonomy drives the operator's axes from where the operator
    left them, above the hole: its clock goes on from the start of the descent the lead went
    on through (the former lead's target), not from the bottom; a clock that did not go on
    through a descent is left as it is."""
    _, model, _ = hard343
    clock = _clock(model)
    clock.state.s = 2 * np.pi * CARRY  # the estimate over the carry
    start, bottom = _target(_clock(model, lead_descent=None), CARRY), _target(clock, CARRY)
    assert start < bottom
    assert clock.autonomous_start(2 * np.pi * bottom) / (2 * np.pi) == pytest.approx(start)
    assert clock.autonomous_start(2 * np.pi * (start - 0.01)) / (2 * np.pi) == pytest.approx(start - 0.01)
    former = _clock(model, lead_descent=None)
    former.state.s = 2 * np.pi * CARRY
    assert former.autonomous_start(2 * np.pi * bottom) == 2 * np.pi * bottom


def test_autonomy_from_half_way_inserts_every_hole(hard363, monkeypatch):
    """``bench/sharing_quality.py --settings hard`` seed 363 (bench seed 163, held out), y at
    1x with autonomy from half-way: the switch comes while the lead is at hole 2's bottom and
    the operator's y at its carry. Going on from the bottom, the agent lifted at once with the
    peg 5 mm down and missed hole 2; from the descent's start it inserts every hole. (Stop 30's
    ``autonomous_match`` goes back from the bottom too, to where the path is at the slave: it
    alone inserts every hole as well, so the former start is run without it.)"""
    from teleprim.sim.operators import ReplayOperator
    from teleprim.sim.session import run_session

    rig, model, op = hard363
    m = run_session(model, "agent-sync", rig, ReplayOperator(op, 1.0), ("y",), autonomous_after=0.5).metrics()
    assert m["success"] and m["holes_inserted"] == [0, 1, 2, 3], (m["holes_inserted"], m["collisions"])
    monkeypatch.setattr(ClockEstimator, "autonomous_start", lambda self, s: float(s))
    m = run_session(model, "agent-sync", rig, ReplayOperator(op, 1.0), ("y",), autonomous_after=0.5,
                    agent_options={"autonomous_match": None}).metrics()
    assert 2 not in m["holes_inserted"] and m["collisions"] == 0
    m = run_session(model, "agent-sync", rig, ReplayOperator(op, 1.0), ("y",), autonomous_after=0.5).metrics()
    assert m["holes_inserted"] == [0, 1, 2, 3]
