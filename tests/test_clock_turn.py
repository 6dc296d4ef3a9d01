"""The filter's turn gate (PhaseFilter(turn_band=), docs/held_out_clock.md section 5): the
clock does not pass the bottom of a hole before the operator has risen from its own.

The failure it answers, (b): a belief behind the operator on a long carry, then the operator
lowers; the read-out's catch-up (and the lead over the dwell) carried the agent's clock past
the bottom onto the withdrawal while the operator was still lowering."""

from __future__ import annotations

import numpy as np
import pytest

from teleprim.sharing.clock import ClockEstimator
from teleprim.sharing.phase_filter import TurnGate, Zigzag, path_turns

from helpers import hole_bottoms, hole_crossing

BINS = 240  # a coarse grid: the kernels run as Python in one CI step


def _mean_y(model, s):
    S = np.broadcast_to(np.asarray(s, float).reshape(1, -1, 1), (model.n_dofs, np.size(s), 1))
    return model.envelope_regressor.predict(np.ascontiguousarray(S))[..., 0][1]


def test_path_turns_are_the_reversals_beyond_the_band():
    G = 400
    u = np.arange(G) / G
    # Two holes a cycle (down to -15 from 30), a 3-unit wiggle on the carry between them.
    y = 30 - 45 * np.exp(-0.5 * ((u - 0.25) / 0.03) ** 2) - 45 * np.exp(-0.5 * ((u - 0.75) / 0.03) ** 2)
    y += 3 * np.exp(-0.5 * ((u - 0.5) / 0.01) ** 2)
    ext, conf, sign = path_turns(y, 10.0, circular=True)
    assert list(sign) == [-1, 1, -1, 1]  # from the carry at u = 0: down into the first hole
    bottoms = sorted(int(e) for e, s in zip(ext, sign) if s > 0)
    assert bottoms == [100, 300]  # the minima, not the wiggle
    for e, c, s in zip(ext, conf, sign):  # confirmed where the path has come back by the band
        assert s * (y[c] - y[e]) >= 10.0
        assert s * (y[(c - 1) % G] - y[e]) < 10.0
    # The operator's zigzag over the same samples finds the same turns, in order.
    z = Zigzag(10.0)
    for v in np.tile(y, 2):
        z.observe(float(v))
    assert z.turns == [-1, 1] * 4


def test_the_gate_takes_one_operator_rise_per_bottom():
    G = 200
    grid = np.arange(G) / G
    y = 30 - 45 * np.exp(-0.5 * ((grid - 0.25) / 0.03) ** 2) - 45 * np.exp(-0.5 * ((grid - 0.75) / 0.03) ** 2)
    gate = TurnGate(y[None, :], np.array([10.0]), grid, circular=True, rising=np.array([5.0]))
    st = gate.new_state(0.1)
    assert gate.cap(st, 0.1, 0.5) == pytest.approx(0.25)  # the first bottom, nothing seen
    for v in np.linspace(30, -15, 20):  # the operator lowers: no rise yet
        gate.observe(st, np.array([v]), np.array([-50.0]))
    assert gate.cap(st, 0.1, 0.5) == pytest.approx(0.25)
    gate.observe(st, np.array([-15.0]), np.array([0.0]))  # resting at the bottom: still held
    assert gate.cap(st, 0.1, 0.5) == pytest.approx(0.25)
    gate.observe(st, np.array([-13.0]), np.array([40.0]))  # rising, not yet the band: on to the path's own rise
    rise = gate.confirmed[0][0]
    assert 0.25 < rise < 0.3 and y[int(round(rise * G))] - y[50] >= 10.0
    assert gate.cap(st, 0.1, 0.5) == pytest.approx(rise)
    for v in np.linspace(-13, 30, 20):  # lifted: the first bottom is free, the second not
        gate.observe(st, np.array([v]), np.array([0.0]))
    assert gate.cap(st, 0.1, 0.9) == pytest.approx(0.75)
    gate.advance(st, 0.25)  # held at the bottom: not passed
    assert st.taken == [-1]
    gate.advance(st, 0.3)  # past it: the rise is taken
    assert st.taken == [1]
    assert gate.cap(st, 0.3, 0.9) == pytest.approx(0.75)


