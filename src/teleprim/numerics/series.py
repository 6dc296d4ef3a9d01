"""Small helpers for multichannel time series."""

from __future__ import annotations

import math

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


def savgol_filter(X: np.ndarray, window: int, polyorder: int, deriv: int = 0,
                  delta: float = 1.0, axis: int = 0, mode: str = "interp") -> np.ndarray:
    """Savitzky–Golay smoothing or derivative along axis 0, as ``scipy.signal.savgol_filter``.

    The same filter as scipy's with ``axis=0, mode="interp"``, the only ones accepted, with the
    same call (the tests compare the two): each output is the ``deriv``-th derivative, at the
    window's centre, of the least-squares polynomial of degree ``polyorder`` through the
    ``window`` samples around it; the first and last ``window // 2`` outputs come from the
    polynomial fitted to the first and last window. Written out because importing
    ``scipy.signal`` (it imports ``scipy.stats``, ``scipy.interpolate`` and
    ``scipy.optimize`` and parses their docstrings) cost 0.84 s of CPU on top of everything
    else ``teleprim learn`` loads, a quarter of the command (``bench/learn.py``); the arithmetic
    is a few matrix products.

    Parameters
    ----------
    X : array, shape (n,) or (n, d)
    window : int
        Odd, ``polyorder < window <= n``.
    polyorder, deriv : int
    delta : float
        Sample spacing (derivatives are per unit of it).
    axis : 0
    mode : "interp"

    Returns
    -------
    array, the shape of ``X``
    """
    if axis != 0 or mode != "interp":
        raise ValueError(f"only axis=0 and mode='interp' are implemented, not axis={axis}, mode={mode!r}")
    X = np.asarray(X, dtype=float)
    Y2 = X[:, None] if X.ndim == 1 else X
    n = Y2.shape[0]
    if window % 2 != 1 or not polyorder < window <= n:
        raise ValueError(f"need an odd window in ({polyorder}, {n}], got {window}")
    half = window // 2
    pos = np.arange(-half, half + 1, dtype=float)
    powers = np.arange(polyorder + 1)
    # Polynomial coefficients of the least-squares fit are pinv(V) @ window values.
    pinv = np.linalg.pinv(pos[:, None] ** powers[None, :])  # (p + 1, window)
    # d^deriv/dx^deriv of x^k is k!/(k - deriv)! x^(k - deriv).
    live = powers >= deriv
    fall = np.array([math.perm(int(k), deriv) for k in powers[live]], dtype=float)
    scale = delta ** -deriv

    def evaluate(coef: np.ndarray, x: np.ndarray) -> np.ndarray:
        basis = x[:, None] ** (powers[live] - deriv)[None, :] * fall[None, :]
        return scale * basis @ coef[live]

    out = np.empty_like(Y2)
    if deriv > polyorder:
        out[:] = 0.0
    else:
        centre = evaluate(pinv, np.zeros(1))[0]  # (window,) filter taps
        windows = np.lib.stride_tricks.sliding_window_view(Y2, window, axis=0)  # (n-w+1, d, w)
        out[half:n - half] = windows @ centre
        out[:half] = evaluate(pinv @ Y2[:window], pos[:half])
        out[n - half:] = evaluate(pinv @ Y2[n - window:], pos[half + 1:])
    return out[:, 0] if X.ndim == 1 else out
