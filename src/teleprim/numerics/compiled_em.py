"""Compiled kernels of the EM's inner loops (numba).

The EM over ``[forcing terms, positions, phase]`` spends its time in the pruned E-step, the
sparse M-step and the monotone dynamic programme. In numpy the pruned E-step needs an
``argpartition`` over every (sample, component) pair and a gather per component, which cost
more than the arithmetic they save; in a loop the bound, the candidates and the exact
densities of the few surviving components are computed sample by sample, without the
intermediate arrays. Each kernel is the one implementation of its computation; the tests
compare it with an independent numpy reference (``tests/test_compiled_em.py``):

- :func:`estep_pruned`: :func:`teleprim.numerics.gmm.estep` without pruning (every pair);
- :func:`mstep_moments`: the dense sums of :func:`teleprim.numerics.gmm.mstep`;
- :func:`monotone_path`: a numpy dynamic programme (one running maximum per row) and an
  exhaustive search on small problems;
- :func:`phase_update`: the batched numpy GMR phase update of
  :func:`teleprim.learning.async_em._refine`.

Compiled on first use and cached on disk (``cache=True``): next to this file when its folder
is writable (an editable install, a virtualenv the user owns), else in numba's user-wide cache
(``~/.cache/numba``), or under ``NUMBA_CACHE_DIR`` when that is set. Where none is writable
(a read-only installation run by a user without a home), the kernels are compiled in memory
on every run instead of failing at import (:func:`teleprim.numerics.jit.kernel`).
"""

from __future__ import annotations

import math

import numpy as np

from teleprim.numerics.constants import LOG_2PI, TWO_PI
from teleprim.numerics.jit import kernel


@kernel
def _wrap(a):
    # The same rounding as numerics.gmm.wrap_angle (a - 2 pi round(a / 2 pi)); inside
    # [-pi, pi] that rounding gives 0 (ties to even), so most calls skip it.
    if -math.pi <= a <= math.pi:
        return a
    return a - TWO_PI * np.round(a / TWO_PI)


@kernel
def _exact(x, mean, prec, circ, diff, log_peak):
    """``log_peak - maha / 2`` of one sample under one component (``prec`` upper triangular)."""
    d = x.shape[0]
    for j in range(d):
        v = x[j] - mean[j]
        diff[j] = _wrap(v) if circ[j] else v
    maha = 0.0
    for j in range(d):
        y = 0.0
        for i in range(j + 1):  # L^-T is upper triangular: rows i <= j only
            y += diff[i] * prec[i, j]
        maha += y * y
    return log_peak - 0.5 * maha