def test_a_bottom_passed_while_rising_waits_for_the_rise():
    G = 200
    grid = np.arange(G) / G
    y = 30 - 45 * np.exp(-0.5 * ((grid - 0.25) / 0.03) ** 2) - 45 * np.exp(-0.5 * ((grid - 0.75) / 0.03) ** 2)
    gate = TurnGate(y[None, :], np.array([10.0]), grid, circular=True, rising=np.array([5.0]))
    st = gate.new_state(0.2)
    gate.observe(st, np.array([-15.0]), np.array([30.0]))
    rise = gate.confirmed[0][0]
    gate.advance(st, rise)  # the clock went on to the path's rise while the operator rose
    assert st.owed == [1]
    assert gate.cap(st, rise, 0.9) == pytest.approx(rise)  # no further: the rise is owed
    for v in np.linspace(-15, 30, 10):
        gate.observe(st, np.array([v]), np.array([30.0]))
    assert st.owed == [0] and st.taken == [0]  # the operator's rise, taken by the bottom passed
    assert gate.cap(st, rise, 0.9) == pytest.approx(gate.confirmed[0][1])  # still rising: the next one's rise
    gate.observe(st, np.array([30.0]), np.array([0.0]))
    assert gate.cap(st, rise, 0.9) == pytest.approx(0.75)  # at rest on the carry: the next bottom


def _behind_then_lowering(model, hole, speed, turn_band, rise=False):
    """The agent-synchronized default clock (the filter and the lead), its belief relocated
    0.03 cycle before hole ``hole``'s descent, the operator at carrying height for 0.2 s, then
    lowering at ``speed`` to 0.3 of the hole's depth and resting there 0.7 s (``rise``: then
    back up to carrying height). Returns the bottom and the largest filter clock and agent
    clock (cycles) before the operator rose, and the agent clock at the end."""
    from teleprim.sharing.agents import AgentSynchronized

    u = np.linspace(0.0, 1.0, 4001)
    y = _mean_y(model, 2 * np.pi * u)
    i = hole_bottoms(u, y, gap=0.08)[hole]
    h, lo, _hi = hole_crossing(y, i, 0.3)
    clock = ClockEstimator(model, [1], **{**AgentSynchronized.CLOCK_DEFAULTS,
                                          "filter_options": {"bins": BINS, "turn_band": turn_band}})
    clock.start(model.start)
    u0 = u[lo] - 0.03
    clock.s = 2 * np.pi * u0
    f = clock.filter
    f.relocate(clock.state.s)
    y0 = float(_mean_y(model, [2 * np.pi * u0])[0])
    ys = [y0] * 200 + list(np.arange(y0, h, -speed * 1e-3)) + [h] * 700
    n_low = len(ys)
    if rise:
        ys += list(np.arange(h, y0, speed * 1e-3)) + [y0] * 300
    top_filter = top_agent = -1.0
    out = 0.0
    for k, yk in enumerate(ys):
        out = clock.update(np.array([0.0, yk, 0.0]), 1e-3) / (2 * np.pi)
        if k < n_low:
            top_filter, top_agent = max(top_filter, f.state.u), max(top_agent, out)
    return u[i], top_filter, top_agent, out


@pytest.mark.parametrize(("hole", "speed"), [(2, 50.0), (3, 100.0)])
def test_the_clock_does_not_pass_a_bottom_the_operator_has_not_reached(rhythmic, hole, speed):
    bottom, top_filter, top_agent, _ = _behind_then_lowering(rhythmic, hole, speed, turn_band=0.5)
    tol = 1.0 / BINS  # the gate holds the clock at the bottom's bin
    assert top_filter <= bottom + tol
    assert top_agent <= bottom + tol


def test_without_the_gate_the_agent_clock_lands_past_the_bottom(rhythmic):
    """The mechanism, shown: without the gate the same case puts the agent's clock on the
    withdrawal (the lead over the dwell: the withdrawal comes back within its band of the
    height the estimate stopped at) while the operator rests above the bottom."""
    bottom, _, top_agent, _ = _behind_then_lowering(rhythmic, 2, 50.0, turn_band=None)
    assert top_agent > bottom + 2.0 / BINS


def test_the_gate_lets_the_clock_on_once_the_operator_rises(rhythmic):
    bottom, _, top_agent, end = _behind_then_lowering(rhythmic, 2, 50.0, turn_band=0.5, rise=True)
    assert top_agent <= bottom + 1.0 / BINS
    assert end > bottom + 0.02  # no deadlock: past the bottom, onto the withdrawal


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan])
def test_the_gate_refuses_bad_bands(rhythmic, bad):
    from teleprim.errors import ArgumentError
    from teleprim.sharing.phase_filter import PhaseFilter

    with pytest.raises(ArgumentError):
        PhaseFilter(rhythmic, [1], bins=BINS, turn_band=bad)


def _two_holes(G=200):
    grid = np.arange(G) / G
    y = 30 - 45 * np.exp(-0.5 * ((grid - 0.25) / 0.03) ** 2) - 45 * np.exp(-0.5 * ((grid - 0.75) / 0.03) ** 2)
    return grid, y


