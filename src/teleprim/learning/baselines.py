"""The DTW baselines the paper compares against (Sec. 2.4, Fig. 4e-f).

Both pre-align every demo to the reference with dynamic time warping (``dtaidistance``'s C
implementation), then fit a GMM to the aligned data with plain EM, every phase now known:

- ``dtw-gmr`` (Calinon et al. 2007; Akgun et al. 2012): DTW on positions, a GMM over
  ``[x_1..x_D, s]``, positions reproduced by GMR from the phase alone, with no feedback
  from the current position;
- ``dtw-dmp`` (Alizadeh 2014): DTW on the forcing terms, a GMM over ``[F_1..F_D, s]``,
  forcing terms reproduced by GMR from the phase and integrated through the DMP.

For rhythmic tasks the phase is circular in the GMM, mapped into each component's
``[mu - pi, mu + pi]``, as the paper describes for GMR.

Once every phase is known, a discrete movement's final GMM is by default *phase-tiled*
(:func:`phase_tiled_gmm`) rather than fitted by EM, for every method alike (see
:func:`teleprim.learning.learn.learn`'s ``encoding``).
"""

from __future__ import annotations

import numpy as np

from teleprim.dmp.phase import Phase
from teleprim.errors import ArgumentError
from teleprim.learning.async_em import initial_gmm
from teleprim.numerics.gmm import GMM, fit_gmm_em, regularize, wrap_phase


