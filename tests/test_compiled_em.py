"""The EM's compiled kernels against numpy references and independent implementations."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import isotonic_regression
from sklearn.mixture._gaussian_mixture import _estimate_gaussian_parameters

from teleprim import learn
from teleprim.learning.async_em import monotone_path
from teleprim.numerics.compiled_em import isotonic_increasing
from teleprim.numerics.constants import TWO_PI
from teleprim.numerics.gmm import GMM, estep, mstep, wrap_angle, wrap_phase


def random_gmm(rng: np.random.Generator, K: int, d: int, circular: bool) -> GMM:
    """Components spread along the last dim (a phase), with random full covariances."""
    means = rng.normal(0.0, 3.0, (K, d))
    means[:, -1] = np.sort(rng.uniform(0, 2 * np.pi if circular else 1.0, K))
    A = rng.normal(0.0, 1.0, (K, d, d))
    covs = A @ np.swapaxes(A, 1, 2) / d + 0.05 * np.eye(d)
    covs[:, -1, :] *= 0.05
    covs[:, :, -1] *= 0.05
    priors = rng.dirichlet(np.ones(K))
    return GMM(priors, means, covs, [d - 1] if circular else [])


def samples(gmm: GMM, n: int, rng: np.random.Generator) -> np.ndarray:
    X = gmm.sample(n, rng)
    if gmm.circular:
        X[:, -1] = wrap_phase(X[:, -1])
    return X


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), K=st.integers(1, 30), d=st.integers(2, 7),
       circular=st.booleans())
def test_pruned_estep_matches_the_unpruned_one(seed, K, d, circular):
    rng = np.random.default_rng(seed)
    gmm = random_gmm(rng, K, d, circular)
    X = samples(gmm, 200, rng)
    prune = (d - 1, gmm.covariances[:, d - 1, d - 1])
    args = (X, gmm.priors, gmm.means, gmm._prec_chol, gmm.circular_mask)
    r_c, ll_c = estep(*args, prune=prune)
    r_u, ll_u = estep(*args)
    # Pruning drops shares below e^-30 only.
    np.testing.assert_allclose(ll_c, ll_u, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(r_c, r_u, atol=1e-10)
    np.testing.assert_allclose(r_c.sum(axis=1), 1.0, atol=1e-12)


def test_pruned_estep_with_an_empty_component():
    """A component of prior 0 has responsibility 0 and leaves the likelihood finite."""
    rng = np.random.default_rng(1)
    gmm = random_gmm(rng, 6, 4, True)
    priors = gmm.priors.copy()
    priors[2] = 0.0
    X = samples(gmm, 100, rng)
    prune = (3, gmm.covariances[:, 3, 3])
    r, ll = estep(X, priors, gmm.means, gmm._prec_chol, gmm.circular_mask, prune=prune)
    assert np.all(r[:, 2] == 0) and np.all(np.isfinite(ll))
    r_n, ll_n = estep(X, priors, gmm.means, gmm._prec_chol, gmm.circular_mask)
    np.testing.assert_allclose(ll, ll_n, rtol=1e-12)
    np.testing.assert_allclose(r, r_n, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), K=st.integers(1, 20), d=st.integers(2, 7),
       circular=st.booleans())
def test_sparse_mstep_matches_the_dense_one(seed, K, d, circular):
    rng = np.random.default_rng(seed)
    gmm = random_gmm(rng, K, d, circular)
    X = samples(gmm, 300, rng)
    resp, _ = gmm.estep(X, d - 1)
    reg = np.full(d, 1e-6)
    a = mstep(X, resp, reg, gmm.circular_mask, sparse=True)
    dense = mstep(X, resp, reg, gmm.circular_mask)
    for x, z in zip(a, dense):
        scale = max(1.0, float(np.abs(z).max()))
        np.testing.assert_allclose(x, z, atol=1e-11 * scale)


def test_mstep_matches_scikit_learn():
    """Means and covariances of one M-step equal scikit-learn's on the same responsibilities."""
    rng = np.random.default_rng(3)
    gmm = random_gmm(rng, 5, 4, False)
    X = samples(gmm, 500, rng)
    resp, _ = gmm.estep(X, 3)
    priors, means, covs = mstep(X, resp, 0.0, sparse=True)

    nk, m_sk, c_sk = _estimate_gaussian_parameters(X, resp, 0.0, "full")
    np.testing.assert_allclose(priors, nk / nk.sum(), rtol=1e-10)
    np.testing.assert_allclose(means, m_sk, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(covs, c_sk, rtol=1e-9, atol=1e-12)


def monotone_path_reference(log_score: np.ndarray, anchored: bool = True) -> np.ndarray:
    """The best non-decreasing path by the plain O(n G^2) recursion: a path at ``(t, g)``
    comes from the best score over ``g' <= g`` at ``t - 1``, ties to the largest ``g'``."""
    n, G = log_score.shape
    best = np.full((n, G), -np.inf)
    came_from = np.zeros((n, G), dtype=np.int64)
    if anchored:
        best[0, 0] = log_score[0, 0]
    else:
        best[0] = log_score[0]
    for t in range(1, n):
        for g in range(G):
            earlier = best[t - 1, : g + 1]
            came_from[t, g] = g - int(np.argmax(earlier[::-1]))  # the last index of the maximum
            best[t, g] = earlier.max() + log_score[t, g]
    path = np.empty(n, dtype=np.int64)
    path[-1] = G - 1 if anchored else int(np.argmax(best[-1]))
    for t in range(n - 1, 0, -1):
        path[t - 1] = came_from[t, path[t]]
    return path


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 40), G=st.integers(1, 40),
       anchored=st.booleans(), ties=st.booleans())
