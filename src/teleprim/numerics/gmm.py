"""Gaussian mixture models with wrapped (circular) dimensions, conditioning and regression.

Pure, vectorised kernels (``log_gaussian``, ``estep``, ``mstep``, ...) sit behind a thin
:class:`GMM` class whose interface follows the ``gmr`` library: ``condition(indices, x)``
returns a GMM, ``predict(indices, X)`` returns conditional means. Densities are evaluated
through Cholesky factors of the covariances, likelihoods are kept in log space.

A dimension may be *circular* (an angle in radians, period 2π), as the phase of a rhythmic
movement is. Following Pervez et al. (Sec. 2.3), a circular value is mapped into
``[mu - pi, mu + pi]`` of each component before that component's density, regression or
moment is computed; means of circular dimensions are circular means, kept in ``[0, 2pi)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import overload

import numpy as np
from scipy.special import logsumexp

from teleprim.errors import ArgumentError
from teleprim.numerics.compiled_em import estep_pruned, mstep_moments
from teleprim.numerics.constants import LOG_2PI, PRUNE_MARGIN, TWO_PI


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Map angles into ``[-pi, pi]`` (nearest multiple of 2π subtracted)."""
    a = np.asarray(a)
    return a - TWO_PI * np.round(a * (1.0 / TWO_PI))


@overload
def wrap_phase(a: float) -> float: ...
@overload
def wrap_phase(a: np.ndarray) -> np.ndarray: ...
def wrap_phase(a: float | np.ndarray) -> float | np.ndarray:
    """Map angles into ``[0, 2pi)``: a float (numpy's float64) for a float, an array of the
    same shape for an array."""
    return np.mod(a, TWO_PI)


def _circular_mask(n_dims: int, circular: Sequence[int]) -> np.ndarray:
    mask = np.zeros(n_dims, dtype=bool)
    mask[list(circular)] = True
    return mask


def deviations(X: np.ndarray, means: np.ndarray, circular_mask: np.ndarray) -> np.ndarray:
    """Differences of every sample to every component mean, circular dims wrapped.

    Parameters
    ----------
    X : array, shape (n_samples, n_dims)
    means : array, shape (n_components, n_dims)
    circular_mask : array of bool, shape (n_dims,)

    Returns
    -------
    diff : array, shape (n_components, n_samples, n_dims)
    """
    diff = X[None, :, :] - means[:, None, :]
    for j in np.flatnonzero(circular_mask):
        diff[..., j] = wrap_angle(diff[..., j])
    return diff


