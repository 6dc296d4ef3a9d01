"""Tests of the DMP: canonical systems, Eq. 1 / Eq. 2 consistency, derivatives, and
learning + reproduction end to end on small synthetic demonstrations."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleprim import Demo, learn
from teleprim.dmp.phase import (
    PHASES,
    DiscretePhase,
    RhythmicPhase,
    make_phase,
    phase_from_dict,
)
from teleprim.dmp.transform import (
    ALPHA_X,
    BETA_X,
    DmpIntegrator,
    acceleration,
    forcing_terms,
    smooth_derivatives,
)
from teleprim.learning.reproduce import forcing, infer_start_phase, make_frame
from teleprim.numerics.gmm import TWO_PI, wrap_angle

# --- 1. canonical systems ----------------------------------------------------------------

@pytest.mark.parametrize("duration, s_end", [(1.0, 0.01), (2.5, 0.01), (0.7, 0.001)])
def test_discrete_phase(duration, s_end):
    ph = DiscretePhase(duration=duration, s_end=s_end)
    u = np.linspace(0.0, 1.0, 21)
    s = ph.from_progress(u)
    np.testing.assert_allclose(ph.to_progress(s), u, atol=1e-12)
    assert s[0] == pytest.approx(1.0) and s[-1] == pytest.approx(s_end)
    assert np.all(np.diff(s) < 0)
    # advance is the closed-form solution of ds/dt = -tau alpha_s s.
    for s0, dt, tau in [(1.0, 0.01, 1.0), (0.3, 0.2, 1.0), (0.5, 0.05, 2.0), (0.9, 1.3, 0.5)]:
        want = s0 * math.exp(-tau * ph.alpha_s * dt)
        assert ph.advance(s0, dt, tau) == pytest.approx(want, rel=1e-14)
        assert ph.rate(s0, tau) == pytest.approx(-tau * ph.alpha_s * s0)
    # After `duration` seconds at tau = 1 the phase is s_end, in one step or in many.
    assert ph.advance(1.0, duration) == pytest.approx(s_end, rel=1e-12)
    s = 1.0
    n = 1000
    for _ in range(n):
        s = ph.advance(s, duration / n)
    assert s == pytest.approx(s_end, rel=1e-9)
    # tau = 2 gets there in half the time.
    assert ph.advance(1.0, duration / 2, tau=2.0) == pytest.approx(s_end, rel=1e-12)
    # The rate is the derivative of the solution.
    h = 1e-6
    assert (ph.advance(0.4, h) - ph.advance(0.4, -h)) / (2 * h) == pytest.approx(ph.rate(0.4), rel=1e-6)


@pytest.mark.parametrize("duration", [1.0, 2.3])
def test_rhythmic_phase(duration):
    ph = RhythmicPhase(duration=duration)
    u = np.linspace(0.0, 0.99, 23)
    np.testing.assert_allclose(ph.to_progress(ph.from_progress(u)), u, atol=1e-12)
    assert ph.from_progress(1.0) == pytest.approx(TWO_PI)
    # to_progress works on wrapped phases.
    np.testing.assert_allclose(ph.to_progress(ph.from_progress(u) + 3 * TWO_PI), u, atol=1e-12)
    assert ph.advance(0.0, duration) == pytest.approx(TWO_PI)
    assert ph.advance(1.0, 2 * duration) == pytest.approx(1.0 + 2 * TWO_PI)
    assert ph.advance(0.0, duration / 2, tau=2.0) == pytest.approx(TWO_PI)
    assert ph.rate(0.3, 2.0) == pytest.approx(2 * TWO_PI / duration)


def test_make_phase():
    assert make_phase("discrete", 2.0) == DiscretePhase(2.0)
    assert make_phase("rhythmic", 2.0) == RhythmicPhase(2.0)
    assert not DiscretePhase(1.0).circular and RhythmicPhase(1.0).circular
    with pytest.raises(ValueError):
        make_phase("oscillating", 1.0)
    assert make_phase("discrete", 2.0, s_end=0.001) == DiscretePhase(2.0, s_end=0.001)
    assert make_phase("rhythmic", 2.0, s_end=0.001) == RhythmicPhase(2.0)  # not a parameter of its kind
    for kind, cls in PHASES.items():
        assert make_phase(kind, 1.5).kind == kind and isinstance(make_phase(kind, 1.5), cls)
        assert phase_from_dict(make_phase(kind, 1.5).to_dict()) == make_phase(kind, 1.5)
        assert tuple(make_phase(kind, 1.5).to_dict()) == cls.keys


@pytest.mark.parametrize("ph", [DiscretePhase(2.0, s_end=0.02), RhythmicPhase(2.0)], ids=["discrete", "rhythmic"])
def test_phase_answers_what_callers_ask(ph):
    # direction: the sign of ds/dt, from the dynamics themselves.
    s_mid = float(ph.from_progress(0.5))
    assert np.sign(ph.advance(s_mid, 0.01) - s_mid) == ph.direction == np.sign(ph.rate(s_mid))
    # end: where a movement from its start is over, reached after `duration` seconds.
    assert ph.end(ph.start) == pytest.approx(ph.advance(ph.start, ph.duration), rel=1e-12)
    # wrap: into the phase's own range; the progress it stands for is unchanged.
    s = ph.from_progress(np.array([0.0, 0.3, 0.99])) + (3 * TWO_PI if ph.circular else 0.0)
    w = ph.wrap(s)
    np.testing.assert_allclose(ph.to_progress(w), ph.to_progress(s), atol=1e-12)
    assert np.all((w >= 0) & (w < TWO_PI)) if ph.circular else w is s
    # limit: the clock never runs past the movement's end (a cycle has none).
    past = ph.advance(ph.start, 2 * ph.duration)
    assert ph.limit(past) == (past if ph.circular else ph.s_end)
    assert ph.limit(s_mid) == s_mid
    # progress_samples: one movement, a cycle without its end (= its start).
    u = ph.progress_samples(5)
    assert u[0] == 0.0 and (u[-1] < 1.0 if ph.circular else u[-1] == 1.0) and np.all(np.diff(u) > 0)
    # progress_along: a demo's phases, unwrapped along it for a cycle.
    along = np.linspace(0.1, 1.4, 40)  # progress past one cycle
    np.testing.assert_allclose(ph.progress_along(ph.wrap(ph.from_progress(along))),
                               along, atol=1e-12)
    assert ph.default_encoding == ("em" if ph.circular else "tiled")


# --- 2. Eq. 2 inverts Eq. 1 --------------------------------------------------------------

def mj(u):
    return 10 * u**3 - 15 * u**4 + 6 * u**5


def mj_d(u):
    return 30 * u**2 - 60 * u**3 + 30 * u**4


def mj_dd(u):
    return 60 * u - 180 * u**2 + 120 * u**3


X0 = np.array([0.2, -0.4])
G = np.array([1.0, 0.5])
T_ANALYTIC = 1.5


def analytic(t, T=T_ANALYTIC):
    """A minimum-jerk reach plus a sine in DOF 1: positions and two time derivatives."""
    u = t / T
    w = 2 * np.pi / T
    x = X0 + (G - X0) * mj(u)[:, None]
    xd = (G - X0) * (mj_d(u) / T)[:, None]
    xdd = (G - X0) * (mj_dd(u) / T**2)[:, None]
    x[:, 1] += 0.3 * np.sin(w * t)
    xd[:, 1] += 0.3 * w * np.cos(w * t)
    xdd[:, 1] += -0.3 * w * w * np.sin(w * t)
    return x, xd, xdd


def euler_step(x, v, F, goal, amp, dt, tau=1.0):
    """Reference: one semi-implicit Euler step of Eq. 1 (velocity first, then position with the
    new velocity); stable for ``dt * tau * sqrt(alpha_x beta_x) < 2 sqrt(2) - 2``."""
    v = v + dt * acceleration(x, v, F, goal, amp, tau)
    return x + dt * tau * v, v


def integrate(t_f, F, x0, v0, goal, amp, dt, tau, t_end):
    n = round(t_end / dt)
    x, v = x0.copy(), v0.copy()
    out = [x.copy()]
    Fi = np.column_stack([np.interp(np.arange(n) * dt, t_f, F[:, d]) for d in range(F.shape[1])])
    for i in range(n):
        x, v = euler_step(x, v, Fi[i], goal, amp, dt, tau)
        out.append(x.copy())
    return np.arange(n + 1) * dt, np.asarray(out)


def test_acceleration_of_eq1_with_eq2_forcing_is_the_demo_acceleration():
    t = np.linspace(0, T_ANALYTIC, 301)
    x, xd, xdd = analytic(t)
    a = G - X0
    for tau in (1.0, 0.5, 2.0):
        F = forcing_terms(x, xd, xdd, G, a, tau)
        # Eq. 1 with v = xd / tau gives dv/dt = xdd / tau.
        np.testing.assert_allclose(acceleration(x, xd / tau, F, G, a, tau), xdd / tau,
                                   rtol=1e-10, atol=1e-10)
    # The paper's Eq. 2 written out, at tau = 1.
    F = forcing_terms(x, xd, xdd, G, a)
    np.testing.assert_allclose(F, xdd / a - ALPHA_X * (BETA_X * (G - x) - xd) / a, rtol=1e-12)
    assert BETA_X == ALPHA_X / 4  # critically damped


def test_forcing_terms_are_invariant_under_time_scaling():
    # y(t) = x(tau t) has derivatives tau x', tau^2 x''; with tau in Eq. 2 its forcing terms
    # at t equal those of x at tau t: the same primitive runs faster.
    tau = 2.0
    t = np.linspace(0, T_ANALYTIC / tau, 151)
    x, xd, xdd = analytic(tau * t)
    F_fast = forcing_terms(x, tau * xd, tau**2 * xdd, G, G - X0, tau)
    F_slow = forcing_terms(x, xd, xdd, G, G - X0, 1.0)
    np.testing.assert_allclose(F_fast, F_slow, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("tau", [1.0, 2.0, 0.5])
def test_integrating_eq1_reproduces_the_trajectory(tau):
    T = T_ANALYTIC / tau
    t = np.linspace(0, T, 3001)
    x, xd, xdd = analytic(tau * t)
    xd, xdd = tau * xd, tau**2 * xdd  # the trajectory played at tau
    a = G - X0
    F = forcing_terms(x, xd, xdd, G, a, tau)
    errs = []
    for dt in (2e-4, 1e-4):
        tt, X = integrate(t, F, x[0], xd[0] / tau, G, a, dt, tau, T)
        want, _, _ = analytic(tau * tt)
        errs.append(np.max(np.abs(X - want)))
    span = np.ptp(x, axis=0).max()
    assert errs[1] < 2e-3 * span
    # Semi-implicit Euler is first order: halving dt halves the error.
    assert 0.35 < errs[1] / errs[0] < 0.65


def test_integration_with_wrong_forcing_does_not_reproduce():
    # Control for the test above: Eq. 2 at another tau gives a visibly different trajectory.
    t = np.linspace(0, T_ANALYTIC, 3001)
    x, xd, xdd = analytic(t)
    a = G - X0
    errs = []
    for tau_f in (1.0, 1.3):
        F = forcing_terms(x, xd, xdd, G, a, tau_f)
        tt, X = integrate(t, F, x[0], xd[0], G, a, 1e-4, 1.0, T_ANALYTIC)
        errs.append(np.max(np.abs(X - analytic(tt)[0])))
    assert errs[1] > 10 * errs[0]


def test_euler_reference_is_stable_within_its_bound():
    # euler_step's docstring: stable for dt * tau * sqrt(alpha_x beta_x) < 2 sqrt(2) - 2. Without
    # forcing, the critically damped system must then settle at the goal from any start.
    k = ALPHA_X * BETA_X
    for tau in (1.0, 2.0):
        for w in (0.3, 0.6, 0.8):
            dt = w / (tau * np.sqrt(k))
            x, v = np.array([1.0]), np.array([0.0])
            for _ in range(3000):
                x, v = euler_step(x, v, np.zeros(1), np.zeros(1), np.ones(1), dt, tau)
            assert abs(x[0]) < 1e-6, f"diverges for dt*tau*sqrt(alpha*beta) = {w} at tau = {tau}"
    # ... and beyond the bound it does diverge, so the bound is the real one.
    dt = 0.9 / np.sqrt(k)
    x, v = np.array([1.0]), np.array([0.0])
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(3000):
            x, v = euler_step(x, v, np.zeros(1), np.zeros(1), np.ones(1), dt, 1.0)
    assert not abs(x[0]) < 1e-6


def test_exact_integrator_matches_fine_euler_and_is_stable_at_any_step():
    F, g, a = np.array([0.7, -0.2]), np.array([1.0, 2.0]), np.array([2.0, 1.0])
    x0, v0 = np.array([0.0, 3.0]), np.array([0.5, -1.0])
    for tau in (1.0, 2.0):
        integ = DmpIntegrator(ALPHA_X, BETA_X, tau, 0.01)
        x, v = integ.step(x0, v0, F, g, a)
        xe, ve = x0.copy(), v0.copy()
        for _ in range(10000):
            xe, ve = euler_step(xe, ve, F, g, a, 1e-6, tau)
        assert np.allclose(x, xe, atol=1e-4) and np.allclose(v, ve, atol=1e-2)
        # Huge steps: no divergence, and the state lands at the equilibrium g + a F / (alpha beta).
        big = DmpIntegrator(ALPHA_X, BETA_X, tau, 5.0)
        xb, vb = big.step(x0, v0, F, g, a)
        assert np.allclose(xb, g + a * F / (ALPHA_X * BETA_X), atol=1e-9) and np.allclose(vb, 0, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), D=st.integers(1, 6), tau=st.sampled_from([0.3, 1.0, 4.0]),
       dt=st.sampled_from([1e-3, 1e-2, 0.3]))
def test_dmp_step_kernel_is_the_matrix_exponential_of_eq1(seed, D, tau, dt):
    """The integrator's compiled step (:func:`teleprim.numerics.compiled.dmp_step`) equals
    ``expm`` of Eq. 1 written as one affine system per DOF, ``[x, v, 1]`` (F held), and
    broadcasting inputs give the same values as full arrays."""
    from scipy.linalg import expm

    rng = np.random.default_rng(seed)
    x, v, F = rng.normal(0, 3, D), rng.normal(0, 10, D), rng.normal(0, 50, D)
    g, a = rng.normal(0, 3, D), rng.uniform(0.2, 3.0, D) * rng.choice([-1.0, 1.0], D)
    xn, vn = DmpIntegrator(ALPHA_X, BETA_X, tau, dt).step(x, v, F, g, a)
    for d in range(D):
        A = np.array([[0.0, tau, 0.0],
                      [-tau * ALPHA_X * BETA_X, -tau * ALPHA_X, tau * (ALPHA_X * BETA_X * g[d] + a[d] * F[d])],
                      [0.0, 0.0, 0.0]])
        want = expm(A * dt) @ np.array([x[d], v[d], 1.0])
        scale = 1.0 + np.abs(want).max() + abs(g[d]) + abs(a[d] * F[d]) / (ALPHA_X * BETA_X)
        assert xn[d] == pytest.approx(want[0], abs=1e-9 * scale)
        assert vn[d] == pytest.approx(want[1], abs=1e-7 * scale * ALPHA_X)
    xb, vb = DmpIntegrator(ALPHA_X, BETA_X, tau, dt).step(x, v, 0.0, g, 1.0)
    xf, vf = DmpIntegrator(ALPHA_X, BETA_X, tau, dt).step(x, v, np.zeros(D), g, np.ones(D))
    assert np.array_equal(xb, xf) and np.array_equal(vb, vf)


# --- 3. smoothed derivatives -------------------------------------------------------------

def test_smooth_derivatives_on_a_noisy_sine():
    rng = np.random.default_rng(0)
    dt = 0.01
    t = np.arange(0, 4.0, dt)
    w = np.pi
    clean = np.column_stack([np.sin(w * t), 0.5 * np.cos(w * t)])
    X = clean + rng.normal(0, 0.05, clean.shape)
    v_true = np.column_stack([w * np.cos(w * t), -0.5 * w * np.sin(w * t)])
    a_true = np.column_stack([-w * w * np.sin(w * t), -0.5 * w * w * np.cos(w * t)])
    inner = slice(20, -20)
    rms = lambda e: float(np.sqrt(np.mean(e[inner] ** 2)))
    fd_v = np.gradient(X, dt, axis=0)
    fd_a = np.gradient(fd_v, dt, axis=0)
    # Default window (0.15 s): a cubic Savitzky-Golay filter over 15 samples divides the
    # noise of the second derivative by about 20 compared with double differences.
    x, xd, xdd = smooth_derivatives(t, X)
    assert rms(x - clean) < 0.05  # smoothing removes noise, not signal
    assert rms(xd - v_true) < 0.3 * rms(fd_v - v_true)
    assert rms(xdd - a_true) < 0.08 * rms(fd_a - a_true)
    # A wider window trades a little bias for much less noise.
    x, xd, xdd = smooth_derivatives(t, X, window=0.5)
    assert rms(x - clean) < 0.02
    assert rms(xd - v_true) < 0.05 * rms(fd_v - v_true)
    assert rms(xd - v_true) < 0.05 * w
    assert rms(xdd - a_true) < 0.005 * rms(fd_a - a_true)
    assert rms(xdd - a_true) < 0.15 * w * w


def test_smooth_derivatives_exact_on_a_cubic():
    # A cubic is reproduced exactly by a cubic Savitzky-Golay filter, edges included.
    t = np.linspace(0.0, 2.0, 201)
    c = np.array([0.3, -1.0, 2.0, -0.7])
    x = c[0] + c[1] * t + c[2] * t**2 + c[3] * t**3
    xd = c[1] + 2 * c[2] * t + 3 * c[3] * t**2
    xdd = 2 * c[2] + 6 * c[3] * t
    xs, xds, xdds = smooth_derivatives(t, x[:, None])
    np.testing.assert_allclose(xs[:, 0], x, atol=1e-9)
    np.testing.assert_allclose(xds[:, 0], xd, atol=1e-8)
    np.testing.assert_allclose(xdds[:, 0], xdd, atol=1e-6)


def test_smooth_derivatives_with_irregular_sampling():
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.008, 0.012, 400))
    w = 2.0
    X = np.sin(w * t)[:, None]
    _x, xd, xdd = smooth_derivatives(t, X)
    inner = slice(20, -20)
    assert np.max(np.abs(xd[inner, 0] - w * np.cos(w * t[inner]))) < 0.02 * w
    assert np.max(np.abs(xdd[inner, 0] + w * w * np.sin(w * t[inner]))) < 0.05 * w * w


# --- 4. learning and reproduction end to end ---------------------------------------------

DURATIONS = (2.0, 2.3, 1.8, 2.1)
DT_DEMO = 0.01
START = np.array([0.0, 0.1])
GOAL = np.array([1.0, -0.5])


def discrete_demos(seed=0):
    """Point-to-point reaches in 2 DOFs, with mild time warps; each starts and ends at rest."""
    rng = np.random.default_rng(seed)
    out = []
    for T in DURATIONS:
        t = np.arange(0.0, T + 1e-9, DT_DEMO)
        u = t / T
        c = rng.uniform(-0.15, 0.15)
        w = u + c * np.sin(np.pi * u) / np.pi  # monotone warp of [0, 1]
        m = mj(w)
        X = START + (GOAL - START) * m[:, None]
        X[:, 1] += 0.4 * m * (1 - m)  # a detour in DOF 1
        out.append(Demo(t, X, ("q0", "q1"), source=f"reach-{T}"))
    return out


def rhythmic_demos(seed=0):
    """One cycle each of a figure-eight-like closed curve, with mild time warps."""
    rng = np.random.default_rng(seed)
    out = []
    for T in DURATIONS:
        t = np.arange(0.0, T + 1e-9, DT_DEMO)
        u = t / T
        c = rng.uniform(-0.1, 0.1)
        th = TWO_PI * (u + c * np.sin(TWO_PI * u) / TWO_PI)
        X = np.column_stack([np.cos(th), 0.5 * np.sin(2 * th) + 0.2])
        out.append(Demo(t, X, ("a", "b"), source=f"cycle-{T}"))
    return out


@functools.cache
def discrete_model():
    return learn(discrete_demos(), kind="discrete", n_samples=200, max_iter=10)


@functools.cache
def rhythmic_model():
    return learn(rhythmic_demos(), kind="rhythmic", n_samples=200, max_iter=10)


def path_distance(X, path):
    """Largest distance from a point of X to the nearest point of the densely sampled path."""
    d = np.sqrt(((X[:, None, :] - path[None, :, :]) ** 2).sum(-1))
    return float(d.min(axis=1).max())


def test_discrete_reproduction_reaches_the_goal_at_rest():
    model = discrete_model()
    demos = discrete_demos()
    ref = demos[model.training.reference]
    np.testing.assert_allclose(model.goal, ref.X[-1], atol=1e-3)
    span = np.ptp(ref.X, axis=0).max()
    r = model.reproduce()
    np.testing.assert_allclose(r.X[0], model.start)
    assert np.max(np.abs(r.X[-1] - model.goal)) < 5e-3 * span
    assert np.max(np.abs(r.V[-1])) < 1e-2 * span
    # It gets there along the demonstrated path, not along any path.
    assert path_distance(r.X, ref.X) < 0.03 * span
    # Durations: the movement takes about as long as the reference did.
    arrive = r.t[np.flatnonzero(np.max(np.abs(r.X - model.goal), axis=1) > 0.05 * span)[-1] + 1]
    assert 0.6 * ref.duration < arrive < 1.2 * ref.duration


def test_discrete_reproduction_to_a_new_goal():
    model = discrete_model()
    for shift in ([0.3, 0.2], [-0.2, -0.3]):
        goal = model.goal + np.array(shift)
        # At rest relative to the new movement's size (the rollout's own rule).
        span = np.ptp(np.vstack([model.start, goal]), axis=0).max()
        r = model.reproduce(goal=goal)
        assert r.t[-1] < 3 * model.phase.duration - 0.05  # it stopped at rest, not at the cap
        assert np.max(np.abs(r.X[-1] - goal)) < 1e-2 * span
        assert np.max(np.abs(r.V[-1])) < 1e-2 * span
        assert np.all(np.isfinite(r.X))


def test_discrete_reproduction_from_a_new_start_keeps_the_goal():
    # As in every DMP formulation since Ijspeert et al.: a new start alone keeps the goal.
    model = discrete_model()
    span = np.ptp(np.vstack([model.start, model.goal]), axis=0).max()
    for offset in ([0.1, -0.05], [-0.3, 0.2]):
        x0 = model.start + np.array(offset)
        r = model.reproduce(start=x0)
        np.testing.assert_allclose(r.X[0], x0)
        assert np.max(np.abs(r.X[-1] - model.goal)) < 1e-3 * np.ptp(np.vstack([x0, model.goal]), axis=0).max()
        assert np.max(np.abs(r.X[-1] - model.goal)) < 2e-3 * span


def test_discrete_reproduction_from_a_new_start_translates_when_asked():
    model = discrete_model()
    offset = np.array([0.1, -0.05])
    r0 = model.reproduce()
    r1 = model.reproduce(start=model.start + offset, translate=True)
    np.testing.assert_allclose(r1.X[0], model.start + offset)
    n = min(len(r0.t), len(r1.t))
    assert np.max(np.abs(r1.X[:n] - offset - r0.X[:n])) < 1e-9


def _arrival_time(r, goal, tol):
    """Time after which the rollout stays within ``tol`` of the goal (inf if it never does)."""
    far = np.max(np.abs(r.X - goal), axis=1) > tol
    if far[-1]:
        return np.inf
    return r.t[np.flatnonzero(far)[-1] + 1] if far.any() else 0.0


def test_tau_halves_the_time_and_keeps_the_path():
    # At the default integration step, as a user calls it.
    model = discrete_model()
    span = np.ptp(np.vstack([model.start, model.goal]), axis=0).max()
    r1 = model.reproduce(tau=1.0)
    with np.errstate(over="ignore", invalid="ignore"):
        r2 = model.reproduce(tau=2.0)
    assert np.max(np.abs(r2.X - model.goal)) < 2 * span, "tau = 2 rollout diverges"
    ratio = _arrival_time(r2, model.goal, 0.05 * span) / _arrival_time(r1, model.goal, 0.05 * span)
    assert ratio == pytest.approx(0.5, abs=0.05)
    # Same path: positions compared at the same phase.
    u = np.linspace(0.0, 1.0, 300)

    def at(r):
        p = model.phase.to_progress(r.s)
        return np.column_stack([np.interp(u, p, r.X[:, d]) for d in range(r.X.shape[1])])

    assert np.max(np.abs(at(r2) - at(r1))) < 0.01 * span


def test_tau_with_the_step_scaled_is_the_same_rollout():
    # With dt scaled by 1/tau the discrete dynamics are the same, step for step.
    model = discrete_model()
    r3 = model.reproduce(tau=2.0, dt=0.005)
    r4 = model.reproduce(tau=1.0, dt=0.01)
    assert len(r3.t) == len(r4.t)
    np.testing.assert_allclose(r3.t, r4.t / 2)
    np.testing.assert_allclose(r3.X, r4.X, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(r3.V, 2 * r4.V, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(r3.s, r4.s, rtol=1e-12)
    span = np.ptp(np.vstack([model.start, model.goal]), axis=0).max()
    assert _arrival_time(r3, model.goal, 0.05 * span) == pytest.approx(
        _arrival_time(r4, model.goal, 0.05 * span) / 2)


def _acc_sum_at_rest(model, x0, s):
    """Sum over DOFs of |dv/dt| of Eq. 1 at rest at x0, written out independently."""
    frame = make_frame(model, x0)
    xm = np.broadcast_to(frame.to_model(model, x0), (len(s), model.n_dofs))
    F = forcing(model, xm, s)
    acc = model.alpha_x * (model.beta_x * (frame.goal - x0)) + frame.amplitude * F
    return np.abs(acc).sum(axis=1)


def test_infer_start_phase_discrete_starts_at_rest():
    model = discrete_model()
    x0 = model.start
    s0 = infer_start_phase(model, x0)
    # The reference starts at rest at its own beginning: the phase is near s = 1.
    assert model.phase.to_progress(s0) < 0.1
    # It is the minimiser over the sampled phases.
    grid = model.phase.from_progress(np.linspace(0.0, 1.0, 1300))
    acc = _acc_sum_at_rest(model, x0, grid)
    assert _acc_sum_at_rest(model, x0, np.array([s0]))[0] == pytest.approx(acc.min(), rel=1e-9, abs=1e-9)
    # Initial acceleration small compared with the demonstrated peak acceleration (the
    # reference is a minimum-jerk reach: its acceleration is zero at the start).
    ref = discrete_demos()[model.training.reference]
    demo_acc = np.gradient(np.gradient(ref.X, DT_DEMO, axis=0), DT_DEMO, axis=0)
    peak = np.abs(demo_acc).max()
    r = model.reproduce(dt=0.005)
    a0 = np.abs((r.V[1] - r.V[0]) / 0.005)
    assert np.max(a0) < 0.25 * peak
    # A phase in mid-movement would not start at rest.
    s_mid = model.phase.from_progress(0.3)
    assert _acc_sum_at_rest(model, x0, np.array([s_mid]))[0] > 10 * acc.min()


def test_infer_start_phase_rhythmic_with_the_demonstrated_velocity():
    model = rhythmic_model()
    ref = rhythmic_demos()[model.training.reference]
    v0 = (ref.X[1] - ref.X[0]) / DT_DEMO
    s0 = infer_start_phase(model, ref.X[0], v0=v0)
    assert 0.0 <= s0 < TWO_PI
    assert abs(wrap_angle(s0)) < 0.2  # the reference's phase there is 0


def test_rhythmic_cycle_closes():
    model = rhythmic_model()
    ref = rhythmic_demos()[model.training.reference]
    span = np.ptp(ref.X, axis=0).max()
    r = model.reproduce(cycles=1, start_phase=0.0)
    assert r.t[-1] == pytest.approx(model.phase.duration, abs=0.011)
    assert np.max(np.abs(r.X[-1] - r.X[0])) < 0.02 * span
    assert path_distance(r.X, ref.X) < 0.05 * span
    # The whole curve is traced: the reproduction visits every part of the demo.
    assert path_distance(ref.X, r.X) < 0.05 * span


def test_rhythmic_reproduction_repeats():
    model = rhythmic_model()
    ref = rhythmic_demos()[model.training.reference]
    span = np.ptp(ref.X, axis=0).max()
    r1 = model.reproduce(cycles=1)
    r2 = model.reproduce(cycles=2)
    n = len(r1.t) - 1
    assert len(r2.t) == 2 * n + 1
    np.testing.assert_allclose(r2.X[: n + 1], r1.X, atol=1e-12)
    # After the start from rest has died out, the second cycle repeats the first.
    settle = int(0.3 * n)
    assert np.max(np.abs(r2.X[n + settle:] - r2.X[settle:n + 1])) < 0.02 * span
    assert np.all((r2.s >= 0) & (r2.s < TWO_PI))
    assert path_distance(r2.X[settle:], ref.X) < 0.05 * span


def test_rhythmic_tau_and_amplitude():
    model = rhythmic_model()
    r1 = model.reproduce(cycles=2, start_phase=0.0)
    r2 = model.reproduce(cycles=2, start_phase=0.0, tau=2.0, dt=0.005)
    # Same number of steps, half the time, same positions (dt * tau is the same).
    np.testing.assert_allclose(r2.t[-1], r1.t[-1] / 2)
    np.testing.assert_allclose(r2.X, r1.X, rtol=1e-9, atol=1e-12)
    # Amplitude scaling about the centre (the rhythmic goal).
    r3 = model.reproduce(cycles=2, start_phase=0.0, amplitude=2.0,
                         start=model.goal + 2.0 * (model.start - model.goal))
    np.testing.assert_allclose(r3.X - model.goal, 2.0 * (r1.X - model.goal), atol=1e-9)
