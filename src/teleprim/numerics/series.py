"""Small helpers for multichannel time series."""

from __future__ import annotations

import numpy as np


def interp_columns(t_new: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Linear interpolation of every column of ``X`` (shape (n, d)) from ``t`` to ``t_new``.

    Returns
    -------
    array, shape (len(t_new), d)
    """
    X = np.asarray(X, dtype=float)
    return np.column_stack([np.interp(t_new, t, X[:, j]) for j in range(X.shape[1])])


def at_progress(u: np.ndarray, progress: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Rows of ``X`` where a non-decreasing ``progress`` first reaches each value of ``u``.

    Linear interpolation of every column over the progress. Where the progress stands still
    (a hesitation) only the first sample of that stretch counts, so the stretch adds nothing.

    Parameters
    ----------
    u : array, shape (m,)
    progress : array, shape (n,)
        Non-decreasing.
    X : array, shape (n, d)

    Returns
    -------
    array, shape (m, d)
    """
    progress = np.asarray(progress, dtype=float)
    keep = np.concatenate([[True], np.diff(progress) > 0])
    return interp_columns(u, progress[keep], np.asarray(X, dtype=float)[keep])
