"""The (progress, pace) grid filter, the agent-synchronized clock's `estimator="filter"`."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import teleprim
from teleprim.data.synth import synthesize
from teleprim.numerics.compiled import FilterTables, filter_terms, filter_work, phase_filter_step, plain
from teleprim.numerics.compiled_filter import F_U
from teleprim.sharing.clock import ClockEstimator
from teleprim.sharing.phase_filter import (
    PhaseFilter,
    SpreadUpdate,
    filter_log_evidence,
    filter_predict,
    filter_step,
)

from helpers import floored_belief, hole_bottoms, hole_crossing

SLOW = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def rhythmic():
    return teleprim.learn(synthesize(5, seed=1).demos[:4], kind="rhythmic")


def _predict_args(rng, R, circular):
    shifts = np.concatenate([[0.0], np.sort(rng.uniform(0.0, 7.0, R - 1))])
    resume = np.concatenate([[0.0], rng.dirichlet(np.ones(R - 1))])
    return {"shifts": shifts, "diffusion": float(rng.uniform(0, 0.3)), "switch": float(rng.uniform(0, 0.3)),
            "pause_in": float(rng.uniform(0, 0.2)), "pause_out": float(rng.uniform(0, 0.2)), "resume": resume,
            "circular": circular}


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), circular=st.booleans(), velocity=st.booleans(), evidence=st.booleans(),
       R=st.integers(2, 9), measured=st.sampled_from([0.0, 1.0, 0.3]), band=st.booleans(),
       deviation=st.sampled_from([0.0, 1.0, 2.5]), lag=st.sampled_from([0.0, 0.05, 0.7]))
def test_compiled_filter_step_matches_the_numpy_reference(seed, circular, velocity, evidence, R, measured, band,
                                                          deviation, lag):
    rng = np.random.default_rng(seed)
    G, D = 50, 2
    b = rng.dirichlet(np.ones(G * R)).reshape(G, R)
    pa = _predict_args(rng, R, circular)
    mean, var, slope = rng.normal(0, 20, (D, G)), rng.uniform(0.5, 30, (D, G)), rng.normal(0, 200, (D, G))
    paces = pa["shifts"] / 2.0
    x, v = rng.normal(0, 20, D), rng.normal(0, 50, D)
    pn2, vf2 = rng.uniform(0.1, 5, D), rng.uniform(0.1, 5, D)
    band_vel2 = rng.uniform(0.0, 30.0, (D, G)) if band else np.zeros((0, 0))
    ev = filter_log_evidence(x, v if velocity else None, mean, var, slope, paces, 15.0, pn2, vf2, 0.16, 4.0,
                             measured, band_vel2, deviation, lag, circular)
    ref = filter_step(b, ev if evidence else None, 0.3, **pa)
    out = np.empty_like(b)
    t = plain(FilterTables(pa["shifts"], pa["diffusion"], pa["switch"], pa["pause_in"], pa["pause_out"],
                           pa["resume"], circular, mean, var, slope, paces, 15.0, pn2, vf2, 0.16, 4.0, 0.3,
                           measured, band_vel2, deviation, lag))
    phase_filter_step(b, t, filter_terms(t), x, v, velocity, evidence, out, filter_work(*b.shape))
    np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-300)
    assert out.sum() == pytest.approx(1.0)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), circular=st.booleans(), R=st.integers(2, 9))
def test_prediction_keeps_the_mass_and_a_whole_bin_shift_is_a_roll(seed, circular, R):
    rng = np.random.default_rng(seed)
    G = 40
    b = rng.dirichlet(np.ones(G * R)).reshape(G, R)
    pa = _predict_args(rng, R, circular)
    assert filter_predict(b, **pa).sum() == pytest.approx(1.0)
    # Without diffusion or pace changes, each level moves by its shift.
    k = rng.integers(0, 5, R)
    k[0] = 0
    plain = {**pa, "shifts": k.astype(float), "diffusion": 0.0, "switch": 0.0, "pause_in": 0.0, "pause_out": 0.0}
    out = filter_predict(b, **plain)
    for j in range(R):
        if circular:
            np.testing.assert_allclose(out[:, j], np.roll(b[:, j], k[j]))
        else:  # the last bin collects what moves past the end
            np.testing.assert_allclose(out[k[j]:-1, j], b[:G - k[j] - 1, j])
            assert out[-1, j] == pytest.approx(b[G - k[j] - 1:, j].sum())


@pytest.fixture(scope="module")
def holes(rhythmic):
    """Per hole: the progress grid around its insertion and the mean path's y there."""
    u = np.linspace(0.0, 1.0, 4001)
    S = np.broadcast_to((2 * np.pi * u).reshape(1, -1, 1), (3, u.size, 1))
    y = rhythmic.envelope_regressor.predict(np.ascontiguousarray(S))[..., 0][1]
    return u, y, hole_bottoms(u, y, gap=0.08)


