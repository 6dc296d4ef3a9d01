"""Compiled kernels for the rest of the default clock's update: the turn gate, the operator's
velocity, the read-out's application, and the whole update in one call (numba).

The phase filter's update (:meth:`teleprim.sharing.phase_filter.PhaseFilter.update`) is the
kernel :func:`~teleprim.numerics.compiled.phase_filter_step` and, around it, a dozen small
steps: the operator's velocity from its last positions, the turn gate's zigzag of the
operator's turns, the read-out, the gate's accounting of the bottoms the clock passed and its
cap. In Python they cost ~100 µs an update, more than half the kernel's own time, and they
kept the session's compiled cycles (:mod:`teleprim.sim.mujoco.cycles`) from running the
update themselves. Here they are one kernel, :func:`filter_update`, that both the Python
update and the compiled cycles call, on the same arrays: the gate's and the velocity's state
live in arrays (:class:`~teleprim.sharing.phase_filter.GateState`,
``PhaseFilter``'s history), so either path may run any update.

The reference is the plain Python the gate was written in (``tests/gate_reference.py``, the
gate of stops 15-26), which ``tests/test_compiled_filter.py`` runs beside these kernels on
random operators, with the same floats in the same order: the same bits.

Layouts (each a plain tuple, see :mod:`teleprim.numerics.compiled`):

- gate tables ``gt = (bottoms, count, confirmed, runs, run_len, floor, band, rising, reach,
  follow, after_descent, circular, du, entered)``: per axis its gated bottoms' progress (D, K),
  how many (D,), where the path has risen the band after each (D, K), the path's rise from
  each bin by bin up to the next top (D, K, W; ``run_len`` (D, K) long each), the highest
  gated bottom (D,), the band (D,), the rising velocity (D,), ``follow``'s reach (in bands),
  the options, the grid's bin width, and where the path comes within the band above each
  bottom on its way down (D, K);
- gate state ``gs = (zig, turns, nturns, taken, owed, owed_at, passed, velocity)``: the
  operator's zigzag per axis (D, ZIG_FIELDS), its turns' directions (D, C) and count (D,), the
  turns taken, the rises owed and where (D,), ``passed = [u, has_velocity, floor]`` (the clock
  up to which the bottoms are accounted for, NaN: not started; whether the operator's velocity
  is known; ``entered`` of the last bottom the clock passed, NaN: none) and that velocity (D,);
- the filter's scalars ``fs`` (:data:`FS_FIELDS`): time, elapsed, u, rate, estimate, pace,
  cap, behind.
"""

from __future__ import annotations

import math

import numpy as np

from teleprim.numerics.compiled import box_sums, filter_read_out, phase_filter_step, remainder, row_sums
from teleprim.numerics.jit import kernel

#: The zigzag's fields per axis (:class:`teleprim.sharing.phase_filter.Zigzag`'s, those the
#: gate reads): direction (0 before the first turn), extremum of the current run, lowest and
#: highest values before the first turn, the value the current run began at, the first run's.
Z_DIR, Z_EXT, Z_LO, Z_HI, Z_START, Z_FIRST = range(6)
ZIG_FIELDS = 6
#: The filter's scalars (``fs``).
F_TIME, F_ELAPSED, F_U, F_RATE, F_ESTIMATE, F_PACE, F_CAP, F_BEHIND = range(8)
FS_FIELDS = 8


def new_zigzag(D: int) -> np.ndarray:
    """A zigzag state per axis with nothing seen (:class:`~teleprim.sharing.phase_filter.Zigzag`'s start)."""
    zig = np.zeros((D, ZIG_FIELDS))
    zig[:, Z_LO], zig[:, Z_HI] = np.inf, -np.inf
    zig[:, Z_START] = zig[:, Z_FIRST] = np.nan
    return zig


