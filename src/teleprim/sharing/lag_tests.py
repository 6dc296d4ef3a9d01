"""The human-synchronized clock's wait: when does the operator lag the primitive?

The human-synchronized agent runs on its own clock (Sec. 3.1); ours also halts it while the
operator lags, so that the agent does not carry the peg on to the next hole while the
operator still holds it in this one. A lag test answers "does an operator axis lag?" once a
cycle. Two are registered (:data:`LAG_TESTS`, chosen by ``HumanSynchronized(lag_test=...)``):

``"progress"`` (default)
    The band (the demonstrated mean on the axis) is cut at its prominent extremes into
    segments it moves along one way (down into a hole, up out of it). The operator lags when
    the band has come more than ``threshold`` (a fraction, default 0.4) further along the
    current segment than the operator; not when the operator has already been at the
    extreme the band is heading to (done ahead), which the test remembers by counting the
    operator's visits to each kind of extreme against the clock's passages.
    :func:`teleprim.numerics.compiled.progress_lags`; tables by :func:`band_segments`.
``"band"`` (stops 11-22)
    The operator lags when it is more than ``threshold`` sd (default 3) plus half the
    axis's spread from the band at the current phase, on the side the band moves away from.
    :func:`teleprim.numerics.compiled.operator_lags`.

Why the band test was replaced: its margin is the demos' spread at the phase. Where demos
disagree in timing the band's sd at a withdrawal is large (study data set 72: 3 sd + slack
= 39 mm at the lift out of hole 3), so an operator still in the hole was not lagging and the
agent's plane axes left with the peg in it; and an operator who did a hole ahead of the
agent, back at carrying height above a band that descends, looked behind: both waited until
one gave up (docs/study.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import find_peaks

from teleprim.errors import ArgumentError
from teleprim.numerics.compiled import (
    LAG_ARMED_HIGH,
    LAG_ARMED_LOW,
    LAG_BAND,
    LAG_PASSED_HIGH,
    LAG_PASSED_LOW,
    LAG_PROGRESS,
    LAG_SEGMENT,
    LAG_VISITS_HIGH,
    LAG_VISITS_LOW,
    SegmentTables,
    plain,
    segment_at,
)

#: Grid points over the cycle at which :func:`band_segments` evaluates the band (10 ms of a
#: 10 s cycle).
GRID = 1000
#: An extreme must stand out by this fraction of the band's range on the axis (the carry's
#: wiggles of a few mm are not segments; a 50 mm descent is).
PROMINENCE = 0.3
#: The zones of an axis's extremes: within this fraction of the typical minimum-to-maximum
#: distance of them (on the insertion axis of the study's rig, 11 mm: below the surface, so
#: a blocked attempt is not a visit to the hole's bottom).
ZONE = 0.2


@dataclass(frozen=True)
class LagTest:
    """One registered lag test: the compiled loop's branch (``code``), its threshold's
    default and meaning, and the check of a given threshold."""

    name: str
    code: int
    default: float
    unit: str
    upper: float

    def check(self, threshold: float) -> float:
        """``threshold`` as a float, or an :class:`~teleprim.errors.ArgumentError`."""
        try:
            t = float(threshold)
        except (TypeError, ValueError):
            t = math.nan
        if not (math.isfinite(t) and 0 < t < self.upper):
            raise ArgumentError(f"wait_for_operator for lag_test={self.name!r} is {self.unit} in "
                                f"(0, {self.upper:g}), got {threshold!r}")
        return t


LAG_TESTS: dict[str, LagTest] = {
    "progress": LagTest("progress", LAG_PROGRESS, 0.4, "a fraction of a segment", 1.0),
    "band": LagTest("band", LAG_BAND, 3.0, "a number of standard deviations", float("inf")),
}


#: A compiled loop's stand-in for the progress test's tables where another test runs (typed
#: as the real ones; never read).
NO_SEGMENTS = plain(SegmentTables(np.full((1, 2), np.inf), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1, np.int64),
                                  np.zeros((1, 1)), np.zeros((1, 3)), True))


def find_lag_test(name: str) -> LagTest:
    """The registered lag test ``name`` (:data:`LAG_TESTS`)."""
    try:
        return LAG_TESTS[name]
    except (KeyError, TypeError):
        raise ArgumentError(f"lag_test must be one of {sorted(LAG_TESTS)}, got {name!r}") from None


def _alternating(idx: np.ndarray, high: np.ndarray, m: np.ndarray, circular: bool) -> tuple[list, list]:
    """Extremes ``idx`` (ascending) of kinds ``high`` with each run of one kind merged into its
    most extreme member, so that maxima and minima alternate (round the cycle too)."""
    out_i: list[int] = []
    out_h: list[bool] = []
    for i, h in zip(idx.tolist(), high.tolist()):
        if out_h and out_h[-1] == h:
            if (m[i] > m[out_i[-1]]) == h:
                out_i[-1] = i
            continue
        out_i.append(i)
        out_h.append(h)
    if circular and len(out_h) > 1 and out_h[0] == out_h[-1]:
        drop = 0 if (m[out_i[-1]] > m[out_i[0]]) == out_h[0] else -1
        out_i.pop(drop)
        out_h.pop(drop)
    return out_i, out_h


def band_segments(band: np.ndarray, follow: np.ndarray, circular: bool, prominence: float = PROMINENCE,
                  zone: float = ZONE) -> SegmentTables:
    """:func:`~teleprim.numerics.compiled.progress_lags`' tables from the band's mean.

    Parameters
    ----------
    band : array, shape (D, G)
        The demonstrated mean of each axis in the slave's frame at progress ``g / G``
        (circular) or ``g / (G - 1)``.
    follow : array of bool, shape (D,)
        The operator's axes (the others get no extremes).
    circular : bool
    prominence, zone : float
        :data:`PROMINENCE`, :data:`ZONE`.

    Returns
    -------
    SegmentTables
    """
    band = np.ascontiguousarray(band, dtype=float)
    D, G = band.shape
    found: list[tuple[list, list]] = []
    for d in range(D):
        m = band[d]
        span = float(m.max() - m.min())
        if not follow[d] or not span > 0:
            found.append(([], []))
            continue
        # Three copies of a cycle find the extremes near its ends as well as inside.
        t = np.concatenate([m, m, m]) if circular else m
        pk, _ = find_peaks(t, prominence=prominence * span)
        tr, _ = find_peaks(-t, prominence=prominence * span)
        idx = np.concatenate([pk, tr])
        high = np.concatenate([np.ones(pk.size, bool), np.zeros(tr.size, bool)])
        if circular:
            keep = (idx >= G) & (idx < 2 * G)
            idx, high = idx[keep] - G, high[keep]
        order = np.argsort(idx, kind="stable")
        out_i, out_h = _alternating(idx[order], high[order], m, circular)
        if not circular:
            # The movement's ends bound its first and last segments (a monotone movement's one).
            if not out_i:
                out_i, out_h = [0], [bool(m[0] > m[-1])]
            if out_i[0] != 0:
                out_i.insert(0, 0)
                out_h.insert(0, not out_h[0])
            if out_i[-1] != G - 1:
                out_i.append(G - 1)
                out_h.append(not out_h[-1])
        found.append((out_i, out_h) if len(out_i) >= 2 else ([], []))
    E = max(2, max(len(i) for i, _ in found))
    at = np.full((D, E), np.inf)
    value = np.zeros((D, E))
    high_t = np.zeros((D, E))
    count = np.zeros(D, dtype=np.int64)
    zones = np.zeros((D, 3))
    scale = G if circular else G - 1
    for d, (out_i, out_h) in enumerate(found):
        n = len(out_i)
        if n < 2:
            continue
        i, h = np.array(out_i), np.array(out_h)
        at[d, :n], value[d, :n], high_t[d, :n], count[d] = i / scale, band[d, i], h, n
        lo, hi = float(np.median(band[d, i[~h]])), float(np.median(band[d, i[h]]))
        if not hi > lo:
            count[d] = 0
            continue
        reach = zone * (hi - lo)
        zones[d] = (lo + reach, hi - reach, 0.5 * (lo + hi))
    return SegmentTables(at, value, high_t, count, band, zones, bool(circular))


def start_memory(segments: tuple, u: float, position: np.ndarray) -> np.ndarray:
    """:func:`~teleprim.numerics.compiled.progress_lags`' memory for a clock starting at
    progress ``u`` with the operator at ``position``: the clock has passed the extreme its
    segment starts at and the operator is taken to have been there; a visit to either kind
    counts once the operator is past the midpoint away from it.

    Returns
    -------
    memory : array, shape (D, 7)
    """
    at, _, high, n_extremes, band, zones, circular = segments  # a SegmentTables or its plain tuple
    D = band.shape[0]
    memory = np.zeros((D, 7))
    for d in range(D):
        n = int(n_extremes[d])
        if n < 2:
            continue
        j = segment_at(at[d], n, float(u), circular)
        memory[d, LAG_SEGMENT] = j
        first = (LAG_PASSED_HIGH, LAG_VISITS_HIGH) if high[d, j] else (LAG_PASSED_LOW, LAG_VISITS_LOW)
        memory[d, list(first)] = 1.0
        mid = zones[d, 2]
        memory[d, LAG_ARMED_HIGH] = 1.0 if position[d] < mid else 0.0
        memory[d, LAG_ARMED_LOW] = 1.0 if position[d] > mid else 0.0
    return memory
