"""Property tests: learning and reproduction stay finite and well-posed on degenerate data.

Degenerate: a DOF that never moves, the same demo given two or three times, one or two
components, many components (a third of the samples per demo); discrete and rhythmic.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from teleprim import Demo, learn, load_model
from teleprim.numerics.gmm import TWO_PI

# Each example learns a model (~0.1-1 s): no shrinking, so a failure reports quickly (the
# falsifying example is still printed).
PROPS = settings(max_examples=8, deadline=None,
                 phases=[Phase.explicit, Phase.reuse, Phase.generate],
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

KINDS = st.sampled_from(["discrete", "rhythmic"])
N_SAMPLES = st.integers(60, 150)
SEEDS = st.integers(0, 2**16)


def _mj(u):
    return 10 * u**3 - 15 * u**4 + 6 * u**5


def make_demos(kind: str, n_dofs: int, seed: int, n_demos: int = 3) -> list[Demo]:
    """Smooth synthetic demos: reaches (discrete) or closed curves (rhythmic), time-warped."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(-1, 1, n_dofs)
    goal = start + rng.choice([-1, 1], n_dofs) * rng.uniform(0.3, 1.0, n_dofs)
    harm = rng.normal(0, 0.4, (n_dofs, 2, 2))
    names = tuple(f"j{i}" for i in range(n_dofs))
    demos = []
    for i in range(n_demos):
        T = rng.uniform(1.2, 2.2)
        rate = rng.choice([50.0, 100.0])
        t = np.arange(0.0, T + 1e-9, 1.0 / rate)
        u = t / T
        if kind == "discrete":
            w = u + rng.uniform(-0.15, 0.15) * np.sin(np.pi * u) / np.pi
            m = _mj(w)[:, None]
            X = start + (goal - start) * m + rng.normal(0, 0.1, n_dofs) * m * (1 - m)
        else:
            th = TWO_PI * (u + rng.uniform(-0.08, 0.08) * np.sin(TWO_PI * u) / TWO_PI)
            X = start + sum(harm[:, h, 0] * np.cos((h + 1) * th)[:, None]
                            + harm[:, h, 1] * np.sin((h + 1) * th)[:, None] for h in range(2))
            X += (0.3 + rng.uniform(0, 0.2)) * np.sin(th)[:, None]  # every DOF moves
        X += rng.normal(0, 1e-3, X.shape)
        demos.append(Demo(t, X, names, source=f"synthetic-{i}"))
    return demos


def with_constant_dof(demos: list[Demo], dof: int, value: float) -> list[Demo]:
    out = []
    for d in demos:
        X = d.X.copy()
        X[:, dof] = value
        out.append(Demo(d.t, X, d.names, source=d.source))
    return out


def assert_model_well_posed(model) -> None:
    g = model.gmm
    for a in (g.priors, g.means, g.covariances):
        assert np.all(np.isfinite(a))
    assert np.all(g.priors >= 0) and np.isclose(g.priors.sum(), 1.0)
    C = g.covariances
    np.testing.assert_array_equal(C, np.swapaxes(C, 1, 2))
    np.linalg.cholesky(C)  # raises if not positive definite
    # Positive definite also at a scale-free level: the correlation matrices.
    sd = np.sqrt(np.diagonal(C, axis1=1, axis2=2))
    assert np.all(sd > 0)
    R = C / sd[:, :, None] / sd[:, None, :]
    assert np.all(np.linalg.eigvalsh(R) > 0)
    for a in (model.goal, model.amplitude, model.start):
        assert np.all(np.isfinite(a))
    if model.kind == "rhythmic":
        assert np.all((g.means[:, -1] >= 0) & (g.means[:, -1] < TWO_PI))
    else:
        assert np.all(np.abs(model.amplitude) > 0)