@kernel
def estep_pruned(X, log_priors, means, prec_chol, var_dim, dim, circ, margin):
    """Responsibilities and log-likelihoods, skipping pairs that provably do not matter.

    A Gaussian's density is at most its peak times the marginal factor of any single
    dimension: ``log N_k(x) <= log N_k^max - (x_j - mu_kj)^2 / (2 Sigma_k,jj)``. A component
    whose bound along ``dim`` lies ``margin`` below the best exact density among the sample's
    three highest-bound components is skipped (its responsibility is exactly 0). When
    ``dim`` localises the components (the phase of a movement does), most pairs are skipped.

    Parameters
    ----------
    X : array, shape (n, d)
    log_priors : array, shape (K,)
    means : array, shape (K, d)
    prec_chol : array, shape (K, d, d)
        ``L^{-T}`` of each covariance.
    var_dim : array, shape (K,)
        Each component's variance along ``dim``.
    dim : int
    circ : array of bool, shape (d,)
    margin : float

    Returns
    -------
    resp : array, shape (n, K)
    log_lik : array, shape (n,)
    """
    n, d = X.shape
    K = means.shape[0]
    log_peak = np.empty(K)
    for k in range(K):
        s = 0.0
        for j in range(d):
            s += math.log(prec_chol[k, j, j])
        log_peak[k] = log_priors[k] - 0.5 * d * LOG_2PI + s
    mdim = means[:, dim].copy()
    cd = circ[dim]
    resp = np.zeros((n, K))
    log_lik = np.empty(n)
    bound = np.empty(K)
    live = np.empty(K, dtype=np.int64)
    val = np.empty(K)
    diff = np.empty(d)
    for i in range(n):
        x = X[i]
        xd = x[dim]
        # The three highest bounds, tracked while they are computed (the earlier component
        # first on ties); -1 where K < 3.
        c0 = c1 = c2 = -1
        b0 = b1 = b2 = -np.inf
        for k in range(K):
            dj = xd - mdim[k]
            if cd:
                dj = _wrap(dj)
            b = log_peak[k] - 0.5 * dj * dj / var_dim[k]
            bound[k] = b
            if c2 < 0 or b > b2:
                if c0 < 0 or b > b0:
                    c2, b2, c1, b1, c0, b0 = c1, b1, c0, b0, k, b
                elif c1 < 0 or b > b1:
                    c2, b2, c1, b1 = c1, b1, k, b
                else:
                    c2, b2 = k, b
        e0 = e1 = e2 = -np.inf
        if c0 >= 0:
            e0 = _exact(x, means[c0], prec_chol[c0], circ, diff, log_peak[c0])
        if c1 >= 0:
            e1 = _exact(x, means[c1], prec_chol[c1], circ, diff, log_peak[c1])
        if c2 >= 0:
            e2 = _exact(x, means[c2], prec_chol[c2], circ, diff, log_peak[c2])
        thr = max(e0, max(e1, e2)) - margin
        # The surviving components, compacted: the normalisation then touches only them.
        m = 0
        top = -np.inf
        for k in range(K):
            if bound[k] >= thr:
                if k == c0:
                    v = e0
                elif k == c1:
                    v = e1
                elif k == c2:
                    v = e2
                else:
                    v = _exact(x, means[k], prec_chol[k], circ, diff, log_peak[k])
                if v > -np.inf:
                    live[m] = k
                    val[m] = v
                    m += 1
                    top = max(top, v)
        if not math.isfinite(top):
            log_lik[i] = -np.inf if top == -np.inf else top
            continue
        total = 0.0
        for a in range(m):
            e = math.exp(val[a] - top)
            val[a] = e
            total += e
        log_lik[i] = top + math.log(total)
        for a in range(m):
            resp[i, live[a]] = val[a] / total
    return resp, log_lik


@kernel
def mstep_moments(X, w, circ):
    """Weights, means and covariances of a full-covariance GMM from responsibilities.

    Sums over the non-zero responsibilities only; circular dims get circular means (in
    ``[0, 2 pi)``) and wrapped deviations. No regularisation is added.

    Parameters
    ----------
    X : array, shape (n, d)
    w : array, shape (n, K)
        Responsibilities (times sample weights, if any).
    circ : array of bool, shape (d,)

    Returns
    -------
    nk : array, shape (K,)
        Summed weights, plus 10 machine epsilons (as the dense :func:`teleprim.numerics.gmm.mstep`).
    means : array, shape (K, d)
    covariances : array, shape (K, d, d)
    """
    n, d = X.shape
    K = w.shape[1]
    # The non-zero responsibilities, in row order, so that the two passes below (means,
    # then deviations from them) skip the zeros without scanning all of ``w`` twice.
    cnt = 0
    for i in range(n):
        for k in range(K):
            if w[i, k] > 0:
                cnt += 1
    rows = np.empty(cnt, dtype=np.int64)
    comp = np.empty(cnt, dtype=np.int64)
    rr = np.empty(cnt)
    c = 0
    for i in range(n):
        for k in range(K):
            r = w[i, k]
            if r > 0:
                rows[c] = i
                comp[c] = k
                rr[c] = r
                c += 1
    nk = np.zeros(K)
    sx = np.zeros((K, d))
    sc = np.zeros((K, d))
    ss = np.zeros((K, d))
    for c in range(cnt):
        i, k, r = rows[c], comp[c], rr[c]
        nk[k] += r
        for j in range(d):
            if circ[j]:
                sc[k, j] += r * math.cos(X[i, j])
                ss[k, j] += r * math.sin(X[i, j])
            else:
                sx[k, j] += r * X[i, j]
    nk += 10.0 * np.finfo(np.float64).eps
    means = np.empty((K, d))
    for k in range(K):
        for j in range(d):
            if circ[j]:
                m = math.atan2(ss[k, j], sc[k, j])
                means[k, j] = m + TWO_PI if m < 0 else m
            else:
                means[k, j] = sx[k, j] / nk[k]
    covs = np.zeros((K, d, d))
    diff = np.empty(d)
    for c in range(cnt):
        i, k, r = rows[c], comp[c], rr[c]
        for j in range(d):
            v = X[i, j] - means[k, j]
            diff[j] = _wrap(v) if circ[j] else v
        for a in range(d):
            ra = r * diff[a]
            for b in range(a + 1):
                covs[k, a, b] += ra * diff[b]
    for k in range(K):
        for a in range(d):
            for b in range(a + 1):
                covs[k, a, b] /= nk[k]
                covs[k, b, a] = covs[k, a, b]
    return nk, means, covs