def cholesky_factors(covariances: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of a stack of covariances, shape (n_components, d, d).

    Raises
    ------
    numpy.linalg.LinAlgError
        If a covariance is not positive definite.
    """
    return np.linalg.cholesky(covariances)


def lower_triangular_inverse(chol: np.ndarray) -> np.ndarray:
    """``L^{-1}`` of a stack of lower-triangular factors by forward substitution.

    Batched over the stack in numpy (one pass per row), which for the small dimensions
    of a DMP model is much faster than one LAPACK call per component.

    Parameters
    ----------
    chol : array, shape (n, d, d)
    """
    n, d, _ = chol.shape
    inv = np.zeros_like(chol)
    for i in range(d):
        rhs = np.zeros((n, d))
        rhs[:, i] = 1.0
        if i:
            rhs -= np.einsum("nj,njk->nk", chol[:, i, :i], inv[:, :i, :])
        inv[:, i, :] = rhs / chol[:, i, i, None]
    return inv


def precision_cholesky(chol: np.ndarray) -> np.ndarray:
    """``L^{-T}`` for each lower factor ``L``: ``(x - mu) @ P`` then has identity covariance.

    Computed by triangular substitution on the Cholesky factor, never by inverting the
    covariance itself.
    """
    return np.swapaxes(lower_triangular_inverse(chol), 1, 2)


def log_gaussian(
    X: np.ndarray,
    means: np.ndarray,
    prec_chol: np.ndarray,
    circular_mask: np.ndarray | None = None,
) -> np.ndarray:
    """Log densities of every sample under every Gaussian component.

    Parameters
    ----------
    X : array, shape (n_samples, n_dims)
    means : array, shape (n_components, n_dims)
    prec_chol : array, shape (n_components, n_dims, n_dims)
        ``L^{-T}`` of each covariance (see :func:`precision_cholesky`).
    circular_mask : array of bool, shape (n_dims,), optional

    Returns
    -------
    log_prob : array, shape (n_samples, n_components)
    """
    n_dims = X.shape[1]
    if circular_mask is None:
        circular_mask = np.zeros(n_dims, dtype=bool)
    K = means.shape[0]
    # (x - mu) P = x P - mu P, all components in one matrix product of shape (n, K d).
    P = np.moveaxis(prec_chol, 0, 1).reshape(n_dims, K * n_dims)
    y = (X @ P).reshape(-1, K, n_dims)
    y -= np.einsum("ki,kij->kj", means, prec_chol)[None, :, :]
    for j in np.flatnonzero(circular_mask):
        # A wrapped deviation differs from the raw one by a multiple of 2π in dim j only.
        raw = X[:, None, j] - means[None, :, j]  # (n, K)
        shift = -TWO_PI * np.round(raw * (1.0 / TWO_PI))
        y += shift[:, :, None] * prec_chol[None, :, j, :]
    log_det = np.log(np.diagonal(prec_chol, axis1=1, axis2=2)).sum(axis=1)
    maha = np.einsum("nkj,nkj->nk", y, y)
    return -0.5 * (n_dims * LOG_2PI + maha) + log_det[None, :]


def regularize(covariances: np.ndarray, reg: float | np.ndarray) -> np.ndarray:
    """Add ``reg`` (scalar or per-dimension vector) to every covariance's diagonal."""
    covariances = covariances.copy()
    d = covariances.shape[-1]
    idx = np.arange(d)
    covariances[:, idx, idx] += np.broadcast_to(np.asarray(reg, dtype=float), (d,))
    return covariances


def estep(
    X: np.ndarray,
    priors: np.ndarray,
    means: np.ndarray,
    prec_chol: np.ndarray,
    circular_mask: np.ndarray | None = None,
    prune: tuple[int, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Responsibilities and per-sample log-likelihoods, in log space.

    Parameters
    ----------
    prune : (dim, var_dim), optional
        Skip negligible pairs by the bound along ``dim``, ``var_dim`` holding each
        component's variance along it, in the compiled kernel
        (:func:`teleprim.numerics.compiled_em.estep_pruned`). Without it every pair is
        evaluated here in numpy: the reference the kernel is tested against.

    Returns
    -------
    resp : array, shape (n_samples, n_components)
    log_lik : array, shape (n_samples,)
    """
    with np.errstate(divide="ignore"):
        log_w = np.log(priors)
    if prune is not None:
        circ = np.zeros(X.shape[1], dtype=bool) if circular_mask is None else circular_mask
        return estep_pruned(np.ascontiguousarray(X, dtype=float), log_w, np.ascontiguousarray(means),
                            np.ascontiguousarray(prec_chol), np.asarray(prune[1], dtype=float),
                            int(prune[0]), np.asarray(circ, dtype=bool), PRUNE_MARGIN)
    weighted = log_gaussian(X, means, prec_chol, circular_mask) + log_w[None, :]
    top = weighted.max(axis=1)
    top = np.where(np.isfinite(top), top, 0.0)
    shifted = np.exp(weighted - top[:, None])
    total = shifted.sum(axis=1)
    with np.errstate(divide="ignore"):
        log_lik = top + np.log(total)
    resp = shifted / np.where(total > 0, total, 1.0)[:, None]
    return resp, log_lik


def circular_mean(angles: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted circular means in ``[0, 2pi)``.

    Parameters
    ----------
    angles : array, shape (n_samples,)
    weights : array, shape (n_samples, n_components)

    Returns
    -------
    means : array, shape (n_components,)
    """
    c = weights.T @ np.cos(angles)
    s = weights.T @ np.sin(angles)
    # atan2 is the paper's three-case arctan rule folded into one call.
    return wrap_phase(np.arctan2(s, c))


def mstep(
    X: np.ndarray,
    resp: np.ndarray,
    reg: float | np.ndarray,
    circular_mask: np.ndarray | None = None,
    sample_weight: np.ndarray | None = None,
    extra_cov: np.ndarray | None = None,
    sparse: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximisation step of EM for a full-covariance GMM.

    Parameters
    ----------
    X : array, shape (n_samples, n_dims)
    resp : array, shape (n_samples, n_components)
    reg : float or array, shape (n_dims,)
        Added to each covariance's diagonal (keeps covariances positive definite).
    circular_mask : array of bool, shape (n_dims,), optional
        Circular dims get circular means and wrapped deviations.
    sample_weight : array, shape (n_samples,), optional
    extra_cov : array, shape (n_components, n_dims, n_dims), optional
        Responsibility-weighted sums of conditional covariances of missing values
        (the expected-second-moment terms of EM with missing data); added before
        normalisation.
    sparse : bool
        Accumulate over samples with non-zero responsibility only (fast when most are zero,
        as after a pruned E-step), in the compiled kernel
        (:func:`teleprim.numerics.compiled_em.mstep_moments`). Without it the dense numpy
        sums here: the reference the kernel is tested against.

    Returns
    -------
    priors : array, shape (n_components,)
    means : array, shape (n_components, n_dims)
    covariances : array, shape (n_components, n_dims, n_dims)
    """
    n_dims = X.shape[1]
    if circular_mask is None:
        circular_mask = np.zeros(n_dims, dtype=bool)
    w = resp if sample_weight is None else resp * sample_weight[:, None]
    if sparse:
        nk, means, covariances = mstep_moments(np.ascontiguousarray(X, dtype=float),
                                               np.ascontiguousarray(w, dtype=float),
                                               np.asarray(circular_mask, dtype=bool))
        if extra_cov is not None:
            covariances += extra_cov / nk[:, None, None]
        return nk / nk.sum(), means, regularize(covariances, reg)
    nk = w.sum(axis=0) + 10.0 * np.finfo(float).eps
    priors = nk / nk.sum()
    means = (w.T @ X) / nk[:, None]
    for j in np.flatnonzero(circular_mask):
        means[:, j] = circular_mean(X[:, j], w)
    diff = deviations(X, means, circular_mask)
    covariances = np.matmul(np.swapaxes(diff * w.T[:, :, None], 1, 2), diff)
    if extra_cov is not None:
        covariances += extra_cov
    covariances /= nk[:, None, None]
    return priors, means, regularize(covariances, reg)


@dataclass
class Conditioner:
    """Gaussian mixture regression from fixed input dims to fixed output dims, precompiled.

    Built by :meth:`GMM.conditioner`; evaluating it allocates a few small arrays only, which
    is what a control loop wants. For circular output dims the predicted value is wrapped into
    ``[0, 2pi)``.
    """

    in_idx: np.ndarray
    out_idx: np.ndarray
    log_priors: np.ndarray  # (K,)
    mean_in: np.ndarray  # (K, n_in)
    mean_out: np.ndarray  # (K, n_out)
    prec_chol_in: np.ndarray  # (K, n_in, n_in)
    gain: np.ndarray  # (K, n_out, n_in): Sigma_oi Sigma_ii^-1
    cond_cov: np.ndarray  # (K, n_out, n_out)
    circ_in: np.ndarray  # bool (n_in,)
    circ_out: np.ndarray  # bool (n_out,)

    def log_weights(self, Xin: np.ndarray) -> np.ndarray:
        """Log of the components' posterior weights given inputs, shape (n, K)."""
        lg = log_gaussian(Xin, self.mean_in, self.prec_chol_in, self.circ_in)
        lg += self.log_priors[None, :]
        return lg - logsumexp(lg, axis=1, keepdims=True)

    def component_means(self, Xin: np.ndarray) -> np.ndarray:
        """Each component's conditional mean, shape (n, K, n_out).

        Circular outputs are left in each component's interval ``[mu - pi, mu + pi]``.
        """
        diff = deviations(Xin, self.mean_in, self.circ_in)  # (K, n, n_in)
        return self.mean_out[None, :, :] + np.einsum("koi,kni->nko", self.gain, diff)

    def predict(self, Xin: np.ndarray) -> np.ndarray:
        """Conditional means, shape (n, n_out)."""
        w = np.exp(self.log_weights(Xin))  # (n, K)
        cm = self.component_means(Xin)  # (n, K, n_out)
        out = np.einsum("nk,nko->no", w, cm)
        if self.circ_out.any():
            # A weighted mean of angles is a circular mean.
            ang = cm[..., self.circ_out]
            c = np.einsum("nk,nko->no", w, np.cos(ang))
            s = np.einsum("nk,nko->no", w, np.sin(ang))
            out[:, self.circ_out] = wrap_phase(np.arctan2(s, c))
        return out


class GMM:
    """A Gaussian mixture model, optionally with circular dimensions.

    Parameters
    ----------
    priors : array, shape (n_components,)
        Mixing weights, positive, summing to one.
    means : array, shape (n_components, n_dims)
    covariances : array, shape (n_components, n_dims, n_dims)
        Symmetric positive definite.
    circular : sequence of int, optional
        Dims that are angles in radians (period 2π).
    """

    def __init__(
        self,
        priors: np.ndarray,
        means: np.ndarray,
        covariances: np.ndarray,
        circular: Sequence[int] = (),
    ) -> None:
        priors = np.asarray(priors, dtype=float)
        means = np.atleast_2d(np.array(means, dtype=float))  # a copy: wrapping must not touch the caller's
        covariances = np.asarray(covariances, dtype=float)
        if covariances.ndim == 2:
            covariances = covariances[None]
        k, d = means.shape
        if priors.shape != (k,) or covariances.shape != (k, d, d):
            raise ArgumentError(
                f"inconsistent shapes: priors {priors.shape}, means {means.shape}, "
                f"covariances {covariances.shape}"
            )
        if not (np.all(np.isfinite(priors)) and np.all(np.isfinite(means))
                and np.all(np.isfinite(covariances))):
            raise ArgumentError("GMM parameters must be finite")
        if np.any(priors < 0) or not np.isclose(priors.sum(), 1.0, atol=1e-6):
            raise ArgumentError("priors must be non-negative and sum to one")
        # Renormalise only when needed, so that a saved and reloaded model is bit-identical.
        total = priors.sum()
        self.priors = priors if abs(total - 1.0) <= 1e-12 else priors / total
        self.means = means
        self.covariances = 0.5 * (covariances + np.swapaxes(covariances, 1, 2))
        self.circular = tuple(sorted(int(c) for c in circular))
        if any(c < 0 or c >= d for c in self.circular):
            raise ArgumentError("circular dims out of range")
        self.circular_mask = _circular_mask(d, self.circular)
        if self.circular:
            self.means[:, self.circular_mask] = wrap_phase(self.means[:, self.circular_mask])
        try:
            self._chol = cholesky_factors(self.covariances)
        except np.linalg.LinAlgError:
            raise ArgumentError("covariances must be positive definite") from None
        self._prec_chol = precision_cholesky(self._chol)

    @property
    def n_components(self) -> int:
        return int(self.means.shape[0])

    @property
    def n_dims(self) -> int:
        return int(self.means.shape[1])

    def _as_2d(self, X: np.ndarray, n_dims: int) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        if X.ndim == 1:
            X = X[None, :] if n_dims > 1 or X.shape[0] == 1 else X[:, None]
        if X.shape[1] != n_dims:
            raise ArgumentError(f"expected {n_dims} columns, got {X.shape[1]}")
        return X

    def estep(self, X: np.ndarray, prune_dim: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Responsibilities (n, K) and log-likelihoods (n,) of samples ``X``.

        ``prune_dim``: skip provably negligible pairs by the bound along that dim.
        """
        prune = None if prune_dim is None else (prune_dim, self.covariances[:, prune_dim, prune_dim])
        return estep(X, self.priors, self.means, self._prec_chol, self.circular_mask, prune)

    def log_component_pdf(self, X: np.ndarray) -> np.ndarray:
        """Log densities under each component (without the priors), shape (n, K)."""
        X = self._as_2d(X, self.n_dims)
        return log_gaussian(X, self.means, self._prec_chol, self.circular_mask)

    def log_pdf(self, X: np.ndarray) -> np.ndarray:
        """Log density of the mixture at each sample, shape (n_samples,)."""
        X = self._as_2d(X, self.n_dims)
        return estep(X, self.priors, self.means, self._prec_chol, self.circular_mask)[1]

    def pdf(self, X: np.ndarray) -> np.ndarray:
        """Density of the mixture at each sample, shape (n_samples,)."""
        return np.exp(self.log_pdf(X))

    def responsibilities(self, X: np.ndarray) -> np.ndarray:
        """Posterior probability of each component for each sample, shape (n, K)."""
        X = self._as_2d(X, self.n_dims)
        return estep(X, self.priors, self.means, self._prec_chol, self.circular_mask)[0]

    def marginal(self, indices: Sequence[int]) -> GMM:
        """The mixture's marginal over ``indices`` (in that order)."""
        idx = np.asarray(indices, dtype=int)
        circ = [i for i, j in enumerate(idx) if self.circular_mask[j]]
        cov = self.covariances[np.ix_(np.arange(self.n_components), idx, idx)]
        return GMM(self.priors, self.means[:, idx], cov, circ)

    def conditioner(self, in_indices: Sequence[int], out_indices: Sequence[int] | None = None) -> Conditioner:
        """Precompile regression from ``in_indices`` to ``out_indices`` (default: the rest)."""
        in_idx = np.asarray(in_indices, dtype=int)
        if out_indices is None:
            out_idx = np.setdiff1d(np.arange(self.n_dims), in_idx)
        else:
            out_idx = np.asarray(out_indices, dtype=int)
        if in_idx.size == 0 or out_idx.size == 0:
            raise ArgumentError("need at least one input and one output dimension")
        if np.intersect1d(in_idx, out_idx).size:
            raise ArgumentError("input and output dimensions overlap")
        cov = self.covariances
        S_ii = cov[:, in_idx[:, None], in_idx[None, :]]
        S_oi = cov[:, out_idx[:, None], in_idx[None, :]]
        S_oo = cov[:, out_idx[:, None], out_idx[None, :]]
        L = cholesky_factors(S_ii)
        Linv = lower_triangular_inverse(L)
        # gain = S_oi S_ii^-1 = (S_oi L^-T) L^-1, through the Cholesky factor.
        gain = np.matmul(np.matmul(S_oi, np.swapaxes(Linv, 1, 2)), Linv)
        cond_cov = S_oo - np.einsum("koi,kpi->kop", gain, S_oi)
        cond_cov = 0.5 * (cond_cov + np.swapaxes(cond_cov, 1, 2))
        with np.errstate(divide="ignore"):
            log_priors = np.log(self.priors)
        return Conditioner(
            in_idx=in_idx,
            out_idx=out_idx,
            log_priors=log_priors,
            mean_in=self.means[:, in_idx],
            mean_out=self.means[:, out_idx],
            prec_chol_in=np.swapaxes(Linv, 1, 2),
            gain=gain,
            cond_cov=cond_cov,
            circ_in=self.circular_mask[in_idx],
            circ_out=self.circular_mask[out_idx],
        )

    def predict(self, in_indices: Sequence[int], X: np.ndarray) -> np.ndarray:
        """Conditional means of the other dims given ``X`` on ``in_indices``.

        Parameters
        ----------
        in_indices : sequence of int
        X : array, shape (n_samples, len(in_indices))

        Returns
        -------
        Y : array, shape (n_samples, n_dims - len(in_indices))
            Outputs in increasing dimension order.
        """
        cond = self.conditioner(in_indices)
        return cond.predict(self._as_2d(X, len(cond.in_idx)))

    def condition(self, in_indices: Sequence[int], x: np.ndarray) -> GMM:
        """The conditional distribution of the other dims given ``x`` on ``in_indices``.

        Parameters
        ----------
        in_indices : sequence of int
        x : array, shape (len(in_indices),)

        Returns
        -------
        GMM over the remaining dims in increasing order.
        """
        cond = self.conditioner(in_indices)
        xin = self._as_2d(np.asarray(x, dtype=float).reshape(1, -1), len(cond.in_idx))
        w = np.exp(cond.log_weights(xin))[0]
        means = cond.component_means(xin)[0]
        circ = np.flatnonzero(cond.circ_out).tolist()
        return GMM(w, means, cond.cond_cov, circ)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n`` samples, shape (n, n_dims); circular dims wrapped into ``[0, 2pi)``."""
        comp = rng.choice(self.n_components, size=n, p=self.priors)
        z = rng.standard_normal((n, self.n_dims))
        X = self.means[comp] + np.einsum("nij,nj->ni", self._chol[comp], z)
        if self.circular:
            X[:, self.circular_mask] = wrap_phase(X[:, self.circular_mask])
        return X

    def to_dict(self) -> dict:
        return {
            "priors": self.priors.tolist(),
            "means": self.means.tolist(),
            "covariances": self.covariances.tolist(),
            "circular": list(self.circular),
        }

    @classmethod
    def from_dict(cls, d: dict) -> GMM:
        """A GMM from :meth:`to_dict`'s structure, validated.

        Raises
        ------
        ValueError
            Naming the entry at fault: unknown or missing keys, entries that are not numbers
            (booleans and strings are refused, not converted), inconsistent shapes, more than
            :data:`MAX_COMPONENTS` components, or parameters :func:`parameter_problem` refuses.
        """
        if not isinstance(d, dict):
            raise TypeError("a GMM must be a dict of priors, means, covariances, circular")
        unknown = sorted(str(k) for k in d if k not in _DICT_KEYS)
        if unknown:
            raise ArgumentError(f"unknown GMM entry {unknown[0]!r}")
        missing = [k for k in _DICT_KEYS[:3] if k not in d]
        if missing:
            raise ArgumentError(f"missing GMM entry {missing[0]!r}")
        arrays = [_number_array(d[k], k, nd) for k, nd in zip(_DICT_KEYS, (1, 2, 3))]
        priors, means, covariances = arrays
        K = priors.shape[0]
        if K > MAX_COMPONENTS:
            raise ArgumentError(f"{K} components, more than the {MAX_COMPONENTS} allowed")
        circular = d.get("circular", [])
        if not isinstance(circular, (list, tuple)) or not all(
                isinstance(c, (int, np.integer)) and not isinstance(c, (bool, np.bool_)) for c in circular):
            raise ArgumentError("circular must be a list of dimension indices")
        problem = parameter_problem(priors, means, covariances, circular)
        if problem:
            raise ArgumentError(problem)
        return cls(priors, means, covariances, circular)


_DICT_KEYS = ("priors", "means", "covariances", "circular")

#: Most components a GMM read from a dict (a model file) may have, and that learning fits.
#: Reproduction's cost grows with K: a default rollout (1228 steps) took 2.0 s at K = 80,
#: 2.9 s at 400 and 18.8 s at 2000 on the 2-core machine under a load of 10 (measured with
#: the components of a learned model repeated); learning's own rule stays within [10, 100].
MAX_COMPONENTS = 1000
#: Largest condition number of a component's correlation matrix (its covariance with unit
#: variances). Learned models reach about 1e4 (covariances regularised by 1e-4 of the data's
#: variance); beyond 1e12 Cholesky solves lose most of their digits.
MAX_CORRELATION_CONDITION = 1e12
#: Smallest component variance along a dimension, relative to the mixture's total variance
#: along it. Learning's regularisation keeps it at about 1e-4; far below, a density's
#: Mahalanobis term at the data's edge overflows.
MIN_RELATIVE_VARIANCE = 1e-9


def _number_array(v: object, name: str, ndim: int) -> np.ndarray:
    # np.asarray would turn True into 1.0 and "2.5" into 2.5: entries must be numbers.
    def numeric(x: object) -> bool:
        if isinstance(x, (list, tuple)):
            return all(numeric(y) for y in x)
        return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))

    if isinstance(v, np.ndarray):
        ok = v.dtype.kind in "iuf"
    else:
        ok = isinstance(v, (list, tuple)) and numeric(v)
    if not ok:
        raise ArgumentError(f"{name} must be an array of numbers")
    try:
        arr = np.asarray(v, dtype=float)
    except (ValueError, OverflowError):
        raise ArgumentError(f"{name} must be a rectangular array of numbers of float range") from None
    if arr.ndim != ndim:
        raise ArgumentError(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    return arr


def parameter_problem(priors: np.ndarray, means: np.ndarray, covariances: np.ndarray,
                      circular: Sequence[int] = ()) -> str | None:
    """What is wrong with a GMM's parameters, or None.

    Checks shapes, finiteness, priors (positive, summing to one within 1e-6), covariances
    (symmetric within 1e-8 of their scale, positive definite by Cholesky, correlation
    condition number at most :data:`MAX_CORRELATION_CONDITION`, variances at least
    :data:`MIN_RELATIVE_VARIANCE` of the mixture's along each dimension) and circular dims.

    Parameters
    ----------
    priors : array, shape (K,)
    means : array, shape (K, d)
    covariances : array, shape (K, d, d)
    circular : sequence of int
    """
    if means.ndim != 2 or means.shape[0] == 0 or means.shape[1] == 0:
        return f"means must be a K x d array with K, d >= 1, got shape {means.shape}"
    K, d = means.shape
    if priors.shape != (K,) or covariances.shape != (K, d, d):
        return (f"inconsistent shapes: priors {priors.shape}, means {means.shape}, "
                f"covariances {covariances.shape}")
    for name, a in (("priors", priors), ("means", means), ("covariances", covariances)):
        if not np.all(np.isfinite(a)):
            return f"{name} must be finite"
    if np.any(priors <= 0) or abs(priors.sum() - 1.0) > 1e-6:
        return f"priors must be positive and sum to 1, they sum to {priors.sum():.9g}"
    if any(int(c) < 0 or int(c) >= d for c in circular) or len(set(circular)) != len(circular):
        return f"circular dims must be distinct indices in [0, {d})"
    var = np.diagonal(covariances, axis1=1, axis2=2)
    if np.any(var <= 0):
        k = int(np.argmax((var <= 0).any(axis=1)))
        return f"covariance {k} is not positive definite (a variance <= 0)"
    sd = np.sqrt(var)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        corr = covariances / sd[:, :, None] / sd[:, None, :]
    asym = np.abs(corr - np.swapaxes(corr, 1, 2)).max(axis=(1, 2))
    if not np.all(asym <= 1e-8):
        return f"covariance {int(np.argmax(~(asym <= 1e-8)))} is not symmetric"
    try:
        np.linalg.cholesky(covariances)
        eig = np.linalg.eigvalsh(0.5 * (corr + np.swapaxes(corr, 1, 2)))
    except np.linalg.LinAlgError:
        return "a covariance is not positive definite (Cholesky fails)"
    with np.errstate(divide="ignore"):
        cond = np.where(eig[:, 0] > 0, eig[:, -1] / eig[:, 0], np.inf)
    if not np.all(cond <= MAX_CORRELATION_CONDITION):
        k = int(np.argmax(~(cond <= MAX_CORRELATION_CONDITION)))
        return (f"covariance {k} is nearly singular (correlation condition number {cond[k]:.3g}, "
                f"more than {MAX_CORRELATION_CONDITION:g})")
    centre = priors @ means
    total = priors @ (var + (means - centre) ** 2)
    low = var < MIN_RELATIVE_VARIANCE * total
    if low.any():
        row, col = np.unravel_index(int(np.argmax(low)), low.shape)
        return (f"covariance {row} has variance {var[row, col]:.3g} along dim {col}, less than "
                f"{MIN_RELATIVE_VARIANCE:g} of the mixture's {total[col]:.3g}")
    return None


def fit_gmm_em(
    X: np.ndarray,
    init: GMM,
    n_iter: int = 100,
    tol: float = 1e-3,
    reg: float | np.ndarray = 1e-6,
    prune_dim: int | None = None,
) -> tuple[GMM, list[float]]:
    """Plain EM for complete data (every variable observed), from a given initialisation.

    The iteration is the same as scikit-learn's ``GaussianMixture`` with full covariances,
    so that the two can be compared; circular dims of ``init`` are honoured.

    Parameters
    ----------
    tol : float
        Stop when the mean log-likelihood per sample changes by less (scikit-learn's rule).
    prune_dim : int, optional
        A dim that localises the components (a phase): the E-step skips pairs it proves
        negligible and the M-step sums sparsely (exact to ~1e-13).

    Returns
    -------
    gmm : GMM
    history : list of float
        Total log-likelihood before each M-step, then after the last one.
    """
    gmm = init
    history: list[float] = []
    n = X.shape[0]
    for _ in range(n_iter):
        resp, log_lik = gmm.estep(X, prune_dim)
        history.append(float(log_lik.sum()))
        if len(history) > 1 and abs(history[-1] - history[-2]) < tol * n:
            break
        priors, means, covs = mstep(X, resp, reg, gmm.circular_mask, sparse=prune_dim is not None)
        gmm = GMM(priors, means, covs, gmm.circular)
    history.append(float(gmm.estep(X, prune_dim)[1].sum()))
    return gmm, history