@SLOW
@given(hole=st.integers(0, 3), level=st.floats(0.25, 0.75), speed=st.floats(15.0, 80.0))
def test_lowering_and_lifting_at_the_same_height_give_beliefs_on_their_sides(rhythmic, holes, hole, level, speed):
    """y alone at one height, the belief spread evenly over the hole's descent and withdrawal:
    lowering moves the belief (and the clock's estimate) onto the descent, lifting onto the withdrawal."""
    u, y, picked = holes
    i = picked[hole]
    h, lo, hi = hole_crossing(y, i, level)
    bottom = u[i]
    sides = {}
    for sign in (-1.0, 1.0):
        # One untempered observation: the evidence model itself.
        f = PhaseFilter(rhythmic, [1], diffusion=0.0, switch=0.0, pause_in=0.0, pause_out=0.0, evidence_weight=1.0)
        near = (f.grid >= u[lo] - 0.02) & (f.grid <= u[hi] + 0.02)
        b = np.zeros_like(f.state.belief)
        b[near, 1:] = 1.0  # every moving pace
        f.state.belief = b / b.sum()
        f.state.u = bottom
        f.update(np.array([0.0, h, 0.0]), velocity=np.array([0.0, sign * speed, 0.0]))
        post = f.state.belief.sum(axis=1)
        mean = float((post * f.grid).sum())
        sides[sign] = (mean, f.state.estimate)
    assert sides[-1.0][0] < bottom < sides[1.0][0]
    assert sides[-1.0][1] < bottom < sides[1.0][1]


def _mean_path(model, u):
    S = np.broadcast_to((2 * np.pi * np.asarray(u)).reshape(1, -1, 1), (3, np.size(u), 1))
    return model.envelope_regressor.predict(np.ascontiguousarray(S))[..., 0].T  # (n, 3)