@kernel
def monotone_path(log_score, anchored):
    """Grid index per sample of the non-decreasing path of highest total score.

    Solves ``max sum_t log_score[t, g_t]`` subject to ``g_0 <= g_1 <= ...``: the running
    maximum of the previous row, with the index where it was last attained (the tests' numpy
    reference's tie rule).

    Parameters
    ----------
    log_score : array, shape (n, G)
    anchored : bool
        Start at grid index 0 and end at ``G - 1``.

    Returns
    -------
    path : array of int64, shape (n,)
    """
    n, G = log_score.shape
    back = np.empty((n, G), dtype=np.int32)
    acc = np.empty(G)
    new = np.empty(G)
    for g in range(G):
        acc[g] = -np.inf
    if anchored:
        acc[0] = log_score[0, 0]
    else:
        for g in range(G):
            acc[g] = log_score[0, g]
    for t in range(1, n):
        run = -np.inf
        arg = 0
        for g in range(G):
            if acc[g] >= run:
                run = acc[g]
                arg = g
            back[t, g] = arg
            new[g] = run + log_score[t, g]
        for g in range(G):
            acc[g] = new[g]
    path = np.empty(n, dtype=np.int64)
    if anchored:
        path[n - 1] = G - 1
    else:
        best = 0
        for g in range(1, G):
            if acc[g] > acc[best]:
                best = g
        path[n - 1] = best
    for t in range(n - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


@kernel
def phase_update(O, s, resp, mean_in, mean_out, gain, var, circular):
    """The precision-weighted GMR update of each sample's phase, over its live components.

    For sample ``i``, each component's GMR prediction of the phase from the observed part,
    ``shat_k = mean_out_k + gain_k (o_i - mean_in_k)``, is averaged with weights
    ``resp_ik / var_k``; components with zero responsibility (pruned) are skipped.

    Parameters
    ----------
    O : array, shape (n, m)
        Observed variables.
    s : array, shape (n,)
        Current phases.
    resp : array, shape (n, K)
    mean_in : array, shape (K, m)
    mean_out, var : array, shape (K,)
        Each component's phase mean and conditional phase variance.
    gain : array, shape (K, m)
    circular : bool
        Circular phase: returns the wrapped step towards the weighted prediction.

    Returns
    -------
    array, shape (n,)
        Circular: the step ``sum w wrap(shat - s) / sum w``; otherwise the new phase
        ``sum w shat / sum w``. Where no component is live, 0 (no step) or ``s``.
    """
    n, m = O.shape
    K = mean_in.shape[0]
    out = np.empty(n)
    for i in range(n):
        num = 0.0
        den = 0.0
        for k in range(K):
            r = resp[i, k]
            if r > 0:
                sh = mean_out[k]
                for j in range(m):
                    sh += gain[k, j] * (O[i, j] - mean_in[k, j])
                wk = r / var[k]
                num += wk * (_wrap(sh - s[i]) if circular else sh)
                den += wk
        if den > 0:
            out[i] = num / den
        else:
            out[i] = 0.0 if circular else s[i]
    return out


@kernel
def isotonic_increasing(y):
    """Least-squares non-decreasing fit of ``y`` (pool adjacent violators, unit weights).

    The same fit as ``scipy.optimize.isotonic_regression(y).x`` (the tests compare them);
    here because importing ``scipy.optimize`` for it cost about as much as the EM itself.

    Parameters
    ----------
    y : array, shape (n,)

    Returns
    -------
    array, shape (n,)
    """
    n = y.shape[0]
    val = np.empty(n)
    wt = np.empty(n)
    cnt = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        val[m] = y[i]
        wt[m] = 1.0
        cnt[m] = 1
        m += 1
        while m > 1 and val[m - 2] > val[m - 1]:
            w = wt[m - 2] + wt[m - 1]
            val[m - 2] = (wt[m - 2] * val[m - 2] + wt[m - 1] * val[m - 1]) / w
            wt[m - 2] = w
            cnt[m - 2] += cnt[m - 1]
            m -= 1
    out = np.empty(n)
    i = 0
    for b in range(m):
        for _ in range(cnt[b]):
            out[i] = val[b]
            i += 1
    return out
