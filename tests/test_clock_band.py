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


def _after_the_rise(model, x0, filter_options, **clock_options):
    """The agent-synchronized default clock (with ``clock_options`` over it) on the knots'
    operator (y alone, x and z at the demo's start): the estimate's furthest over the rest and
    the agent's clock at its end (cycles)."""
    from teleprim.sharing.agents import AgentSynchronized

    clock = ClockEstimator(model, [1], **{**AgentSynchronized.CLOCK_DEFAULTS, **clock_options,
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
    est, agent = _after_the_rise(model, x0, {"band_rate": band_rate, "band_deviation": 0.0})
    assert est > 0.2  # on the carry (the truth: 0.27-0.30), not at the end of the lift (0.10-0.14)
    assert agent > 0.28


def test_the_former_velocity_term_leaves_the_clock_at_the_end_of_the_lift(hard252):
    """The mechanism, shown: without the band term the same operator leaves the estimate at
    the end of the lift and, with the lead of stop 17 (its band 0.25 of the spread, its pace at
    most 4 times the learned one), the agent's clock where the lead stops, 0.06 or more
    behind. The default band since stop 20 (0.6, docs/held_out_clock.md section 12) carries
    the agent's clock onto the carry here even without the band term: the two answer the same
    case from both sides."""
    model, x0 = hard252
    est, agent = _after_the_rise(model, x0, {"band_rate": 0.0}, lead=0.25, lead_pace=4.0)
    assert est < 0.16
    assert agent < 0.24
    est, agent = _after_the_rise(model, x0, {"band_rate": 0.0})
    assert est < 0.16
    assert agent > 0.28


def test_the_band_term_is_the_bands_rate_at_the_pace(hard252):
    """Its variance: (band_rate / duration)**2 times the position's (band plus position noise),
    times the pace squared; nothing in a hesitation, and the former term with band_rate 0."""
    model, _ = hard252
    f = PhaseFilter(model, [1], bins=BINS, band_rate=10.0)
    expect = (10.0 / f.duration) ** 2 * (f.var + f.pos_noise2[:, None])
    np.testing.assert_allclose(f.band_vel2, expect)
    assert PhaseFilter(model, [1], bins=BINS, band_rate=0.0).band_vel2.size == 0
    default = PhaseFilter(model, [1], bins=BINS)  # docs/held_out_clock.md section 8
    assert (default.band_rate, default.band_deviation) == (5.0, 1.0)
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
                        {**AgentSynchronized.CLOCK_DEFAULTS,
                         "filter_options": {"band_rate": 5.0, "band_deviation": 0.0}})
    u = np.linspace(0.0, 1.0, 4001)
    y = _mean_y(rhythmic, 2 * np.pi * u)
    sides, bottom, gated = _sides(rhythmic, (u, y, hole_bottoms(u, y, gap=0.08)), hole, level, speed)
    assert sides[-1.0][1] < bottom < sides[1.0][1]
    assert sides[-1.0][0] <= gated


@pytest.fixture(scope="module")
def tune55():
    """The model and the operator's y of ``bench/sharing_quality.py --settings tune``'s seed 55
    (a tuning seed): 4 demos learned, the fifth the operator's, carrying 10 % higher."""
    import teleprim
    from teleprim.data import synth

    old = {k: getattr(synth, k) for k in ("DURATION_RANGE", "HESITATION_RANGE")}
    try:
        synth.DURATION_RANGE, synth.HESITATION_RANGE = (8.0, 26.0), (0.5, 2.0)
        ds = synth.synthesize(5, seed=55, rate=100.0)
    finally:
        for k, v in old.items():
            setattr(synth, k, v)
    op = ds.demos[4]
    y = np.where(op.X[:, 1] > 0, 1.1 * op.X[:, 1], op.X[:, 1])
    return teleprim.learn(ds.demos[:4], kind="rhythmic"), op.t - op.t[0], y, op.X[0], np.asarray(ds.progress[4])


def _carry_before_hole_3(tune55, filter_options, dt=0.02):
    """The default clock on tune 55's operator replayed at 0.5x (y alone), one call per filter
    period, to 33 s: the estimate's furthest over 26-33 s (cycles), the operator's true progress
    there 0.67-0.80 (the carry before hole 3, a rest, then a slow descent of 9 mm inside the band)."""
    from teleprim.sharing.agents import AgentSynchronized

    model, ty, y, x0, progress = tune55
    clock = ClockEstimator(model, [1], **{**AgentSynchronized.CLOCK_DEFAULTS,
                                          "filter_options": {"bins": BINS, **filter_options}})
    t = np.arange(1, round(33.0 / dt) + 1) * dt
    yy = np.interp(0.5 * t, ty, y)
    clock.start(np.array([x0[0], yy[0], x0[2]]))
    furthest = -1.0
    for tk, yk in zip(t, yy):
        clock.update(np.array([x0[0], yk, x0[2]]), dt)
        if tk >= 26.0:
            furthest = max(furthest, clock.filter.state.estimate % 1.0)
    assert 0.66 < np.interp(0.5 * 26.0, ty, progress) % 1.0 < np.interp(0.5 * 33.0, ty, progress) % 1.0 < 0.81
    return furthest


def test_inside_the_band_the_band_term_is_off_and_the_carry_is_not_left_for_its_look_alike(tune55):
    """band_deviation (section 6.7): band_rate=5 alone loosened the velocity term on the carry
    before hole 3, where the operator follows the demos' band (a rest, then -5 to -7 mm/s), and
    the belief moved to the look-alike carry after the hole; the estimate went to hole 3's
    bottom (0.91) while the truth was 0.72-0.75, and in the bench run (tune 55 y x0.5) the
    lift out of hole 3 was read as the lift out of hole 0, the agent's clock +0.04 ahead, a
    collision. Scaled by the operator's own deviation, the term is off there and the estimate
    stays on the carry (furthest 0.846 on this grid, 0.852 on the default 600 bins). The former
    term (band_rate 0) is at the edge in this construction (the recording, not the slave's
    path of the bench run): 0.867 here, 0.912 on 600 bins, so it is not asserted."""
    assert _carry_before_hole_3(tune55, {"band_rate": 5.0, "band_deviation": 1.0}) < 0.88


def test_the_band_term_everywhere_leaves_the_carry_for_its_look_alike(tune55):
    """The mechanism, kept: band_rate=5 alone (band_deviation 0) puts the estimate on hole 3's
    bottom (0.912, on 240 and 600 bins) while the operator is still on the carry before it."""
    assert _carry_before_hole_3(tune55, {"band_rate": 5.0, "band_deviation": 0.0}) > 0.9


def test_the_band_term_scaled_by_the_deviation(hard252):
    """band_deviation k: the band term times min(1, dx**2 / (k**2 (var + position noise**2)));
    an operator on the mean path gets the former velocity term, one k band sd's off it the
    whole band term."""
    from teleprim.sharing.phase_filter import filter_log_evidence

    model, _ = hard252
    f = PhaseFilter(model, [1], bins=BINS, band_rate=5.0, band_deviation=1.0)
    g = BINS // 5
    sd = float(np.sqrt(f.var[0, g] + f.pos_noise2[0]))
    args = (f.mean, f.var, f.slope, f.paces, f.duration, f.pos_noise2, f.vel_floor2, f.vel_rel2, f.nu, 0.0)
    v = np.array([30.0])
    for dx, expect in ((0.0, None), (2.0 * sd, f.band_vel2)):
        x = f.mean[:, g] + dx
        scaled = filter_log_evidence(x, v, *args, f.band_vel2, 1.0)[g]
        np.testing.assert_allclose(scaled, filter_log_evidence(x, v, *args, expect)[g], rtol=1e-12)
    half = filter_log_evidence(f.mean[:, g] + 0.5 * sd, v, *args, f.band_vel2, 1.0)[g]
    quarter = filter_log_evidence(f.mean[:, g] + 0.5 * sd, v, *args, 0.25 * f.band_vel2)[g]
    np.testing.assert_allclose(half, quarter, rtol=1e-9)
    with pytest.raises(ValueError):
        PhaseFilter(model, [1], bins=BINS, band_deviation=-1.0)
