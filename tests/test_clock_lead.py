"""The clock's lead over the still stretches of the operator's axes (ClockEstimator(lead=...)):
where the target is, how the agent's clock approaches it, and that the estimate is unchanged."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teleprim.errors import ArgumentError
from teleprim.sharing.clock import ClockEstimator

from helpers import hole_bottoms, hole_crossing

SLOW = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _mean_y(model, s):
    S = np.broadcast_to(np.asarray(s, float).reshape(1, -1, 1), (model.n_dofs, np.size(s), 1))
    return model.envelope_regressor.predict(np.ascontiguousarray(S))[..., 0][1]


@pytest.fixture(scope="module")
def travel(rhythmic):
    """The middle of the longest stretch where the mean path's y is at carrying height."""
    s = np.linspace(0.0, 2 * np.pi, 2001)
    y = _mean_y(rhythmic, s)
    high = y > 0.8 * y.max()
    best, start, run = (0, 0), None, 0
    for i, h in enumerate(high):
        if h:
            start = i if start is None else start
            run = i - start + 1
            if run > best[1]:
                best = (start, run)
        else:
            start = None
    i0, n = best
    return float(s[i0 + n // 3]), float(y[i0 + n // 3])


_CLOCKS: dict[float, ClockEstimator] = {}


@SLOW
@given(u=st.floats(0.0, 0.999), lead=st.sampled_from([0.05, 0.25, 0.5]))
def test_the_target_is_the_last_phase_before_the_mean_path_departs(rhythmic, u, lead):
    """Against a brute-force scan of the mean path: between the estimate and the target the
    path on the operator's axis stays within the band; just past it, it leaves the band."""
    c = _CLOCKS.get(lead) or _CLOCKS.setdefault(lead, ClockEstimator(rhythmic, [1], lead=lead))
    s = 2 * np.pi * u
    target = c._still_until(s)
    assert s - 1e-12 <= target <= s + np.pi + 1e-9
    band = lead * c.operator.spread[0]
    g = 2 * np.pi / 1000  # the target's grid
    y0 = _mean_y(rhythmic, 2 * np.pi * round(u * 1000) / 1000)[0]
    inside = _mean_y(rhythmic, np.arange(2 * np.pi * round(u * 1000) / 1000, target - 1e-9, g))
    assert np.all(np.abs(inside - y0) <= band + 1e-9)
    if target < s + np.pi - 2 * g:
        assert abs(_mean_y(rhythmic, [2 * np.pi * round(u * 1000) / 1000 + (target - s) + g])[0] - y0) > band


def test_the_agent_clock_leads_over_a_still_stretch_within_its_pace(rhythmic, travel):
    s_mid, y_mid = travel
    c = ClockEstimator(rhythmic, [1], lead=0.25, lead_pace=4.0)
    c.start(rhythmic.start)
    c.s = s_mid  # moved from outside: estimate and clock both
    x = np.array([0.0, y_mid, 0.0])
    target = c._still_until(s_mid)
    assert target > s_mid + 0.3  # a still stretch lies ahead
    dt, fastest = 1e-3, 4.0 * rhythmic.phase.omega
    prev = c.s
    for _ in range(300):
        out = c.update(x, dt)
        assert out >= c.state.s - 1e-12  # never behind the estimate
        assert out - prev <= max(fastest * dt, c.state.s - prev) + 1e-12  # at most lead_pace, or the estimate
        assert out >= prev  # never backwards
        prev = out
    assert c.s <= max(c._still_until(c.state.s), c.state.s) + 1e-9
    assert c.s - c.state.s > 0.1  # it did lead the estimate (at most 0.4 rad in 0.3 s)
    assert c.settings()["lead"] == 0.25


def test_without_lead_the_clock_is_the_estimate(rhythmic, travel):
    s_mid, y_mid = travel
    plain, lead = ClockEstimator(rhythmic, [1]), ClockEstimator(rhythmic, [1], lead=0.25)
    for c in (plain, lead):
        c.start(rhythmic.start)
        c.s = s_mid
    x = np.array([0.0, y_mid, 0.0])
    for _ in range(500):
        a = plain.update(x, 1e-3)
        lead.update(x, 1e-3)
        assert a == plain.state.s
    # The lead's estimate is Table 1's window estimate, unchanged by the lead.
    assert lead.state.s == pytest.approx(plain.state.s, abs=1e-12)
    assert lead.s > lead.state.s


def test_the_lead_holds_outside_the_demonstrations_and_keeps_estimating_in_a_halt(rhythmic, travel):
    s_mid, y_mid = travel
    c = ClockEstimator(rhythmic, [1], lead=0.25)
    c.start(rhythmic.start)
    c.s = s_mid
    for _ in range(200):
        c.update(np.array([0.0, y_mid, 0.0]), 1e-3)
    held = c.s
    far = np.array([0.0, 1e4, 0.0])
    for _ in range(100):
        assert c.update(far, 1e-3) == held
    est = c.state.s
    for _ in range(400):  # a tracking halt: the agent's clock holds, the estimate goes on
        assert c.observe(np.array([0.0, y_mid, 0.0]), 1e-3) == held
    assert c.state.s > est


@pytest.mark.parametrize("kwargs", [{"lead": 0.0}, {"lead": np.nan}, {"lead_pace": 0.0}])
def test_the_lead_refuses_bad_parameters(rhythmic, kwargs):
    with pytest.raises(ArgumentError):
        ClockEstimator(rhythmic, [1], **kwargs)


@pytest.fixture(scope="module")
def holes(rhythmic):
    """Per hole: the progress grid around its insertion and the mean path's y there."""
    u = np.linspace(0.0, 1.0, 4001)
    y = _mean_y(rhythmic, 2 * np.pi * u)
    return u, y, hole_bottoms(u, y, gap=0.08)


def _sides(rhythmic, holes, hole, level, speed):
    """The agent-synchronized default (the filter with the lead), y alone passing one height,
    its belief spread evenly over the hole's descent and withdrawal and the clock before both:
    after 0.1 s lowering, the estimate is on the descent, before the bottom, and the agent's
    clock not past the turn gate's bottom (the lead goes on through the descent to the gated
    bottom, ``lead_descent``; at 16 times the learned pace it reaches it within the 0.1 s);
    lifting puts the estimate past it, on the withdrawal (the agent's clock moves there at a
    bounded rate). Returns the sides, the mean path's bottom and the gate's."""
    from teleprim.sharing.agents import AgentSynchronized

    u, y, picked = holes
    i = picked[hole]
    h, lo, hi = hole_crossing(y, i, level)
    bottom = 2 * np.pi * u[i]
    sides = {}
    for sign in (-1.0, 1.0):
        clock = ClockEstimator(rhythmic, [1], **AgentSynchronized.CLOCK_DEFAULTS)
        clock.start(rhythmic.start)
        clock.s = 2 * np.pi * (u[lo] - 0.02)
        f = clock.filter
        f.relocate(clock.state.s)
        near = (f.grid >= u[lo] - 0.02) & (f.grid <= u[hi] + 0.02)
        b = np.zeros_like(f.state.belief)
        b[near, 1:] = 1.0  # every moving pace
        f.state.belief = b / b.sum()
        for k in range(1, 101):  # 0.1 s of y passing through h
            clock.update(np.array([0.0, h + sign * speed * (k - 100) * 1e-3, 0.0]), 1e-3)
        sides[sign] = (clock.s, 2 * np.pi * f.state.estimate)
    return sides, bottom, _gated_bottom(clock, bottom)


def _gated_bottom(clock, bottom):
    """The turn gate's bottom (radians) of the hole whose mean-path bottom is ``bottom``: the
    filter's own, on its progress bins, within a bin of the mean path's."""
    f = clock.filter
    gated = 2 * np.pi * f.gate.bottoms[0, :f.gate.bottom_count[0]]
    k = int(np.argmin(np.abs(gated - bottom)))
    assert abs(gated[k] - bottom) <= 2 * np.pi / f.grid.size
    return float(gated[k])


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(hole=st.integers(0, 3), level=st.floats(0.3, 0.75), speed=st.floats(15.0, 80.0))
def test_the_default_clock_puts_lowering_and_lifting_on_their_sides(rhythmic, holes, hole, level, speed):
    sides, bottom, gated = _sides(rhythmic, holes, hole, level, speed)
    assert sides[-1.0][1] < bottom < sides[1.0][1]
    assert sides[-1.0][0] <= gated


@pytest.mark.parametrize(("hole", "level", "speed"), [(1, 0.375, 20.0), (2, 0.55, 36.0), (2, 0.65, 15.0)])
def test_the_default_clock_tells_a_slow_lowering_from_lifting(rhythmic, holes, hole, level, speed):
    """The former gap (strict xfails until the filter's pace range reached down to 0.1 and its
    speed error came down to 0.25): a lowering slower than 45 mm/s fitted the withdrawal at a
    fast pace about as well as the descent at the slowest pace, and was read as lifting."""
    sides, bottom, gated = _sides(rhythmic, holes, hole, level, speed)
    assert sides[-1.0][1] < bottom < sides[1.0][1]
    assert sides[-1.0][0] <= gated


def test_the_former_filter_reads_a_slow_lowering_as_lifting(rhythmic, holes, monkeypatch):
    """The mechanism, shown: with the former pace range (0.2 to 5) and speed error (0.4) the
    same slow lowering puts the estimate past the bottom."""
    from teleprim.sharing.agents import AgentSynchronized

    former = {"paces": np.geomspace(0.2, 5.0, 11).tolist(), "speed_error": 0.4}
    monkeypatch.setattr(AgentSynchronized, "CLOCK_DEFAULTS",
                        {**AgentSynchronized.CLOCK_DEFAULTS, "filter_options": former})
    sides, bottom, _ = _sides(rhythmic, holes, 1, 0.375, 20.0)
    assert sides[-1.0][1] > bottom


@pytest.mark.parametrize(("pace", "cycles"), [(2.0, 0.5), (4.0, 0.6)])
def test_the_default_clock_keeps_a_fast_operators_pace(rhythmic, pace, cycles):
    """y alone on the mean path at 2x and 4x the learned pace (the held-out 2x replays run at
    up to 5.6x): after the first third of the run the estimate's slope is within 10 % of the
    operator's pace, and it ends within 0.05 cycle of the truth (the agent's clock may be
    further ahead: it leads over the still stretch ahead)."""
    from teleprim.sharing.agents import AgentSynchronized

    T = rhythmic.phase.duration
    n = int(cycles * T / pace / 1e-3)
    t = np.arange(1, n + 1) * 1e-3
    truth = 2 * np.pi * pace * t / T
    y = _mean_y(rhythmic, truth)
    clock = ClockEstimator(rhythmic, [1], **AgentSynchronized.CLOCK_DEFAULTS)
    start = rhythmic.envelope_regressor.predict(np.full((rhythmic.n_dofs, 1, 1), truth[0]))[:, 0, 0]
    clock.start(start)  # the slave's whole position at the start
    est, out = np.empty(n), np.empty(n)
    for k in range(n):
        out[k] = clock.update(np.array([0.0, y[k], 0.0]), 1e-3)
        est[k] = clock.state.s
    h = n // 3
    slope = np.polyfit(t[h:], est[h:], 1)[0]
    assert slope == pytest.approx(2 * np.pi * pace / T, rel=0.1)
    assert abs(est[-1] - truth[-1]) < 0.05 * 2 * np.pi
    assert np.all(out >= est - 1e-12)