@kernel
def zigzag_observe(zig, turns, nturns, d, band, v):
    """``Zigzag.observe(v)`` on axis ``d``: a turn, when it comes, appended to ``turns[d]``
    (raises where the row is full: the caller grows it first)."""
    z = zig[d]
    sign = 0.0
    direction = z[Z_DIR]
    if direction == 0.0:
        if v < z[Z_LO]:
            z[Z_LO] = v
        if v > z[Z_HI]:
            z[Z_HI] = v
        if v - z[Z_LO] >= band:
            z[Z_START] = z[Z_LO]
            sign = 1.0
        elif z[Z_HI] - v >= band:
            z[Z_START] = z[Z_HI]
            sign = -1.0
    elif direction * (v - z[Z_EXT]) > 0:
        z[Z_EXT] = v
    elif direction * (z[Z_EXT] - v) >= band:
        z[Z_START] = z[Z_EXT]
        sign = -direction
    if sign != 0.0:
        n = nturns[d]
        if n >= turns.shape[1]:
            raise ValueError("the turn gate's turns are full")
        turns[d, n] = sign
        nturns[d] = n + 1
        if n == 0:
            z[Z_FIRST] = z[Z_START]
        z[Z_DIR], z[Z_EXT] = sign, v


@kernel
def _own_turn(gt, gs, d, j):
    """``TurnGate._own_turn``: whether the operator's turn ``j`` on axis ``d`` may be taken."""
    after_descent = gt[10]
    if not after_descent or j > 0:
        return True
    return gs[0][d, Z_FIRST] <= gt[5][d] + gt[6][d]


@kernel
def _take(gt, gs, d, sign, after):
    """``TurnGate._take``: the operator's first turn of ``sign`` on axis ``d`` after ``after``
    that :func:`_own_turn` allows, or -1."""
    turns, nturns = gs[1], gs[2]
    for j in range(after + 1, nturns[d]):
        if turns[d, j] == sign and _own_turn(gt, gs, d, j):
            return j
    return -1


@kernel
def _up_to(gt, gs, d, k, p):
    """``TurnGate._up_to``: where on the withdrawal from gated bottom ``k`` of axis ``d`` (at
    ``p``) the path has risen as far as the operator from its low, while it rises (else inf)."""
    runs, run_len, band, rising, reach, du = gt[3], gt[4], gt[6], gt[7], gt[8], gt[12]
    zig, passed, velocity = gs[0], gs[6], gs[7]
    if passed[1] == 0.0 or not velocity[d] > rising[d]:
        return math.inf
    rise = zig[d, Z_EXT] - zig[d, Z_START]
    if rise >= reach * band[d]:
        return math.inf
    n = run_len[d, k]
    # np.searchsorted(run, rise) (side "left"; NaN sorts last): the first bin risen that far
    b = n
    if rise == rise:
        b = 0
        while b < n and runs[d, k, b] < rise:
            b += 1
    return p + min(b, n - 1) * du


@kernel
def _follow(gt, gs, d, u):
    """``TurnGate._follow``: the furthest the clock may go on axis ``d``'s withdrawal it is on
    (inf: none)."""
    bottoms, count, run_len, circular, du = gt[0], gt[1], gt[4], gt[11], gt[12]
    turns, nturns, taken = gs[1], gs[2], gs[3]
    n = nturns[d]
    if n == 0 or turns[d, n - 1] < 0 or taken[d] != n - 1:
        return math.inf
    for k in range(count[d]):
        p = bottoms[d, k] + (np.floor(u - bottoms[d, k]) if circular else 0.0)  # the copy at or before u
        if p <= u and u < p + (run_len[d, k] - 1) * du:
            return _up_to(gt, gs, d, k, p)
    return math.inf


@kernel
def gate_observe(gt, gs, x, v, has_velocity):
    """``TurnGate.observe``: one operator position ``x`` (D,) on its axes and its velocity
    ``v`` (D,; ``has_velocity`` False: unknown)."""
    band = gt[6]
    zig, turns, nturns, taken, owed, _owed_at, passed, velocity = gs
    passed[1] = 1.0 if has_velocity else 0.0
    if has_velocity:
        for d in range(x.shape[0]):
            velocity[d] = v[d]
    for d in range(x.shape[0]):
        n = nturns[d]
        zigzag_observe(zig, turns, nturns, d, band[d], x[d])
        m = nturns[d]
        if m > n and turns[d, m - 1] > 0 and owed[d] > 0 and _own_turn(gt, gs, d, m - 1):
            taken[d] = m - 1  # the rise a bottom already passed was waiting for
            owed[d] -= 1


