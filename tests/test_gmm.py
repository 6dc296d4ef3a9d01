"""Tests of the Gaussian mixture kernels against independent references.

References: the ``gmr`` library (regression and conditioning), ``scipy.stats`` (densities),
scikit-learn's ``GaussianMixture`` (EM), numpy's ``linalg`` (triangular inverses) and
closed forms (circular statistics, law of total variance).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gmr import GMM as RefGMM
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp
from scipy.stats import circmean, multivariate_normal
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

from teleprim.learning.async_em import initial_gmm
from teleprim.numerics.gmm import (
    GMM,
    TWO_PI,
    circular_mean,
    estep,
    fit_gmm_em,
    lower_triangular_inverse,
    mstep,
    wrap_angle,
)
from teleprim.numerics.stacked import StackedRegressor

FEW = settings(max_examples=40, deadline=None)


# --- helpers -----------------------------------------------------------------------------

def random_spd(rng: np.random.Generator, d: int, lo: float = 0.2, hi: float = 3.0) -> np.ndarray:
    """A random SPD matrix with eigenvalues in [lo, hi] (condition number <= hi / lo)."""
    Q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    return (Q * rng.uniform(lo, hi, d)) @ Q.T


def random_gmm_params(rng: np.random.Generator, K: int, d: int, spread: float = 2.0):
    priors = rng.uniform(0.2, 1.0, K)
    priors /= priors.sum()
    means = rng.normal(0.0, spread, (K, d))
    covs = np.stack([random_spd(rng, d) for _ in range(K)])
    return priors, means, covs


def circ_dist(a, b):
    return np.abs(wrap_angle(np.asarray(a) - np.asarray(b)))


@st.composite
def gmm_and_split(draw):
    """Random GMM parameters and a random non-empty proper subset of input dims (any order)."""
    K = draw(st.integers(1, 6))
    d = draw(st.integers(2, 7))
    seed = draw(st.integers(0, 2**32 - 1))
    n_in = draw(st.integers(1, d - 1))
    perm = draw(st.permutations(range(d)))
    return K, d, seed, list(perm[:n_in])


# --- 1. regression and conditioning equal gmr's ------------------------------------------

def test_output_order_is_increasing_in_both_libraries():
    # One component with distinguishable means: the outputs of a regression from dim 1 are
    # dims 0 and 2, in that order, in teleprim and in gmr.
    means = np.array([[0.0, 10.0, 20.0]])
    covs = np.eye(3)[None]
    ours = GMM([1.0], means, covs).predict([1], np.array([[10.0]]))
    ref = RefGMM(1, np.array([1.0]), means, covs).predict(np.array([1]), np.array([[10.0]]))
    np.testing.assert_allclose(ours, [[0.0, 20.0]], atol=1e-12)
    np.testing.assert_allclose(ref, [[0.0, 20.0]], atol=1e-12)


@FEW
@given(gmm_and_split())
def test_predict_equals_gmr(case):
    K, d, seed, in_idx = case
    rng = np.random.default_rng(seed)
    priors, means, covs = random_gmm_params(rng, K, d)
    ours = GMM(priors, means, covs)
    ref = RefGMM(K, priors, means, covs)
    X = ours.sample(25, rng)[:, in_idx]
    got = ours.predict(in_idx, X)
    want = ref.predict(np.array(in_idx), X)
    assert got.shape == (25, d - len(in_idx))
    np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-8)


@FEW
@given(gmm_and_split())
def test_condition_equals_gmr(case):
    K, d, seed, in_idx = case
    rng = np.random.default_rng(seed)
    priors, means, covs = random_gmm_params(rng, K, d)
    ours = GMM(priors, means, covs)
    ref = RefGMM(K, priors, means, covs)
    x = ours.sample(1, rng)[0, in_idx]
    got = ours.condition(in_idx, x)
    want = ref.condition(np.array(in_idx), x)
    np.testing.assert_allclose(got.priors, want.priors, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(got.means, want.means, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(got.covariances, want.covariances, rtol=1e-8, atol=1e-8)
    # The mixture's mean of the conditional is the regression's prediction.
    np.testing.assert_allclose(got.priors @ got.means, ours.predict(in_idx, x[None])[0],
                               rtol=1e-9, atol=1e-9)


# --- 2. densities equal scipy's ----------------------------------------------------------

@FEW
@given(st.integers(1, 6), st.integers(1, 7), st.integers(0, 2**32 - 1))
def test_log_pdf_equals_scipy_mixture(K, d, seed):
    rng = np.random.default_rng(seed)
    priors, means, covs = random_gmm_params(rng, K, d)
    g = GMM(priors, means, covs)
    X = np.vstack([g.sample(30, rng), rng.normal(0.0, 8.0, (10, d))])
    comp = np.column_stack([multivariate_normal(means[k], covs[k]).logpdf(X) for k in range(K)])
    want = logsumexp(comp + np.log(priors)[None, :], axis=1)
    np.testing.assert_allclose(g.log_pdf(X), want, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(g.log_component_pdf(X), comp, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(g.responsibilities(X).sum(axis=1), 1.0, rtol=1e-12)


# --- 3. EM equals scikit-learn's -------------------------------------------------------

def _sklearn_em(X, init: GMM, n_iter: int, reg: float):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        sk = GaussianMixture(
            init.n_components, covariance_type="full", max_iter=n_iter, tol=0, reg_covar=reg,
            weights_init=init.priors, means_init=init.means,
            precisions_init=np.linalg.inv(init.covariances),
        ).fit(X)
    return sk


def _em_against_sklearn(X, init, n_iter, reg=1e-6) -> dict[str, bool]:
    """Run both EMs from the same start; which of their properties agree."""
    gmm, history = fit_gmm_em(X, init, n_iter=n_iter, tol=0, reg=reg)
    sk = _sklearn_em(X, init, n_iter, reg)
    want = sk.score(X) * X.shape[0]
    scale = np.abs(X).max(axis=0)
    return {
        "final log-likelihood": bool(history[-1] == pytest.approx(want, rel=1e-6)),
        # history: one entry before each M-step, then one after the last.
        "iterations": len(history) - 1 == sk.n_iter_ == n_iter,
        # EM never decreases the likelihood.
        "monotone": bool(np.all(np.diff(history) >= -1e-9 * np.abs(history[:-1]))),
        # Same initialisation, so the same components in the same order.
        "priors": bool(np.allclose(gmm.priors, sk.weights_, rtol=1e-6, atol=1e-9)),
        "means": bool(np.allclose(gmm.means / scale, sk.means_ / scale, rtol=1e-6, atol=1e-8)),
    }


def test_em_equals_sklearn_on_blobs():
    rng = np.random.default_rng(1)
    centres = np.array([[0.0, 0.0, 0.0], [4.0, 1.0, -2.0], [-3.0, 5.0, 1.0]])
    X = np.vstack([c + rng.standard_normal((120, 3)) @ random_spd(rng, 3, 0.3, 1.5)
                   for c in centres])
    init = GMM(np.full(3, 1 / 3), centres + rng.normal(0, 1.0, centres.shape),
               np.stack([np.eye(3) * 2.0] * 3))
    agree = _em_against_sklearn(X, init, 15)
    assert all(agree.values()), agree


def _project_like_data(n_demos=3, n=200, seed=0):
    """Columns [F1, F2 (~1e3), x1, x2 (~mm), s]; s decays exponentially like a DMP clock."""
    rng = np.random.default_rng(seed)
    u = np.linspace(0.0, 1.0, n)
    s = 0.01**u
    out = []
    for _ in range(n_demos):
        w = u + 0.05 * rng.standard_normal() * np.sin(np.pi * u)
        x1 = 100.0 * (10 * w**3 - 15 * w**4 + 6 * w**5) + rng.normal(0, 0.3, n)
        x2 = 50.0 * np.sin(np.pi * w) + rng.normal(0, 0.3, n)
        F1 = 3000.0 * np.sin(2 * np.pi * w) + rng.normal(0, 20.0, n)
        F2 = -1500.0 * np.cos(2 * np.pi * w) + rng.normal(0, 20.0, n)
        out.append(np.column_stack([F1, F2, x1, x2, s]))
    return out


def test_em_equals_sklearn_on_project_shaped_data():
    demos = _project_like_data()
    X = np.vstack(demos)
    init = initial_gmm(demos[0], 8, 1e-6, circular=False)
    agree = _em_against_sklearn(X, init, 20)
    assert all(agree.values()), agree


# --- 4. pruned E-step and sparse M-step ---------------------------------------------

def _localised_gmm(rng, K, d, j, circular):
    """Components spread along dim ``j`` with small variance there, random elsewhere."""
    priors, means, covs = random_gmm_params(rng, K, d)
    span = TWO_PI if circular else 1.0
    means[:, j] = np.sort(rng.uniform(0, span, K)) if K > 1 else span / 2
    sd = rng.uniform(0.01, 0.05, K) * span
    # Rescale row/column j: keeps covariances SPD and correlations unchanged.
    scale = np.ones((K, d))
    scale[:, j] = sd / np.sqrt(covs[:, j, j])
    covs = covs * scale[:, :, None] * scale[:, None, :]
    return GMM(priors, means, covs, [j] if circular else [])


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 12), st.integers(2, 6), st.integers(0, 2**32 - 1), st.booleans())
def test_pruned_estep_equals_dense(K, d, seed, circular):
    rng = np.random.default_rng(seed)
    j = int(rng.integers(d))
    g = _localised_gmm(rng, K, d, j, circular)
    X = g.sample(300, rng)
    X[:40, j] = rng.uniform(-1.0, 8.0, 40)  # some samples between and outside components
    var_j = g.covariances[:, j, j]
    mask = g.circular_mask
    r_dense, ll_dense = estep(X, g.priors, g.means, g._prec_chol, mask)
    r_pruned, ll_pruned = estep(X, g.priors, g.means, g._prec_chol, mask, prune=(j, var_j))
    np.testing.assert_allclose(r_pruned, r_dense, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ll_pruned, ll_dense, rtol=1e-12, atol=1e-12)
    # The method interface is the same computation.
    r_m, ll_m = g.estep(X, prune_dim=j)
    np.testing.assert_array_equal(r_m, r_pruned)
    np.testing.assert_array_equal(ll_m, ll_pruned)
    # Sparse M-step on the pruned responsibilities equals the dense M-step.
    dense = mstep(X, r_pruned, 1e-6, mask)
    sparse = mstep(X, r_pruned, 1e-6, mask, sparse=True)
    for a, b in zip(sparse, dense):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13)


def test_pruning_actually_prunes_localised_components():
    # Guard for the equality test above: with localised components most pairs are skipped.
    rng = np.random.default_rng(3)
    g = _localised_gmm(rng, 10, 4, 2, False)
    X = g.sample(500, rng)
    r, _ = g.estep(X, prune_dim=2)
    assert np.mean(r == 0.0) > 0.25


# --- 5. circular dims ------------------------------------------------------------------

def _circular_gmm(rng, K=3, d=3, j=2):
    priors, means, covs = random_gmm_params(rng, K, d, spread=1.0)
    means[:, j] = rng.uniform(0, TWO_PI, K)
    return GMM(priors, means, covs, [j])


def test_log_pdf_is_periodic_in_a_circular_dim():
    rng = np.random.default_rng(4)
    g = _circular_gmm(rng)
    X = g.sample(100, rng)
    base = g.log_pdf(X)
    for k in (-3, -1, 1, 2, 5):
        Y = X.copy()
        Y[:, 2] += k * TWO_PI
        np.testing.assert_allclose(g.log_pdf(Y), base, rtol=1e-10, atol=1e-10)


def test_circular_density_maps_into_each_components_interval():
    # Paper, Sec. 2.3: a phase is mapped into [mu - pi, mu + pi] of each component before its
    # density is computed. Reference: scipy densities at the mapped values.
    rng = np.random.default_rng(5)
    g = _circular_gmm(rng, K=4)
    X = g.sample(50, rng)
    X[:, 2] = rng.uniform(-10, 20, 50)
    comp = []
    for k in range(g.n_components):
        Y = X.copy()
        Y[:, 2] = g.means[k, 2] + wrap_angle(X[:, 2] - g.means[k, 2])
        comp.append(multivariate_normal(g.means[k], g.covariances[k]).logpdf(Y))
    want = logsumexp(np.column_stack(comp) + np.log(g.priors), axis=1)
    np.testing.assert_allclose(g.log_pdf(X), want, rtol=1e-9, atol=1e-9)


def test_sample_just_below_two_pi_is_near_a_mean_at_zero():
    eps = 0.03
    cov = np.diag([1.0, 0.01])
    g = GMM([1.0], [[0.0, 0.02]], cov, circular=[1])
    lp_high = g.log_pdf(np.array([[0.3, TWO_PI - eps]]))
    lp_low = g.log_pdf(np.array([[0.3, -eps]]))
    np.testing.assert_allclose(lp_high, lp_low, rtol=1e-12)
    want = multivariate_normal([0.0, 0.02], cov).logpdf([0.3, -eps])
    np.testing.assert_allclose(lp_high, want, rtol=1e-12)
    # And not the density of a point 2pi away, which would be astronomically small.
    assert lp_high[0] > -10


def test_circular_mean_of_angles_straddling_zero():
    angles = np.array([0.1, TWO_PI - 0.1, 0.3, TWO_PI - 0.2, 0.05])
    w = np.ones((5, 1))
    m = circular_mean(angles, w)[0]
    assert 0.0 <= m < TWO_PI
    assert circ_dist(m, 0.0) < 0.1  # an arithmetic mean would give about pi
    assert circ_dist(m, circmean(angles)) < 1e-12
    # Weighted, several components at once, against scipy's weighted circular mean.
    rng = np.random.default_rng(6)
    ang = rng.uniform(-1.0, 1.0, 40) % TWO_PI
    W = rng.uniform(0, 1, (40, 3))
    got = circular_mean(ang, W)
    for k in range(3):
        want = np.arctan2(W[:, k] @ np.sin(ang), W[:, k] @ np.cos(ang))
        assert circ_dist(got[k], want) < 1e-12
        assert 0.0 <= got[k] < TWO_PI


def test_mstep_circular_mean_straddling_zero():
    rng = np.random.default_rng(7)
    s = np.mod(rng.normal(0.0, 0.2, 400), TWO_PI)
    X = np.column_stack([rng.normal(size=400), s])
    _priors, means, covs = mstep(X, np.ones((400, 1)), 1e-6, np.array([False, True]))
    assert circ_dist(means[0, 1], 0.0) < 0.05
    # Variance of the wrapped deviations (about 0.2^2), not of the raw values (about pi^2).
    assert covs[0, 1, 1] == pytest.approx(0.04, rel=0.2)


def test_conditioning_on_a_circular_input_is_periodic():
    rng = np.random.default_rng(8)
    g = _circular_gmm(rng, K=4)
    s = rng.uniform(0, TWO_PI, (60, 1))
    base = g.predict([2], s)
    for k in (-2, 1, 3):
        np.testing.assert_allclose(g.predict([2], s + k * TWO_PI), base, rtol=1e-9, atol=1e-9)
    c0 = g.condition([2], s[0])
    c1 = g.condition([2], s[0] + TWO_PI)
    np.testing.assert_allclose(c1.priors, c0.priors, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(c1.means, c0.means, rtol=1e-9, atol=1e-9)


def test_predicting_a_circular_output():
    rng = np.random.default_rng(9)
    g = _circular_gmm(rng, K=5)
    X = rng.normal(0, 3.0, (500, 2))
    pred = g.predict([0, 1], X)[:, 0]
    assert np.all((pred >= 0.0) & (pred < TWO_PI))
    # One component: the conditional mean in closed form, wrapped.
    mu = np.array([0.5, -1.0, 6.2])
    cov = random_spd(rng, 3)
    g1 = GMM([1.0], mu, cov, circular=[2])
    gain = cov[2, :2] @ np.linalg.inv(cov[:2, :2])
    want = mu[2] + (X - mu[:2]) @ gain
    got = g1.predict([0, 1], X)[:, 0]
    assert np.all((got >= 0.0) & (got < TWO_PI))
    assert np.max(circ_dist(got, want)) < 1e-9
    cond = g1.condition([0, 1], X[0])
    assert 0.0 <= cond.means[0, 0] < TWO_PI
    assert circ_dist(cond.means[0, 0], want[0]) < 1e-9


def test_constructor_does_not_modify_its_arguments():
    # Wrapping circular means into [0, 2pi) must not write into the caller's array.
    means = np.array([[7.0, 1.0], [-1.0, 2.0]])
    covs = np.stack([np.eye(2)] * 2)
    priors = np.array([0.5, 0.5])
    kept = means.copy()
    g = GMM(priors, means, covs, circular=[0])
    np.testing.assert_array_equal(means, kept)
    np.testing.assert_allclose(g.means[:, 0], np.mod(kept[:, 0], TWO_PI))


# --- 6. numerical safety ---------------------------------------------------------------

@pytest.mark.parametrize("priors, means, covs", [
    ([1.0], [[0.0, 0.0]], [[[1.0, 2.0], [2.0, 1.0]]]),  # indefinite
    ([1.0], [[0.0, 0.0]], [[[1.0, 0.0], [0.0, 0.0]]]),  # singular
    ([1.0], [[0.0, 0.0]], [[[-1.0, 0.0], [0.0, 1.0]]]),  # negative variance
    ([0.5, 0.6], [[0.0], [1.0]], [[[1.0]], [[1.0]]]),  # priors sum to 1.1
    ([0.5, 0.3], [[0.0], [1.0]], [[[1.0]], [[1.0]]]),  # priors sum to 0.8
    ([1.5, -0.5], [[0.0], [1.0]], [[[1.0]], [[1.0]]]),  # negative prior
    ([np.nan], [[0.0]], [[[1.0]]]),
    ([1.0], [[np.nan]], [[[1.0]]]),
    ([1.0], [[0.0]], [[[np.nan]]]),
    ([1.0], [[np.inf]], [[[1.0]]]),
    ([1.0], [[0.0, 0.0]], [[[1.0, np.nan], [np.nan, 1.0]]]),
])
def test_constructor_rejects_invalid_parameters(priors, means, covs):
    with pytest.raises(ValueError):
        GMM(np.array(priors), np.array(means), np.array(covs))


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 13), st.integers(1, 5), st.integers(0, 2**32 - 1))
def test_lower_triangular_inverse(d, n, seed):
    rng = np.random.default_rng(seed)
    covs = np.stack([random_spd(rng, d, 0.05, 20.0) for _ in range(n)])
    L = np.linalg.cholesky(covs)
    inv = lower_triangular_inverse(L)
    eye = np.broadcast_to(np.eye(d), (n, d, d))
    np.testing.assert_allclose(inv @ L, eye, atol=1e-10)
    np.testing.assert_allclose(L @ inv, eye, atol=1e-10)
    np.testing.assert_allclose(inv, np.linalg.inv(L), rtol=1e-9, atol=1e-10)
    assert np.all(np.triu(inv, 1) == 0.0)


def test_log_pdf_far_from_all_components_is_finite():
    rng = np.random.default_rng(10)
    priors, means, covs = random_gmm_params(rng, 4, 3)
    g = GMM(priors, means, covs)
    std = np.sqrt(np.max(np.linalg.eigvalsh(covs)))
    X = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [1.0, 1.0, 1.0]]) * 1e3 * std * 2.0
    lp = g.log_pdf(X)
    assert np.all(np.isfinite(lp))
    assert np.all(lp < -1e5)
    # Still the exact value: the best component dominates.
    comp = np.column_stack([multivariate_normal(means[k], covs[k]).logpdf(X) for k in range(4)])
    np.testing.assert_allclose(lp, logsumexp(comp + np.log(priors), axis=1), rtol=1e-9)
    r = g.responsibilities(X)
    assert np.all(np.isfinite(r))
    np.testing.assert_allclose(r.sum(axis=1), 1.0)
    # Regression far from the data stays finite too.
    assert np.all(np.isfinite(g.predict([0, 1], X[:, :2])))


# --- 7. stacked regressor ----------------------------------------------------------------

def _stack(rng, n_stack, K, d, circular):
    out = []
    for _ in range(n_stack):
        priors, means, covs = random_gmm_params(rng, K, d, spread=1.5)
        if circular:
            means[:, -1] = rng.uniform(0, TWO_PI, K)
        out.append(GMM(priors, means, covs, [d - 1] if circular else []))
    return out


@pytest.mark.parametrize("circular", [False, True])
@pytest.mark.parametrize("in_idx, out_idx", [([1, 2], [0]), ([2], [0, 1]), ([2, 0], [1])])
def test_stacked_regressor_equals_per_gmm(circular, in_idx, out_idx):
    rng = np.random.default_rng(11)
    gmms = _stack(rng, 3, 5, 3, circular)
    reg = StackedRegressor(gmms, in_idx, out_idx)
    Xin = np.stack([g.sample(20, rng)[:, in_idx] for g in gmms])
    mean, var = reg.predict(Xin, return_var=True)
    np.testing.assert_array_equal(reg.predict(Xin), mean)
    assert mean.shape == var.shape == (3, 20, len(out_idx))
    for dd, g in enumerate(gmms):
        want = g.conditioner(in_idx, out_idx).predict(Xin[dd])
        np.testing.assert_allclose(mean[dd], want, rtol=1e-10, atol=1e-10)
        for i in range(0, 20, 4):
            # Law of total variance from the conditional GMM (outputs in increasing order).
            cond = g.condition(in_idx, Xin[dd, i])
            assert list(out_idx) == sorted(out_idx)
            w, m = cond.priors, cond.means
            c = np.diagonal(cond.covariances, axis1=1, axis2=2)
            mu = w @ m
            tv = w @ c + w @ (m * m) - mu * mu
            np.testing.assert_allclose(mean[dd, i], mu, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(var[dd, i], tv, rtol=1e-7, atol=1e-9)