@pytest.mark.parametrize("pace", [0.6, 1.0, 1.7])
def test_clock_follows_the_mean_path_replayed_at_a_pace(rhythmic, pace):
    """The model's own mean path on y, z replayed at a constant pace: the filter's pace and the
    clock's slope come out within 10 % of it, and the clock stays within 3 % of a cycle."""
    T = rhythmic.phase.duration / pace
    dt = 1e-3
    t = np.arange(0.0, T, dt)
    utrue = 0.02 + t / rhythmic.phase.duration * pace
    X = _mean_path(rhythmic, utrue)
    clock = ClockEstimator(rhythmic, [1, 2], estimator="filter")
    s0 = clock.start(X[0])
    clock.s = 2 * np.pi * utrue[0]
    assert abs(s0 / (2 * np.pi) - utrue[0]) < 0.05
    S = [clock.s]
    paces = []
    for i in range(1, t.size):
        S.append(clock.update(X[i], dt))
        if i % 20 == 0 and t[i] > 0.3 * T:
            paces.append(clock.filter.state.pace)
    u = np.array(S) / (2 * np.pi)
    assert np.abs(u - utrue)[t > 1.0].max() < 0.03
    slope = (u[-1] - u[t.size // 5]) / (t[-1] - t[t.size // 5]) * rhythmic.phase.duration
    assert slope == pytest.approx(pace, rel=0.1)
    assert np.median(paces) == pytest.approx(pace, rel=0.15)


def test_filter_state_is_explicit(rhythmic):
    """Restoring a copy of the state replays the same clock, bit for bit."""
    clock = ClockEstimator(rhythmic, [1], estimator="filter")
    u = np.linspace(0.0, 0.3, 3000)
    X = _mean_path(rhythmic, u)
    clock.start(X[0])
    for x in X[:1000]:
        clock.update(x, 1e-3)
    # (the filter's state holds the velocity's history and the turn gate's state too)
    saved = (copy.deepcopy(clock.state), copy.deepcopy(clock.filter.state), clock.filter._time)
    first = [clock.update(x, 1e-3) for x in X[1000:]]
    clock.state, clock.filter.state, clock.filter._time = saved
    again = [clock.update(x, 1e-3) for x in X[1000:]]
    assert first == again
    assert np.all(np.diff(first) >= 0)  # the clock never runs backwards


@pytest.mark.parametrize("options", [{}, {"band_rate": 10.0, "measured_speed": 1.0, "bins": 120},
                                     {"band_rate": 5.0, "band_deviation": 1.0, "measured_speed": 1.0, "bins": 120},
                                     {"turn_floor": True, "bins": 120}])
def test_every_filter_update_of_a_run_is_the_numpy_reference(rhythmic, monkeypatch, options):
    """Over a clock's run, each kernel update equals filter_step on the same belief and inputs."""
    import teleprim.sharing.phase_filter as pf

    checked, floors = [], []

    update = pf.filter_update

    def kernel_and_reference(b, out, t, terms, work, pu, box, gt, gs, hist, meta, velocity, no_velocity, fs, x,
                             given, outside, velocity_evidence, *rest):
        # The whole update's kernel (compiled_filter.filter_update), then its step's reference
        # on the same belief and inputs (the velocity it measured, where it used one).
        known = update(b, out, t, terms, work, pu, box, gt, gs, hist, meta, velocity, no_velocity, fs, x, given,
                       outside, velocity_evidence, *rest)
        use_velocity, use_evidence = bool(velocity_evidence and known), not outside
        v = velocity.copy() if use_velocity else no_velocity
        t = FilterTables(*t)
        ev = filter_log_evidence(x, v if use_velocity else None, t.mean, t.var, t.slope, t.paces, t.duration,
                                 t.pos_noise2, t.vel_floor2, t.vel_rel2, t.nu, t.measured,
                                 t.band_vel2, t.band_deviation, t.velocity_lag, t.circular) if use_evidence else None
        ref = filter_step(b, ev, t.weight, shifts=t.shifts, diffusion=t.diffusion, switch=t.switch,
                          pause_in=t.pause_in, pause_out=t.pause_out, resume=t.resume, circular=t.circular)
        grid, floor = rest[3], rest[-1]
        lo = gs[6][2] if gt is not None and floor else np.nan
        if not np.isnan(lo):  # turn_floor: the posterior from the gate's floor on
            ref = floored_belief(ref, grid, t.circular, fs[F_U], lo)
            floors.append(lo)
        np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-300)
        checked.append(use_velocity)
        return known

    monkeypatch.setattr(pf, "filter_update", kernel_and_reference)
    u = np.linspace(0.0, 0.5, 4000)
    X = _mean_path(rhythmic, u)
    clock = ClockEstimator(rhythmic, [1], estimator="filter", filter_options={"spread_update": False, **options})
    clock.start(X[0])
    s = [clock.update(x, 1e-3) for x in X]
    assert len(checked) >= 150 and any(checked)
    if options.get("turn_floor"):
        assert len(floors) >= 50  # the clock passed a gated bottom: the floor was applied
    else:
        assert not floors
    assert s[-1] > s[0]


@pytest.mark.parametrize("kwargs", [{"bins": 8}, {"paces": [0.0, 1.0]}, {"evidence_weight": 0.0}, {"lead": 1.0},
                                    {"switch": 0.7}, {"gain": float("nan")}])
def test_filter_refuses_bad_parameters(rhythmic, kwargs):
    with pytest.raises(ValueError):
        PhaseFilter(rhythmic, [1], **kwargs)


def _clustered_belief(rng, G, R):
    """A belief with one or two bumps over a floor that may be exactly zero (as after a start)."""
    u = np.arange(G) / G
    pu = np.zeros(G)
    for _ in range(int(rng.integers(1, 3))):
        c, w = rng.uniform(0, 1), rng.uniform(0.002, 0.3)
        d = (u - c + 0.5) % 1.0 - 0.5
        pu += rng.uniform(0.1, 1.0) * np.exp(-0.5 * (d / w) ** 2)
    pu += rng.choice([0.0, 1e-12, 1e-4]) * rng.random(G)
    b = pu[:, None] * rng.dirichlet(np.ones(R), size=G)
    return b / b.sum()


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 100_000), G=st.integers(16, 700), R=st.integers(2, 13), circular=st.booleans(),
       lead=st.floats(0.01, 0.99))
