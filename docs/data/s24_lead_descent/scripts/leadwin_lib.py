"""Prototype: the lead's still stretch ends where the mean path moves by more than the band
*within a window* of W progress (env LEAD_WINDOW, a fraction of a cycle), not from its value
at the estimate: a slow drift of the mean path over a travel (demos carrying at changing
heights) is still; a descent is not."""
import os
import numpy as np
from teleprim.sharing import clock as C
from teleprim.numerics.constants import TWO_PI

W = float(os.environ.get("LEAD_WINDOW", "0"))

def first_departure_window(path, i, n, band, circular, w):
    D = path.shape[0]
    G = path.shape[1] - 1
    for k in range(n):
        j = (i + k) % G if circular else i + k
        back = max(0, k - w)
        jb = (i + back) % G if circular else i + back
        for d in range(D):
            if abs(path[d, j] - path[d, jb]) > band[d]:
                return k
    return n

def _still_until(self, s):
    ph = self.model.phase
    u0 = float(ph.to_progress(np.array([s]))[0])
    mean_u, M = self._mean_path()
    G = mean_u.size - 1
    i = int(round(u0 * G))
    band = self._lead_band
    n = G // 2 if ph.circular else G + 1 - i
    w = int(round(W * G)) if W > 0 else n
    k = first_departure_window(M, i, n, band, bool(ph.circular), w)
    du = max(k - 1, 0) / G
    if ph.circular:
        return float(s + TWO_PI * du)
    return float(ph.from_progress(np.array([min(u0 + du, 1.0)]))[0])

if W > 0:
    C.ClockEstimator._still_until = _still_until

if os.environ.get("LEAD_TO_CAP"):
    def _far(self, s):
        return float(s + np.pi)
    C.ClockEstimator._still_until = _far

DESCENT = os.environ.get("LEAD_DESCENT")
if DESCENT is not None:
    RISE = float(DESCENT)  # the path may rise at most this fraction of the lead band on the way (0: not at all beyond the band)
    from teleprim.numerics.compiled import first_departure
    def _still_until_descent(self, s):
        ph = self.model.phase
        u0 = float(ph.to_progress(np.array([s]))[0])
        mean_u, M = self._mean_path()
        G = mean_u.size - 1
        i = int(round(u0 * G))
        band = self._lead_band
        n = G // 2 if ph.circular else G + 1 - i
        k = int(first_departure(M, i, n, band, bool(ph.circular)))
        du = max(k - 1, 0) / G
        f = self.filter
        gate = None if f is None else f.gate
        if gate is not None and k < n:
            j = (i + k) % G if ph.circular else i + k
            D = M.shape[0]
            ext = du
            for d in range(D):
                if M[d, j] - M[d, i] < -band[d]:  # this axis departs downwards
                    u1 = u0 + du
                    nxt = next(gate._ahead(d, u1, u1 + 0.5, closed=True), None)
                    if nxt is None:
                        continue
                    p = nxt[0]
                    # the path from the departure to that bottom: no rise of more than the band (a descent)
                    kk = np.arange(j, j + int(round((p - u1) * G)) + 1)
                    seg = M[d, kk % G] if ph.circular else M[d, np.minimum(kk, G)]
                    rise = np.max(seg - np.minimum.accumulate(seg))
                    if rise <= RISE * band[d]:
                        ext = max(ext, p - u0)
            du = ext
        if ph.circular:
            return float(s + TWO_PI * du)
        return float(ph.from_progress(np.array([min(u0 + du, 1.0)]))[0])
    C.ClockEstimator._still_until = _still_until_descent