def _risen(y, grid, bottom, rise):
    """The first bin after ``bottom`` (progress) where the path has risen ``rise`` from it."""
    b = int(round(bottom * grid.size))
    k = b + int(np.argmax(y[b:] - y[b] >= rise))
    return grid[k]


@pytest.mark.parametrize("follow", [False, True])
def test_the_gate_follows_the_operators_rise_up_the_withdrawal(follow):
    """turn_follow (docs/held_out_clock.md section 7): once the operator has risen the band from
    a bottom, the clock goes up the withdrawal no further than where the path has risen as far
    as the operator, while it rises; at rest (its carry) the gate lets it go. Without it the
    clock is free up to the next bottom as soon as the rise is the band (stop 15's gate): a belief on a
    look-alike phase ahead (0.5x, tune 55 / held 150) ran the clock past the withdrawal."""
    grid, y = _two_holes()
    gate = TurnGate(y[None, :], np.array([10.0]), grid, circular=True, rising=np.array([5.0]), follow=follow)
    st = gate.new_state(0.2)
    for v in np.linspace(30, -15, 20):  # lowers into the first hole
        gate.observe(st, np.array([v]), np.array([-50.0]))
    for v in (-14.0, -8.0, -2.0):  # rises 13 from its low (the band is 10): the bottom is free
        gate.observe(st, np.array([v]), np.array([40.0]))
    follow_at = _risen(y, grid, 0.25, 13.0)
    assert 0.25 < follow_at < 0.3
    free = gate.confirmed[0][1]  # without follow, a rising operator frees the clock to the next bottom's rise
    # Before the bottom and just past it, the clock may go only as far as the operator's rise.
    for u in (0.2, 0.25, 0.26):
        gate.advance(st, u)
        assert gate.cap(st, u, 0.9) == pytest.approx(follow_at if follow else free)
    for v in (5.0, 12.0):  # rises on: the cap with it (the run's highest, 27 above its low)
        gate.observe(st, np.array([v]), np.array([40.0]))
    assert gate.cap(st, 0.26, 0.9) == pytest.approx(_risen(y, grid, 0.25, 27.0) if follow else free)
    gate.observe(st, np.array([12.0]), np.array([0.0]))  # at rest: let go, to the next bottom
    assert gate.cap(st, 0.26, 0.9) == pytest.approx(0.75)


def test_the_follow_gate_does_not_hold_a_clock_behind_a_new_descent():
    """The operator lowers again (its latest turn is down): the clock on the previous
    withdrawal is behind, and the follow cap does not hold it."""
    grid, y = _two_holes()
    gate = TurnGate(y[None, :], np.array([10.0]), grid, circular=True, rising=np.array([5.0]), follow=True)
    st = gate.new_state(0.2)
    for v in list(np.linspace(30, -15, 20)) + list(np.linspace(-15, 30, 10)) + list(np.linspace(30, 10, 5)):
        gate.observe(st, np.array([v]), np.array([-40.0 if v < 30 else 40.0]))
    gate.advance(st, 0.26)
    assert gate.cap(st, 0.26, 0.9) == pytest.approx(0.75)


def test_the_follow_gate_lets_go_past_its_reach():
    """follow_reach: risen that many bands from its low (out of the hole), the operator no
    longer holds the clock, though still rising (hard 258: an operator rising slowly above
    the demos' carry held the clock on the withdrawal while the truth went on)."""
    grid, y = _two_holes()
    gate = TurnGate(y[None, :], np.array([10.0]), grid, circular=True, rising=np.array([5.0]), follow=True,
                    reach=2.0)
    st = gate.new_state(0.2)
    for v in np.linspace(30, -15, 20):
        gate.observe(st, np.array([v]), np.array([-50.0]))
    for v in (-14.0, -8.0, -2.0):
        gate.observe(st, np.array([v]), np.array([40.0]))
    gate.advance(st, 0.26)
    assert gate.cap(st, 0.26, 0.9) == pytest.approx(_risen(y, grid, 0.25, 13.0))  # 1.3 bands: followed
    gate.observe(st, np.array([5.5]), np.array([20.0]))  # 20.5 above its low: 2.05 bands
    assert gate.cap(st, 0.26, 0.9) == pytest.approx(gate.confirmed[0][1])  # the stop-15 gate's, while rising


