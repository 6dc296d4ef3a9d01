"""The human-synchronized clock's lag tests (teleprim.sharing.lag_tests): the band's segments,
the progress test's kernel against a plain reference, and what it answers on a learned model."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import teleprim
from teleprim.data.synth import synthesize
from teleprim.errors import ArgumentError
from teleprim.numerics.compiled import progress_lags
from teleprim.sharing.agents import HumanSynchronized
from teleprim.sharing.lag_tests import LAG_TESTS, band_segments, start_memory

from helpers import hole_bottoms

MANY = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def rhythmic():
    return teleprim.learn(synthesize(5, seed=1).demos[:4], kind="rhythmic")


def _wave(G: int = 400) -> np.ndarray:
    """A cycle with two holes: carry at 40, down to -15 at u = 0.25 and 0.75 (a 3 mm wiggle
    on the carries, which is not an extreme)."""
    u = np.arange(G) / G
    y = 40.0 - 55.0 * (np.exp(-((u - 0.25) / 0.04) ** 2) + np.exp(-((u - 0.75) / 0.04) ** 2))
    return y + 1.5 * np.sin(2 * np.pi * 12 * u) * (y > 30)


def test_band_segments_cut_the_band_at_its_prominent_extremes():
    """Two minima at the holes, one maximum on each carry between them; the carry's wiggles
    are no extremes; the zones lie 20 % of the way in from the typical extremes."""
    y = _wave()
    band = np.stack([np.zeros_like(y), y])
    seg = band_segments(band, np.array([False, True]), circular=True)
    assert seg.n_extremes.tolist() == [0, 4]
    at, high, value = seg.at[1, :4], seg.high[1, :4], seg.value[1, :4]
    assert np.all(np.diff(at) > 0)
    lows = at[high == 0]
    assert np.allclose(np.sort(lows), [0.25, 0.75], atol=0.01)
    assert np.all(value[high == 0] < -14) and np.all(value[high == 1] > 38)
    assert list(high) in ([1, 0, 1, 0], [0, 1, 0, 1])  # they alternate
    lo, hi = np.median(value[high == 0]), np.median(value[high == 1])
    assert seg.zones[1] == pytest.approx([lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo), 0.5 * (lo + hi)])


def test_band_segments_of_a_movement_end_at_its_ends():
    """A non-circular band has its ends as the first and last segments' bounds: down and back
    up, three extremes; a monotone reach, one segment."""
    u = np.linspace(0.0, 1.0, 300)
    seg = band_segments((30.0 - 40.0 * np.sin(np.pi * u) ** 2)[None, :], np.array([True]), circular=False)
    assert seg.n_extremes[0] == 3
    assert seg.at[0, :3].tolist() == [0.0, pytest.approx(0.5, abs=0.01), 1.0]
    assert seg.high[0, :3].tolist() == [1.0, 0.0, 1.0]
    reach = band_segments((50.0 * u ** 2)[None, :], np.array([True]), circular=False)
    assert reach.n_extremes[0] == 2
    assert reach.at[0, :2].tolist() == [0.0, 1.0] and reach.high[0, :2].tolist() == [0.0, 1.0]


def _reference(u, p, at, value, high, zones, band, mem, fraction):
    """progress_lags for one axis, written out with Python's lists (the circular case)."""
    n, G = len(at), len(band)
    lo_top, hi_bottom, mid = zones
    if p < mid:
        mem["armed"][1] = True
    if p > mid:
        mem["armed"][0] = True
    for kind, inside in ((1, p >= hi_bottom), (0, p <= lo_top)):
        if inside and mem["armed"][kind]:
            mem["armed"][kind] = False
            mem["visits"][kind] = min(mem["visits"][kind] + 1, mem["passed"][kind] + 1)
    before = [i for i in range(n) if at[i] <= u]
    j = before[-1] if before else n - 1
    if j != mem["segment"]:
        kind = int(high[j])
        mem["passed"][kind] += 1
        mem["visits"][kind] = max(mem["visits"][kind], mem["passed"][kind] - 1)
        mem["segment"] = j
    k = (j + 1) % n
    if mem["visits"][int(high[k])] > mem["passed"][int(high[k])]:
        return False
    x = u * G
    g = int(np.floor(x)) % G
    m = band[g] + (band[(g + 1) % G] - band[g]) * (x - np.floor(x))
    e0, e1 = value[j], value[k]
    beta = min(max((m - e0) / (e1 - e0), 0.0), 1.0)
    return beta - (p - e0) / (e1 - e0) > fraction