def assert_rollout_finite(r, model, demos, extra=None) -> None:
    for a in (r.t, r.s, r.X, r.V):
        assert np.all(np.isfinite(a))
    assert np.isfinite(r.start_phase)
    assert r.X.shape[0] == r.t.shape[0] > 1
    # No blow-up: the rollout stays within a generous box around the demonstrated range
    # (and the requested goal).
    pts = [d.X for d in demos] + [model.goal[None], r.X[:1]]
    if extra is not None:
        pts.append(np.atleast_2d(extra))
    allx = np.vstack(pts)
    lo, hi = allx.min(axis=0), allx.max(axis=0)
    pad = 5.0 * np.maximum(hi - lo, 0.1)
    assert np.all(r.X >= lo - pad) and np.all(r.X <= hi + pad)


def shifted_goal(model):
    return model.goal + 0.2 * np.where(model.scaled, np.abs(model.amplitude), 1.0)


def reproduce_all(model) -> list:
    if model.kind == "rhythmic":
        return [model.reproduce(cycles=1.5), model.reproduce(amplitude=0.5, feedback=False)]
    # tau = 2 with the step halved (the default step is tested in test_dmp.py).
    return [model.reproduce(), model.reproduce(goal=shifted_goal(model)),
            model.reproduce(tau=2.0, dt=0.005)]


def check_rollouts(model, demos) -> None:
    extra = shifted_goal(model) if model.kind == "discrete" else None
    for r in reproduce_all(model):
        assert_rollout_finite(r, model, demos, extra)


# --- properties ----------------------------------------------------------------------------

@PROPS
@given(KINDS, st.integers(2, 3), N_SAMPLES, SEEDS, st.data())
def test_constant_dof(kind, n_dofs, n, seed, data):
    dof = data.draw(st.integers(0, n_dofs - 1))
    value = data.draw(st.sampled_from([0.0, 0.3, -12.5]))
    K = data.draw(st.sampled_from([2, 5]))
    demos = with_constant_dof(make_demos(kind, n_dofs, seed), dof, value)
    model = learn(demos, kind=kind, n_samples=n, max_iter=5, components=K)
    assert_model_well_posed(model)
    check_rollouts(model, demos)
    # A DOF that never moved does not move in an unscaled reproduction.
    r = model.reproduce()
    assert np.max(np.abs(r.X[:, dof] - value)) < 1e-6 * (1 + abs(value))


@PROPS
@given(KINDS, st.integers(1, 3), N_SAMPLES, SEEDS, st.integers(2, 3))
def test_duplicated_demos(kind, n_dofs, n, seed, copies):
    demo = make_demos(kind, n_dofs, seed, n_demos=1)[0]
    demos = [demo] * copies
    model = learn(demos, kind=kind, n_samples=n, max_iter=5, components=4)
    assert_model_well_posed(model)
    check_rollouts(model, demos)
    # A copy of the reference aligns to it: its estimated phase is close to the reference's
    # (the joint-likelihood phase step pulls the ends a few percent inwards). Over 75 random
    # draws of these settings (the strategies' ranges, numpy seed 1) the largest deviation
    # had median 0.042 and maximum 0.161, the tail all discrete (34 draws: median 0.115): there
    # realign scores paths by p(o | s) alone (stop 15), and on a copy's slow stretches, where
    # positions barely change, that ties many phases; with the former score (the paths' own
    # phase prior) the same draws gave discrete median 0.105, maximum 0.126.
    u = np.linspace(0.0, 1.0, n)
    for p in model.training.progress:
        assert np.all(np.diff(p) >= 0)
        assert np.max(np.abs(np.asarray(p) - u)) < 0.2


@PROPS
@given(KINDS, st.integers(1, 3), N_SAMPLES, SEEDS, st.sampled_from([1, 2]))
def test_tiny_number_of_components(kind, n_dofs, n, seed, K):
    demos = make_demos(kind, n_dofs, seed)
    model = learn(demos, kind=kind, n_samples=n, max_iter=5, components=K)
    assert model.gmm.n_components == K
    assert_model_well_posed(model)
    check_rollouts(model, demos)


@PROPS
@given(KINDS, st.integers(1, 2), N_SAMPLES, SEEDS)
def test_large_number_of_components(kind, n_dofs, n, seed):
    K = n // 3
    demos = make_demos(kind, n_dofs, seed)
    model = learn(demos, kind=kind, n_samples=n, max_iter=5, components=K)
    assert model.gmm.n_components == K
    assert_model_well_posed(model)
    check_rollouts(model, demos)