def test_compiled_read_out_is_the_numpy_reference_to_the_bit(seed, G, R, circular, lead):
    from teleprim.numerics.compiled import filter_read_out as compiled_read_out
    from teleprim.sharing.phase_filter import filter_read_out, marginal_and_box

    rng = np.random.default_rng(seed)
    b = _clustered_belief(rng, G, R)
    paces = np.concatenate([[0.0], np.sort(rng.uniform(0.2, 5.0, R - 1))])
    pu, box = marginal_and_box(b, circular)
    got = compiled_read_out(b, pu, box, paces, lead, circular)
    ref = filter_read_out(b, paces, lead, circular)
    assert (got[0], got[1]) == ref[:2]
    assert got[2] == ref[2]  # the same bits: the kernel sums in numpy's order
    assert -G // 4 <= got[1] <= G // 4 and 0.0 <= got[2] <= paces[-1]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 100_000), n=st.integers(0, 2000), spread=st.floats(0.0, 30.0))
def test_pairwise_sum_is_numpys_sum_to_the_bit(seed, n, spread):
    from teleprim.numerics.compiled import _pairwise_sum

    rng = np.random.default_rng(seed)
    a = rng.random(n) * np.exp(rng.normal(0.0, spread, n))
    lo = int(rng.integers(0, n + 1))
    assert _pairwise_sum(a, lo, n - lo) == a[lo:].sum()


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 100_000), G=st.integers(2, 300), circular=st.booleans(), levels=st.integers(1, 4))
def test_cluster_extent_kernel_is_the_loop(seed, G, circular, levels):
    from teleprim.numerics.compiled import cluster_extent as compiled_extent
    from teleprim.sharing.phase_filter import cluster_extent

    rng = np.random.default_rng(seed)
    box = rng.integers(0, levels + 1, G).astype(float)  # few levels: plateaus and ties at the floor
    g = int(rng.integers(0, G))
    floor = float(rng.integers(0, levels + 1)) - rng.choice([0.0, 0.5])
    reach = int(rng.integers(0, G + 2))
    lo, hi = compiled_extent(box, g, floor, reach, circular)
    assert (lo, hi) == cluster_extent(box, g, floor, reach, circular)
    assert 0 <= lo <= reach and 0 <= hi <= reach


def _replayed(rhythmic, seconds, dt=1e-3, u0=0.0):
    u = u0 + np.linspace(0.0, seconds / rhythmic.phase.duration, int(seconds / dt))
    return _mean_path(rhythmic, u)


@pytest.mark.parametrize("options", [{}, {"band_rate": 10.0, "measured_speed": 1.0},
                                     {"band_rate": 5.0, "band_deviation": 1.0}])