@MANY
@given(seed=st.integers(0, 10_000), fraction=st.floats(0.1, 0.8), u0=st.floats(0.0, 0.999))
def test_compiled_progress_lags_is_the_reference(seed, fraction, u0):
    """The kernel and the plain reference give the same answers and the same memory along a
    clock that moves on (wrapping round the cycle) with an operator moving at random."""
    y = _wave()
    seg = band_segments(y[None, :], np.array([True]), circular=True)
    n = int(seg.n_extremes[0])
    at, value, high, zones = seg.at[0, :n].tolist(), seg.value[0, :n].tolist(), seg.high[0, :n].tolist(), seg.zones[0]
    rng = np.random.default_rng(seed)
    p = float(rng.uniform(-20, 45))
    memory = start_memory(seg, u0, np.array([p]))
    ref = {"segment": int(memory[0, 0]), "passed": [memory[0, 2], memory[0, 1]],
           "visits": [memory[0, 4], memory[0, 3]], "armed": [memory[0, 6] != 0, memory[0, 5] != 0]}
    u = u0
    for _ in range(400):
        u = (u + rng.uniform(0.0, 0.01)) % 1.0
        p = float(np.clip(p + rng.normal(0.0, 6.0), -25.0, 50.0))
        got = progress_lags(u, np.array([p]), np.array([True]), tuple(seg), memory, fraction)
        want = _reference(u, p, at, value, high, zones, seg.band[0], ref, fraction)
        assert got == want
        assert memory[0, 0] == ref["segment"]
        assert [memory[0, 2], memory[0, 1]] == ref["passed"] and [memory[0, 4], memory[0, 3]] == ref["visits"]
    assert np.isfinite(memory).all()


def _model_band(model):
    s = np.linspace(0.0, 2 * np.pi, 4001)
    S = np.broadcast_to(s.reshape(1, -1, 1), (3, s.size, 1))
    return s, model.envelope_regressor.predict(np.ascontiguousarray(S))[..., 0][1]


def _run(agent, x, y_path):
    """Steps at 1 ms with the operator's y along ``y_path``; the clock after each."""
    clock = []
    for y in y_path:
        x[1] = y
        agent.step(x, 1e-3)
        clock.append(agent.s)
    return np.array(clock)


def test_an_operator_still_in_the_hole_holds_the_clock_at_the_lift(rhythmic):
    """At a hole's bottom with the operator's y held there, the progress test halts the clock
    early in the lift (before the band is half-way up) and holds it until max_wait; the clock
    goes on as soon as the operator lifts."""
    s, y = _model_band(rhythmic)
    i = hole_bottoms(s, y, gap=0.5)[1]
    x = np.array([40.0, y[i], -30.0])
    agent = HumanSynchronized(rhythmic, ["y"], start_phase=float(s[i] - 0.05), max_wait=5.0)
    agent.reset(x)
    clock = _run(agent, x, [y[i]] * 4000)
    stop = np.flatnonzero(np.diff(clock) == 0)
    assert stop.size > 2500 and np.all(np.diff(stop) == 1)  # it waited, without a break
    s_stop = clock[stop[0]]
    j = np.searchsorted(s, s_stop)
    top = y[i:i + 600].max()
    assert y[j] < y[i] + 0.5 * (top - y[i])  # before the band is half-way up
    # The operator lifts: the clock runs again.
    up = _run(agent, x, np.linspace(y[i], top, 300))
    assert up[-1] > up[0]