def _lift_with_a_look_alike_ahead(model, follow, reach_bands=1.8, speed=20.0):
    """held 150 y x0.5's mechanism (docs/held_out_clock.md section 7), constructed: the default
    clock with the measured candidate's band options, relocated 0.03 cycle before hole 3's
    descent, the operator lowering to the bottom at 100 mm/s and resting there 0.3 s; then the
    belief is put on the descent into hole 0 of the next cycle (the look-alike ahead the bench
    run's belief found) and the operator lifts slowly (``speed``) until it has risen
    ``reach_bands`` turn bands. Returns where the path's
    withdrawal from hole 3 has risen as far as the operator at the end (cycles) and the
    largest agent clock during the lift."""
    from teleprim.sharing.agents import AgentSynchronized

    u = np.linspace(0.0, 1.0, 4001)
    y = _mean_y(model, 2 * np.pi * u)
    bottoms = hole_bottoms(u, y, gap=0.08)
    i, i0 = bottoms[3], bottoms[0]
    _h, lo, _hi = hole_crossing(y, i, 0.3)
    clock = ClockEstimator(model, [1], **{**AgentSynchronized.CLOCK_DEFAULTS,
                                          "filter_options": {"bins": BINS, "turn_follow": follow,
                                                             "band_rate": 5.0, "band_deviation": 1.0}})
    clock.start(model.start)
    u0 = u[lo] - 0.03
    clock.s = 2 * np.pi * u0
    f = clock.filter
    f.relocate(clock.state.s)
    y0, yb = float(_mean_y(model, [2 * np.pi * u0])[0]), float(y[i])
    for yk in [y0] * 200 + list(np.arange(y0, yb, -100.0 * 1e-3)) + [yb] * 300:
        clock.update(np.array([0.0, yk, 0.0]), 1e-3)
    near = (f.grid >= u[i0] - 0.04) & (f.grid <= u[i0] - 0.01)
    b = np.zeros_like(f.state.belief)
    b[near, 1:6] = 1.0  # the slow moving paces, on the look-alike descent ahead
    f.state.belief = b / b.sum()
    band = float(f.gate.band[0])
    end = yb + reach_bands * band
    top = -1.0
    for yk in np.arange(yb, end, speed * 1e-3):
        top = max(top, clock.update(np.array([0.0, yk, 0.0]), 1e-3) / (2 * np.pi))
    k = i + int(np.argmax(y[i:] - yb >= end - yb))
    return float(u[k]), top


@pytest.mark.parametrize("follow", [True, False])
def test_a_slow_lift_with_the_belief_ahead_keeps_the_clock_on_the_withdrawal(rhythmic, follow):
    """With the follow gate (``turn_follow``, the default since stop 17) the agent's clock stays at most a few
    bins past where the withdrawal has risen as far as the operator; without it (stop 15's
    gate) it runs past: the mechanism (the test that fails before the change)."""
    risen, top = _lift_with_a_look_alike_ahead(rhythmic, follow)
    if follow:
        assert top <= risen + 2.0 / BINS
    else:
        assert top > risen + 0.02


@pytest.mark.parametrize("after_descent", [False, True])
def test_a_first_rise_from_the_start_height_is_no_rise_from_a_hole(after_descent):
    """turn_after_descent (docs/study.md, data set 4): a subject that starts at 23.6 mm and first
    rises to its carry at 37-45 mm (above the demos') has made a zigzag turn up before any hole.
    Taken by hole 0's bottom, it left the rise out of hole 0 to hole 1's bottom, which then did
    not gate: the clock ran through hole 1 while the subject was still lowering into it (hole 1
    skipped, a false bias learned, the rest of the trial lost). With ``after_descent`` each bottom
    takes the rise out of its own hole."""
    grid, y = _two_holes()
    gate = TurnGate(y[None, :], np.array([10.0]), grid, circular=True, rising=np.array([5.0]),
                    after_descent=after_descent)
    st = gate.new_state(0.1)

    def go(a, b, v):
        for x in np.linspace(a, b, 20):
            gate.observe(st, np.array([x]), np.array([v]))

    go(15.0, 45.0, 40.0)  # from the start height up to a carry above the path's
    go(45.0, 45.0, 0.0)
    go(45.0, -15.0, -40.0)  # down into hole 0, resting at its bottom
    go(-15.0, -15.0, 0.0)
    assert gate.cap(st, 0.1, 0.5) == pytest.approx(0.6 if not after_descent else 0.25)
    go(-15.0, 45.0, 40.0)  # out of hole 0 and on to hole 1
    go(45.0, 45.0, 0.0)
    gate.advance(st, 0.3)
    go(45.0, 10.0, -40.0)  # lowering into hole 1, not yet at its bottom
    cap = gate.cap(st, 0.3, 0.9)
    if after_descent:
        assert cap == pytest.approx(0.75)  # held at hole 1's bottom until the subject rises
        go(10.0, -15.0, -40.0)
        go(-15.0, 40.0, 40.0)
        assert gate.cap(st, 0.3, 0.9) > 0.75  # then on
    else:
        assert cap > 0.75 + 0.05  # the failure: hole 1's bottom took hole 0's rise


