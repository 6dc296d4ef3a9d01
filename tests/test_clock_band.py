"""The filter's band velocity term (PhaseFilter(band_rate=), docs/held_out_clock.md section 6):
an operator who rises above the demos' carrying height where their mean path is flat, then
lowers slowly, does not leave the clock at the end of the lift.

The failure it answers (the "behind" family, traced on ``bench/sharing_quality.py --settings
hard``'s 252, y at 2x): the velocity term's sd is ``speed_error`` times the predicted speed
plus a floor of 0.15 of the axis's spread per learned cycle, so where the mean path is flat
its sd is a fraction of a mm/s. A held-out operator rising 14 mm above the demos' carry at
40-50 mm/s is then hundreds of sd from every carry phase, and only the end of the lift explains
it: the belief's forward tail is cut, and when the operator lowers slowly at its own carrying
height there is no mass where that fits; the clock stays 0.1-0.15 cycle behind."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_clock_lead import _mean_y, _sides

from teleprim.sharing.clock import ClockEstimator
from teleprim.sharing.phase_filter import PhaseFilter

from helpers import hole_bottoms

BINS = 240  # a coarse grid: the kernels run as Python in one CI step

#: The slave's y on the operator's axis in that run (mm, knots of the trace at 20 ms): down into
#: hole 0 and up out of it at the rig's 250 mm/s, then a rise 14 mm above the demos' carrying
#: height (32-39 mm) at 40-50 mm/s, a slow lowering (10-25 mm/s) to 46.6 mm, and a rest there.
#: The operator's true progress over the rest is 0.265-0.30 of the cycle.
KNOTS_T = [0.0, 0.06, 0.30, 0.32, 0.50, 0.60, 0.96, 1.00, 1.22, 1.80]
KNOTS_Y = [39.0, 36.0, -15.0, -15.0, 30.0, 37.5, 51.0, 51.0, 46.6, 46.6]


@pytest.fixture(scope="module")
def hard252():
    """The model of ``bench/sharing_quality.py``'s hard generator seed 252 (a tuning seed)."""
    import teleprim
    from teleprim.data import synth_hard

    ds = synth_hard.synthesize_hard(4, seed=252, rate=100.0)
    return teleprim.learn(ds.demos, kind="rhythmic"), ds.demos[0].X[0]


def _after_the_rise(model, x0, filter_options):
    """The agent-synchronized default clock on the knots' operator (y alone, x and z at the
    demo's start): the estimate's furthest over the rest and the agent's clock at its end
    (cycles)."""
    from teleprim.sharing.agents import AgentSynchronized

    clock = ClockEstimator(model, [1], **{**AgentSynchronized.CLOCK_DEFAULTS,
                                          "filter_options": {"bins": BINS, **filter_options}})
    t = np.arange(1, 1801) * 1e-3
    y = np.interp(t, KNOTS_T, KNOTS_Y)
    clock.start(np.array([x0[0], y[0], x0[2]]))
    out, est = 0.0, -1.0
    for tk, yk in zip(t, y):
        out = clock.update(np.array([x0[0], yk, x0[2]]), 1e-3) / (2 * np.pi)
        if tk >= KNOTS_T[-2]:
            est = max(est, clock.filter.state.estimate % 1.0)
    return est, out % 1.0


@pytest.mark.parametrize("band_rate", [5.0, 10.0])
def test_a_rise_above_the_carry_then_a_slow_lowering_leaves_the_clock_on_the_carry(hard252, band_rate):
    model, x0 = hard252
    est, agent = _after_the_rise(model, x0, {"band_rate": band_rate})
    assert est > 0.2  # on the carry (the truth: 0.27-0.30), not at the end of the lift (0.10-0.14)
    assert agent > 0.28


def test_the_former_velocity_term_leaves_the_clock_at_the_end_of_the_lift(hard252):
    """The mechanism, shown: without the band term the same operator leaves the estimate at
    the end of the lift and the agent's clock where the lead stops, 0.06 or more behind."""
    model, x0 = hard252
    est, agent = _after_the_rise(model, x0, {"band_rate": 0.0})
    assert est < 0.16
    assert agent < 0.24


def test_the_band_term_is_the_bands_rate_at_the_pace(hard252):
    """Its variance: (band_rate / duration)**2 times the position's (band plus position noise),
    times the pace squared; nothing in a hesitation, and the former term with band_rate 0."""
    model, _ = hard252
    f = PhaseFilter(model, [1], bins=BINS, band_rate=10.0)
    expect = (10.0 / f.duration) ** 2 * (f.var + f.pos_noise2[:, None])
    np.testing.assert_allclose(f.band_vel2, expect)
    assert PhaseFilter(model, [1], bins=BINS, band_rate=0.0).band_vel2.size == 0
    assert PhaseFilter(model, [1], bins=BINS).band_rate == 0.0  # the default: the former term
    with pytest.raises(ValueError):
        PhaseFilter(model, [1], bins=BINS, band_rate=-1.0)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(hole=st.integers(0, 3), level=st.floats(0.3, 0.75), speed=st.floats(15.0, 80.0))
def test_with_the_band_term_lowering_and_lifting_stay_on_their_sides(rhythmic, monkeypatch, hole, level, speed):
    """Issue 11's property with the band term on (``band_rate`` 5, the setting measured in
    docs/held_out_clock.md section 6; section 4.2's grid of 192 cases passes whole with it, at
    10 one case, hole 2 at 15 mm/s and 0.75 of its depth, puts the lowering estimate on the
    bottom, the agent's clock before it): a single-axis operator lowering or lifting through
    one height leaves the estimate on the descent or on the withdrawal."""
    from teleprim.sharing.agents import AgentSynchronized

    monkeypatch.setattr(AgentSynchronized, "CLOCK_DEFAULTS",
                        {**AgentSynchronized.CLOCK_DEFAULTS, "filter_options": {"band_rate": 5.0}})
    u = np.linspace(0.0, 1.0, 4001)
    y = _mean_y(rhythmic, 2 * np.pi * u)
    sides, bottom = _sides(rhythmic, (u, y, hole_bottoms(u, y, gap=0.08)), hole, level, speed)
    assert sides[-1.0][1] < bottom < sides[1.0][1]
    assert sides[-1.0][0] < bottom
