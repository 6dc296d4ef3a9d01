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