@kernel
def gate_advance(gt, gs, u):
    """``TurnGate.advance``: the clock is at ``u``; each gated bottom it passed since the last
    call takes its operator turn, or is owed one, and moves the gate's floor (``passed[2]``)
    to where the path came within the band above it."""
    bottoms, count, confirmed, circular = gt[0], gt[1], gt[2], gt[11]
    taken, owed, owed_at, passed = gs[3], gs[4], gs[5], gs[6]
    u0 = passed[0]
    if u0 == u0 and u > u0:
        for d in range(count.shape[0]):
            if count[d] == 0:
                continue
            n = np.floor(u0) if circular else 0.0
            while n <= u:
                for k in range(count[d]):
                    p = bottoms[d, k] + n
                    if u0 <= p and p < u:
                        j = _take(gt, gs, d, 1.0, taken[d])
                        if j >= 0:
                            taken[d] = j
                        else:  # passed while the operator was rising (not yet the band): its rise is owed
                            owed[d] += 1
                            owed_at[d] = confirmed[d, k] + n
                        e = gt[13][d, k] + n
                        if not passed[2] >= e:  # NaN: the first
                            passed[2] = e
                if not circular:
                    break
                n += 1.0
    if u0 != u0:
        passed[0] = u
    elif u > u0:
        passed[0] = u


@kernel
def gate_cap(gt, gs, u, reach):
    """``TurnGate.cap``: the furthest the clock may go from ``u`` (at most ``u + reach``)."""
    bottoms, count, confirmed, rising, follow, circular = gt[0], gt[1], gt[2], gt[7], gt[9], gt[11]
    nturns, taken_at, owed, owed_at, passed, velocity = gs[2], gs[3], gs[4], gs[5], gs[6], gs[7]
    cap = u + reach
    u1 = u + reach
    for d in range(count.shape[0]):
        if owed[d] > 0:  # passed rising: no further than the path's own rise of the band
            c = owed_at[d]
            cap = c if c < cap else cap
            continue
        if follow:
            c = _follow(gt, gs, d, u)
            cap = c if c < cap else cap
        taken = taken_at[d]
        free = passed[1] != 0.0 and velocity[d] > rising[d]
        if count[d] == 0 or u1 < u:
            continue
        n = np.floor(u) if circular else 0.0
        done = False
        while n <= u1 and not done:
            for k in range(count[d]):
                p = bottoms[d, k] + n
                if u <= p and p <= u1:
                    j = _take(gt, gs, d, 1.0, taken)
                    if j < 0:
                        c = confirmed[d, k] + n if free else p
                        cap = c if c < cap else cap
                        done = True
                        break
                    if follow and j == nturns[d] - 1:  # the operator's rise now: follow it
                        c = _up_to(gt, gs, d, k, p)
                        cap = c if c < cap else cap
                        done = True
                        break
                    taken = j
            if not circular:
                break
            n += 1.0
    return u if u > cap else cap


@kernel
def measure_velocity(hist, meta, time, x, span, velocity):
    """``PhaseFilter._measure_velocity``: the operator's position ``x`` (D,) at ``time`` into
    the history (a ring of rows ``[time, x]``, ``meta = [first row, rows]``), the rows more
    than ``span`` old dropped (two kept); the velocity over the history into ``velocity``.
    Returns whether there is one (the history spans half of ``span`` at least)."""
    H = hist.shape[0]
    D = x.shape[0]
    first, n = meta[0], meta[1]
    if n >= H:
        raise ValueError("the velocity's history is full")
    row = (first + n) % H
    hist[row, 0] = time
    for d in range(D):
        hist[row, 1 + d] = x[d]
    n += 1
    old = span * (1.0 - 1e-9)
    while n > 2 and time - hist[(first + 1) % H, 0] >= old:
        first = (first + 1) % H
        n -= 1
    meta[0], meta[1] = first, n
    elapsed = time - hist[first, 0]
    if elapsed >= 0.5 * span:
        last = (first + n - 1) % H
        for d in range(D):
            velocity[d] = (hist[last, 1 + d] - hist[first, 1 + d]) / elapsed
        return True
    return False