def test_a_subject_that_starts_in_a_hole_keeps_its_first_rise():
    """after_descent does not withhold a first rise that begins at a bottom's depth (an operator
    that starts in a hole): no deadlock at the next bottom."""
    grid, y = _two_holes()
    gate = TurnGate(y[None, :], np.array([10.0]), grid, circular=True, rising=np.array([5.0]),
                    after_descent=True)
    st = gate.new_state(0.2)
    for x in np.linspace(-15.0, 30.0, 20):
        gate.observe(st, np.array([x]), np.array([40.0]))
    for _ in range(5):
        gate.observe(st, np.array([30.0]), np.array([0.0]))
    assert gate.cap(st, 0.2, 0.9) == pytest.approx(0.75)  # the first bottom is free
    gate.advance(st, 0.3)
    assert st.taken == [0]


def _three_holes_one_long_dwell(G=400):
    """y over a cycle: three holes dwelt briefly (sharp bottoms) and one, at 0.1, dwelt for 0.08
    of the cycle (a long dwell, or a short cycle: study data seed 52's hole 0, 0.057 there), all
    at the same depth, and a 12-unit dip of the carry at 0.6 (a carry height that changes)."""
    grid = np.arange(G) / G
    y = np.full(G, 30.0)
    for c, w in ((0.1, 0.04), (0.35, 0.004), (0.8, 0.004), (0.95, 0.004)):
        dist = np.maximum(np.abs((grid - c + 0.5) % 1.0 - 0.5) - w, 0.0)
        y = np.minimum(y, 30.0 - 45.0 * np.exp(-0.5 * (dist / 0.012) ** 2))
    y -= 12.0 * np.exp(-0.5 * ((grid - 0.6) / 0.03) ** 2)
    return grid, y


@pytest.mark.parametrize("deep", [False, True])
def test_a_hole_dwelt_long_is_gated_at_the_depth_of_the_others(deep):
    """gate_deep (docs/held_out_clock.md section 15): a bottom too slow for SHARP but at the
    depth of the sharp ones is a hole too. Without it the gate counts three bottoms a cycle for
    the operator's four rises, so each later bottom takes the rise out of the hole before it and
    holds nothing: the clock runs through the next hole while the operator is still in this one."""
    grid, y = _three_holes_one_long_dwell()
    gate = TurnGate(y[None, :], np.array([10.0]), grid, circular=True, rising=np.array([5.0]), gate_deep=deep)
    bottoms = gate.gated[0][0]
    holes = [0.06, 0.35, 0.8, 0.95] if deep else [0.35, 0.8, 0.95]  # the long dwell's first bin; never the dip
    assert bottoms == pytest.approx(holes, abs=0.005)
    st = gate.new_state(0.0)

    def go(a, b, v):
        for x in np.linspace(a, b, 20):
            gate.observe(st, np.array([x]), np.array([v]))

    go(30.0, -15.0, -40.0)  # into the long-dwelt hole
    go(-15.0, -15.0, 0.0)
    assert gate.cap(st, 0.0, 0.5) == pytest.approx(bottoms[0])
    go(-15.0, 30.0, 40.0)  # out of it, and on: the clock passes the long-dwelt bottom
    go(30.0, 30.0, 0.0)
    gate.advance(st, 0.3)
    go(30.0, -15.0, -40.0)  # lowering into the second hole, resting at its bottom
    go(-15.0, -15.0, 0.0)
    cap = gate.cap(st, 0.3, 0.5)
    if deep:
        assert cap == pytest.approx(bottoms[1])  # held at the second hole until the operator rises
    else:
        assert cap == pytest.approx(bottoms[1])  # the failure: the second took the first hole's rise


def test_deep_gating_adds_nothing_to_an_axis_without_a_sharp_bottom():
    """A travel on x or z reverses slowly: it has no sharp bottom, so gate_deep gates none of it
    (the slow reversals stop 15 measured as a loss to hold)."""
    G = 400
    grid = np.arange(G) / G
    x = 40.0 * np.cos(2 * np.pi * grid)  # one slow reversal a cycle, at 0.5
    for deep in (False, True):
        gate = TurnGate(x[None, :], np.array([20.0]), grid, circular=True, rising=np.array([5.0]), gate_deep=deep)
        assert gate.gated[0][0].size == 0