def test_monotone_path_matches_the_numpy_reference(seed, n, G, anchored, ties):
    rng = np.random.default_rng(seed)
    score = rng.normal(size=(n, G))
    if ties:  # integer scores make ties, where the two must break them alike
        score = np.round(score)
    np.testing.assert_array_equal(monotone_path(score, anchored), monotone_path_reference(score, anchored))


@pytest.mark.parametrize("seed", range(20))
def test_monotone_path_is_the_best_monotone_path(seed):
    """Exhaustive check on small problems: no non-decreasing path scores higher."""
    rng = np.random.default_rng(seed)
    n, G = 5, 4
    score = rng.normal(size=(n, G))
    path = monotone_path(score, anchored=False)
    assert np.all(np.diff(path) >= 0)
    best = max(sum(score[t, g] for t, g in enumerate(p))
               for p in itertools.combinations_with_replacement(range(G), n))
    assert score[np.arange(n), path].sum() == pytest.approx(best, abs=1e-12)
    path = monotone_path(score, anchored=True)
    assert path[0] == 0 and path[-1] == G - 1
    best = max(sum(score[t, g] for t, g in enumerate(p))
               for p in itertools.combinations_with_replacement(range(G), n)
               if p[0] == 0 and p[-1] == G - 1)
    assert score[np.arange(n), path].sum() == pytest.approx(best, abs=1e-12)


def refine_reference(gmm, O, u, phase, steps, resp=None):
    """The numpy reference of :func:`teleprim.learning.async_em._refine`: each component's GMR
    prediction of the phase, precision-weighted by the responsibilities, batched over samples."""
    from teleprim.learning.async_em import _phase_values

    d = gmm.n_dims
    cond = gmm.conditioner(list(range(d - 1)), [d - 1])
    v = np.maximum(cond.cond_cov[:, 0, 0], 1e-12)
    shat = cond.component_means(O)[..., 0]
    for step in range(steps):
        s = _phase_values(phase, u)
        r = resp if (step == 0 and resp is not None) else gmm.responsibilities(np.column_stack([O, s]))
        if phase.circular:
            upd = np.sum(r * wrap_angle(shat - s[:, None]) / v, axis=1) / np.sum(r / v, axis=1)
            u = u + upd / TWO_PI
        else:
            upd = np.sum(r * shat / v, axis=1) / np.sum(r / v, axis=1)
            u = phase.to_progress(np.clip(upd, phase.from_progress(1.0), 1.0))
    return np.clip(isotonic_regression(np.clip(u, 0.0, 1.0)).x, 0.0, 1.0)


@pytest.mark.parametrize("kind", ["rhythmic", "discrete"])
def test_phase_refinement_matches_the_numpy_reference(kind):
    """The compiled GMR phase update equals the numpy one on a model learned from synth data."""
    from teleprim.data.synth import synthesize
    from teleprim.learning.async_em import _refine

    ds = synthesize(2, 4)
    model = learn(ds.demos, kind=kind, max_iter=2, n_samples=300)
    gmm, phase = model.gmm, model.phase
    d = gmm.n_dims
    rng = np.random.default_rng(0)
    Z = gmm.sample(300, rng)
    order = np.argsort(Z[:, -1])
    O = Z[order, :-1]
    u = np.sort(rng.uniform(0.0, 1.0, 300))
    resp = gmm.estep(np.column_stack([O, phase.from_progress(u) % (2 * np.pi)
                                      if phase.circular else phase.from_progress(u)]), d - 1)[0]
    for steps in (1, 2):
        a = _refine(gmm, O, u, phase, steps, resp)
        b = refine_reference(gmm, O, u, phase, steps, resp)
        np.testing.assert_allclose(a, b, atol=1e-12)
        assert np.all(np.diff(a) >= 0) and not np.allclose(a, u)


@settings(max_examples=80, deadline=None)
@given(y=st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=60), ties=st.booleans())
def test_isotonic_fit_matches_scipy(y, ties):
    y = np.round(np.asarray(y)) if ties else np.asarray(y)
    ours = isotonic_increasing(y)
    np.testing.assert_allclose(ours, isotonic_regression(y).x, rtol=1e-12, atol=1e-9)
    assert np.all(np.diff(ours) >= -1e-12)