ROUND_TRIP = settings(max_examples=6, deadline=None,
                      phases=[Phase.explicit, Phase.reuse, Phase.generate],
                      suppress_health_check=[HealthCheck.too_slow])


def _round_trip(kind, n_dofs, n, seed, variant):
    demos = make_demos(kind, n_dofs, seed)
    if variant == "constant":
        demos = with_constant_dof(demos, 0, 0.25)
    elif variant == "duplicate":
        demos = [demos[0]] * 2
    model = learn(demos, kind=kind, n_samples=n, max_iter=5, components=3)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "model.json")
        model.save(path)
        loaded = load_model(path)
    return model, loaded


ROUND_TRIP_CASES = (KINDS, st.integers(1, 3), N_SAMPLES, SEEDS,
                    st.sampled_from(["plain", "constant", "duplicate"]))


@ROUND_TRIP
@given(*ROUND_TRIP_CASES)
def test_save_load_round_trip_reproduces_the_same(kind, n_dofs, n, seed, variant):
    model, loaded = _round_trip(kind, n_dofs, n, seed, variant)
    assert loaded.gmm.circular == model.gmm.circular
    assert loaded.phase == model.phase and loaded.names == model.names
    np.testing.assert_array_equal(loaded.amplitude, model.amplitude)
    np.testing.assert_array_equal(loaded.goal, model.goal)
    np.testing.assert_array_equal(loaded.scaled, model.scaled)
    for a, b in zip(reproduce_all(loaded), reproduce_all(model)):
        np.testing.assert_array_equal(a.t, b.t)
        span = 1.0 + np.abs(b.X).max()
        np.testing.assert_allclose(a.X, b.X, rtol=0, atol=1e-12 * span)
        np.testing.assert_allclose(a.V, b.V, rtol=0, atol=1e-10 * span)
        np.testing.assert_allclose(a.s, b.s, rtol=1e-12)


@ROUND_TRIP
@given(*ROUND_TRIP_CASES)
def test_save_load_round_trip_is_lossless(kind, n_dofs, n, seed, variant):
    # JSON floats round-trip exactly, so the loaded model should be bit-identical; then so is
    # every reproduction.
    model, loaded = _round_trip(kind, n_dofs, n, seed, variant)
    np.testing.assert_array_equal(loaded.gmm.priors, model.gmm.priors)
    np.testing.assert_array_equal(loaded.gmm.means, model.gmm.means)
    np.testing.assert_array_equal(loaded.gmm.covariances, model.gmm.covariances)
    for a, b in zip(reproduce_all(loaded), reproduce_all(model)):
        np.testing.assert_array_equal(a.X, b.X)


# --- the documented amplitude rule on a constant DOF -----------------------------------

def test_constant_dof_of_a_discrete_model_is_not_scaled():
    # features.dmp_parameters: DOFs whose start and goal nearly coincide get a = 1 and do not
    # scale. A DOF that is exactly constant in every demo is the extreme case.
    demos = with_constant_dof(make_demos("discrete", 2, 0, n_demos=3), 1, 0.3)
    model = learn(demos, kind="discrete", n_samples=100, max_iter=5, components=5)
    assert not model.scaled[1]
    assert model.amplitude[1] == 1.0
    assert model.scaled[0]


def test_constant_dof_of_a_discrete_model_follows_a_new_goal():
    # With a = 1 and a zero forcing term, the DOF is a critically damped spring to its goal.
    demos = with_constant_dof(make_demos("discrete", 2, 0, n_demos=3), 1, 0.3)
    model = learn(demos, kind="discrete", n_samples=100, max_iter=5, components=5)
    goal = model.goal.copy()
    goal[1] = 0.5
    r = model.reproduce(goal=goal)
    assert abs(r.X[-1, 1] - 0.5) < 0.01
    # And it gets there monotonically, as the spring would (no overshoot beyond 1 %).
    assert np.all(r.X[:, 1] > 0.3 - 0.002) and np.all(r.X[:, 1] < 0.5 + 0.002)
