"""A grid (HMM) filter over the operator's progress and pace: the agent's clock (issue 11).

Table 1 re-estimates the clock as the best phase in a window ahead of the current one, from
the operator's *position* alone, and predicts its rate from the average of past moves. On
held-out operators (``bench/sharing_quality.py --settings tune``) that loses the operator in
three ways: a move of the window counts the clock's own lead again as pace; where the
operator's axes are flat (y during an x travel) the window's best phase is anywhere; and a
carrying height the demos never had pulls the phase to where the demos were that high.

This filter keeps a belief over the joint state ``(u, r)``: the operator's *progress* ``u``
through the learned cycle (the fraction of the learned duration, :mod:`teleprim.dmp.phase`)
and its *pace* ``r``, relative to the learned pace (``du/dt = r / duration``), with a level
``r = 0`` for a hesitation. Every ``period`` seconds:

- **predict**: each pace level moves its progress by ``r period / duration`` (a fractional
  shift on the grid), plus diffusion; the pace drifts to neighbouring levels, and enters or
  leaves a hesitation, with small probabilities (the learned pace is the prior on ``r``);
- **update**: the model's density of the operator's axes at each progress, from the GMR of
  the positions given the phase (the demonstrated band, ``mean_d(u)``, ``var_d(u)``):
  the position is Student-t around the band (a held-out operator carries higher than the
  demos: heavy tails, not a pull), and the operator's velocity is Student-t around
  ``mean_d'(u) r / duration`` -- so lowering and lifting at the same height are told apart,
  and the pace is measured directly. The log-evidence is tempered by ``evidence_weight``
  (observations 20 ms apart are not independent).

The clock the agent runs is smooth and never runs backwards: between updates it advances at
the posterior pace plus a correction ``gain * (estimate - clock)``, the estimate being the
posterior mean of the progress near its mode. It does not pass the bottom of a hole before
the operator has risen from it (:class:`TurnGate`, ``turn_band``).

The numeric core is the kernel :func:`teleprim.numerics.compiled.phase_filter_step`;
:func:`filter_step` (numpy) is the reference it is tested against. :class:`PhaseFilter` is a
thin class around the kernel with its state explicit (:class:`FilterState`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from teleprim.errors import ArgumentError
from teleprim.numerics.compiled import (
    FilterTables,
    box_sums,
    filter_evidence,
    filter_finish,
    filter_mix,
    filter_shift,
    filter_terms,
    filter_weigh,
    filter_work,
    next_bottom,
    plain,
    row_sums,
)
from teleprim.numerics.compiled import filter_read_out as compiled_read_out
from teleprim.numerics.compiled_filter import (
    F_BEHIND,
    F_CAP,
    F_ELAPSED,
    F_ESTIMATE,
    F_PACE,
    F_RATE,
    F_TIME,
    apply_read_out,
    filter_update,
    floor_belief,
    gate_advance,
    gate_cap,
    gate_observe,
    measure_velocity,
    new_zigzag,
)
from teleprim.numerics.constants import TWO_PI


def _shift(col: np.ndarray, bins: float, circular: bool) -> np.ndarray:
    """``col`` moved ``bins`` (>= 0, fractional) along the grid; linear interpolation.

    Discrete movements end at the last bin: mass shifted past it stays there.
    """
    k = int(np.floor(bins))
    f = bins - k
    G = col.size
    if circular:
        return (1.0 - f) * np.roll(col, k) + f * np.roll(col, k + 1)
    out = np.zeros(G)
    for kk, w in ((k, 1.0 - f), (k + 1, f)):
        if w == 0.0:
            continue
        if kk >= G:
            out[-1] += w * col.sum()
            continue
        out[kk:] += w * col[:G - kk]
        out[-1] += w * col[G - kk:].sum()
    return out


def filter_predict(belief: np.ndarray, shifts: np.ndarray, diffusion: float, switch: float,
                   pause_in: float, pause_out: float, resume: np.ndarray, circular: bool) -> np.ndarray:
    """One prediction step of the belief over (progress, pace).

    Parameters
    ----------
    belief : array, shape (G, R)
        Probabilities (sum 1); pace level 0 is the hesitation (``shifts[0] == 0``).
    shifts : array, shape (R,)
        Progress moved per step at each pace level, in bins (>= 0).
    diffusion : float
        Fraction of each bin's mass that moves to each neighbouring bin.
    switch : float
        Probability of moving to each neighbouring moving pace level.
    pause_in, pause_out : float
        Probability of entering a hesitation from a moving level, and of leaving it.
    resume : array, shape (R,)
        Distribution over the moving levels a hesitation resumes at (``resume[0] == 0``).
    circular : bool
        Rhythmic: the progress grid wraps around.

    Returns
    -------
    array, shape (G, R)
    """
    R = belief.shape[1]
    moved = np.empty_like(belief)
    for j in range(R):
        moved[:, j] = _shift(belief[:, j], float(shifts[j]), circular)
    if diffusion > 0:
        if circular:
            up, down = np.roll(moved, 1, axis=0), np.roll(moved, -1, axis=0)
        else:  # reflecting ends
            up = np.vstack([moved[:1], moved[:-1]])
            down = np.vstack([moved[1:], moved[-1:]])
        moved = (1.0 - 2.0 * diffusion) * moved + diffusion * (up + down)
    out = np.zeros_like(moved)
    run = moved[:, 1:]
    n = R - 1
    # Moving levels: drift to a neighbour (reflecting at the slowest and fastest level).
    kept = (1.0 - pause_in) * run
    drift = np.zeros_like(run)
    drift += (1.0 - 2.0 * switch) * kept
    if n > 1:
        drift[:, 1:] += switch * kept[:, :-1]
        drift[:, :-1] += switch * kept[:, 1:]
        drift[:, 0] += switch * kept[:, 0]
        drift[:, -1] += switch * kept[:, -1]
    else:
        drift += 2.0 * switch * kept
    out[:, 1:] = drift + pause_out * moved[:, :1] * resume[None, 1:]
    out[:, 0] = (1.0 - pause_out) * moved[:, 0] + pause_in * run.sum(axis=1)
    return out


def filter_log_evidence(x_op: np.ndarray, v_op: np.ndarray | None, mean: np.ndarray, var: np.ndarray,
                        slope: np.ndarray, paces: np.ndarray, duration: float, pos_noise2: np.ndarray,
                        vel_floor2: np.ndarray, vel_rel2: float, nu: float, measured: float = 0.0,
                        band_vel2: np.ndarray | None = None, band_deviation: float = 0.0,
                        velocity_lag: float = 0.0, circular: bool = True) -> np.ndarray:
    """Log-evidence of the operator's axes at every (progress, pace) cell.

    Parameters
    ----------
    x_op : array, shape (D,)
        The operator's position on its axes (model units).
    v_op : array, shape (D,), or None
        Its velocity (model units/s); None: position only.
    mean, var : array, shape (D, G)
        The demonstrated band: GMR mean and variance of each axis at each progress bin.
    slope : array, shape (D, G)
        ``d mean / du`` (units per cycle).
    paces : array, shape (R,)
        Pace levels relative to the learned pace.
    duration : float
        The learned duration (s).
    pos_noise2, vel_floor2 : array, shape (D,)
        Added variance of the position, floor of the velocity's variance.
    vel_rel2 : float
        Squared relative error of the predicted speed (the demos' segments differ in speed).
    nu : float
        Degrees of freedom of the Student-t terms.
    measured : float
        Weight of the *measured* speed in the relative error: the velocity's variance is
        ``vel_floor2 + vel_rel2 (pred**2 + measured v_op**2)`` (0: the predicted speed alone).
    band_vel2 : array, shape (D, G), or None
        Variance of the velocity implied by the demonstrated band at the learned pace; times
        ``pace**2``, it adds to the velocity's variance (None or empty: nothing).
    band_deviation : float
        > 0: the band term is scaled by the operator's own deviation from the mean path,
        ``min(1, dx**2 / (band_deviation**2 (var + pos_noise2)))`` per axis and bin (0: the
        whole band term everywhere).
    velocity_lag : float
        Seconds the measured velocity lags the position (> 0: at pace ``r`` the predicted
        velocity of bin ``g`` is the slope at progress ``velocity_lag r / duration`` before it,
        linearly interpolated; 0: the slope at ``g``).
    circular : bool
        Rhythmic grid (the lag wraps; otherwise it stops at the first bin).

    Returns
    -------
    array, shape (G, R)
    """
    c = -0.5 * (nu + 1.0)
    vp = var + pos_noise2[:, None]
    dx = x_op[:, None] - mean
    pos = (c * np.log1p(dx * dx / (nu * vp)) - 0.5 * np.log(vp)).sum(axis=0)  # (G,)
    if v_op is None:
        return np.broadcast_to(pos[:, None], (mean.shape[1], paces.size)).copy()
    if velocity_lag > 0:
        G = slope.shape[1]
        du = 1.0 / G if circular else 1.0 / (G - 1)
        p = np.arange(G)[:, None] - (paces * velocity_lag / duration)[None, :] / du  # (G, R) fractional bins
        if not circular:
            p = np.maximum(p, 0.0)
        k = np.floor(p)
        f = p - k
        k0 = k.astype(int) % G if circular else k.astype(int)
        k1 = (k0 + 1) % G if circular else np.minimum(k0 + 1, G - 1)
        lagged = (1.0 - f)[None] * slope[:, k0] + f[None] * slope[:, k1]  # (D, G, R)
        pred = lagged * (paces[None, None, :] / duration)
    else:
        pred = slope[:, :, None] * (paces[None, None, :] / duration)  # (D, G, R)
    vv = vel_floor2[:, None, None] + vel_rel2 * pred * pred
    if band_vel2 is not None and band_vel2.size:
        band = band_vel2 if band_deviation == 0 else band_vel2 * np.minimum(1.0, dx * dx / (band_deviation ** 2 * vp))
        vv = vv + band[:, :, None] * (paces * paces)[None, None, :]
    if measured > 0:
        along = (pred * v_op[:, None, None] >= 0) & (paces > 0)[None, None, :]
        vv = vv + vel_rel2 * measured * (v_op * v_op)[:, None, None] * along
    dv = v_op[:, None, None] - pred
    vel = (c * np.log1p(dv * dv / (nu * vv)) - 0.5 * np.log(vv)).sum(axis=0)
    return pos[:, None] + vel


def filter_step(belief: np.ndarray, log_evidence: np.ndarray | None, weight: float, **predict) -> np.ndarray:
    """Predict, then weigh by ``exp(weight * log_evidence)`` and normalise (numpy reference).

    A belief that the evidence would empty (every cell below float range) keeps the
    prediction: the filter never returns NaN.
    """
    b = filter_predict(belief, **predict)
    if log_evidence is None:
        return b / b.sum()
    e = weight * log_evidence
    post = b * np.exp(e - e.max())
    total = post.sum()
    if not (total > 0 and np.isfinite(total)):
        return b / b.sum()
    return post / total


def cluster_extent(box: np.ndarray, g: int, floor: float, reach: int, circular: bool) -> tuple[int, int]:
    """The steps ``(lo, hi)`` the read-out's cluster runs back and on from bin ``g``.

    Each at most ``reach``, while ``box`` (shape (G,)) stays above ``floor``; rhythmic grids
    wrap, others stop at their ends. The reference of the kernel
    :func:`teleprim.numerics.compiled.cluster_extent` (:meth:`PhaseFilter.update`'s read-out calls
    the kernel: this loop in Python was most of the read-out's cost).
    """
    G = box.size
    lo = hi = 0
    while hi < reach and box[(g + hi + 1) % G if circular else min(g + hi + 1, G - 1)] > floor \
            and (circular or g + hi + 1 < G):
        hi += 1
    while lo < reach and box[(g - lo - 1) % G if circular else max(g - lo - 1, 0)] > floor \
            and (circular or g - lo - 1 >= 0):
        lo += 1
    return lo, hi


def marginal_and_box(belief: np.ndarray, circular: bool, compiled: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The belief's progress marginal and its box-smoothed version (``±G/40`` bins), shapes (G,).

    Parameters
    ----------
    belief : array, shape (G, R)
        ``G >= 16`` (the filter's least).
    circular : bool
        Rhythmic: the box wraps around the grid.
    compiled : bool
        By the kernels :func:`teleprim.numerics.compiled.row_sums` (``belief.sum(axis=1)``'s
        bits) and :func:`~teleprim.numerics.compiled.box_sums` (``np.convolve``'s sums to
        rounding), ~10x faster (the filter's read-outs use them), not numpy (the reference).
    """
    G = belief.shape[0]
    w = max(G // 40, 1)
    if compiled:
        pu = np.empty(G)
        row_sums(np.ascontiguousarray(belief), pu)
        box = np.empty(G)
        box_sums(pu, w, bool(circular), box)
        return pu, box
    pu = belief.sum(axis=1)
    if circular:
        box = np.convolve(np.concatenate([pu[-w:], pu, pu[:w]]), np.ones(2 * w + 1), mode="valid")
    else:
        box = np.convolve(pu, np.ones(2 * w + 1), mode="same")
    return pu, box


def filter_read_out(belief: np.ndarray, paces: np.ndarray, lead: float, circular: bool) -> tuple[int, int, float]:
    """The filter's estimate and pace from its belief (numpy reference of the kernel
    :func:`teleprim.numerics.compiled.filter_read_out`; see :meth:`PhaseFilter.update`).

    Parameters
    ----------
    belief : array, shape (G, R)
    paces : array, shape (R,)
    lead : float
    circular : bool

    Returns
    -------
    g : int
        The mode of the box-smoothed marginal.
    offset : int
        The ``lead`` quantile of the cluster around it, in bins from ``g``.
    pace : float
        The cluster's mean pace (NaN: the cluster holds no mass).
    """
    pu, box = marginal_and_box(belief, circular)
    G = pu.size
    g = int(np.argmax(box))
    lo, hi = cluster_extent(box, g, 1e-3 * box[g], G // 4, circular)  # at most half a cycle
    offs = np.arange(-lo, hi + 1)
    idx = np.mod(g + offs, G) if circular else g + offs
    local = pu[idx]
    m = float(local.sum())
    if not m > 0:
        return g, 0, float("nan")
    cdf = np.cumsum(local) / m
    k = min(int(np.searchsorted(cdf, lead)), offs.size - 1)
    return g, int(offs[k]), float((belief[idx] * paces[None, :]).sum() / m)


class Zigzag:
    """The turns of a series on one axis that reverse it by more than ``band``, as its values
    come (:meth:`observe`): a run goes on while the series extends its extremum and ends where
    it comes back by ``band``; the first run is set by the first move of ``band`` either way.

    Attributes
    ----------
    turns : list of int
        Each confirmed turn's new direction (+1 up, -1 down), in order.
    at : list of (int, int)
        Each turn's extremum and the value where it was confirmed (the first that has come
        back ``band`` from it), as indices of :meth:`observe`'s calls.
    first : float
        The value the first turn's run began at (the lowest, or highest, value before it:
        where the operator started, not a low of its own); NaN before the first turn.
    """

    def __init__(self, band: float) -> None:
        self.band = float(band)
        self.turns: list[int] = []
        self.at: list[tuple[int, int]] = []
        self.first = np.nan
        self.n = 0
        self.dir, self.ext, self.iext = 0, 0.0, 0
        self.lo, self.hi, self.ilo, self.ihi = np.inf, -np.inf, 0, 0
        self.start = np.nan  # the value of the extremum the current run began at (NaN: none yet)

    def observe(self, v: float) -> None:
        i, b = self.n, self.band
        self.n += 1
        if self.dir == 0:
            if v < self.lo:
                self.lo, self.ilo = v, i
            if v > self.hi:
                self.hi, self.ihi = v, i
            if v - self.lo >= b:
                self.start = self.lo
                self._turn(self.ilo, i, 1, v)
            elif self.hi - v >= b:
                self.start = self.hi
                self._turn(self.ihi, i, -1, v)
        elif self.dir * (v - self.ext) > 0:
            self.ext, self.iext = v, i
        elif self.dir * (self.ext - v) >= b:
            self.start = self.ext
            self._turn(self.iext, i, -self.dir, v)

    def _turn(self, extremum: int, confirmed: int, sign: int, v: float) -> None:
        self.turns.append(sign)
        self.at.append((extremum, confirmed))
        if len(self.turns) == 1:
            self.first = float(self.start)
        self.dir, self.ext, self.iext = sign, v, confirmed


def path_turns(path: np.ndarray, band: float, circular: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The turns of a path (shape (G,)) on one axis that reverse it by more than ``band``
    (:class:`Zigzag` over its bins): the bin of each one's extremum, the bin where it is
    confirmed and its new direction (+1 up, -1 down), in order.

    Rhythmic (``circular``) paths are walked three times round and the turns confirmed in the
    middle round kept (bins modulo G), so the wrap is seen like any bin.
    """
    G = path.size
    z = Zigzag(band)
    for v in np.tile(path, 3 if circular else 1):
        z.observe(float(v))
    at = np.asarray(z.at, dtype=int).reshape(-1, 2)
    e, c, sg = at[:, 0], at[:, 1], np.asarray(z.turns, dtype=int)
    if circular:
        keep = (c >= G) & (c < 2 * G)
        e, c, sg = e[keep] % G, c[keep] - G, sg[keep]
    return e, c, sg


class TurnGate:
    """The clock may not pass a sharp bottom of the model's mean path on an operator axis
    before the operator has risen from its own low (``PhaseFilter(turn_band=)``;
    docs/held_out_clock.md section 5).

    A bottom is a minimum that the mean path rises from by more than ``band`` within
    :attr:`SHARP` of the cycle (:func:`path_turns`): on y the bottom of a hole, past which the
    withdrawal and the travel on the agent's axes follow, so that a clock early there moves the
    agent while the peg is still in the hole. The tops of the carries are not gated (after them
    come the still carry and the descent, where the agent's clock leads on purpose), nor the
    slow reversals of a travel on x or z. The operator's own turns are the same zigzag over its
    positions at the filter's updates (:class:`Zigzag`). Each bottom the clock passes takes the
    operator's next unused rise; a bottom with none left caps the clock at it, except that an
    operator rising now (velocity above ``rising``), its rise not yet the band, lets the clock
    on to where the path itself has risen the band, and no further until the operator has too.
    So an operator still lowering, or resting at the bottom, keeps the clock out of the
    withdrawal whatever the belief says (the read-out's catch-up carried it there, failure (b)),
    and one that lowered and lifted while the clock was behind has left its rise to take.

    Parameters
    ----------
    mean : array, shape (D, G)
        The mean path on the operator's axes over the filter's grid.
    band : array, shape (D,)
        The reversal a turn needs, per axis (the path's and the operator's).
    grid : array, shape (G,)
        Progress of each bin.
    circular : bool
    rising : array, shape (D,), optional
        The upward velocity at which the operator counts as rising (default: never).
    follow : bool
        After the clock has passed a gated bottom with the operator's rise (its rise the band),
        keep it, up the path's withdrawal to the next top, no further than where the mean path
        has risen from the bottom as far as the operator has risen from its own low, while that
        rise is the operator's latest turn and it is rising (velocity above ``rising``;
        docs/held_out_clock.md section 7). False: from
        the rise on, no cap (the gate of stop 15).
    reach : float
        With ``follow``: once the operator has risen this many ``band`` from its low, the gate
        lets the clock go (inf: up to the withdrawal's top).
    after_descent : bool
        A gated bottom takes only a rise out of a low (:meth:`_own_turn`): not the zigzag's
        first run when it began above every gated bottom of the axis by more than ``band``
        (an operator who first rises from the start height to a carry above it has made a
        "rise" before any hole; taken by hole 0's bottom, it left the rise out of hole 0 to
        hole 1's bottom, which then did not gate: docs/study.md, data set 4). One that starts
        in a hole and rises keeps its rise. False: any rise (the gate of stops 15-17).
    gate_deep : bool
        Also gate the bottoms that are not sharp but lie within ``band`` of the axis's highest
        sharp bottom: a hole whose dwell is a longer part of the cycle than :attr:`SHARP` (a
        short cycle, or demos that dwelt long). Each bottom takes one operator rise, so one
        hole left ungated gave every later bottom the rise out of the hole before it, and the
        gate held nothing (docs/held_out_clock.md section 15). An axis with no sharp bottom
        (a travel on x or z) gains none. False: sharp bottoms only (the gate of stops 15-20).
    """

    #: A bottom is gated when the path comes back by the band within this fraction of the cycle
    #: (movement) after it: the withdrawal from a hole (0.010-0.037 on the 8 models of the
    #: bench's settings looked at, docs/held_out_clock.md 5.2), not the slow reversal of a
    #: travel on x or z (0.14-0.59 there), where holding the clock until the operator's own
    #: axis had turned as far left it behind.
    SHARP = 0.05

    def __init__(self, mean: np.ndarray, band: np.ndarray, grid: np.ndarray, circular: bool,
                 rising: np.ndarray | None = None, follow: bool = False, reach: float = np.inf,
                 after_descent: bool = False, gate_deep: bool = False) -> None:
        self.circular = bool(circular)
        self.follow = bool(follow)
        self.after_descent = bool(after_descent)
        self.floor = np.full(mean.shape[0], np.inf)  # per axis: the highest gated bottom of the path
        self.reach = float(reach)
        mean = np.asarray(mean, dtype=float)
        # Per axis and gated bottom: the path's rise from it, bin by bin up to the next top.
        self.withdrawal: list[list[np.ndarray]] = []
        self.band = np.asarray(band, dtype=float)
        self.rising = np.full(self.band.shape, np.inf) if rising is None else np.asarray(rising, dtype=float)
        self.grid = np.asarray(grid, dtype=float)
        self.gated: list[tuple[np.ndarray, np.ndarray]] = []  # per axis: progress of each bottom, +1
        self.confirmed: list[np.ndarray] = []  # per axis: progress where the path has risen the band
        self.entered: list[np.ndarray] = []  # per axis: progress where the path is last the band above each
        G = self.grid.size
        for d in range(mean.shape[0]):
            e, c, sg = path_turns(mean[d], float(self.band[d]), self.circular)
            lag = (c - e) % G if self.circular else c - e  # bins from the extremum to its confirmation
            up = (sg > 0) & (lag / max(G - (0 if self.circular else 1), 1) <= self.SHARP)
            if gate_deep and np.any(up):
                up |= (sg > 0) & (mean[d, e] <= mean[d, e[up]].max() + self.band[d])
            self.gated.append((self.grid[e[up]], sg[up]))
            if np.any(up):
                self.floor[d] = float(mean[d, e[up]].max())
            self.confirmed.append(self.grid[e[up]] + lag[up] * (self.grid[1] - self.grid[0]))
            entries = []
            for k in np.flatnonzero(up):  # back from the bottom to where the path is the band above it
                n = 0
                while n < G - 1 and (self.circular or e[k] - n > 0) and \
                        mean[d, (e[k] - n - 1) % G] < mean[d, e[k]] + self.band[d]:
                    n += 1
                entries.append(self.grid[e[k]] - (n + 1) * (self.grid[1] - self.grid[0]))
            self.entered.append(np.asarray(entries, dtype=float))
            runs = []
            for k in np.flatnonzero(up):  # from the bottom to the next turn's extremum (the top)
                nxt = e[(k + 1) % e.size] if self.circular else (e[k + 1] if k + 1 < e.size else G - 1)
                n = int((nxt - e[k]) % G) if self.circular else int(nxt - e[k])
                idx = (e[k] + np.arange(n + 1)) % G if self.circular else e[k] + np.arange(n + 1)
                runs.append(np.maximum.accumulate(mean[d, idx] - mean[d, e[k]]))
            self.withdrawal.append(runs)
        # The gated bottoms' progress as one array (D, K), each axis's first ``bottom_count[d]``,
        # for the compiled kernels (next_bottom, descent_bottom).
        self.bottom_count = np.array([pos.size for pos, _sg in self.gated], dtype=np.int64)
        self.bottoms = np.full((len(self.gated), max(1, int(self.bottom_count.max(initial=0)))), np.inf)
        for d, (pos, _sg) in enumerate(self.gated):
            self.bottoms[d, :pos.size] = pos
        # The rest of the compiled gate's tables (teleprim.numerics.compiled_filter's ``gt``):
        # the confirmations and the withdrawals, padded (inf: searchsorted's bins are the same).
        K = self.bottoms.shape[1]
        confirmed = np.full((len(self.gated), K), np.inf)
        entered = np.full((len(self.gated), K), -np.inf)
        run_len = np.zeros((len(self.gated), K), dtype=np.int64)
        for d, runs in enumerate(self.withdrawal):
            confirmed[d, :self.confirmed[d].size] = self.confirmed[d]
            entered[d, :self.entered[d].size] = self.entered[d]
            for j, r in enumerate(runs):
                run_len[d, j] = r.size
        W = max(1, int(run_len.max(initial=0)))
        padded = np.full((len(self.gated), K, W), np.inf)
        for d, runs in enumerate(self.withdrawal):
            for j, r in enumerate(runs):
                padded[d, j, :r.size] = r
        self.tables = (self.bottoms, self.bottom_count, confirmed, padded, run_len, self.floor, self.band,
                       self.rising, self.reach, self.follow, self.after_descent, self.circular,
                       float(self.grid[1] - self.grid[0]), entered)

    def new_state(self, u: float | None) -> GateState:
        """A gate's state with the clock at ``u`` (None: not started): no operator turns, none taken."""
        D = len(self.gated)
        return GateState(zig=new_zigzag(D), turns=np.zeros((D, GateState.ROOM)), nturns=np.zeros(D, dtype=np.int64),
                         taken=np.full(D, -1, dtype=np.int64), owed=np.zeros(D, dtype=np.int64),
                         owed_at=np.full(D, np.inf), passed=np.array([np.nan if u is None else float(u), 0.0, np.nan]),
                         velocity=np.zeros(D))

    def observe(self, st: GateState, x: np.ndarray, v: np.ndarray | None = None) -> None:
        """One operator position (shape (D,)) on its axes, and its velocity (None: unknown)."""
        st.make_room()
        x = np.ascontiguousarray(x, dtype=float)
        gate_observe(self.tables, st.arrays(), x, x if v is None else np.ascontiguousarray(v, dtype=float),
                     v is not None)

    def next_bottom(self, d: int, u: float, within: float) -> float | None:
        """Progress (unwrapped) of axis ``d``'s first gated bottom at ``u`` or after it, up to
        ``u + within``; None if there is none."""
        p = next_bottom(self.bottoms, self.bottom_count, int(d), float(u), float(within), self.circular)
        return None if math.isnan(p) else float(p)

    def advance(self, st: GateState, u: float) -> None:
        """The clock is at ``u``: each gated turn it passed (``passed_u <= p < u``) since the last
        call takes its operator turn (a clock held at a turn has not passed it), and the
        gate's floor moves to where the path came within the band above it (:attr:`entered`)."""
        gate_advance(self.tables, st.arrays(), float(u))

    def cap(self, st: GateState, u: float, reach: float) -> float:
        """The furthest the clock may go from ``u`` (at most ``u + reach``): the extremum of the
        first gated turn ahead that has no operator turn left to take. An operator rising on the
        axis now (velocity above ``rising``), its rise not yet the band, lets the clock on to
        where the path has risen the band, and no further until the operator has too."""
        return float(gate_cap(self.tables, st.arrays(), float(u), float(reach)))


@dataclass
class GateState:
    """The turn gate's state (:class:`TurnGate`), part of :class:`FilterState`: arrays, so that
    the compiled update (:mod:`teleprim.numerics.compiled_filter`) and Python work on the same.

    Attributes
    ----------
    zig : array, shape (D, ZIG_FIELDS)
        The operator's zigzag on each axis (:class:`Zigzag`'s fields the gate reads).
    turns : array, shape (D, C)
        Each axis's confirmed turns' directions (+1 up, -1 down), the first ``nturns[d]``.
    nturns : array of int, shape (D,)
    taken : array of int, shape (D,)
        Per axis, the operator turn the last gated turn the clock passed took (-1: none).
    owed, owed_at : arrays, shape (D,)
        Per axis, gated turns the clock passed while the operator was rising (its rise not yet
        the band), and where the path has risen the band after the last of them.
    passed : array, shape (3,)
        The clock up to which the gated turns are accounted for (NaN: not started), whether
        the operator's velocity is known (1) or not (0), and the gate's floor: where the mean
        path came within the band above the last gated bottom the clock passed (NaN: none;
        ``PhaseFilter(turn_floor=)``).
    velocity : array, shape (D,)
        The operator's last velocity on its axes (where known).
    """

    #: Turns a new state has room for; :meth:`make_room` doubles it when the next might not fit.
    ROOM = 64

    zig: np.ndarray
    turns: np.ndarray
    nturns: np.ndarray
    taken: np.ndarray
    owed: np.ndarray
    owed_at: np.ndarray
    passed: np.ndarray
    velocity: np.ndarray

    def arrays(self) -> tuple:
        """The compiled gate's state tuple (``gs``)."""
        return (self.zig, self.turns, self.nturns, self.taken, self.owed, self.owed_at, self.passed, self.velocity)

    def make_room(self, turns: int = 1) -> None:
        """Make room for ``turns`` more turns on every axis."""
        C = self.turns.shape[1]
        if int(self.nturns.max(initial=0)) + turns > C:
            grown = np.zeros((self.turns.shape[0], 2 * C + turns))
            grown[:, :C] = self.turns
            self.turns = grown

    @property
    def passed_u(self) -> float | None:
        """The clock up to which the gated turns are accounted for (None: not started)."""
        u = float(self.passed[0])
        return None if math.isnan(u) else u

    @property
    def floor(self) -> float | None:
        """The gate's floor (:attr:`passed`; None: the clock has passed no gated bottom)."""
        f = float(self.passed[2])
        return None if math.isnan(f) else f


@dataclass
class FilterState:
    """The filter's state, explicit so that a loop can log or restore it.

    Attributes
    ----------
    belief : array, shape (G, R)
        Posterior over (progress bin, pace level).
    u : float
        The clock's progress (rhythmic: unwrapped, cycles).
    rate : float
        The clock's advance (progress/s) until the next update.
    estimate : float
        The posterior's progress near its mode (rhythmic: unwrapped near ``u``).
    pace : float
        The posterior's pace there, relative to the learned one.
    elapsed : float
        Seconds since the last update.
    cap : float
        The furthest the clock may go until the next update (the turn gate's; inf: none).
    gate : GateState or None
        The turn gate's state (``PhaseFilter(turn_band=None)``: None).
    history : array, shape (H, 1 + D)
        The operator's positions at the last updates, ``[time, x]`` rows in a ring
        (``history_meta = [first row, rows]``): the velocity's (``velocity_span``).
    velocity : array, shape (D,)
        The operator's velocity from them, where ``velocity_known``.
    """

    belief: np.ndarray
    u: float
    rate: float = 0.0
    estimate: float = 0.0
    pace: float = 1.0
    elapsed: float = 0.0
    held: bool = False
    behind: bool = False
    cap: float = np.inf
    gate: GateState | None = None
    history: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    history_meta: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=np.int64))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(0))
    velocity_known: bool = False


class SpreadUpdate:
    """One filter update (:func:`~teleprim.numerics.compiled.phase_filter_step`, then the
    read-out) cut into pieces that :meth:`work_to` runs a share at a time: the kernel's stages
    over blocks of the grid, in the kernel's order, so the belief is the kernel's to the bit
    (``tests/test_phase_filter.py``). One object serves every update of a filter (its buffers
    and its plan of pieces are made once; :meth:`begin` starts an update).

    Parameters
    ----------
    shape : tuple of int
        ``(G, R)``, the belief's shape.
    tables : FilterTables
        The filter's :class:`~teleprim.numerics.compiled.FilterTables`; its fields are passed
        to the stages by name, so a field added to the tables cannot shift the others.
    terms : tuple
        Its :func:`~teleprim.numerics.compiled.filter_terms`.
    paces : array, shape (R,)
    lead : float
    circular : bool
    grid : array, shape (G,)
        Progress of each bin (the floor's, :meth:`begin`).

    Attributes
    ----------
    out : array, shape (G, R)
        The posterior, once :attr:`done`.
    read_out : tuple
        ``(g, offset, pace)`` of :func:`filter_read_out` on it, once :attr:`done`.
    """

    #: Grid rows per piece of the evidence (a log1p per cell) and of its weighing (an exp per
    #: cell): pieces of similar cost, a few per control cycle.
    EVIDENCE_ROWS = 24
    WEIGH_ROWS = 75
    #: The fraction of the period by which the work is done (slack for late cycles).
    DONE_BY = 0.8

    def __init__(self, shape: tuple[int, int], tables: FilterTables, terms: tuple, paces: np.ndarray,
                 lead: float, circular: bool, grid: np.ndarray) -> None:
        G, R = shape
        self.grid = grid
        self.u, self.floor = 0.0, math.nan
        self.tables, self.terms = tables, terms
        self.paces, self.lead, self.circular = paces, float(lead), bool(circular)
        self.belief = np.empty((G, R))
        self.moved = np.empty((G, R))
        self.out = np.empty((G, R))
        self.ev = np.empty((G, R))
        self.work = filter_work(max(self.EVIDENCE_ROWS, self.WEIGH_ROWS), R)
        self.x_op = np.empty(0)
        self.v_op = np.empty(0)
        self.use_velocity = False
        self.top, self.total = -np.inf, 0.0
        self.read_out: tuple = (0, 0, float("nan"))
        Piece = tuple[Callable[[int, int], None], int, int]
        head: list[Piece] = [(self._shift, 0, R // 2), (self._shift, R // 2, R),
                             (self._mix, 0, G // 2), (self._mix, G // 2, G)]
        tail: list[Piece] = [(self._floor, 0, 0), (self._read, 0, 0)]
        rows = self.EVIDENCE_ROWS
        evidence: list[Piece] = [(self._evidence, a, min(a + rows, G)) for a in range(0, G, rows)]
        weigh: list[Piece] = [(self._weigh, a, min(a + self.WEIGH_ROWS, G)) for a in range(0, G, self.WEIGH_ROWS)]
        self._plans = {True: head + evidence + weigh + [(self._finish, 0, 0)] + tail,
                       False: head + [(self._normalise, 0, 0)] + tail}
        self.pieces = self._plans[False]
        self.next = len(self.pieces)

    def begin(self, belief: np.ndarray, x_op: np.ndarray, v_op: np.ndarray, use_velocity: bool,
              use_evidence: bool, u: float = 0.0, floor: float = math.nan) -> None:
        """Start an update of ``belief`` (copied) at the operator's ``x_op``, ``v_op`` (shape (D,)),
        its posterior kept from ``floor`` on (NaN: all of it) with the clock at ``u``
        (:func:`~teleprim.numerics.compiled_filter.floor_belief`)."""
        self.belief[...] = belief
        self.u, self.floor = float(u), float(floor)
        self.x_op, self.v_op = np.array(x_op, dtype=float), np.array(v_op, dtype=float)
        self.use_velocity = bool(use_velocity)
        self.top, self.total = -np.inf, 0.0
        self.pieces = self._plans[bool(use_evidence)]
        self.next = 0

    @property
    def done(self) -> bool:
        return self.next >= len(self.pieces)

    def work_to(self, fraction: float) -> int:
        """Run pieces until ``fraction`` (clipped to [0, 1]) of them are done; returns how many ran."""
        goal = math.ceil(min(max(fraction, 0.0), 1.0) * len(self.pieces))
        ran = 0
        pieces = self.pieces
        while self.next < goal:
            fn, a, b = pieces[self.next]
            fn(a, b)
            self.next += 1
            ran += 1
        return ran

    def _shift(self, j0: int, j1: int) -> None:
        t = self.tables
        filter_shift(self.belief, t.shifts, t.circular, self.moved, j0, j1)

    def _mix(self, g0: int, g1: int) -> None:
        t = self.tables
        filter_mix(self.moved, t.diffusion, t.switch, t.pause_in, t.pause_out, t.resume, t.circular, self.out,
                   g0, g1)

    def _evidence(self, g0: int, g1: int) -> None:
        t = self.tables
        self.top = filter_evidence(t.mean, t.nu, t.weight, *self.terms, self.x_op, self.v_op, self.use_velocity,
                                   self.ev, g0, g1, self.top, t.vel_rel2, t.measured, t.paces, t.band_vel2,
                                   t.band_deviation, self.work)

    def _weigh(self, g0: int, g1: int) -> None:
        self.total = filter_weigh(self.out, self.ev, self.top, g0, g1, self.total, self.work)

    def _finish(self, _a: int, _b: int) -> None:
        filter_finish(self.out, self.ev, self.total)

    def _normalise(self, _a: int, _b: int) -> None:
        filter_finish(self.out, self.ev, 0.0)  # total 0: the prediction, normalised

    def _floor(self, _a: int, _b: int) -> None:
        if not math.isnan(self.floor):
            floor_belief(self.out, self.grid, self.circular, self.u, self.floor)

    def _read(self, _a: int, _b: int) -> None:
        pu, box = marginal_and_box(self.out, self.circular, compiled=True)
        self.read_out = compiled_read_out(self.out, pu, box, self.paces, self.lead, self.circular)


class PhaseFilter:
    """Grid filter over (progress, pace) from the operator's axes; see the module docstring.

    Parameters
    ----------
    model : Primitive
    operator_dofs : sequence of int
    bins : int
        Progress bins over the learned cycle or movement.
    paces : array_like, optional
        Moving pace levels relative to the learned pace (default 13 from 0.1 to 6.4, geometric,
        a factor sqrt(2) apart): held-out operators replayed at 2x run at up to 5.6 times the
        learned pace, and a slow lowering (15-45 mm/s) is slower than 0.2 of the learned
        descent, which the former range (0.2 to 5) could only explain as another phase.
    period : float
        Seconds between updates.
    evidence_weight : float
        Tempering of the log-evidence per update.
    position_noise : float
        The operator's own deviation from the demonstrated band, as a fraction of each
        operator axis's spread over the movement (sd).
    velocity_noise : float
        Floor of the velocity's sd, as a fraction of the spread times the learned pace.
    speed_error : float
        Relative sd of the predicted speed. The velocity term's sd grows with the predicted
        speed, so a velocity *against* the predicted direction is only ``1 / speed_error`` sd
        away at any fast pace: at 0.4 a lowering operator fitted the withdrawal at a fast pace
        nearly as well as the descent (the gap of ``tests/test_clock_lead.py``); 0.25 puts it
        4 sd away, while the pace levels absorb the operator's own speed.
    velocity_evidence : bool
        Use the operator's velocity (False: positions only).
    velocity_span : float
        Seconds over which the operator's velocity is measured.
    nu : float
        Student-t degrees of freedom.
    diffusion, switch, pause_in, pause_out : float
        Transition probabilities per update (see :func:`filter_predict`).
    pace_sd : float
        Prior sd of ``log r`` around the learned pace (the start belief and where a
        hesitation resumes).
    gain : float
        1/s: how fast the clock closes on the estimate.
    fastest : float
        The clock never runs faster than this times the learned pace.
    lead : float
        Quantile of the belief's progress the clock closes on (0.5: its median; higher: as
        far ahead as the evidence allows, see :meth:`update`).
    turn_band : float or None
        The read-out's turn gate (:class:`TurnGate`): the clock (and the agent's lead) may not
        pass a sharp bottom of the model's mean path on an operator axis, one it rises from by
        more than this fraction of the axis's spread (the bottom of a hole), before the
        operator's own position has risen as much (or is rising: then only as far as the path
        rises that much). 0.5: a quarter of a hole's depth on y. None: no gate (the read-out
        as it was before stop 15).
    spread_update : bool
        Real-time scheduling: each update's work is spread over the :meth:`advance` calls
        until the next update (:class:`SpreadUpdate`) and its estimate applied then, one
        ``period`` later; no control cycle pays for a whole update. The beliefs are the same,
        to the bit, one period late. False (the default): the whole update at once, its
        estimate at once (``docs/simulation_speed.md`` compares the two).
    measured_speed : float
        Weight of the operator's *measured* speed in the velocity term's relative error
        (docs/held_out_clock.md section 6): where the velocity is along the predicted one (or
        the path is flat) and the level is moving, its variance is ``floor + speed_error**2
        (pred**2 + measured_speed v**2)``, so an operator rising where the mean path is flat
        (a held-out carrying height) is about ``1 / speed_error`` sd away, not ``v / floor``;
        a velocity against the predicted one, and a hesitation, keep the predicted speed's
        variance (the slow lowering stays on its side). 0 (the default): the predicted speed
        alone, as before; 1 was measured worse on the hard tuning seeds (it also weakens the
        pace evidence of a fast operator), so it is an option only.
    band_rate : float
        The velocity the demonstrated band implies (docs/held_out_clock.md section 6): a demo
        off the mean path by the band's sd ``sqrt(var_d(u) + position noise**2)`` that changes
        that deviation over ``1 / band_rate`` of the cycle moves ``band_rate`` times that sd
        per learned cycle faster or slower than the path; at pace ``r`` this velocity's
        variance, ``(band_rate sd r / duration)**2``, adds to the velocity term's. Where the
        mean path is flat (a carry) the velocity term's sd was the floor alone (a fraction of
        a mm/s), so an operator rising above the demos' carrying height there was hundreds of
        sd from every carry phase and only the end of the lift explained it: the belief's
        forward tail was cut, and the clock stayed behind (the "behind" family, section 5.1).
        Where the path moves fast the predicted speed's error dominates, and a hesitation
        (``r = 0``) gets nothing. 5 (the default, with ``band_deviation=1`` and the follow
        gate: docs/held_out_clock.md section 8); 0: the velocity term of stop 15. Alone, 5 was
        measured once on the held-out seeds 0-9: hard 43 -> 48 of 60, held 37 -> 35.
    band_deviation : float
        With ``band_rate``: the band term only as far as the operator is off the mean path
        (docs/held_out_clock.md section 6.7): at each bin it is scaled by
        ``min(1, (dx / (band_deviation sd))**2)``, ``dx`` the operator's deviation from the mean
        path and ``sd`` the band's, so an operator inside the band keeps the former velocity
        term (a carry followed at the demos' height is not loosened), one off the band gets the
        whole term. Computed per update (a log per cell and axis). 1 (the default); 0: the band
        term everywhere, as ``band_rate`` alone. ``band_rate=5, band_deviation=1`` without the
        follow gate was measured once on the held-out seeds 0-9: hard 43 -> 50 of 60, default
        60 -> 59, held 37 -> 35.
    velocity_lag : float
        The measured velocity is a difference over the last ``velocity_span``: the operator's
        mean velocity about half a span *before* its position. With ``velocity_lag`` > 0 the
        velocity term compares it with the path's velocity ``velocity_lag * velocity_span``
        seconds before each cell (at the cell's pace: ``velocity_lag velocity_span r /
        duration`` of progress back), not at the cell; at a fast pace that is a few hundredths
        of a cycle (docs/held_out_clock.md section 7). 0 (the default): at the cell, as before.
        Part of the precomputed tables (no cost per update). 0.5 changed none of the three 2x
        "behind" tuning runs it was tried on; not measured further.
    turn_follow : bool
        With the turn gate: once the operator has risen from a gated bottom, the clock (and the
        agent's lead) still goes up the path's withdrawal no further than where the mean path
        has risen as far above the bottom as the operator above its own low (``TurnGate(follow=)``),
        so a belief that has found a look-alike phase ahead (the next cycle's lift out of hole 0
        at 0.5x) cannot run the clock past a withdrawal the operator is still making. True (the
        default); False: the gate of stop 15. With the band options and ``follow_reach=2`` it
        was chosen on the tuning settings (183 of the 210 tuning runs against their 179 and
        stop 15's 173, none lost) and measured on held-out seeds against stop 15's default
        (docs/held_out_clock.md sections 7-8): seeds 0-19, 19 runs fixed and 3 lost of 360;
        seeds 20-29, under a rule fixed before they were run, 11 fixed and 3 lost of 180.
    follow_reach : float
        With ``turn_follow``: the gate follows the operator's rise up to this many turn bands
        (``turn_band`` times the axis's spread) from its low, then lets the clock go (inf: up
        to the withdrawal's top, where an operator rising slowly above the demos' carry held
        it, hard 258; 2, the default: out of the hole, a few mm above the plate on y).
    turn_after_descent : bool
        With the turn gate: a gated bottom takes only a rise of the operator's that follows a
        descent (``TurnGate(after_descent=)``), not the first move of an operator who rises from
        where it started to a carry above it: taken by hole 0's bottom, that rise left the real
        rise out of hole 0 to hole 1's bottom, which then did not gate (docs/study.md, data set
        4). True (the default from stop 18, docs/held_out_clock.md section 9); False: any rise,
        as stops 15-17.
    turn_gate_deep : bool
        With the turn gate: also gate the bottoms too slow to be sharp that lie at a sharp
        bottom's depth (``TurnGate(gate_deep=)``), so that a hole whose dwell is a long part of
        the cycle is gated like the others. True (the default from stop 21: on never-run seeds
        6 runs fixed, none lost, docs/held_out_clock.md section 15); False: the gate of stops
        15-20.
    turn_floor : bool
        With the turn gate: keep the posterior at or after the gate's floor, where the mean
        path came within the band above the last gated bottom the clock passed (the clock
        passed it on the operator's rise, so the operator has been in that hole); on a circular
        grid each bin is read as its copy nearest the clock, as the read-out reads it. It is
        for a slow operator who hovers above the model's carry: the belief's forward tail
        reached the next cycle's return to the start, where the path is high too, that copy
        read as behind, and the clock stopped for good (held 101 and 478 at 0.5x). Measured
        from the hole's entry, not its bottom: a gate that let the clock past a bottom on an
        earlier rise left the operator still at that bottom (hard 567). Nothing is cut where
        nothing would be left. False (the default): the belief of stops 15-29. True fixed 6
        runs and lost none on 900 development runs, and fixed none and lost one on 360
        never-run ones (where a gate a hole ahead of the operator made the floor cut the
        truth, hard 607), so it is an option (docs/held_out_clock.md section 20).
    """

    def __init__(self, model, operator_dofs, bins: int = 600, paces=None, period: float = 0.02,
                 evidence_weight: float = 0.3, position_noise: float = 0.1, velocity_noise: float = 0.15,
                 speed_error: float = 0.25, velocity_evidence: bool = True, velocity_span: float = 0.1,
                 nu: float = 4.0, diffusion: float = 0.05, switch: float = 0.02, pause_in: float = 0.01,
                 pause_out: float = 0.03, pace_sd: float = 0.7, gain: float = 5.0, fastest: float = 10.0,
                 lead: float = 0.85, turn_band: float | None = 0.5, spread_update: bool = False,
                 measured_speed: float = 0.0, band_rate: float = 5.0, band_deviation: float = 1.0,
                 velocity_lag: float = 0.0, turn_follow: bool = True, follow_reach: float = 2.0,
                 turn_after_descent: bool = True, turn_gate_deep: bool = True, turn_floor: bool = False) -> None:
        self.model = model
        self.phase = model.phase
        self.circular = model.phase.circular
        self.dofs = np.asarray(list(operator_dofs), dtype=int)
        if isinstance(bins, bool) or int(bins) != bins or bins < 16:
            raise ArgumentError(f"bins must be an integer >= 16, got {bins!r}")
        self.bins = int(bins)
        moving = np.geomspace(0.1, 6.4, 13) if paces is None else np.asarray(paces, dtype=float)
        if moving.ndim != 1 or moving.size < 1 or not np.all(np.isfinite(moving) & (moving > 0)):
            raise ArgumentError(f"paces must be positive numbers, got {paces!r}")
        self.paces = np.concatenate([[0.0], np.sort(moving)])
        for name, v in (("period", period), ("evidence_weight", evidence_weight), ("nu", nu),
                        ("velocity_span", velocity_span), ("pace_sd", pace_sd), ("gain", gain),
                        ("fastest", fastest), ("speed_error", speed_error), ("velocity_noise", velocity_noise)):
            if not (np.isfinite(v) and v > 0):
                raise ArgumentError(f"{name} must be a positive number, got {v!r}")
        for name, v in (("position_noise", position_noise), ("diffusion", diffusion), ("switch", switch),
                        ("pause_in", pause_in), ("pause_out", pause_out)):
            if not (np.isfinite(v) and 0 <= v <= (0.5 if name in ("diffusion", "switch") else np.inf)):
                raise ArgumentError(f"{name} out of range, got {v!r}")
        self.period, self.weight, self.nu = float(period), float(evidence_weight), float(nu)
        self.velocity_evidence, self.velocity_span = bool(velocity_evidence), float(velocity_span)
        self.diffusion, self.switch = float(diffusion), float(switch)
        self.pause_in, self.pause_out = float(pause_in), float(pause_out)
        self.pace_sd, self.gain, self.fastest = float(pace_sd), float(gain), float(fastest)
        if not (np.isfinite(lead) and 0 < lead < 1):
            raise ArgumentError(f"lead must be in (0, 1), got {lead!r}")
        self.lead = float(lead)
        self.spread_update = bool(spread_update)
        self._job: SpreadUpdate | None = None  # spread_update's pieces and buffers, made at the first update
        self._pending = False  # an update in progress (spread_update), applied at the next
        self._tables: tuple | None = None  # the kernel's FilterTables (_build_tables), at the first use
        self._named_tables: FilterTables | None = None  # the same, by name (SpreadUpdate)
        self._terms: tuple | None = None  # and their filter_terms
        self._work = np.empty((0, 0))  # and the update's work space (filter_work)
        self.duration = float(self.phase.duration)
        G = self.bins
        self.grid = np.arange(G) / G if self.circular else np.linspace(0.0, 1.0, G)
        du = self.grid[1] - self.grid[0]
        mean, var = model.envelope_on(self.phase.from_progress(self.grid), return_var=True)
        self.mean = np.ascontiguousarray(mean[self.dofs, :, 0])  # (D, G)
        self.var = np.ascontiguousarray(np.maximum(var[self.dofs, :, 0], 1e-12))
        if self.circular:
            self.slope = (np.roll(self.mean, -1, axis=1) - np.roll(self.mean, 1, axis=1)) / (2 * du)
        else:
            self.slope = np.gradient(self.mean, du, axis=1)
        self.slope = np.ascontiguousarray(self.slope)
        # Each axis's spread over the movement: the scale of the noise terms.
        spread = np.sqrt(self.var.mean(axis=1) + self.mean.var(axis=1))
        self.spread = spread
        if turn_band is not None and not (np.isfinite(turn_band) and turn_band > 0):
            raise ArgumentError(f"turn_band must be a positive number or None, got {turn_band!r}")
        self.turn_band = None if turn_band is None else float(turn_band)
        # Rising: a quarter of the axis's spread per second (a lift at 15 mm/s on y is one).
        self.gate = None if turn_band is None else TurnGate(self.mean, float(turn_band) * spread, self.grid,
                                                            self.circular, rising=0.25 * spread,
                                                            follow=bool(turn_follow), reach=follow_reach,
                                                            after_descent=bool(turn_after_descent),
                                                            gate_deep=bool(turn_gate_deep))
        self.pos_noise2 = (float(position_noise) * spread) ** 2
        self.vel_floor2 = np.maximum(float(velocity_noise) * spread / self.duration, 1e-9) ** 2
        self.vel_rel2 = float(speed_error) ** 2
        if not (np.isfinite(measured_speed) and measured_speed >= 0):
            raise ArgumentError(f"measured_speed must be >= 0, got {measured_speed!r}")
        self.measured_speed = float(measured_speed)
        if not (np.isfinite(band_rate) and band_rate >= 0):
            raise ArgumentError(f"band_rate must be >= 0, got {band_rate!r}")
        self.band_rate = float(band_rate)
        # The velocity a deviation of the band's sd implies when it changes over 1/band_rate of
        # the cycle at the learned pace, (D, G); empty: not used (the former velocity term).
        self.band_vel2 = np.zeros((0, 0)) if self.band_rate == 0 else np.ascontiguousarray(
            (self.band_rate / self.duration) ** 2 * (self.var + self.pos_noise2[:, None]))
        if not (np.isfinite(band_deviation) and band_deviation >= 0):
            raise ArgumentError(f"band_deviation must be >= 0, got {band_deviation!r}")
        self.band_deviation = float(band_deviation)
        if not (follow_reach > 0):  # inf allowed
            raise ArgumentError(f"follow_reach must be > 0, got {follow_reach!r}")
        if not (np.isfinite(velocity_lag) and 0 <= velocity_lag <= 1):
            raise ArgumentError(f"velocity_lag must be in [0, 1], got {velocity_lag!r}")
        self.velocity_lag = float(velocity_lag)
        self.turn_floor = bool(turn_floor)
        self.shifts = self.paces * (self.period / self.duration) / du
        logr = np.log(self.paces[1:])
        prior = np.exp(-0.5 * (logr / self.pace_sd) ** 2)
        self.resume = np.concatenate([[0.0], prior / prior.sum()])
        self._time = 0.0
        # The update's read-out buffers, and the velocity the step takes where there is none.
        self._pu, self._box, self._no_velocity = np.empty(G), np.empty(G), np.zeros(self.dofs.size)
        self.state = self._new_state(0.0, None)

    # -- belief helpers ------------------------------------------------------------------
    def _initial(self, u0: float, pace_belief: np.ndarray | None = None, width: float = 0.005) -> np.ndarray:
        """A belief concentrated at progress ``u0`` (sd ``width``), pace from the prior."""
        d = self.grid - np.mod(u0, 1.0) if self.circular else self.grid - u0
        if self.circular:
            d = (d + 0.5) % 1.0 - 0.5
        pu = np.exp(-0.5 * (d / width) ** 2)
        pr = self.resume * (1.0 - self.pause_out) if pace_belief is None else pace_belief
        if pace_belief is None:
            pr = pr.copy()
            pr[0] = 0.3  # an operator often rests at the start
        b = pu[:, None] * pr[None, :]
        return b / b.sum()

    def _predict_kwargs(self) -> dict:
        return {"shifts": self.shifts, "diffusion": self.diffusion, "switch": self.switch,
                "pause_in": self.pause_in, "pause_out": self.pause_out, "resume": self.resume,
                "circular": self.circular}

    def _build_tables(self) -> None:
        """The update kernel's tables (:class:`~teleprim.numerics.compiled.FilterTables`), their
        fixed terms and the work space, from the filter's settings."""
        self._named_tables = FilterTables(
            shifts=self.shifts, diffusion=self.diffusion, switch=self.switch, pause_in=self.pause_in,
            pause_out=self.pause_out, resume=self.resume, circular=self.circular, mean=self.mean, var=self.var,
            slope=self.slope, paces=self.paces, duration=self.duration, pos_noise2=self.pos_noise2,
            vel_floor2=self.vel_floor2, vel_rel2=self.vel_rel2, nu=self.nu, weight=self.weight,
            measured=self.measured_speed, band_vel2=self.band_vel2, band_deviation=self.band_deviation,
            velocity_lag=self.velocity_lag * self.velocity_span)
        self._tables = plain(self._named_tables)
        self._terms = filter_terms(self._tables)
        self._work = filter_work(*self.state.belief.shape)

    def _new_state(self, u0: float, gate_u: float | None) -> FilterState:
        """A state at progress ``u0`` with no velocity history (the gate's clock at ``gate_u``)."""
        # The history keeps the rows of the last velocity_span s, at updates at least a period
        # apart (each drops the rows that old): a few more rows than that span holds.
        rows = int(np.ceil(self.velocity_span / self.period)) + 8
        return FilterState(belief=self._initial(u0), u=u0, estimate=u0,
                           gate=None if self.gate is None else self.gate.new_state(gate_u),
                           history=np.zeros((rows, 1 + self.dofs.size)), velocity=np.zeros(self.dofs.size))

    @property
    def velocity(self) -> np.ndarray | None:
        """The operator's velocity on the filter's axes at the last update (None: not known)."""
        st = self.state
        return st.velocity.copy() if st.velocity_known else None

    def _scalars(self) -> np.ndarray:
        """The state's scalars for the compiled update (``fs``, in the order of
        :data:`~teleprim.numerics.compiled_filter.FS_FIELDS`)."""
        st = self.state
        return np.array([self._time, st.elapsed, st.u, st.rate, st.estimate, st.pace, st.cap,
                         1.0 if st.behind else 0.0])

    def _take_scalars(self, fs: np.ndarray) -> None:
        st = self.state
        self._time, st.elapsed = float(fs[F_TIME]), float(fs[F_ELAPSED])
        st.rate, st.estimate, st.pace = float(fs[F_RATE]), float(fs[F_ESTIMATE]), float(fs[F_PACE])
        st.cap, st.behind = float(fs[F_CAP]), bool(fs[F_BEHIND])

    # -- clock interface ---------------------------------------------------------------
    @property
    def s(self) -> float:
        return float(self.phase.from_progress(self.state.u))

    def start(self, s0: float) -> None:
        """Start at phase ``s0`` (the Table 1 start rule picks it)."""
        u0 = float(self.phase.to_progress(np.array([s0]))[0])
        self.state = self._new_state(u0, u0)
        self._pending = False
        self._time = 0.0

    def relocate(self, s: float) -> None:
        """The clock was moved from outside (autonomy): the belief follows, its pace kept."""
        st = self.state
        u = float(self.phase.to_progress(np.array([s]))[0])
        if self.circular:
            u += np.floor(s / TWO_PI) if np.isfinite(s) else 0.0
        pace = st.belief.sum(axis=0)
        st.belief = self._initial(u, pace / pace.sum())
        self._pending = False
        st.u = st.estimate = u
        st.cap = np.inf
        st.history_meta[:] = 0
        st.velocity_known = False
        st.gate = None if self.gate is None else self.gate.new_state(u)

    def _history_room(self) -> None:
        """Room for one more row in the velocity's history. Updates a period apart never fill
        it; a caller that updates more often (``update`` without ``advance``) grows it."""
        st = self.state
        H = st.history.shape[0]
        if st.history_meta[1] >= H:
            first, n = int(st.history_meta[0]), int(st.history_meta[1])
            rows = st.history[(first + np.arange(n)) % H]
            st.history = np.zeros((2 * H, rows.shape[1]))
            st.history[:n] = rows
            st.history_meta[0] = 0

    def _measure_velocity(self, xd: np.ndarray) -> None:
        st = self.state
        st.velocity_known = bool(measure_velocity(st.history, st.history_meta, self._time, xd, self.velocity_span,
                                                  st.velocity))

    def advance(self, dt: float) -> float:
        """Move the clock on by ``dt`` at the current rate (no update); returns the phase."""
        st = self.state
        st.u = min(st.u + st.rate * dt, st.cap)
        if not self.circular:
            st.u = min(st.u, 1.0)
        st.elapsed += dt
        if self._pending and self._job is not None:
            self._job.work_to(st.elapsed / (SpreadUpdate.DONE_BY * self.period))
        return self.s

    def update(self, position: np.ndarray, outside: bool = False, velocity: np.ndarray | None = None) -> None:
        """One predict/update round at the operator's ``position``; sets the clock's rate.

        ``outside``: the operator is where the demos never were; the belief is only predicted.
        ``velocity`` (shape (n_dofs,)): use this instead of the one measured from positions.

        The read-out (estimate, pace, and the clock's rate until the next update): where the
        operator's axes are flat (y during a travel) nothing tells how far the operator got:
        the belief spreads from where it stopped to where the axes would move again (a
        descent; further hypotheses are refuted by the flat axes). The agent's axes are safe
        anywhere in that stretch but too late at its end, so the estimate is the ``lead``
        quantile of the progress in the belief's main cluster: ahead within what the evidence
        allows, waiting above the next hole, and the belief's centre wherever the evidence is
        sharp. The cluster is the stretch around the mode of the box-smoothed marginal
        (``±bins/40``) where that stays above ``1e-3`` of its peak. The turn gate caps the
        estimate (:class:`TurnGate`). The whole update is the kernel
        :func:`~teleprim.numerics.compiled_filter.filter_update` (``spread_update``: its
        stages a share at a time, :class:`SpreadUpdate`).
        """
        st = self.state
        xd = np.ascontiguousarray(np.asarray(position, dtype=float)[self.dofs])
        given = None if velocity is None else np.ascontiguousarray(np.asarray(velocity, dtype=float)[self.dofs])
        if self._tables is None:
            self._build_tables()
        assert self._terms is not None and self._named_tables is not None  # built with the tables
        if st.gate is not None:
            st.gate.make_room()
        self._history_room()
        if not self.spread_update:
            # The whole update in one kernel (the compiled cycles call it too).
            fs = self._scalars()
            out = np.empty_like(st.belief)
            gate = self.gate
            known = filter_update(
                st.belief, out, self._tables, self._terms, self._work, self._pu, self._box,
                None if gate is None else gate.tables, None if st.gate is None else st.gate.arrays(), st.history,
                st.history_meta, st.velocity, self._no_velocity, fs, xd, given, bool(outside), self.velocity_evidence,
                self.velocity_span, self.period, self.paces, self.grid, self.lead, self.gain, self.fastest,
                self.duration, self.turn_floor)
            st.belief = out
            st.velocity_known = bool(known)
            self._take_scalars(fs)
            return
        self._time += st.elapsed if st.elapsed > 0 else self.period
        st.elapsed = 0.0
        self._measure_velocity(xd)
        if given is not None:
            st.velocity[:] = given
            st.velocity_known = True
        v = self.velocity
        if self.gate is not None and st.gate is not None:
            self.gate.observe(st.gate, xd, v)
        if not self.velocity_evidence:
            v = None
        v_arg = np.zeros_like(xd) if v is None else v
        job = self._job
        if job is None:
            job = self._job = SpreadUpdate(st.belief.shape, self._named_tables, self._terms, self.paces, self.lead,
                                           self.circular, self.grid)
        elif self._pending:  # the previous update: its rest, if any, then its estimate
            job.work_to(1.0)
            st.belief = job.out.copy()
            self._apply_read_out(*job.read_out)
        floor = math.nan
        if self.turn_floor and self.gate is not None and st.gate is not None:
            self.gate.advance(st.gate, st.u)  # as the whole update: the floor at the clock now
            floor = float(st.gate.passed[2])
        job.begin(st.belief, xd, v_arg, v is not None, not outside, st.u, floor)
        self._pending = True

    def _apply_read_out(self, g: int, offset: int, pace: float) -> None:
        """The clock's estimate, pace and rate from a read-out (:func:`filter_read_out`; the
        kernel :func:`~teleprim.numerics.compiled_filter.apply_read_out`)."""
        st = self.state
        fs = self._scalars()
        apply_read_out(None if self.gate is None else self.gate.tables, None if st.gate is None else st.gate.arrays(),
                       fs, int(g), int(offset), float(pace), self.grid, self.circular, self.gain, self.fastest,
                       self.duration)
        self._take_scalars(fs)

    def snapshot(self) -> dict:
        """The clock, estimate and pace, for logs."""
        st = self.state
        return {"u": st.u, "estimate": st.estimate, "pace": st.pace, "rate": st.rate}


__all__ = ["FilterState", "GateState", "PhaseFilter", "SpreadUpdate", "TurnGate", "Zigzag", "cluster_extent",
           "filter_log_evidence", "filter_predict", "filter_read_out", "filter_step", "marginal_and_box", "path_turns"]