def dtw_progress(reference: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Progress of each sample of ``other`` on the reference's clock, by DTW.

    Each sample's progress is the mean normalised index of the reference samples it is
    matched to on the optimal warping path; the result is non-decreasing.

    Parameters
    ----------
    reference, other : array, shape (n, n_features)
        Already scaled as the distance should see them.

    Returns
    -------
    array, shape (n_other,)
    """
    # Imported here: the EM's re-timing (fit_aligned_gmm) needs this module, not DTW.
    from dtaidistance import dtw, dtw_ndim

    a = np.ascontiguousarray(other, dtype=float)
    b = np.ascontiguousarray(reference, dtype=float)
    # use_c: dtaidistance's default is its pure-Python loop. One feature goes to the 1-D
    # routine, which the n-D one does not accept.
    if a.ndim == 2 and a.shape[1] == 1:
        path = np.asarray(dtw.warping_path(a[:, 0].copy(), b[:, 0].copy(), use_c=True))
    else:
        path = np.asarray(dtw_ndim.warping_path(a, b, use_c=True))
    n_other, n_ref = other.shape[0], reference.shape[0]
    total = np.bincount(path[:, 0], weights=path[:, 1], minlength=n_other)
    count = np.bincount(path[:, 0], minlength=n_other)
    return np.maximum.accumulate(total / count / (n_ref - 1.0))


def dtw_align(features: list[np.ndarray], reference: int) -> list[np.ndarray]:
    """DTW progress of every demo against the reference, features standardised over all demos."""
    scale = np.vstack(features).std(axis=0)
    scale[scale <= 0] = 1.0
    ref = features[reference] / scale
    n = ref.shape[0]
    return [np.linspace(0.0, 1.0, n) if j == reference else dtw_progress(ref, f / scale)
            for j, f in enumerate(features)]


def fit_aligned_gmm(data: list[np.ndarray], progress: list[np.ndarray], reference: int,
                    phase: Phase, n_components: int, reg: np.ndarray, max_iter: int = 100,
                    tol: float = 1e-3, init: GMM | None = None) -> tuple[GMM, list[float], int]:
    """Plain EM on ``[data, s]`` of all demos, every phase known.

    Initialised from segments of the reference, or from ``init`` (a GMM over the same
    variables, e.g. the asynchronous EM's before the demos are re-timed).

    Returns
    -------
    gmm : GMM
    history : list of float
        Log-likelihood per iteration.
    iterations : int
    """
    def with_phase(X: np.ndarray, u: np.ndarray) -> np.ndarray:
        s = phase.from_progress(u)
        return np.column_stack([X, wrap_phase(s) if phase.circular else s])

    Z = np.vstack([with_phase(X, u) for X, u in zip(data, progress)])
    if init is None:
        init = initial_gmm(with_phase(data[reference], progress[reference]), n_components, reg,
                           phase.circular)
    gmm, history = fit_gmm_em(Z, init, n_iter=max_iter, tol=tol, reg=reg,
                              prune_dim=Z.shape[1] - 1)
    return gmm, history, len(history) - 1


#: Width of a phase-tiled component's window: its standard deviation in progress is
#: ``TILE_WIDTH / K`` (measured on the 12 LASA tuning shapes, seed 0: 0.5 gave the EM a
#: median 0.90x the DTW average, 1.0 gave 1.17x; see docs/lasa.md).
TILE_WIDTH = 0.5


def tile_weights(u: np.ndarray, n_components: int, width: float = TILE_WIDTH) -> np.ndarray:
    """Soft assignment of samples to ``n_components`` windows evenly spaced in progress.

    Window ``k`` is a Gaussian in progress centred at ``(k + 1/2) / K`` with standard
    deviation ``width / K``; each sample's weights are normalised to sum to one.

    Parameters
    ----------
    u : array, shape (N,)
        Progress of every sample, in [0, 1].

    Returns
    -------
    array, shape (N, n_components)
    """
    K = n_components
    centres = (np.arange(K) + 0.5) / K
    logw = -0.5 * ((np.asarray(u, dtype=float)[:, None] - centres[None, :]) * (K / width)) ** 2
    # In log space: far from every centre (u near 0 or 1 with a narrow width) the weights
    # would all underflow to zero.
    logw -= logw.max(axis=1, keepdims=True)
    w = np.exp(logw)
    return w / w.sum(axis=1, keepdims=True)


def phase_tiled_gmm(data: list[np.ndarray], progress: list[np.ndarray], phase: Phase,
                    n_components: int, reg: np.ndarray, width: float = TILE_WIDTH) -> GMM:
    """A GMM over ``[data, s]`` whose components tile the movement along its phase.

    Every component is the weighted mean and covariance of *all* demos' samples within one
    window of progress (:func:`tile_weights`), its prior the window's share of the samples.
    With the phases known, this is what GMR given the phase needs: at every phase, the
    components that answer are local in phase and hold every demo. EM on the same points
    lets a component specialise on one demo (or a group of them) over a stretch of the
    phase; the regression given the phase then switches between demos where their
    components' phase ranges interleave, and the reproduction wiggles, loops and cuts
    across the demos' mean (measured on LASA: GMR positions 1.7-6x the DTW average with EM,
    0.7-1.5x tiled; docs/lasa.md).

    Discrete phases only (a rhythmic phase's windows would have to wrap around the cycle).

    Parameters
    ----------
    data : list of array, each shape (n_j, d)
    progress : list of array, each shape (n_j,)
        Each sample's progress on the reference's clock, in [0, 1] (need not be monotone).
    phase : Phase
        Discrete.
    n_components : int
    reg : array, shape (d + 1,)
        Added to every covariance's diagonal (the phase's last).
    width : float
        Window standard deviation, in units of ``1 / n_components`` of progress.

    Returns
    -------
    GMM
        Over ``[data, s]``, ``n_components`` components ordered along the phase.
    """
    if phase.circular:
        raise ArgumentError("phase-tiled encoding is defined for discrete phases only")
    U = np.concatenate([np.asarray(u, dtype=float) for u in progress])
    Z = np.vstack([np.column_stack([X, phase.from_progress(np.asarray(u, dtype=float))])
                   for X, u in zip(data, progress)])
    W = tile_weights(U, n_components, width)
    Nk = W.sum(axis=0)
    means = (W.T @ Z) / Nk[:, None]
    covs = np.empty((n_components, Z.shape[1], Z.shape[1]))
    for k in range(n_components):  # centred per component (no cancellation), O(N d) memory
        dev = Z - means[k]
        covs[k] = (dev * W[:, k:k + 1]).T @ dev / Nk[k]
    return GMM(Nk / Nk.sum(), means, regularize(covs, reg))