@kernel
def apply_read_out(gt, gs, fs, g, offset, pace, grid, circular, gain, fastest, duration):
    """``PhaseFilter._apply_read_out``: the clock's estimate, pace and rate in ``fs`` from a
    read-out (:func:`~teleprim.numerics.compiled.filter_read_out`), capped by the turn gate
    (``gt`` None: none)."""
    if not math.isfinite(pace):  # no mass near the mode: keep the clock's rate
        return
    u = fs[F_U]
    est = grid[g] + offset * (grid[1] - grid[0])
    if circular:
        # The nearest copy of the estimate to the clock (unwrapped).
        est = u + (remainder(est - u + 0.5, 1.0) - 0.5)
    if gt is not None:
        # Not past a bottom of the path the operator has not risen from (half a cycle on at most).
        gate_advance(gt, gs, u)
        cap = gate_cap(gt, gs, u, 0.5)
        fs[F_CAP] = cap
        est = cap if cap < est else est
    fs[F_ESTIMATE], fs[F_PACE] = est, pace
    err = est - u
    fs[F_BEHIND] = 1.0 if err < 0 else 0.0
    rate = pace / duration + gain * err
    rate = 0.0 if 0.0 > rate else rate
    top = fastest / duration
    fs[F_RATE] = top if top < rate else rate


@kernel
def floor_belief(belief, grid, circular, u, lo):
    """Keep the belief's progress at ``lo`` or after it (unwrapped; on a circular grid each
    bin is the copy of its progress nearest the clock ``u``), normalised. Where nothing is left,
    the belief is left as it was. Returns the mass kept (before normalising)."""
    G, R = belief.shape
    kept = 0.0
    total = 0.0
    for g in range(G):
        q = grid[g]
        if circular:
            q = u + (remainder(q - u + 0.5, 1.0) - 0.5)
        m = 0.0
        for r in range(R):
            m += belief[g, r]
        total += m
        if q >= lo:
            kept += m
    if not kept > 0.0:
        return 0.0
    scale = 1.0 / kept
    for g in range(G):
        q = grid[g]
        if circular:
            q = u + (remainder(q - u + 0.5, 1.0) - 0.5)
        keep = q >= lo
        for r in range(R):
            belief[g, r] = belief[g, r] * scale if keep else 0.0
    return kept / total


@kernel
def filter_update(belief, out, tables, terms, work, pu, box, gt, gs, hist, meta, velocity, no_velocity, fs, x,
                  given, outside, velocity_evidence, span, period, paces, grid, lead, gain, fastest, duration,
                  floor):
    """``PhaseFilter.update`` (the whole update at once), its velocity measured here: the
    time, the operator's velocity (:func:`measure_velocity`), the turn gate's turns
    (:func:`gate_observe`), the predict/update step into ``out`` (G, R)
    (:func:`~teleprim.numerics.compiled.phase_filter_step`; ``work`` its work space, ``pu``,
    ``box`` (G,) the read-out's), the read-out and its application (:func:`apply_read_out`).
    ``no_velocity`` (D,) zeros: the step's velocity where it has none; ``given`` (D,) or None:
    the velocity to use instead of the measured one (the history is kept all the same).
    ``floor``: with the gate, the posterior is kept from the gate's floor on
    (:func:`floor_belief`, ``PhaseFilter(turn_floor=)``) before the read-out.
    Returns whether the velocity is known."""
    circular = tables[6]
    if fs[F_ELAPSED] > 0:
        fs[F_TIME] += fs[F_ELAPSED]
    else:
        fs[F_TIME] += period
    fs[F_ELAPSED] = 0.0
    known = measure_velocity(hist, meta, fs[F_TIME], x, span, velocity)
    if given is not None:
        for d in range(velocity.shape[0]):
            velocity[d] = given[d]
        known = True
    if gt is not None:
        gate_observe(gt, gs, x, velocity, known)
    use_velocity = velocity_evidence and known
    phase_filter_step(belief, tables, terms, x, velocity if use_velocity else no_velocity, use_velocity,
                      not outside, out, work)
    if gt is not None and floor:
        # Not before the hole of the last gated bottom the clock passed (the gate's floor): the
        # operator's rise let it pass there, and a look-alike phase further on reads as behind.
        u = fs[F_U]
        gate_advance(gt, gs, u)
        lo = gs[6][2]
        if lo == lo:
            floor_belief(out, grid, circular, u, lo)
    G = out.shape[0]
    row_sums(out, pu)
    box_sums(pu, max(G // 40, 1), circular, box)
    g, offset, pace = filter_read_out(out, pu, box, paces, lead, circular)
    apply_read_out(gt, gs, fs, g, offset, pace, grid, circular, gain, fastest, duration)
    return known
