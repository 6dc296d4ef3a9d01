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
"""

from __future__ import annotations

import numpy as np

from teleprim.dmp.phase import Phase
from teleprim.learning.async_em import initial_gmm
from teleprim.numerics.gmm import GMM, fit_gmm_em, wrap_phase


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