def test_spread_update_gives_the_kernels_beliefs_one_period_late_in_bounded_pieces(rhythmic, options):
    """spread_update: the same beliefs and read-outs as the whole update, to the bit, applied at
    the next update; every control cycle runs a bounded share of the pieces."""
    # A coarse grid: the test also runs as plain Python (NUMBA_DISABLE_JIT=1).
    whole, spread = (PhaseFilter(rhythmic, [1], bins=120, spread_update=s, **options) for s in (False, True))
    for f in (whole, spread):
        f.start(0.3)
    dt = 1e-3
    cycles = round(whole.period / dt)
    beliefs, late, per_cycle, at_update = [], [], [], []
    for i, x in enumerate(_replayed(rhythmic, 2.0)):
        whole.advance(dt)
        before = spread._job.next if spread._job is not None else 0
        spread.advance(dt)
        if spread._job is not None and spread._pending:
            per_cycle.append(spread._job.next - before)
        if whole.state.elapsed >= whole.period * (1 - 1e-9):
            if i > 200 and i % 500 < cycles:  # now and then the operator is outside: no evidence
                outside = True
            else:
                outside = False
            whole.update(x, outside=outside)
            beliefs.append((whole.state.belief.copy(), whole.state.pace, whole.state.estimate % 1.0))
            done = spread._job.done if spread._job is not None else True
            spread.update(x, outside=outside)
            at_update.append(done)
            late.append((spread.state.belief.copy(), spread.state.pace, spread.state.estimate % 1.0))
    assert len(beliefs) >= 95
    for (b, pace, est), (b_late, pace_late, est_late) in zip(beliefs[1:-1], late[2:]):
        assert np.array_equal(b, b_late)
        assert pace == pace_late and est == pytest.approx(est_late, abs=1e-12)
    pieces = len(spread._job.pieces)
    assert all(at_update[1:])  # every update's work was done within the period, before the next
    assert max(per_cycle) <= -(-pieces // int(SpreadUpdate.DONE_BY * cycles)) + 1


def test_spread_update_keeps_the_floor(rhythmic):
    """turn_floor with spread_update: each update's posterior, applied a period later, has no
    mass before the floor its start saw (the progress of each bin read as its copy nearest the
    clock then). Not the whole update's to the bit: the floor is the clock's, and the spread
    clock's estimate is a period late (the whole update is against numpy above)."""
    f = PhaseFilter(rhythmic, [1], bins=120, spread_update=True, turn_floor=True)
    u0 = float(f.gate.bottoms[0, 0]) - 0.05  # from just before a gated bottom: the clock passes it
    f.start(2 * np.pi * u0 + 0.3)
    floored = 0
    for x in _replayed(rhythmic, 3.0, u0=u0):
        f.advance(1e-3)
        if f.state.elapsed >= f.period * (1 - 1e-9):
            job = f._job
            due = None if job is None or not f._pending else (job.u, job.floor)
            f.update(x)
            if due is not None and not np.isnan(due[1]):
                u, lo = due
                q = u + (np.mod(f.grid - u + 0.5, 1.0) - 0.5)
                assert f.state.belief[q < lo].sum() == 0.0 and f.state.belief.sum() == pytest.approx(1.0)
                floored += (q < lo).any()
    assert floored >= 20


def test_spread_update_forgets_its_work_on_start_and_relocate(rhythmic):
    f = PhaseFilter(rhythmic, [1], bins=120, spread_update=True)
    f.start(0.3)
    X = _replayed(rhythmic, 0.5)
    for x in X[:100]:
        f.advance(1e-3)
        if f.state.elapsed >= f.period * (1 - 1e-9):
            f.update(x)
    assert f._pending
    f.relocate(2.0)
    b = f.state.belief.copy()
    f.update(X[100])  # nothing stale applied: the belief is the relocated one
    assert np.array_equal(f.state.belief, b) and f._pending
    f.start(0.3)
    assert not f._pending


@pytest.mark.parametrize("spread", [False, True])
def test_the_velocity_history_grows_for_updates_closer_than_a_period(rhythmic, spread):
    """Updates far closer than the filter's period (a caller's own, without the clock's
    schedule) overflow the history sized for its period: it grows, and the velocity stays the
    one over the last velocity_span s of positions, as the list it replaced gave."""
    f = PhaseFilter(rhythmic, [1], bins=120, spread_update=spread)
    f.start(0.5)
    rows = f.state.history.shape[0]
    seen: list = []
    known = 0
    for i in range(6 * rows):
        f.advance(1e-4 if i % 4 else 0.03)
        x = np.array([0.0, 10.0 * np.sin(i / 7.0), 0.0])
        f.update(x)
        seen.append((f._time, x[[1]]))
        while len(seen) > 2 and f._time - seen[1][0] >= f.velocity_span * (1.0 - 1e-9):
            seen.pop(0)
        span = f._time - seen[0][0]
        want = (seen[-1][1] - seen[0][1]) / span if span >= 0.5 * f.velocity_span else None
        got = f.velocity
        assert (got is None) == (want is None)
        if got is not None:
            assert np.array_equal(got, want)
            known += 1
    assert f.state.history.shape[0] > rows and known > rows


def test_the_models_band_on_a_grid_is_its_regressors_kept_and_not_pickled(rhythmic):
    """Primitive.envelope_on: the envelope regressor's prediction on a phase grid, the same
    arrays (read-only) on every call, the same bits as predicting anew, and left out of a
    pickled model (a worker recomputes it)."""
    import pickle

    s = 2 * np.pi * np.linspace(0.0, 1.0, 97)
    mean, var = rhythmic.envelope_on(s, return_var=True)
    S = np.ascontiguousarray(np.broadcast_to(s.reshape(1, -1, 1), (rhythmic.n_dofs, s.size, 1)))
    want_mean, want_var = rhythmic.envelope_regressor.predict(S, return_var=True)
    assert np.array_equal(mean, want_mean) and np.array_equal(var, want_var)
    again = rhythmic.envelope_on(s, return_var=True)
    assert again[0] is mean and not mean.flags.writeable
    assert np.array_equal(rhythmic.envelope_on(s), want_mean)
    copy_ = pickle.loads(pickle.dumps(rhythmic))
    assert copy_._envelope_memo == {}
    assert np.array_equal(copy_.envelope_on(s), want_mean)
