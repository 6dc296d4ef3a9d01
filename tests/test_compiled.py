"""The compiled kernels (numba) against their numpy references: GMR and the forcing field, the
clock's window search and start likelihood, the agents' fused step, the operator-lag and outside
tests.

``.ci/run`` runs this file again with ``NUMBA_DISABLE_JIT=1``: the kernels then run as plain
Python (covered line by line), on fewer points (``AS_PYTHON``), the models learned with the JIT
on (the ``learn_model`` fixture)."""

from __future__ import annotations

import functools
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teleprim.data.synth import synthesize
from teleprim.learning.reproduce import ForcingField, forcing
from teleprim.numerics.compiled import gmr_point, plain
from teleprim.sharing.agents import AgentSynchronized, HumanSynchronized
from teleprim.sharing.clock import ClockEstimator, PhaseLikelihood

#: The kernels run as Python: the same checks on fewer points, so the run stays a minute or two.
AS_PYTHON = os.environ.get("NUMBA_DISABLE_JIT", "0").strip() not in ("", "0")
SLOW = settings(max_examples=8 if AS_PYTHON else 25, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
MANY = settings(max_examples=6 if AS_PYTHON else 60, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def synth1():
    return synthesize(5, seed=1)


@pytest.fixture(scope="module")
def rhythmic(synth1, learn_model):
    return learn_model(synth1.demos[:4], kind="rhythmic")


@pytest.fixture(scope="module")
def discrete(reaching_demos_factory, learn_model):
    return learn_model(reaching_demos_factory(3), kind="discrete")


@pytest.fixture(scope="module")
def phase_only(reaching_demos_factory, learn_model):
    """A model whose forcing terms depend on the phase alone (the DMP + DTW baseline)."""
    return learn_model(reaching_demos_factory(3), kind="discrete", method="dtw-dmp")


@pytest.mark.parametrize("which", ["rhythmic", "discrete", "phase_only"])
@pytest.mark.parametrize("feedback", [True, False])
def test_compiled_forcing_field_matches_batched_forcing(which, feedback, request):
    model = request.getfixturevalue(which)
    rng = np.random.default_rng(0)
    fast = ForcingField(model, feedback)
    span = np.abs(model.amplitude) + 1.0
    for _ in range(10 if AS_PYTHON else 50):
        x = model.goal + rng.normal(0.0, 1.0, model.n_dofs) * span
        s = float(model.phase.from_progress(rng.uniform(0, 1)))
        F0 = forcing(model, x[None, :], np.array([s]), feedback)[0]
        np.testing.assert_allclose(fast(x, s), F0, rtol=1e-10, atol=1e-9 * (1 + np.abs(F0).max()))


@pytest.mark.parametrize("which", ["rhythmic", "discrete"])
def test_gmr_point_kernel_is_the_batched_regression(which, request):
    """StackedRegressor.predict_point (the kernel) == predict (numpy, every component) for the
    envelope x_d | s and the forcing regression F_d | x_d, s, a circular phase included."""
    model = request.getfixturevalue(which)
    rng = np.random.default_rng(5)
    for reg in (model.envelope_regressor, model.forcing_regressor):
        P, D, n_in = 7, model.n_dofs, reg.mean_in.shape[-1]
        xin = model.goal[None, :, None] + rng.normal(0.0, 20.0, (P, D, n_in))
        xin[..., -1] = model.phase.from_progress(rng.uniform(-0.2, 1.2, (P, D)))  # outside one cycle too
        mean, var = reg.predict_point(xin)
        ref_mean, ref_var = reg.predict(np.ascontiguousarray(np.swapaxes(xin, 0, 1)), return_var=True)
        np.testing.assert_allclose(mean, ref_mean[..., 0].T, rtol=1e-10, atol=1e-9 * (1 + np.abs(ref_mean).max()))
        np.testing.assert_allclose(var, ref_var[..., 0].T, rtol=1e-8, atol=1e-9 * (1 + np.abs(ref_var).max()))
        # Some stack entries only (rows, operator_lags' operator axes): those rows the same bits
        # as the full call, the others left as they were.
        for rows in ([True] + [False] * (D - 1), [False] * (D - 1) + [True], [d % 2 == 0 for d in range(D)]):
            on = np.array(rows)
            m2, v2 = np.full((P, D), 7.0), np.full((P, D), 7.0)
            gmr_point(np.ascontiguousarray(xin), plain(reg.tables()), m2, v2, on)
            assert m2[:, on].tobytes() == mean[:, on].tobytes() and v2[:, on].tobytes() == var[:, on].tobytes()
            assert (m2[:, ~on] == 7.0).all() and (v2[:, ~on] == 7.0).all()


@SLOW
@given(seed=st.integers(0, 10_000), dofs=st.sampled_from([(1,), (0, 1), (0, 1, 2)]),
       step=st.sampled_from([2e-5, 2e-4, 1e-3]), lookback=st.integers(0, 1200), ahead=st.integers(0, 4000),
       forward=st.booleans(), prior_sd=st.sampled_from([0.01, 0.1, 1.0]), spread=st.sampled_from([5.0, 40.0]),
       velocity=st.booleans(), noise=st.sampled_from([0.0, 3.0]))
def test_window_best_sample_equals_naive_argmax(rhythmic, seed, dofs, step, lookback, ahead, forward, prior_sd,
                                                spread, velocity, noise):
    """Pruned coarse-to-fine search (the kernel) == argmax over every sample and component,
    with and without the operator's velocity and position noise as evidence."""
    rng = np.random.default_rng(seed)
    pl = PhaseLikelihood(rhythmic, dofs, position_noise=noise)
    x = rhythmic.goal + rng.normal(0.0, spread, 3)
    extra = pl.velocity_factors(rng.normal(0.0, 60.0, 3), np.full(len(dofs), 5.0)) if velocity else None
    s0 = float(rng.uniform(-10, 10))
    units = np.arange(-lookback, ahead + 1, dtype=float)
    offsets = (1.0 if forward else -1.0) * step * units
    if np.ptp(offsets) >= np.pi:
        return  # the estimator refuses windows of half a cycle or more
    naive = pl.log_likelihood(x, np.mod(s0 + offsets, 2 * np.pi), extra) - 0.5 * (units * step / prior_sd) ** 2
    n, f_best, f_zero = pl.best_in_window(x, s0, step, lookback, ahead, forward, prior_sd, log_extra=extra)
    assert n == int(np.argmax(naive)) - lookback
    assert f_best == pytest.approx(naive.max(), abs=1e-8)
    assert f_zero <= f_best + 1e-12
    assert f_zero <= naive[lookback] + 1e-8  # pruning only drops terms


@settings(max_examples=40 if AS_PYTHON else 200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), D=st.integers(1, 3), K=st.integers(1, 12), circular=st.booleans(),
       width=st.floats(0.01, 3.0), sd_scale=st.sampled_from([1e-3, 0.05, 1.0]))
def test_window_upper_bound_bounds_every_sample_of_its_run(seed, D, K, circular, width, sd_scale):
    """_upper_on (the window search's branch and bound) is at least the likelihood at every
    sample of the run it bounds, with means inside, outside and (angles) across the wrap."""
    from teleprim.numerics.compiled import _log_likelihood_at, _upper_on

    rng = np.random.default_rng(seed)
    log_c = rng.normal(0.0, 5.0, (D, K))
    rel = rng.uniform(-np.pi, width + np.pi, (D, K))
    sd = sd_scale * rng.uniform(0.1, 2.0, (D, K))
    keep = np.tile(np.arange(K), (D, 1))
    n_keep = rng.integers(1, K + 1, D)
    for d in range(D):
        keep[d] = rng.permutation(K)
    buf = np.empty(K)
    u = np.linspace(0.0, width, 41)
    for a, b in ((0, 40), (3, 17), (20, 21), (39, 40), (10, 10)):
        bound = _upper_on(u[a], u[b], log_c, rel, sd, keep, n_keep, circular, buf)
        for j in range(a, b + 1):
            assert _log_likelihood_at(u[j], log_c, rel, sd, keep, n_keep, circular, buf) <= bound + 1e-12 * (
                1 + abs(bound))


def test_compiled_start_likelihood_is_exact_near_its_maximum(rhythmic):
    pl = PhaseLikelihood(rhythmic, range(3))
    s = np.linspace(0, 2 * np.pi, 1300, endpoint=False)
    rng = np.random.default_rng(3)
    for _ in range(3 if AS_PYTHON else 40):
        x = rhythmic.goal + rng.normal(0.0, 30.0, 3)
        a, b = pl.log_likelihood_pruned(x, s), pl.log_likelihood(x, s)
        near = b > b.max() - 10
        np.testing.assert_allclose(a[near], b[near], atol=1e-9)
        assert np.all(a <= b + 1e-9)  # pruning only drops terms
        assert np.argmax(a) == np.argmax(b)


@functools.lru_cache(maxsize=8)
def _eq1_transition(alpha_x: float, beta_x: float, tau: float, dt: float) -> np.ndarray:
    """Eq. 1's exact transition over ``dt`` (``expm``), shape (2, 2); the same for every step."""
    from scipy.linalg import expm

    ab = alpha_x * beta_x
    return expm(np.array([[0.0, tau], [-tau * ab, -tau * alpha_x]]) * dt)


def _reference_motion(agent, position, dt):
    """The agent's motion step in numpy from its current state: the operator's axes follow the
    slave, batched forcing terms at the clock, Eq. 1 by ``expm``, the clipped command."""
    model, frame = agent.model, agent.frame
    x, v = agent.x.copy(), agent.v.copy()
    if not agent.autonomous:
        f = agent._follow
        v[f] = (position[f] - agent._last[f]) / (dt * agent.tau)
        x[f] = position[f]
    driven = agent._all if agent.autonomous else agent.agent_mask
    F = forcing(model, (model.goal + (x - frame.goal) / frame.scale)[None, :], np.array([agent.s]),
                agent.feedback)[0]
    ab = model.alpha_x * model.beta_x
    phi = _eq1_transition(float(model.alpha_x), float(model.beta_x), float(agent.tau), float(dt))
    x_eq = frame.goal + frame.amplitude * F / ab
    x_new = x_eq + phi[0, 0] * (x - x_eq) + phi[0, 1] * v
    v_new = phi[1, 0] * (x - x_eq) + phi[1, 1] * v
    x[driven], v[driven] = x_new[driven], v_new[driven]
    cmd = np.where(driven, agent.tau * v + agent.tracking_gain * (x - position), 0.0)
    return x, v, np.clip(cmd, -agent.velocity_limit, agent.velocity_limit)


@pytest.mark.parametrize("kind", ["agent-sync", "human-sync"])
def test_compiled_agent_step_matches_the_numpy_reference(rhythmic, synth1, kind):
    """Every step of a run (shared, then autonomous): the fused numba step gives the state and
    the command of the numpy reference from the same state."""
    op = synth1.demos[4]
    cls = AgentSynchronized if kind == "agent-sync" else HumanSynchronized
    agent = cls(rhythmic, ["y"], velocity_limit=200.0, tracking_threshold=3.0, coupling=False)
    x = op.X[0].copy()
    agent.reset(x)
    t0 = op.t - op.t[0]
    moved = 0.0
    n = 300 if AS_PYTHON else 1500  # 0.75 s shared, then 0.75 s autonomous
    for i in range(n):
        y = np.interp((i + 1) * 1e-3, t0, op.X[:, 1])
        x_ref, v_ref, cmd_ref = _reference_motion(agent, x, 1e-3)
        s_before = agent.s
        v = agent.step(x, 1e-3)
        np.testing.assert_allclose(v, cmd_ref, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(agent.x, x_ref, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(agent.v, v_ref, rtol=1e-9, atol=1e-9)
        moved = max(moved, abs(agent.s - s_before))
        x += v * 1e-3
        x[1] = y
        if i == n // 2:
            agent.set_autonomous(True)
    assert moved > 0


@MANY
@given(seed=st.integers(0, 10_000), autonomous=st.booleans(), dt=st.sampled_from([1e-3, 2.5e-3, 1e-2]),
       scale=st.sampled_from([0.1, 10.0, 1e3]), hold_axis=st.sampled_from([-1, 0, 1, 2]))
def test_agent_step_kernel_is_the_masked_update_and_agent_motion_bit_for_bit(rhythmic, seed, autonomous, dt, scale,
                                                                            hold_axis):
    """agent_step == the numpy operator-axis update, a copy into last, agent_motion (what
    _Agent.step did before the fusion), then the hold in a bore written in numpy, to the bit,
    on the state, last, command and error."""
    from teleprim.numerics.compiled import (
        FrameTables,
        StepTables,
        agent_motion,
        agent_step,
        plain,
    )

    rng = np.random.default_rng(seed)
    agent = AgentSynchronized(rhythmic, ["y"], velocity_limit=rng.uniform(10.0, 500.0),
                              tracking_threshold=3.0)
    agent.reset(rhythmic.start + rng.normal(0.0, scale, 3))
    agent.s = float(rng.uniform(0.0, 2 * np.pi))
    agent.x, agent.v = rhythmic.start + rng.normal(0.0, scale, 3), rng.normal(0.0, scale, 3)
    position, last = rhythmic.start + rng.normal(0.0, scale, 3), rhythmic.start + rng.normal(0.0, scale, 3)
    f, frame, integ = agent._field, agent.frame, agent._integrator(dt)
    limit = np.ascontiguousarray(agent.velocity_limit)
    driven = agent._all if autonomous else agent.agent_mask
    follow = agent._none if autonomous else agent._follow
    assert FrameTables(*agent._frame_tables).goal is frame.goal
    # The level on the hold's axis is above or below the slave as the draw falls; the plane
    # is the other two axes, with bores around the slave.
    level = float(position[hold_axis] + rng.normal(0.0, scale)) if hold_axis >= 0 else 0.0
    plane = np.array([d for d in range(3) if d != hold_axis][:2], dtype=np.int64)
    holes = position[plane][None, :] + rng.normal(0.0, scale, (int(rng.integers(0, 4)), 2))
    tail = (agent._frame_tables, f.args, plain(StepTables(integ.phi_flat, integ._k, agent.tau, agent.tracking_gain,
                                                          limit, hold_axis, level, plane, holes)))
    # Reference: the former sequence, then the hold.
    x, v = agent.x.copy(), agent.v.copy()
    if not autonomous:
        v[follow] = (position[follow] - last[follow]) / (dt * agent.tau)
        x[follow] = position[follow]
    ref_last = position.copy()
    ref_cmd = np.zeros(3)
    ref_err = agent_motion(x, v, position, driven, agent.s, *tail, ref_cmd)
    if hold_axis >= 0 and len(holes) and follow[hold_axis] and position[hold_axis] < level:
        near = holes[np.argmin(((holes - position[plane]) ** 2).sum(axis=1))]
        if np.dot(position[plane] - near, ref_cmd[plane] * driven[plane]) > 0:  # away from the centre
            x[driven], v[driven], ref_cmd[driven], ref_err = position[driven], 0.0, 0.0, 0.0
    # Fused.
    x2, v2, last2, cmd2 = agent.x.copy(), agent.v.copy(), last.copy(), np.full(3, np.nan)
    err = agent_step(x2, v2, last2, position, follow, dt * agent.tau, driven, agent.s, *tail, cmd2)
    assert err == ref_err
    for a, b in ((x2, x), (v2, v), (last2, ref_last), (cmd2, ref_cmd)):
        assert np.array_equal(a, b)
    assert np.all(np.abs(cmd2) <= limit) and np.all(np.isfinite(cmd2))


def _reference_lags(agent, position):
    """HumanSynchronized.operator_lags in numpy, the envelope by the batched regression."""
    model, frame = agent.model, agent.frame
    s = float(np.mod(agent.s, 2 * np.pi))
    ds = 0.01 * abs(float(model.phase.rate(s)))
    S = np.broadcast_to(np.array([s, s + ds]).reshape(1, 2, 1), (model.n_dofs, 2, 1))
    mean, var = model.envelope_regressor.predict(np.ascontiguousarray(S), return_var=True)
    mean, var = mean[..., 0].T, var[..., 0].T  # (2, D)
    centre = frame.goal + (mean[0] - model.goal) * frame.scale
    moving = (mean[1] - mean[0]) * frame.scale  # where the primitive goes in the next 10 ms
    sd = np.sqrt(var[0]) * np.abs(frame.scale)
    off = position - centre
    margin = agent.wait_for_operator * sd + 0.5 * agent._spread * np.abs(frame.scale)
    behind = (off * moving < 0) & (np.abs(off) > margin)
    return bool(np.any(behind[agent._follow]))


def test_compiled_operator_lags_is_the_numpy_method(rhythmic):
    """HumanSynchronized.operator_lags: the compiled kernel and the numpy reference agree on
    positions around the band over the whole cycle, and both answers occur."""
    agent = HumanSynchronized(rhythmic, ["x", "y"], velocity_limit=200.0, lag_test="band")
    agent.reset(rhythmic.start)
    rng = np.random.default_rng(7)
    seen = set()
    for s in np.linspace(0.0, 2 * np.pi, 30 if AS_PYTHON else 60, endpoint=False):
        for _ in range(5 if AS_PYTHON else 20):
            position = rhythmic.start + rng.normal(0.0, 30.0, 3)
            agent.s = float(s)
            answer = agent.operator_lags(position)
            assert answer == _reference_lags(agent, position), (s, position)
            seen.add(answer)
    assert seen == {True, False}


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 100_000), G=st.integers(1, 700), R=st.integers(1, 300), spread=st.floats(0.0, 30.0))
def test_row_sums_are_numpys_to_the_bit(seed, G, R, spread):
    """compiled.row_sums (the filter's progress marginal) == ``a.sum(axis=1)``, bit for bit,
    rows short (sequential), of the eight running sums (8..128) and long (pairwise halves)."""
    from teleprim.numerics.compiled import row_sums

    rng = np.random.default_rng(seed)
    a = rng.random((G, R)) * np.exp(rng.normal(0.0, spread, (G, R)))
    out = np.empty(G)
    row_sums(a, out)
    assert out.tobytes() == a.sum(axis=1).tobytes()
    if G >= 16:  # the filter's read-out marginal (to the bit) and box (to rounding), by the kernels and by numpy
        from teleprim.sharing.phase_filter import marginal_and_box

        for circular in (True, False):
            ref, got = marginal_and_box(a, circular), marginal_and_box(a, circular, compiled=True)
            assert ref[0].tobytes() == got[0].tobytes()
            np.testing.assert_allclose(got[1], ref[1], rtol=1e-13, atol=0)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 100_000), G=st.integers(3, 300), w=st.integers(1, 20), circular=st.booleans())