def test_an_operator_who_did_the_hole_ahead_is_not_waited_for(rhythmic):
    """An operator back at carrying height above a band that descends lags, unless it has
    been down at the hole's bottom since the clock passed the last one: then it is ahead and
    the clock runs through the descent at the learned pace."""
    s, y = _model_band(rhythmic)
    bottoms = hole_bottoms(s, y, gap=0.5)
    i = bottoms[1]
    top = y[bottoms[0]:i].max()
    start = float(s[i] - 0.6)  # on the carry before hole 1
    rate = rhythmic.phase.omega
    runs = {}
    for ahead in (False, True):
        x = np.array([40.0, top, -30.0])
        agent = HumanSynchronized(rhythmic, ["y"], start_phase=start)
        agent.reset(x)
        path = [top] * 50
        if ahead:  # down to the bottom and back up while the band is still on the carry
            path += list(np.linspace(top, y[i], 200)) + list(np.linspace(y[i], top, 200))
        n = int(0.6 / (rate * 1e-3)) + 600
        path += [top] * (n - len(path))
        runs[ahead] = _run(agent, x, path)
    expected = start + len(runs[True]) * 1e-3 * rate
    assert runs[True][-1] == pytest.approx(expected, rel=1e-6)  # never waited
    assert runs[False][-1] < expected - 0.5 * rate  # waited at the descent (max_wait 2 s)


def test_the_band_test_is_a_setting_and_thresholds_are_checked(rhythmic):
    """lag_test='band' is stops 11-22's test with its default 3 sd; an unknown test or a
    threshold outside its range is an ArgumentError naming the choices."""
    assert HumanSynchronized(rhythmic, ["y"]).wait_for_operator == LAG_TESTS["progress"].default == 0.4
    band = HumanSynchronized(rhythmic, ["y"], lag_test="band")
    assert band.wait_for_operator == 3.0 and band.settings()["lag_test"] == "band"
    assert HumanSynchronized(rhythmic, ["y"], lag_test="band", wait_for_operator=1.5).wait_for_operator == 1.5
    with pytest.raises(ArgumentError, match="fraction"):
        HumanSynchronized(rhythmic, ["y"], wait_for_operator=3.0)
    with pytest.raises(ArgumentError, match="band.*progress"):
        HumanSynchronized(rhythmic, ["y"], lag_test="sd")
    for bad in ("abc", float("nan"), 0.0, -1.0, [0.4]):
        with pytest.raises(ArgumentError, match="wait_for_operator"):
            HumanSynchronized(rhythmic, ["y"], wait_for_operator=bad)
    assert HumanSynchronized(rhythmic, ["y"], wait_for_operator=None).operator_lags(rhythmic.start) is False


def test_a_discrete_movement_waits_for_an_operator_held_at_its_start(discrete):
    """A discrete model (its phase runs down, its band has ends): an operator on the demos' mean
    path is never waited for; one held at the start is, once the band has come 0.4 of the way."""
    names = list(discrete.names)
    D = discrete.n_dofs
    u = np.linspace(0.0, 1.0, 400)
    S = np.broadcast_to(np.asarray(discrete.phase.from_progress(u), float)[None, :, None], (D, u.size, 1))
    path = discrete.envelope_regressor.predict(np.ascontiguousarray(S))[..., 0].T  # (400, D)
    waits = {}
    for follows in (True, False):
        agent = HumanSynchronized(discrete, [names[0]], start_phase=float(discrete.phase.from_progress(0.0)))
        x = path[0].copy()
        agent.reset(x)
        waited = 0
        for _ in range(int(discrete.phase.duration / 1e-3)):
            k = min(int(round(float(discrete.phase.to_progress(agent.s)) * 399)), 399)
            if follows:
                x[0] = path[k, 0]
            agent.step(x, 1e-3)
            waited += agent.waiting
        waits[follows] = waited
    assert waits[True] == 0
    assert waits[False] > 500  # held at the start: the clock waited (max_wait 2 s)
