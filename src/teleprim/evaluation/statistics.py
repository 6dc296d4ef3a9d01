"""Descriptive statistics and paired tests over independent units (the study's Figs. 10-11).

Pure functions of small arrays, with results as JSON-ready dicts: a quantity that is not
defined for the data (a standard deviation of one value, a t statistic of differences with
no spread) is ``None`` with a ``status`` that says why, never NaN or infinity.

- :func:`describe`: n, mean, standard deviation (ddof 1), standard error and the t-based
  confidence interval ``mean ± t_{(1+level)/2, n-1} sd / sqrt(n)``;
- :func:`paired_test`: the paired t-test (:func:`scipy.stats.ttest_rel`) and the Wilcoxon
  signed-rank test (:func:`scipy.stats.wilcoxon`) of two measures taken on the same units,
  with the confidence interval of the mean difference.

The paired t-test is the one reported (``"reported": "t"``): with the handful of units a
study affords (5 data sets, say) the exact two-sided Wilcoxon p-value cannot fall below
``2 / 2^n`` (0.0625 at n = 5), so it can never reject at 5 %; the t-test's confidence
interval of the mean difference is the same computation as its p-value. The Wilcoxon test
is given beside it as the check that does not assume normal differences (counts of
collisions are skewed).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats as sps

from teleprim.errors import TeleprimError

#: Confidence level of every interval.
CI_LEVEL = 0.95
#: Relative spread below which differences count as constant (t undefined).
_FLAT = 1e-12


def _finite(values: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(values, dtype=float).reshape(-1)
    if not np.isfinite(a).all():
        raise TeleprimError(f"{what}: values must be finite, got {a.tolist()}")
    return a


def t_interval(mean: float, sd: float, n: int, level: float = CI_LEVEL) -> tuple[float, float]:
    """The t-based confidence interval of a mean from ``n`` >= 2 values.

    Parameters
    ----------
    mean, sd : float
        Sample mean and standard deviation (ddof 1).
    n : int
        Number of values, at least 2.
    level : float
        Confidence level in (0, 1).

    Returns
    -------
    (low, high) : tuple of float
    """
    if n < 2:
        raise TeleprimError(f"a confidence interval needs at least 2 values, got {n}")
    half = float(sps.t.ppf(0.5 + level / 2, n - 1)) * sd / np.sqrt(n)
    return float(mean - half), float(mean + half)


def describe(values: Sequence[float] | np.ndarray, level: float = CI_LEVEL) -> dict[str, Any]:
    """Mean, standard deviation and t-based confidence interval of independent values.

    Parameters
    ----------
    values : array_like, shape (n,)
        One value per independent unit, finite.
    level : float
        Confidence level.

    Returns
    -------
    dict
        ``n, mean, sd, sem, ci_low, ci_high, level, status``. With n = 1, ``sd``, ``sem``
        and the interval are ``None`` and ``status`` is ``"n too small"``; otherwise
        ``status`` is ``"ok"``. An empty input raises :class:`TeleprimError`.
    """
    a = _finite(values, "describe")
    n = int(a.size)
    if n == 0:
        raise TeleprimError("describe: no values")
    out: dict[str, Any] = {"n": n, "mean": float(a.mean()), "sd": None, "sem": None, "ci_low": None,
                           "ci_high": None, "level": level, "status": "n too small"}
    if n >= 2:
        sd = float(a.std(ddof=1))
        lo, hi = t_interval(out["mean"], sd, n, level)
        out.update(sd=sd, sem=sd / float(np.sqrt(n)), ci_low=lo, ci_high=hi, status="ok")
    return out


def _wilcoxon(d: np.ndarray) -> dict[str, Any]:
    """Two-sided Wilcoxon signed-rank test of differences ``d``; zero differences are dropped
    (Wilcoxon's own rule), exact p without ties, the normal approximation with tie
    correction otherwise."""
    scale = max(float(np.abs(d).max()), 1.0) if d.size else 1.0
    nz = d[np.abs(d) > _FLAT * scale]
    out: dict[str, Any] = {"statistic": None, "p": None, "n_nonzero": int(nz.size), "n_zero": int(d.size - nz.size),
                           "method": None, "status": "ok"}
    if nz.size == 0:
        out["status"] = "all differences zero" if d.size else "n too small"
        return out
    absd = np.abs(nz)
    ties = np.unique(absd).size < absd.size
    method = "approx" if ties or nz.size > 50 else "exact"
    if method == "approx" and nz.size < 10:
        out["status"] = "ties: normal approximation with few non-zero differences"
    res = sps.wilcoxon(nz, zero_method="wilcox", alternative="two-sided", method=method)
    out.update(statistic=float(res.statistic), p=float(min(1.0, res.pvalue)), method=method)
    return out


def paired_test(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray,
                level: float = CI_LEVEL) -> dict[str, Any]:
    """Paired comparison of two measures taken on the same units (``a[i]`` with ``b[i]``).

    Parameters
    ----------
    a, b : array_like, shape (n,)
        Per-unit values of the two conditions, in the same unit order, finite.
    level : float
        Confidence level of the interval of the mean difference.

    Returns
    -------
    dict
        ``n``; ``difference``: :func:`describe` of ``a - b``; ``t``: ``statistic, df, p,
        status`` of the paired t-test; ``wilcoxon``: ``statistic, p, n_nonzero, n_zero,
        method, status``; ``reported``: ``"t"``. Undefined values are ``None`` with the
        reason in ``status``: ``"n too small"`` (n < 2), ``"all differences zero"``,
        ``"constant differences"`` (no spread: t is infinite).
    """
    x, y = _finite(a, "paired_test"), _finite(b, "paired_test")
    if x.shape != y.shape:
        raise TeleprimError(f"paired_test: {x.size} and {y.size} values do not pair")
    if x.size == 0:
        raise TeleprimError("paired_test: no values")
    d = x - y
    n = int(d.size)
    diff = describe(d, level)
    t: dict[str, Any] = {"statistic": None, "df": n - 1, "p": None, "status": "ok"}
    scale = max(float(np.abs(x).max()), float(np.abs(y).max()), 1.0)
    if n < 2:
        t["status"] = "n too small"
    elif not np.any(np.abs(d) > _FLAT * scale):
        t["status"] = "all differences zero"
    elif diff["sd"] <= _FLAT * scale:
        t["status"] = "constant differences"
    else:
        res = sps.ttest_rel(x, y)
        t.update(statistic=float(res.statistic), p=float(res.pvalue))
    wil = _wilcoxon(d) if n >= 2 else {"statistic": None, "p": None, "n_nonzero": int(np.count_nonzero(d)),
                                        "n_zero": int(n - np.count_nonzero(d)), "method": None,
                                        "status": "n too small"}
    return {"n": n, "difference": diff, "t": t, "wilcoxon": wil, "reported": "t"}


__all__ = ["CI_LEVEL", "describe", "paired_test", "t_interval"]