def test_box_sums_are_the_window_sums(seed, G, w, circular):
    """compiled.box_sums against a hand-written window sum (wrapping or cut at the ends), in
    exact rational arithmetic on small integers, so any order must give the same value."""
    from teleprim.numerics.compiled import box_sums

    w = min(w, (G - 1) // 2)
    if w < 1:
        return
    pu = np.random.default_rng(seed).integers(0, 1000, G).astype(float)
    out = np.empty(G)
    box_sums(pu, w, circular, out)
    for g in range(G):
        window = [g + i for i in range(-w, w + 1)]
        idx = [k % G for k in window] if circular else [k for k in window if 0 <= k < G]
        assert out[g] == sum(pu[idx])


@MANY
@given(seed=st.integers(0, 10_000), scale=st.sampled_from([1.0, 30.0, 300.0]), outside=st.floats(0.5, 6.0))
def test_compiled_outside_test_is_the_numpy_one(rhythmic, seed, scale, outside):
    """ClockEstimator.is_outside: all_far_at on the full position == the numpy test on its
    operator DOFs; a DOF index past the position is refused as the gathered copy refuses it."""
    rng = np.random.default_rng(seed)
    clock = ClockEstimator(rhythmic, [0, 1], outside=outside)
    position = rhythmic.start + rng.normal(0.0, scale, 3)
    op = clock.operator
    dx = position[op.dofs][:, None] - op.mu_x
    assert clock.is_outside(position) == bool(np.all((dx * dx / op.var_x).min(axis=1) > outside ** 2))
    with pytest.raises(IndexError):
        clock.is_outside(position[:1])
    with pytest.raises(IndexError):
        position[:1][op.dofs]  # what the gathered copy does
