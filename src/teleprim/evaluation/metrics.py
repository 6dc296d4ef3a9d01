"""Scores of an estimated alignment against the synthetic data's ground truth.

The truth is the nominal progress of every sample (:mod:`teleprim.data.synth` writes it);
these functions turn it into the interval of true aligned times on a reference demo's clock
(:func:`true_phase_interval`), key it on the nominal path so that holds are not
over-resolved (:func:`path_key`), and score an estimate by its distance to that interval, as
a fraction of a cycle (:func:`alignment_error`).
"""

from __future__ import annotations

import numpy as np

from teleprim.errors import TeleprimError


def true_phase_interval(
    progress_ref: np.ndarray, progress_other: np.ndarray, atol: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth alignment of another demo to a reference, in the reference's normalised time.

    The reference's progress, linearly interpolated between its samples, is a monotone
    function P(s) of its normalised time s = k / (n_ref − 1). For each sample of the other
    demo with progress p, the true aligned times form the interval {s : |P(s) − p| ≤ atol};
    it has length > 0 where the reference hesitated at p (P constant). Values of p outside the
    reference's range map to the nearer end, 0 or 1. An alignment estimate s_hat is scored by
    its distance to the interval: ``np.maximum(lo - s_hat, 0) + np.maximum(s_hat - hi, 0)``.

    Parameters
    ----------
    progress_ref : array, shape (n_ref,)
        Reference progress per sample, non-decreasing, n_ref ≥ 2.
    progress_other : array, shape (n_other,)
        The other demo's progress per sample.
    atol : float
        Tolerance on progress; 0 for the exact inverse.

    Returns
    -------
    lo, hi : arrays, shape (n_other,)
        Interval ends in [0, 1], ``lo <= hi``.
    """
    P = np.asarray(progress_ref, dtype=float)
    p = np.asarray(progress_other, dtype=float)
    if P.ndim != 1 or P.size < 2:
        raise TeleprimError("reference progress must be one column of at least 2 samples")
    if np.any(np.diff(P) < 0):
        raise TeleprimError("reference progress must be non-decreasing")
    n = P.size
    # lo: the first s with P(s) >= p - atol.
    q = p - atol
    j = np.searchsorted(P, q, side="left")
    jj = np.clip(j, 1, n - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = (q - P[jj - 1]) / (P[jj] - P[jj - 1])
    lo = np.where(j <= 0, 0.0, np.where(j >= n, 1.0, (jj - 1 + np.nan_to_num(f)) / (n - 1)))
    # hi: the last s with P(s) <= p + atol.
    q = p + atol
    j = np.searchsorted(P, q, side="right") - 1
    jj = np.clip(j, 0, n - 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = (q - P[jj]) / (P[jj + 1] - P[jj])
    hi = np.where(j < 0, 0.0, np.where(j >= n - 1, 1.0, (jj + np.nan_to_num(f)) / (n - 1)))
    lo, hi = np.clip(lo, 0.0, 1.0), np.clip(hi, 0.0, 1.0)
    return np.minimum(lo, hi), np.maximum(lo, hi)


def path_key(progress: np.ndarray, nominal: np.ndarray) -> np.ndarray:
    """Normalised arc length of the nominal path at each progress value, in [0, 1].

    It stands still wherever the nominal path does (holds, lining up over a hole): there the
    task has no internal timing that data could reveal, so every moment of the reference's
    stay at that pose is an equally true alignment.

    Parameters
    ----------
    progress : array, shape (n,)
    nominal : array, shape (m, 4)
        Columns u, x, y, z of the nominal path.
    """
    steps = np.linalg.norm(np.diff(nominal[:, 1:], axis=0), axis=1)
    # Tiny steps (numerical residue of a static segment) do not count as motion.
    steps[steps < 1e-6 * max(steps.max(), 1e-300)] = 0.0
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    arc /= arc[-1] if arc[-1] > 0 else 1.0
    return np.interp(progress, nominal[:, 0], arc)


def alignment_error(
    progress_ref: np.ndarray,
    progress_other: np.ndarray,
    estimate: np.ndarray,
    nominal: np.ndarray | None = None,
    circular: bool = True,
) -> np.ndarray:
    """Distance of an estimated alignment to the true one, as a fraction of a cycle.

    Parameters
    ----------
    progress_ref : array, shape (n_ref,)
        True progress of the reference demo at its samples, evenly spaced in time.
    progress_other : array, shape (n,)
        True progress of the other demo at the samples being scored.
    estimate : array, shape (n,)
        Estimated progress of those samples on the reference's normalised clock.
    nominal : array, shape (m, 4), optional
        With the nominal path, alignment is scored on the path (see :func:`path_key`);
        without it, on the progress along the nominal timeline.
    circular : bool
        Rhythmic task: an error of ``e`` and ``1 - e`` are the same.

    Returns
    -------
    err : array, shape (n,)
    """
    if nominal is not None:
        progress_ref = path_key(progress_ref, nominal)
        progress_other = path_key(progress_other, nominal)
    lo, hi = true_phase_interval(progress_ref, progress_other)
    u = np.asarray(estimate, dtype=float)
    if circular:
        u = np.mod(u, 1.0)
        # The cycle's end is its start: score against the interval or its shifted copies.
        e = np.minimum.reduce([np.maximum(lo + k - u, 0) + np.maximum(u - hi - k, 0) for k in (-1, 0, 1)])
        return e
    return np.maximum(lo - u, 0) + np.maximum(u - hi, 0)


__all__ = ["alignment_error", "path_key", "true_phase_interval"]
