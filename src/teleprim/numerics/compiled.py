"""Compiled kernels for the 1 kHz control step and for rollouts (numba).

A control step evaluates a few hundred small Gaussians. In numpy each of the ~150 array
operations that takes costs a microsecond or two of call overhead, far more than its
arithmetic; these kernels do the arithmetic in loops. Each is the one implementation of its
computation at a point; the tests (``tests/test_compiled.py``, also run as plain Python with
``NUMBA_DISABLE_JIT=1``) compare it with an independent batched numpy reference:

- :func:`gmr_point`: GMR of one output at a few points (reference
  :meth:`teleprim.numerics.stacked.StackedRegressor.predict`);
- :func:`forcing_point`: the forcing terms with position feedback (reference
  :func:`teleprim.learning.reproduce.forcing`);
- :func:`dmp_step`: the exact step of Eq. 1 with the forcing term held (reference: the
  matrix exponential of the whole system, in the tests);
- :func:`agent_motion`: the motion part of a control step (forcing terms, :func:`dmp_step`,
  command); :func:`hold_in_bore`: the agent's axes held while the operator's peg is in a bore and
  the command would move it away from the bore's centre;
  :func:`agent_step`: the operator-axis update, the motion and the hold, in one call;
- :func:`operator_lags`: ``HumanSynchronized.operator_lags`` by the band (its GMR and its
  test); :func:`progress_lags`: by the band's progress, with its memory of the operator;
- :func:`window_argmax`: the clock window's best sample by a pruned coarse-to-fine search
  (reference: the argmax of :meth:`teleprim.sharing.clock.PhaseLikelihood.log_likelihood`
  over every sample); :func:`grid_log_likelihood`: that likelihood near its maximum
  (start-clock inference); :func:`all_far`, :func:`all_far_at`: the clock's "outside" test;
- :func:`phase_filter_step`: the default clock filter's predict/update over progress and pace
  (reference :func:`teleprim.sharing.phase_filter.filter_step`), with the evidence's fixed
  parts from :func:`filter_terms`; its evidence and weighing take their logarithms and
  exponentials in vectorised passes (:mod:`teleprim.numerics.vector_math`, within 1 ulp of
  numpy's, so the reference is met to rounding, not to the bit); :func:`filter_read_out`:
  its estimate and pace (reference :func:`teleprim.sharing.phase_filter.filter_read_out`).

Kernels that need many arrays take them as one tuple each, laid out by a NamedTuple
(:class:`GmrTables`, :class:`ForcingTables`, :class:`FrameTables`, :class:`StepTables`,
:class:`LagTables`, :class:`SegmentTables`, :class:`WindowTables`, :class:`FilterTables`) that the class owning the
arrays builds once; the kernels unpack it in the NamedTuple's field order. Callers pass
:func:`plain` of it: numba's dispatcher types a plain tuple in C but a NamedTuple in Python,
which costs microseconds per table on every call of a 1 kHz step. Compiled on first use and
cached on disk where numba can (:func:`teleprim.numerics.jit.kernel`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from teleprim.numerics.constants import COARSE_NATS, GMR_PRUNE, PRUNE_NATS, TWO_PI
from teleprim.numerics.jit import kernel, vector_kernel
from teleprim.numerics.vector_math import exp_into, log1p_into, log_into


def plain(tables: tuple) -> tuple:
    """``tables`` (a NamedTuple, possibly nested) as plain tuples, the form the kernels are
    called with (see the module docstring)."""
    return tuple(plain(v) if isinstance(v, tuple) else v for v in tables)


class GmrTables(NamedTuple):
    """One output's GMR given ``I`` inputs for a stack of ``D`` mixtures of ``K`` components
    (built by :meth:`teleprim.numerics.stacked.StackedRegressor.tables`).

    Attributes
    ----------
    log_const : array, shape (D, K)
        ``log prior + log normaliser`` of each component's input marginal.
    mu_in : array, shape (D, K, I)
    prec : array, shape (D, K, I, I)
        Cholesky factors of the input precisions (``y = diff @ prec``).
    mu_out, var_out : array, shape (D, K)
        Output mean and conditional variance per component.
    gain : array, shape (D, K, I)
        Regression of the output on the inputs per component.
    circ_in : array of bool, shape (I,)
        Inputs that are angles.
    var_last : array, shape (D, K)
        Each component's variance of the last input (the phase), for the pruning bound.
    """

    log_const: np.ndarray
    mu_in: np.ndarray
    prec: np.ndarray
    mu_out: np.ndarray
    gain: np.ndarray
    var_out: np.ndarray
    circ_in: np.ndarray
    var_last: np.ndarray


class ForcingTables(NamedTuple):
    """What :func:`forcing_point` needs of a model (built by
    :class:`teleprim.learning.reproduce.ForcingField`).

    Attributes
    ----------
    env, frc : GmrTables
        The envelope ``x_d | s`` and the forcing regression ``F_d | x_d, s`` (``F_d | s`` when
        ``phase_only``; ``env`` is then unused).
    band : float
        Half-width of the demonstrated band, in standard deviations.
    sign, slope_lo, slope_hi : array, shape (D,)
        Sign of each amplitude and the bounds of the feedback's secant slope.
    feedback : bool
        Condition on the position as well as on the phase.
    phase_only : bool
        The model's forcing terms depend on the phase alone (``dtw-dmp``).
    """

    env: GmrTables
    frc: GmrTables
    band: float
    sign: np.ndarray
    slope_lo: np.ndarray
    slope_hi: np.ndarray
    feedback: bool
    phase_only: bool


class FrameTables(NamedTuple):
    """An agent's spatial frame: ``x_model = model_goal + (x - goal) / scale``; all shape (D,)."""

    goal: np.ndarray
    scale: np.ndarray
    amplitude: np.ndarray
    model_goal: np.ndarray


class StepTables(NamedTuple):
    """The step of Eq. 1 and the command of an agent.

    Attributes
    ----------
    phi : array, shape (4,)
        The exact step matrix, row-major (:class:`teleprim.dmp.transform.DmpIntegrator`).
    inv_ab : float
        ``1 / (alpha_x beta_x)``.
    tau, gain : float
        Temporal scaling and the command's gain towards the DMP's position (1/s).
    limit : array, shape (D,)
        Velocity limit per axis (``<= 0``: none).
    hold_axis : int
        The axis of :func:`hold_in_bore` (the rig's insertion axis; ``-1``: no hold).
    hold_level : float
        Below it on ``hold_axis`` the peg is in a bore (the plate's surface).
    plane : int array, shape (2,)
        The plate's two axes.
    holes : array, shape (n_holes, 2)
        The bores' centres on ``plane`` (none: no hold).
    """

    phi: np.ndarray
    inv_ab: float
    tau: float
    gain: float
    limit: np.ndarray
    hold_axis: int
    hold_level: float
    plane: np.ndarray
    holes: np.ndarray


class LagTables(NamedTuple):
    """:func:`operator_lags`' fixed arguments, all shape (D,): the model's and the frame's goal,
    the frame's scale and its absolute value, and each axis's slack (half its spread, scaled)."""

    model_goal: np.ndarray
    frame_goal: np.ndarray
    frame_scale: np.ndarray
    abs_scale: np.ndarray
    slack: np.ndarray


class SegmentTables(NamedTuple):
    """:func:`progress_lags`' fixed arguments: each operator axis's demonstrated band (its mean
    in the slave's frame) cut at its prominent extremes into segments it moves along one way
    (built by :func:`teleprim.sharing.lag_tests.band_segments`).

    Attributes
    ----------
    at : array, shape (D, E)
        Each axis's extremes' progress (``[0, 1)``), ascending; a non-circular phase's first
        and last are the band's ends. Entries from ``n_extremes[d]`` on are padding.
    value : array, shape (D, E)
        The band's mean there.
    high : array, shape (D, E)
        1.0 where the extreme is a maximum, 0.0 a minimum (they alternate).
    n_extremes : array of int64, shape (D,)
        Extremes per axis; an axis with fewer than 2 is never tested.
    band : array, shape (D, G)
        The band's mean at progress ``g / G`` (circular) or ``g / (G - 1)``.
    zones : array, shape (D, 3)
        The top of the low zone, the bottom of the high zone and the midpoint between the
        axis's typical minimum and maximum: an operator *visits* an extreme of a kind by
        entering its zone after having been past the midpoint.
    circular : bool
    """

    at: np.ndarray
    value: np.ndarray
    high: np.ndarray
    n_extremes: np.ndarray
    band: np.ndarray
    zones: np.ndarray
    circular: bool


#: The human-synchronized clock's lag tests as the compiled session loop branches on them
#: (:data:`teleprim.sharing.lag_tests.LAG_TESTS`): none (``wait_for_operator=None``), the
#: band's (:func:`operator_lags`), the progress test (:func:`progress_lags`).
NO_LAG_TEST, LAG_BAND, LAG_PROGRESS = 0, 1, 2

#: :func:`progress_lags`' memory per axis (rows of its ``memory``, shape (D, 7)): the segment
#: the clock is in, the maxima and minima it has passed, the operator's visits to each kind,
#: and whether a visit to each kind would count (the operator has been past the midpoint).
LAG_SEGMENT, LAG_PASSED_HIGH, LAG_PASSED_LOW, LAG_VISITS_HIGH, LAG_VISITS_LOW, LAG_ARMED_HIGH, LAG_ARMED_LOW = range(7)


class FilterTables(NamedTuple):
    """The (progress, pace) filter's fixed arrays and settings (built by
    :class:`teleprim.sharing.phase_filter.PhaseFilter`; meanings as in
    :func:`teleprim.sharing.phase_filter.filter_predict` and
    :func:`~teleprim.sharing.phase_filter.filter_log_evidence`). ``mean``, ``var``, ``slope``:
    shape (D, G); ``shifts``, ``resume``, ``paces``: shape (R,); ``pos_noise2``,
    ``vel_floor2``: shape (D,)."""

    shifts: np.ndarray
    diffusion: float
    switch: float
    pause_in: float
    pause_out: float
    resume: np.ndarray
    circular: bool
    mean: np.ndarray
    var: np.ndarray
    slope: np.ndarray
    paces: np.ndarray
    duration: float
    pos_noise2: np.ndarray
    vel_floor2: np.ndarray
    vel_rel2: float
    nu: float
    weight: float
    measured: float = 0.0
    band_vel2: np.ndarray = np.zeros((0, 0))  # (D, G); empty: no band term
    band_deviation: float = 0.0  # > 0: the band term scaled by the operator's deviation, per update
    velocity_lag: float = 0.0  # s; > 0: the predicted velocity of a cell is the path's slope that long before it


class WindowTables(NamedTuple):
    """The clock's factorised ``(x_d, s)`` likelihood over ``D`` DOFs and ``K`` components (built
    by :class:`teleprim.sharing.clock.PhaseLikelihood`); arrays of shape (D, K).

    Attributes
    ----------
    mu_x, var_x : array
        Position mean and variance per component.
    log_cx : array
        ``log pi_k - 0.5 log(2 pi var_x)``.
    gain : array
        Regression of the phase on the position.
    mu_s, sd_s : array
        Phase mean and conditional standard deviation.
    log_norm_s : array
        ``-log(sd_s sqrt(2 pi))``.
    circular : bool
        The phase is an angle.
    """

    mu_x: np.ndarray
    var_x: np.ndarray
    log_cx: np.ndarray
    gain: np.ndarray
    mu_s: np.ndarray
    sd_s: np.ndarray
    log_norm_s: np.ndarray
    circular: bool


@kernel
def _nearest(du, circular):
    """``du``, or for angles the difference to the nearest copy (one comparison when
    ``|du| < 3 pi``, as for wrapped inputs and means)."""
    if circular:
        if abs(du) > 3 * math.pi:
            du -= TWO_PI * np.round(du / TWO_PI)
        if du > math.pi:
            du -= TWO_PI
        elif du < -math.pi:
            du += TWO_PI
    return du


@vector_kernel
def _phase_bounds(x_last, mu_last, log_const, var_last, circular, bound):
    """``bound[k] = log_const[k] - 0.5 v**2 / var_last[k]``, ``v`` the last input's difference
    to each component's mean (for angles, to its nearest copy, :func:`_nearest`): the upper
    bound of each component's log-weight in :func:`gmr_point`, in a loop of its own, over
    contiguous arrays, which LLVM vectorises."""
    for k in range(mu_last.shape[0]):
        v = _nearest(x_last - mu_last[k], circular)
        bound[k] = log_const[k] - 0.5 * v * v / var_last[k]


@kernel
def gmr_point(xin, t, mean, var, rows=None):
    """GMR of one output given ``I`` inputs, per stack entry, for ``P`` input rows.

    A Gaussian's quadratic form is at least that of its last input (the phase) alone, which
    bounds every log-weight cheaply: components bounded ``GMR_PRUNE`` below a weight reached
    are skipped (as the pruned E-step does), a few of the K are evaluated in full.

    Parameters
    ----------
    xin : array, shape (P, D, I)
    t : GmrTables
    mean, var : array, shape (P, D)
        Filled with the conditional mean and variance.
    rows : array of bool, shape (D,), optional
        Only these stack entries (the others' ``mean`` and ``var`` are left as they are; each
        entry's regression is its own, so those computed are the same bits). Default: all.
    """
    log_const, mu_in, prec, mu_out, gain, var_out, circ_in, var_last = t
    P, D, n_in = xin.shape
    K = log_const.shape[1]
    last = n_in - 1
    work = np.empty((4, K))  # one allocation, not four: a 1 kHz step makes a dozen of these calls
    lg = work[0]
    cm = work[1]
    bound = work[2]
    mu_last = work[3]
    small = np.empty((2, n_in))
    diff = small[0]
    xw = small[1]
    for d in range(D):
        if rows is not None:  # (numba compiles this test away for callers without rows)
            if not rows[d]:
                continue
        for k in range(K):  # contiguous, for the bound's loop
            mu_last[k] = mu_in[d, k, last]
        bound_at = np.nan
        b = 0
        for p in range(P):
            # Angles wrapped once into [0, 2pi): then a comparison per component finds the
            # nearest copy (means lie in [0, 2pi) too), cheaper than rounding every time.
            for i in range(n_in):
                xw[i] = xin[p, d, i]
                if circ_in[i]:
                    xw[i] -= TWO_PI * math.floor(xw[i] / TWO_PI)
            if not xw[last] == bound_at:  # rows at the same phase (forcing_point's) share the bound
                bound_at = xw[last]
                _phase_bounds(xw[last], mu_last, log_const[d], var_last[d], circ_in[last], bound)
                b = 0
                for k in range(1, K):
                    if bound[k] > bound[b]:
                        b = k
            top = -np.inf
            threshold = -np.inf
            for rank in range(2):
                for k in range(K):
                    if (rank == 0) != (k == b):
                        continue  # the best-bounded component first, then the others
                    if rank == 1 and bound[k] < threshold:
                        lg[k] = -np.inf
                        continue
                    for i in range(n_in):
                        diff[i] = _nearest(xw[i] - mu_in[d, k, i], circ_in[i])
                    q = 0.0
                    for j in range(n_in):
                        y = 0.0
                        for i in range(n_in):
                            y += diff[i] * prec[d, k, i, j]
                        q += y * y
                    c = mu_out[d, k]
                    for i in range(n_in):
                        c += gain[d, k, i] * diff[i]
                    cm[k] = c
                    lg[k] = log_const[d, k] - 0.5 * q
                    top = max(top, lg[k])
                threshold = top - GMR_PRUNE
            wsum = 0.0
            m = 0.0
            second = 0.0
            for k in range(K):
                if lg[k] == -np.inf:
                    continue
                w = math.exp(lg[k] - top)
                wsum += w
                m += w * cm[k]
                second += w * (var_out[d, k] + cm[k] * cm[k])
            m /= wsum
            mean[p, d] = m
            var[p, d] = max(second / wsum - m * m, 0.0)


@kernel
def _all_components(D, K):
    """Index lists that keep every one of K components for each of D DOFs (no pruning)."""
    all_k = np.empty((D, K), dtype=np.int64)
    for d in range(D):
        for k in range(K):
            all_k[d, k] = k
    return all_k, np.full(D, K, dtype=np.int64)


@kernel
def _log_sum_exp(buf, n, top):
    """``log(sum(exp(buf[:n])))`` given their largest, ``top``."""
    acc = 0.0
    for i in range(n):
        acc += math.exp(buf[i] - top)
    return top + math.log(acc)


@kernel
def _log_likelihood_at(u, log_c, rel, sd, keep, n_keep, circular, buf):
    """The kept components' log-likelihood at window position ``u``, summed over DOFs.

    Each term is computed once into ``buf`` (shape (K,)), then its log-sum-exp: the same
    arithmetic in the same order as computing it twice."""
    total = 0.0
    for d in range(log_c.shape[0]):
        top = -np.inf
        for n in range(n_keep[d]):
            k = keep[d, n]
            z = _nearest(u - rel[d, k], circular) / sd[d, k]
            t = log_c[d, k] - 0.5 * z * z
            buf[n] = t
            top = max(top, t)
        total += _log_sum_exp(buf, n_keep[d], top)
    return total


@kernel
def _upper_on(ua, ub, log_c, rel, sd, keep, n_keep, circular, buf):
    """An upper bound of :func:`_log_likelihood_at` over window positions ``[ua, ub]``: each
    kept term at its largest on the interval (at the point of the interval nearest its mean,
    on the circle for angles), then their log-sum-exp (which grows with every term)."""
    total = 0.0
    for d in range(log_c.shape[0]):
        top = -np.inf
        for n in range(n_keep[d]):
            k = keep[d, n]
            r = rel[d, k]
            gap = max(max(ua - r, r - ub), 0.0)
            if circular and gap > 0.0:
                gap = min(gap, max(max(ua - (r - TWO_PI), (r - TWO_PI) - ub), 0.0),
                          max(max(ua - (r + TWO_PI), (r + TWO_PI) - ub), 0.0))
            z = gap / sd[d, k]
            t = log_c[d, k] - 0.5 * z * z
            buf[n] = t
            top = max(top, t)
        total += _log_sum_exp(buf, n_keep[d], top)
    return total


@kernel
def window_argmax(x_op, t, s0, step, lookback, n_ahead, forward, prior_sd, log_extra):
    """Best sample of the clock window, by a pruned coarse-to-fine search.

    ``x_op`` (shape (D,)) is the operator's position on the DOFs of ``t`` (a
    :class:`WindowTables`).

    ``log_extra`` (shape (D, K)) is added to each component's constant factor: evidence that does
    not depend on the phase inside a component (the operator's velocity, see
    :meth:`teleprim.sharing.clock.PhaseLikelihood.velocity_factors`); zeros for none.

    The window's samples are ``s0 + sign * step * (i - lookback)`` for ``i = 0 .. lookback +
    n_ahead`` (``sign`` +1 if ``forward``); the log-prior is ``-0.5 ((i - lookback) step /
    prior_sd)^2``.

    Components that cannot lift a sample to within ``PRUNE_NATS`` of a value the posterior
    reaches are skipped. The log-posterior ``f`` is semi-concave: ``f'' >= -L`` with ``L`` the
    sum over DOFs of the largest kept ``1 / sd_s^2`` plus ``1 / prior_sd^2``. So near any local
    maximum ``s*``, ``f(s) >= f(s*) - L (s - s*)^2 / 2``. On a coarse sub-grid of spacing ``h``
    the point nearest the best ``s*`` is within ``eps = L h^2 / 8`` of ``f(s*)``; every coarse
    point within ``eps`` of the coarse maximum is refined on the full grid over ``±h``, which
    contains the full grid's best sample: the same answer as the argmax over every sample.
    The refinement is a branch and bound over runs of samples (a run whose upper bound,
    :func:`_upper_on` plus the prior at its best, is below a value reached is skipped, the
    others are split at their middle sample): the same sample and the same values as
    evaluating every refined sample, for about a hundred evaluations instead of ``M K``.

    Returns
    -------
    best : int
        Index ``i`` of the best sample.
    f_best, f_zero : float
        Log-posterior at the best sample and at the clock itself (``i = lookback``).
    """
    mu_x, var_x, log_cx, gain, mu_s, sd_s, log_norm_s, circular = t
    prune, coarse_nats = PRUNE_NATS, COARSE_NATS
    D, K = mu_x.shape
    M = lookback + n_ahead + 1
    width = step * (M - 1)
    # Window position j runs along the phase: j = i going forward, j = M - 1 - i going back.
    log_c = np.empty((D, K))
    rel = np.empty((D, K))
    peak = np.empty((D, K))
    start = s0 - lookback * step if forward else s0 - n_ahead * step
    for d in range(D):
        for k in range(K):
            dx = x_op[d] - mu_x[d, k]
            log_c[d, k] = log_cx[d, k] - 0.5 * dx * dx / var_x[d, k] + log_norm_s[d, k] + log_extra[d, k]
            r = mu_s[d, k] + gain[d, k] * dx - start
            if circular:
                r = r - TWO_PI * math.floor(r / TWO_PI)
                if r > 0.5 * (width + TWO_PI):
                    r -= TWO_PI
            rel[d, k] = r
            gap = max(max(-r, r - width), 0.0)
            g = gap / sd_s[d, k]
            peak[d, k] = log_c[d, k] - 0.5 * g * g
    # Prior in window positions: zero at the clock's own sample.
    j_zero = lookback if forward else n_ahead
    inv_prior = step / prior_sd

    def prior(j):
        a = (j - j_zero) * inv_prior
        return -0.5 * a * a

    # A value the posterior reaches: at the samples nearest each DOF's best component.
    all_k, n_all = _all_components(D, K)
    buf = np.empty(K)
    reached = -np.inf
    for d in range(D):
        b = 0
        for k in range(1, K):
            if peak[d, k] > peak[d, b]:
                b = k
        pos = min(max(rel[d, b], 0.0), width)
        j = round(pos / step)
        j = min(max(j, 0), M - 1)
        v = prior(j) + _log_likelihood_at(step * j, log_c, rel, sd_s, all_k, n_all, circular, buf)
        reached = max(reached, v)
    upper = np.empty(D)
    for d in range(D):
        top = -np.inf
        for k in range(K):
            top = max(top, peak[d, k])
        acc = 0.0
        for k in range(K):
            acc += math.exp(peak[d, k] - top)
        upper[d] = top + math.log(acc)
    total_upper = upper.sum()
    keep = np.empty((D, K), dtype=np.int64)
    n_keep = np.zeros(D, dtype=np.int64)
    curvature = 1.0 / (prior_sd * prior_sd)
    for d in range(D):
        others = total_upper - upper[d]
        best_k = 0
        worst_var = np.inf
        for k in range(K):
            if peak[d, k] > peak[d, best_k]:
                best_k = k
            if peak[d, k] + others >= reached - prune:
                keep[d, n_keep[d]] = k
                n_keep[d] += 1
        if n_keep[d] == 0:
            keep[d, 0] = best_k
            n_keep[d] = 1
        for n in range(n_keep[d]):
            v = sd_s[d, keep[d, n]] ** 2
            worst_var = min(worst_var, v)
        curvature += 1.0 / worst_var
    # Coarse pass, then the full grid around every coarse point that could hide the best.
    h = math.sqrt(8.0 * coarse_nats / curvature)
    c = int(max(1.0, min(h / step, M // 8)))
    best_j = 0
    f_best = -np.inf
    if M < 64 or c < 2:
        for j in range(M):
            v = prior(j) + _log_likelihood_at(step * j, log_c, rel, sd_s, keep, n_keep, circular, buf)
            if v > f_best:
                f_best, best_j = v, j
    else:
        n_coarse = (M - 1) // c + 1
        extra = 1 if (n_coarse - 1) * c != M - 1 else 0
        cj = np.empty(n_coarse + extra, dtype=np.int64)
        fc = np.empty(n_coarse + extra)
        for n in range(n_coarse):
            cj[n] = n * c
        if extra:
            cj[n_coarse] = M - 1
        f_max = -np.inf
        for n in range(cj.size):
            fc[n] = prior(cj[n]) + _log_likelihood_at(step * cj[n], log_c, rel, sd_s, keep, n_keep, circular, buf)
            f_max = max(f_max, fc[n])
        eps = curvature * (c * step) ** 2 / 8.0 + 1e-9 * (1.0 + abs(f_max))
        # The full grid over ±c around every coarse point within eps of the best: its best
        # sample (the earliest of equal ones) by branch and bound. A run of samples whose
        # upper bound (the prior at its best plus _upper_on) is below a value reached cannot
        # hold it; the others are split at their middle sample. The best coarse point is in
        # the refined set and starts as the value reached: the same answer as evaluating
        # every refined sample, for a fraction of the evaluations.
        for n in range(cj.size):
            if fc[n] == f_max:
                f_best, best_j = fc[n], cj[n]
                break
        stack = np.empty((2 * cj.size + 128, 2), dtype=np.int64)
        sp = 0
        done_to = -1  # refined positions are contiguous runs: skip what is already done
        for n in range(cj.size):
            if fc[n] < f_max - eps:
                continue
            lo_j = max(cj[n] - c, done_to + 1)
            hi_j = min(cj[n] + c, M - 1)
            if lo_j <= hi_j:
                stack[sp, 0], stack[sp, 1] = lo_j, hi_j
                sp += 1
            done_to = max(done_to, hi_j)
        while sp > 0:
            sp -= 1
            a, b = stack[sp, 0], stack[sp, 1]
            if b - a < 3:
                for j in range(a, b + 1):
                    v = prior(j) + _log_likelihood_at(step * j, log_c, rel, sd_s, keep, n_keep, circular, buf)
                    if v > f_best or (v == f_best and j < best_j):
                        f_best, best_j = v, j
                continue
            jp = min(max(j_zero, a), b)
            bound = prior(jp) + _upper_on(step * a, step * b, log_c, rel, sd_s, keep, n_keep, circular, buf)
            if bound < f_best - 1e-9 * (1.0 + abs(f_best)):
                continue
            mid = (a + b) // 2
            v = prior(mid) + _log_likelihood_at(step * mid, log_c, rel, sd_s, keep, n_keep, circular, buf)
            if v > f_best or (v == f_best and mid < best_j):
                f_best, best_j = v, mid
            if sp + 2 > stack.shape[0]:  # cannot happen (depth log2 M per run); be safe
                grown = np.empty((2 * stack.shape[0], 2), dtype=np.int64)
                grown[:sp] = stack[:sp]
                stack = grown
            stack[sp, 0], stack[sp, 1] = mid + 1, b
            stack[sp + 1, 0], stack[sp + 1, 1] = a, mid - 1
            sp += 2
    f_zero = prior(j_zero) + _log_likelihood_at(step * j_zero, log_c, rel, sd_s, keep, n_keep, circular, buf)
    best_i = best_j if forward else M - 1 - best_j
    return best_i, f_best, f_zero


@kernel
def forcing_point(x_model, s, t, out, rows=None):
    """Forcing terms at one model-frame position ``x_model`` (shape (D,)) and phase ``s`` into
    ``out`` (shape (D,)); ``t`` is a :class:`ForcingTables`.

    The envelope ``x_d | s`` gives the demonstrated band; the position is clipped into it, and
    the forcing regression at the clipped position and at the band's centre gives a secant
    slope, bounded by ``slope_lo``/``slope_hi``, applied to the offset (see
    :mod:`teleprim.learning.reproduce`). Without ``feedback``: the regression at the centre.
    ``rows`` (bool, shape (D,)): only these axes (each axis's regression is its own, so those
    computed are the same bits); the others' ``out`` is 0. Default: all.
    """
    env, frc, band, sign, slope_lo, slope_hi, feedback, phase_only = t
    D = x_model.shape[0]
    s_in = np.empty((1, D, 1))
    s_in[:] = s
    if phase_only:
        F0 = np.empty((1, D))
        F0v = np.empty((1, D))
        gmr_point(s_in, frc, F0, F0v, rows)
        for d in range(D):
            out[d] = F0[0, d] if rows is None or rows[d] else 0.0
        return
    xbar = np.empty((1, D))
    var = np.empty((1, D))
    gmr_point(s_in, env, xbar, var, rows)
    n = 2 if feedback else 1
    both = np.zeros((n, D, 2))
    xc = np.zeros(D)
    for d in range(D):
        if rows is not None:
            if not rows[d]:
                continue
        half = band * math.sqrt(var[0, d])
        xc[d] = min(max(x_model[d], xbar[0, d] - half), xbar[0, d] + half)
        both[0, d, 0] = xc[d] if feedback else xbar[0, d]
        both[0, d, 1] = s
        if feedback:
            both[1, d, 0] = xbar[0, d]
            both[1, d, 1] = s
    F = np.empty((n, D))
    Fv = np.empty((n, D))
    gmr_point(both, frc, F, Fv, rows)
    for d in range(D):
        if rows is not None:
            if not rows[d]:
                out[d] = 0.0
                continue
        if not feedback:
            out[d] = F[0, d]
            continue
        dx = xc[d] - xbar[0, d]
        slope = 0.0
        if abs(dx) > 1e-12:
            slope = min(max((F[0, d] - F[1, d]) / dx * sign[d], slope_lo[d]), slope_hi[d])
        out[d] = F[1, d] + sign[d] * slope * dx


@kernel
def dmp_step(x, v, F, goal, amplitude, phi, inv_ab, x_out, v_out):
    """The exact step of Eq. 1 with ``F`` held over it, per DOF, into ``x_out``, ``v_out``.

    With ``F`` constant the system is linear with equilibrium ``x* = goal + amplitude F /
    (alpha_x beta_x)``; the deviation ``[x - x*, v]`` moves by the step matrix ``phi`` (the
    matrix exponential, 4 values row-major; :class:`teleprim.dmp.transform.DmpIntegrator`).
    All arrays shape (D,); ``inv_ab = 1 / (alpha_x beta_x)``.

    Returns
    -------
    bool
        Every new value is finite.
    """
    finite = True
    for d in range(x.shape[0]):
        x_eq = goal[d] + amplitude[d] * F[d] * inv_ab
        e = x[d] - x_eq
        x_out[d] = x_eq + phi[0] * e + phi[1] * v[d]
        v_out[d] = phi[2] * e + phi[3] * v[d]
        if not (math.isfinite(x_out[d]) and math.isfinite(v_out[d])):
            finite = False
    return finite


@kernel
def grid_log_likelihood(x_op, t, s_grid, out):
    """``sum_d log p(x_d, s)`` at every phase of ``s_grid`` (start-clock inference) into ``out``.

    ``t`` is a :class:`WindowTables`. Components whose constant factor (their best value at any
    phase) cannot lift a phase to within ``PRUNE_NATS`` of a value reached on the grid are
    skipped, as in :func:`window_argmax`; values are exact near the maximum, lower bounds
    elsewhere.
    """
    mu_x, var_x, log_cx, gain, mu_s, sd_s, log_norm_s, circular = t
    prune = PRUNE_NATS
    D, K = mu_x.shape
    G = s_grid.shape[0]
    log_c = np.empty((D, K))
    m = np.empty((D, K))
    upper = np.empty(D)
    for d in range(D):
        top = -np.inf
        for k in range(K):
            dx = x_op[d] - mu_x[d, k]
            log_c[d, k] = log_cx[d, k] - 0.5 * dx * dx / var_x[d, k] + log_norm_s[d, k]
            m[d, k] = mu_s[d, k] + gain[d, k] * dx
            top = max(top, log_c[d, k])
        acc = 0.0
        for k in range(K):
            acc += math.exp(log_c[d, k] - top)
        upper[d] = top + math.log(acc)

    def term(d, k, s):
        du = s - m[d, k]
        if circular:
            du -= TWO_PI * np.round(du / TWO_PI)
        z = du / sd_s[d, k]
        return log_c[d, k] - 0.5 * z * z

    def total_at(s, keep, n_keep):
        tot = 0.0
        for d in range(D):
            top = -np.inf
            for n in range(n_keep[d]):
                v = term(d, keep[d, n], s)
                top = max(top, v)
            acc = 0.0
            for n in range(n_keep[d]):
                acc += math.exp(term(d, keep[d, n], s) - top)
            tot += top + math.log(acc)
        return tot

    all_k, n_all = _all_components(D, K)
    # A value reached: at each DOF's best component's conditional mean (nearest grid phase).
    reached = -np.inf
    for d in range(D):
        b = 0
        for k in range(1, K):
            if log_c[d, k] > log_c[d, b]:
                b = k
        best_g, best_dist = 0, np.inf
        for g in range(G):
            du = s_grid[g] - m[d, b]
            if circular:
                du -= TWO_PI * np.round(du / TWO_PI)
            if abs(du) < best_dist:
                best_dist, best_g = abs(du), g
        v = total_at(s_grid[best_g], all_k, n_all)
        reached = max(reached, v)
    total_upper = upper.sum()
    keep = np.empty((D, K), dtype=np.int64)
    n_keep = np.zeros(D, dtype=np.int64)
    for d in range(D):
        others = total_upper - upper[d]
        for k in range(K):
            if log_c[d, k] + others >= reached - prune:
                keep[d, n_keep[d]] = k
                n_keep[d] += 1
    for g in range(G):
        out[g] = total_at(s_grid[g], keep, n_keep)


@kernel
def all_far(x_op, mu_x, var_x, threshold2):
    """True when every DOF ``d`` has ``(x_d - mu_dk)^2 / var_dk > threshold2`` for every ``k``."""
    D, K = mu_x.shape
    for d in range(D):
        for k in range(K):
            dx = x_op[d] - mu_x[d, k]
            if dx * dx <= threshold2 * var_x[d, k]:
                return False
    return True


@kernel
def all_far_at(position, dofs, mu_x, var_x, threshold2):
    """:func:`all_far` of ``position[dofs]`` (the full position: no gathered copy per cycle)."""
    K = mu_x.shape[1]
    for i in range(dofs.shape[0]):
        if dofs[i] < 0 or dofs[i] >= position.shape[0]:
            raise IndexError("a DOF index outside the position")  # as the gathered copy would
    for i in range(dofs.shape[0]):
        x = position[dofs[i]]
        for k in range(K):
            dx = x - mu_x[i, k]
            if dx * dx <= threshold2 * var_x[i, k]:
                return False
    return True


@kernel
def first_departure(path, i, n, band, circular):
    """The first of the ``n`` grid samples from ``i`` on (rhythmic: the grid wraps, its last
    column ``G`` = ``path.shape[1] - 1`` being the first's) where some axis's ``path`` (D, G + 1)
    is more than ``band`` (D,) from its value at ``i``; ``n`` if none. The lead's target
    (``ClockEstimator._still_until``); the reference is
    :func:`teleprim.sharing.clock.first_departure_reference` (numpy), the same comparisons."""
    D = path.shape[0]
    G = path.shape[1] - 1
    for k in range(n):
        j = (i + k) % G if circular else i + k
        for d in range(D):
            if abs(path[d, j] - path[d, i]) > band[d]:
                return k
    return n


@kernel
def remainder(x, m):
    """``np.mod(x, m)`` for ``m > 0`` (numpy's remainder: ``fmod``, then ``+ m`` for a negative
    one, and zero as ``+0.0``): a rhythmic phase's or progress's wrap inside a kernel."""
    r = np.fmod(x, m)
    if r != 0.0:
        if r < 0.0:
            r += m
    else:
        r = 0.0
    return r


@kernel
def next_bottom(bottoms, count, d, u, within, circular):
    """Progress (unwrapped) of axis ``d``'s first gated bottom at ``u`` or after it, up to
    ``u + within`` (NaN: none): ``TurnGate.next_bottom``, over the gate's bottoms ``bottoms``
    (D, K), each axis's first ``count[d]`` (the reference, ``tests/test_compiled_session.py``)."""
    u1 = u + within
    n = math.floor(u) if circular else 0.0
    while n <= u1:
        for k in range(count[d]):
            p = bottoms[d, k] + n
            if u <= p and p <= u1:
                return p
        if not circular:
            break
        n += 1.0
    return math.nan


@kernel
def descent_bottom(path, i, k, u1, band, allowance, bottoms, count, circular):
    """The lead's descent (:func:`still_progress`): the progress (unwrapped) of the gated
    bottom that
    the mean path ``path`` (D, G + 1) descends to from its departure ``k`` samples after
    sample ``i`` (progress ``u1`` just before it), on the axes that depart downwards there (the
    furthest when several do), the way there nowhere higher than ``allowance`` times the axis's
    ``band`` above its lowest so far; NaN where there is none. The gate's bottoms as
    :func:`next_bottom`'s. The reference is
    :func:`teleprim.sharing.clock.descent_bottom_reference` (numpy)."""
    D = path.shape[0]
    G = path.shape[1] - 1
    j = (i + k) % G if circular else i + k
    out = math.nan
    for d in range(D):
        if not path[d, j] - path[d, i] < -band[d]:
            continue  # not departing downwards on this axis
        p = next_bottom(bottoms, count, d, u1, 0.5, circular)
        if p != p:
            continue
        n = int(np.rint((p - u1) * G)) + 1  # Python's round: half to even
        low = math.inf
        climb = -math.inf
        for m in range(n):
            c = (j + m) % G if circular else min(j + m, G)
            x = path[d, c]
            low = x if x < low else low
            climb = max(climb, x - low)
        if n > 0 and climb <= allowance * band[d]:
            out = p if out != out else max(out, p)
    return out


@kernel
def still_progress(u0, path, band, allowance, descent, bottoms, count, circular):
    """``ClockEstimator._still_until`` in progress: how far (a fraction of the movement) ahead of
    progress ``u0`` the mean path ``path`` (D, G + 1; 1 + G samples over the movement) stays
    within ``band`` (D,) of its value there (within half a cycle where ``circular``); with
    ``descent``, where that departure is a descent into a gated bottom
    (:func:`descent_bottom`, ``allowance`` and the gate's ``bottoms``, ``count``), the bottom."""
    G = path.shape[1] - 1
    i = int(np.rint(u0 * G))  # Python's round: half to even
    n = G // 2 if circular else G + 1 - i
    k = first_departure(path, i, n, band, circular)
    du = max(k - 1, 0) / G
    if descent and k < n:
        bottom = descent_bottom(path, i, k, u0 + du, band, allowance, bottoms, count, circular)
        if bottom == bottom:
            du = bottom - u0 if bottom - u0 > du else du
    return du


@kernel
def row_sums(a, out):
    """``a.sum(axis=1)`` of a C-contiguous (G, R) array into ``out`` (G,), in numpy's own order
    (its pairwise summation along each row: for ``R <= 128`` eight running sums, as
    :func:`_block_sum`, kept in registers; longer rows by :func:`_pairwise_sum`); the filter's
    progress marginal (:func:`teleprim.sharing.phase_filter.marginal_and_box`), whose numpy
    sum cost ~25 µs an update. ``tests/test_compiled.py`` checks it against ``np.sum``."""
    G, R = a.shape
    flat = a.reshape(G * R)
    for g in range(G):
        lo = g * R
        if R > 128:
            out[g] = _pairwise_sum(flat, lo, R)
        elif R < 8:
            res = 0.0
            for i in range(lo, lo + R):
                res += flat[i]
            out[g] = res
        else:
            r0, r1, r2, r3 = flat[lo], flat[lo + 1], flat[lo + 2], flat[lo + 3]
            r4, r5, r6, r7 = flat[lo + 4], flat[lo + 5], flat[lo + 6], flat[lo + 7]
            i = 8
            while i < R - R % 8:
                r0 += flat[lo + i]
                r1 += flat[lo + i + 1]
                r2 += flat[lo + i + 2]
                r3 += flat[lo + i + 3]
                r4 += flat[lo + i + 4]
                r5 += flat[lo + i + 5]
                r6 += flat[lo + i + 6]
                r7 += flat[lo + i + 7]
                i += 8
            res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
            while i < R:
                res += flat[lo + i]
                i += 1
            out[g] = res


@kernel
def agent_motion(x, v, position, driven, s, frame, forcing, step, cmd):
    """One motion step of an agent: forcing terms at the clock, Eq. 1 over ``dt``, command.

    ``x``, ``v`` (the DMP state, shape (D,)) are updated in place on the ``driven`` axes
    (unless the step is not finite), and ``cmd`` receives ``tau v + gain (x - position)`` on
    those axes, 0 elsewhere, clipped to ``±limit`` (``limit <= 0``: no limit). ``frame`` is a
    :class:`FrameTables`, ``forcing`` a :class:`ForcingTables`, ``step`` a :class:`StepTables`.

    Returns
    -------
    float
        The largest ``|x - position|`` over the driven axes (the tracking error).
    """
    f_goal, f_scale, f_amp, model_goal = frame
    phi, inv_ab, tau, gain, limit = step[0], step[1], step[2], step[3], step[4]
    D = x.shape[0]
    xm = np.empty(D)
    for d in range(D):
        xm[d] = model_goal[d] + (x[d] - f_goal[d]) / f_scale[d]
    F = np.empty(D)
    forcing_point(xm, s, forcing, F, driven)  # an axis the agent does not drive needs none
    xn = np.empty(D)
    vn = np.empty(D)
    finite = dmp_step(x, v, F, f_goal, f_amp, phi, inv_ab, xn, vn)
    lead_max = 0.0
    for d in range(D):
        if not driven[d]:
            cmd[d] = 0.0
            continue
        if finite:
            x[d], v[d] = xn[d], vn[d]
        lead = x[d] - position[d]
        c = tau * v[d] + gain * lead
        if not math.isfinite(c):
            c = 0.0
        if limit[d] > 0:
            c = min(max(c, -limit[d]), limit[d])
        cmd[d] = c
        if math.isfinite(lead):
            lead_max = max(lead_max, abs(lead))
    return lead_max


@kernel
def hold_in_bore(x, v, cmd, position, follow, driven, axis, level, plane, holes):
    """While the operator holds the peg in a bore, the agent does not drag it out sideways.

    When ``axis`` (``>= 0``) is the operator's (``follow``) and ``position`` there is below
    ``level``, the tip is below the plate's surface, so in the bore whose centre (``holes``,
    on the ``plane`` axes) is nearest. If the agent's command ``cmd`` then moves the peg away
    from that centre, every ``driven`` axis gets the slave's position at rest as its DMP
    state (``x``, ``v``) and a zero command, as a coupled halt does; the agent goes on from
    there once the operator has lifted the peg out. Such a command could only press the peg
    into the bore's wall (a collision), or drag it out before the operator has. A command
    towards the centre goes on: the agent is still centring a peg the operator lowered early.
    Nothing while autonomous (``follow`` all False): the agent's own motion then lifts it.

    Returns
    -------
    bool
        Whether the axes were held.
    """
    if axis < 0 or holes.shape[0] == 0 or not follow[axis] or not position[axis] < level:
        return False
    a, b = plane[0], plane[1]
    near, best = 0, np.inf
    for h in range(holes.shape[0]):
        da, db = position[a] - holes[h, 0], position[b] - holes[h, 1]
        d2 = da * da + db * db
        if d2 < best:
            near, best = h, d2
    away = 0.0
    if driven[a]:
        away += (position[a] - holes[near, 0]) * cmd[a]
    if driven[b]:
        away += (position[b] - holes[near, 1]) * cmd[b]
    if not away > 0.0:
        return False
    for d in range(x.shape[0]):
        if driven[d]:
            x[d] = position[d]
            v[d] = 0.0
            cmd[d] = 0.0
    return True


@kernel
def agent_step(x, v, last, position, follow, dt_tau, driven, s, frame, forcing, step, cmd):
    """A control step's state update and motion in one call (``_Agent.step`` between its checks
    and its clock).

    First the operator's axes (``follow``; all False when autonomous): ``v = (position -
    last) / dt_tau``, ``x = position`` there; then ``last`` receives ``position``; then
    :func:`agent_motion` with the other arguments; then :func:`hold_in_bore` with ``step``'s
    hold axis, level, plane and holes.

    Returns
    -------
    float
        The largest ``|x - position|`` over the driven axes (the tracking error; 0 when held).
    """
    D = x.shape[0]
    for d in range(D):
        if follow[d]:
            v[d] = (position[d] - last[d]) / dt_tau
            x[d] = position[d]
    for d in range(D):
        last[d] = position[d]
    lead_max = agent_motion(x, v, position, driven, s, frame, forcing, step, cmd)
    if hold_in_bore(x, v, cmd, position, follow, driven, step[5], step[6], step[7], step[8]):
        return 0.0
    return lead_max


@kernel
def operator_lags(xin, env, mean, var, position, follow, lag, wait):
    """``HumanSynchronized.operator_lags`` after its phases.

    :func:`gmr_point` of the envelope ``env`` (a :class:`GmrTables`) at the phases ``xin``
    (shape (2, D, 1): now and 10 ms on) into ``mean``, ``var`` (2, D) on the operator's axes
    (``follow``; the others' rows are left as they are), then per operator axis
    (``follow``): the band's centre and sd in the slave's frame, where it moves, and whether
    ``position`` is more than ``wait sd + slack`` from the centre on the side the band moves
    away from (``lag`` a :class:`LagTables`).

    Returns
    -------
    bool
        True when some operator axis lags.
    """
    model_goal, frame_goal, frame_scale, abs_scale, slack = lag
    gmr_point(xin, env, mean, var, follow)  # the operator's axes only: the others are not read
    lags = False
    for d in range(position.shape[0]):
        if not follow[d]:
            continue
        centre = frame_goal[d] + (mean[0, d] - model_goal[d]) * frame_scale[d]
        moving = (mean[1, d] - mean[0, d]) * frame_scale[d]
        sd = math.sqrt(var[0, d]) * abs_scale[d]
        off = position[d] - centre
        margin = wait * sd + slack[d]
        if off * moving < 0 and abs(off) > margin:
            lags = True
    return lags


@kernel
def segment_at(at, n, u, circular):
    """The segment (the index of the extreme it starts at) of ``at[:n]`` (ascending) that
    holds progress ``u``: before the first extreme a circular band is in the last segment."""
    j = -1
    for i in range(n):
        if at[i] <= u:
            j = i
    if j < 0:
        j = n - 1 if circular else 0
    return j


@kernel
def progress_lags(u, position, follow, segments, memory, fraction):
    """``HumanSynchronized.operator_lags`` by the band's progress (``lag_test="progress"``).

    Per operator axis (``follow``) with two extremes or more (``segments`` a
    :class:`SegmentTables`): the clock at progress ``u`` is in a segment from extreme ``e0``
    towards ``e1``; the band has come a fraction ``beta`` of the way (clipped to [0, 1]) and
    the operator's position ``pi``. The axis lags when ``beta - pi > fraction``, unless the
    operator has already visited the extreme the band is heading to, more often than the
    clock has passed extremes of that kind: an operator who did the hole ahead of the agent,
    now back up, is ahead, not behind. ``memory`` (shape (D, 7), see :data:`LAG_SEGMENT`) is
    updated in place: each call is one observation of the operator.

    Returns
    -------
    bool
        True when some operator axis lags.
    """
    at, value, high, n_extremes, band, zones, circular = segments
    G = band.shape[1]
    lags = False
    for d in range(position.shape[0]):
        n = n_extremes[d]
        if not follow[d] or n < 2:
            continue
        p = position[d]
        # The operator's visits: entering a zone counts once per pass beyond the midpoint.
        if p < zones[d, 2]:
            memory[d, LAG_ARMED_HIGH] = 1.0
        if p > zones[d, 2]:
            memory[d, LAG_ARMED_LOW] = 1.0
        if p >= zones[d, 1] and memory[d, LAG_ARMED_HIGH] != 0.0:
            memory[d, LAG_ARMED_HIGH] = 0.0
            memory[d, LAG_VISITS_HIGH] = min(memory[d, LAG_VISITS_HIGH] + 1.0, memory[d, LAG_PASSED_HIGH] + 1.0)
        if p <= zones[d, 0] and memory[d, LAG_ARMED_LOW] != 0.0:
            memory[d, LAG_ARMED_LOW] = 0.0
            memory[d, LAG_VISITS_LOW] = min(memory[d, LAG_VISITS_LOW] + 1.0, memory[d, LAG_PASSED_LOW] + 1.0)
        # The clock's passages of extremes (it only moves on).
        j = segment_at(at[d], n, u, circular)
        if j != int(memory[d, LAG_SEGMENT]):
            passed = LAG_PASSED_HIGH if high[d, j] != 0.0 else LAG_PASSED_LOW
            visits = LAG_VISITS_HIGH if high[d, j] != 0.0 else LAG_VISITS_LOW
            memory[d, passed] += 1.0
            # An operator who never reached an extreme the clock passed is one behind at most.
            memory[d, visits] = max(memory[d, visits], memory[d, passed] - 1.0)
            memory[d, LAG_SEGMENT] = j
        k = j + 1
        if k == n:
            if not circular:
                continue  # past the last extreme: the movement's end
            k = 0
        if high[d, k] != 0.0:
            if memory[d, LAG_VISITS_HIGH] > memory[d, LAG_PASSED_HIGH]:
                continue
        elif memory[d, LAG_VISITS_LOW] > memory[d, LAG_PASSED_LOW]:
            continue
        # The band's mean at u, linear between grid points.
        x = u * G if circular else u * (G - 1)
        g = int(math.floor(x))
        f = x - g
        if circular:
            g = g % G
            m = band[d, g] * (1.0 - f) + band[d, (g + 1) % G] * f
        elif g >= G - 1:
            m = band[d, G - 1]
        else:
            m = band[d, g] * (1.0 - f) + band[d, g + 1] * f
        e0, e1 = value[d, j], value[d, k]
        beta = (m - e0) / (e1 - e0)
        beta = 0.0 if beta < 0.0 else (1.0 if beta > 1.0 else beta)
        if beta - (p - e0) / (e1 - e0) > fraction:
            lags = True
    return lags


@vector_kernel
def _add_shifted(b, kk, w, circular, out):
    """``out`` += ``w b`` moved ``kk`` (>= 0) bins along (one of :func:`_shift_col`'s two)."""
    G = b.shape[0]
    if circular:
        kk = kk % G
        for g in range(G - kk):  # the wrap without a modulo per element (its cost)
            out[g + kk] += w * b[g]
        for g in range(G - kk, G):
            out[g + kk - G] += w * b[g]
    else:
        kk = min(kk, G - 1)
        for g in range(G - kk):
            out[g + kk] += w * b[g]
        for g in range(G - kk, G):  # past the end: onto the last bin, in the same order
            out[G - 1] += w * b[g]


@vector_kernel
def _shift_col(b, bins, circular, out):
    """``b`` (shape (G,)) moved ``bins`` (>= 0) along into ``out`` (shape (G,), not ``b``)
    (:func:`teleprim.sharing.phase_filter._shift`): its floor's share, then the next bin's."""
    k = math.floor(bins)
    f = bins - k
    for g in range(b.shape[0]):
        out[g] = 0.0
    if 1.0 - f != 0.0:
        _add_shifted(b, k, 1.0 - f, circular, out)
    if f != 0.0:
        _add_shifted(b, k + 1, f, circular, out)


@kernel
def _normalise(out):
    """Scale a 2-D belief in place to sum to one."""
    total = 0.0
    for g in range(out.shape[0]):
        for j in range(out.shape[1]):
            total += out[g, j]
    for g in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[g, j] /= total


@vector_kernel
def box_sums(pu, w, circular, out):
    """``out[g]`` = the sum of ``pu[g - w .. g + w]`` (shape (G,), ``G >= 2 w + 1``), rhythmic
    grids wrapping, others without the bins past their ends: the read-out's box-smoothed
    marginal (:func:`teleprim.sharing.phase_filter.marginal_and_box`, whose numpy reference
    is ``np.convolve``; its dot products are BLAS's, in another order, so the two agree to
    rounding, not to the bit). Each sum runs over its window in order, offset by offset, so
    that the loop over ``g`` vectorises."""
    G = pu.shape[0]
    ext = np.zeros(G + 2 * w)
    for g in range(G):
        ext[w + g] = pu[g]
    if circular:
        for i in range(w):
            ext[i] = pu[G - w + i]
            ext[w + G + i] = pu[i]
    for g in range(G):
        out[g] = 0.0
    for i in range(2 * w + 1):
        for g in range(G):
            out[g] += ext[g + i]


@kernel
def cluster_extent(box, g, floor, reach, circular):
    """How far the belief's main cluster runs from bin ``g``: the steps ``lo`` back and ``hi``
    on (each at most ``reach``) while ``box`` (shape (G,)) stays above ``floor``; rhythmic
    (``circular``) grids wrap, others stop at their ends. Only comparisons: the same answer as
    the reference :func:`teleprim.sharing.phase_filter.cluster_extent` (a Python loop that cost
    most of the filter's read-out)."""
    G = box.shape[0]
    hi = 0
    while hi < reach:
        n = g + hi + 1
        if circular:
            n %= G
        elif n >= G:
            break
        if not box[n] > floor:
            break
        hi += 1
    lo = 0
    while lo < reach:
        n = g - lo - 1
        if circular:
            n %= G
        elif n < 0:
            break
        if not box[n] > floor:
            break
        lo += 1
    return lo, hi


@kernel
def _block_sum(a, lo, n):
    """``a[lo:lo + n].sum()`` for ``n <= 128`` in numpy's order (8 running sums)."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r = np.empty(8)
    for j in range(8):
        r[j] = a[lo + j]
    i = 8
    while i < n - n % 8:
        for j in range(8):
            r[j] += a[lo + i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@kernel
def _pairwise_sum(a, lo, n):
    """``a[lo:lo + n].sum()`` in numpy's own order (its pairwise summation: blocks of at most
    128 by :func:`_block_sum`, halves above, split at a multiple of 8), so that
    :func:`filter_read_out` gives the bits of its numpy reference (``tests/test_phase_filter.py``
    checks it against ``np.sum``). numpy's recursion walked with an explicit stack: numba's
    cached recursive functions crash when loaded from the cache."""
    if n <= 128:
        return _block_sum(a, lo, n)
    f_lo = np.empty(64, dtype=np.int64)
    f_n = np.empty(64, dtype=np.int64)
    f_stage = np.empty(64, dtype=np.int64)
    vals = np.empty(64)
    top, nv = 1, 0
    f_lo[0], f_n[0], f_stage[0] = lo, n, 0
    while top > 0:
        flo, fn = f_lo[top - 1], f_n[top - 1]
        if fn <= 128:
            vals[nv] = _block_sum(a, flo, fn)
            nv += 1
            top -= 1
            continue
        n2 = fn // 2
        n2 -= n2 % 8
        stage = f_stage[top - 1]
        f_stage[top - 1] = stage + 1
        if stage == 0:  # the left half first, then the right, then their sum
            f_lo[top], f_n[top], f_stage[top] = flo, n2, 0
            top += 1
        elif stage == 1:
            f_lo[top], f_n[top], f_stage[top] = flo + n2, fn - n2, 0
            top += 1
        else:
            vals[nv - 2] = vals[nv - 2] + vals[nv - 1]
            nv -= 1
            top -= 1
    return vals[0]


@kernel
def filter_read_out(belief, pu, box, paces, lead, circular):
    """The (progress, pace) filter's read-out after the search for its main cluster: the
    reference is :func:`teleprim.sharing.phase_filter.filter_read_out` (numpy and a Python
    loop), whose sums this repeats in numpy's order, to the bit.

    Parameters
    ----------
    belief : array, shape (G, R)
    pu, box : array, shape (G,)
        The belief's progress marginal and its box-smoothed version.
    paces : array, shape (R,)
    lead : float
        Quantile of the cluster's progress returned.
    circular : bool

    Returns
    -------
    g : int
        The mode of ``box``.
    offset : int
        The ``lead`` quantile's bin, relative to ``g``.
    pace : float
        The cluster's mean pace; NaN when the cluster holds no mass.
    """
    G, R = belief.shape
    g = 0
    for i in range(1, G):
        if box[i] > box[g]:
            g = i
    lo, hi = cluster_extent(box, g, 1e-3 * box[g], G // 4, circular)
    n = lo + hi + 1
    idx = np.empty(n, dtype=np.int64)
    local = np.empty(n)
    for i in range(n):
        j = g - lo + i
        if circular:
            j %= G
        idx[i] = j
        local[i] = pu[j]
    m = _pairwise_sum(local, 0, n)
    if not m > 0:
        return g, 0, np.nan
    k = 0
    acc = 0.0
    for i in range(n):  # np.searchsorted(np.cumsum(local) / m, lead): the first cdf >= lead
        acc += local[i]
        if acc / m >= lead:
            break
        k += 1
    k = min(k, n - 1)
    weighted = np.empty(n * R)
    for i in range(n):
        for j in range(R):
            weighted[i * R + j] = belief[idx[i], j] * paces[j]
    return g, k - lo, _pairwise_sum(weighted, 0, n * R) / m


@kernel
def lagged_slope(slope, d, g, back, circular):
    """``slope[d]`` (shape (D, G)) at ``back`` (>= 0, progress) before bin ``g``, linearly
    interpolated between bins; rhythmic grids wrap, others stop at the first bin: the lagged
    velocity of :func:`filter_terms` (``velocity_lag``; its numpy reference is
    :func:`teleprim.sharing.phase_filter.filter_log_evidence`)."""
    G = slope.shape[1]
    du = 1.0 / G if circular else 1.0 / (G - 1)
    p = g - back / du
    if circular:
        k = math.floor(p)
        f = p - k
        k0 = int(k) % G
        k1 = (k0 + 1) % G
    else:
        if p <= 0.0:
            return slope[d, 0]
        k = math.floor(p)
        f = p - k
        k0 = int(k)
        k1 = min(k0 + 1, G - 1)
    return (1.0 - f) * slope[d, k0] + f * slope[d, k1]


@kernel
def filter_terms(t):
    """The parts of the filter's evidence that depend only on its tables, computed once
    (:class:`FilterTables` ``t`` in): ``nu * var`` and ``0.5 log var`` of each position term,
    shape (D, G), and the predicted velocity, ``nu * var`` and ``0.5 log var`` of each
    velocity term, shape (D, G, R). The same operations as the step would do, so its bits are
    unchanged; they are most of its transcendental calls. With ``band_deviation > 0`` the band
    term depends on the operator's position and is left to :func:`filter_evidence`. With
    ``velocity_lag > 0`` the predicted velocity at bin ``g`` and pace ``r`` is the slope at
    progress ``velocity_lag r / duration`` before it (:func:`lagged_slope`)."""
    (shifts, diffusion, switch, pause_in, pause_out, resume, circular, mean, var, slope, paces, duration,
     pos_noise2, vel_floor2, vel_rel2, nu, weight, measured, band_vel2, band_deviation, velocity_lag) = t
    D, G = mean.shape
    R = paces.shape[0]
    pos_nv = np.empty((D, G))
    pos_half_log = np.empty((D, G))
    pred = np.empty((D, G, R))
    vel_nv = np.empty((D, G, R))
    vel_half_log = np.empty((D, G, R))
    for d in range(D):
        for g in range(G):
            vp = var[d, g] + pos_noise2[d]
            pos_nv[d, g] = nu * vp
            pos_half_log[d, g] = 0.5 * math.log(vp)
            for j in range(R):
                sl = slope[d, g] if velocity_lag == 0 else lagged_slope(slope, d, g, paces[j] * velocity_lag / duration,
                                                                        circular)
                pr = sl * (paces[j] / duration)
                vv = vel_floor2[d] + vel_rel2 * pr * pr
                if band_vel2.shape[1] > 0 and band_deviation == 0:
                    vv += band_vel2[d, g] * (paces[j] * paces[j])
                pred[d, g, j] = pr
                vel_nv[d, g, j] = nu * vv
                vel_half_log[d, g, j] = 0.5 * math.log(vv)
    return pos_nv, pos_half_log, pred, vel_nv, vel_half_log


@kernel
def filter_shift(belief, shifts, circular, moved, j0, j1):
    """Stage 1 of :func:`phase_filter_step`: pace columns ``j0:j1`` of ``belief`` (G, R)
    moved along the progress grid into ``moved`` (G, R).

    The stages take the :class:`FilterTables` fields they use one by one, not the tuple:
    numba's dispatcher types a tuple of arrays in Python, microseconds per call, which a
    spread update (:class:`teleprim.sharing.phase_filter.SpreadUpdate`) pays a few times per
    control cycle."""
    G = belief.shape[0]
    col = np.empty(G)
    res = np.empty(G)
    for j in range(j0, j1):
        for g in range(G):  # a contiguous copy: the shift's loops then vectorise
            col[g] = belief[g, j]
        _shift_col(col, shifts[j], circular, res)
        for g in range(G):
            moved[g, j] = res[g]


@kernel
def filter_mix(moved, diffusion, switch, pause_in, pause_out, resume, circular, out, g0, g1):
    """Stage 2: rows ``g0:g1`` of the prediction into ``out`` (G, R): the diffusion of
    ``moved`` (all its columns shifted) along the grid, then the pace levels' transitions."""
    G, R = moved.shape
    n = R - 1
    row = np.empty(R)
    for g in range(g0, g1):
        if diffusion > 0:
            gu, gd = g - 1, g + 1
            if gu < 0:
                gu = G - 1 if circular else 0
            if gd >= G:
                gd = 0 if circular else G - 1
            for j in range(R):
                row[j] = (1.0 - 2.0 * diffusion) * moved[g, j] + diffusion * (moved[gu, j] + moved[gd, j])
        else:
            for j in range(R):
                row[j] = moved[g, j]
        run_total = 0.0
        for j in range(1, R):
            run_total += row[j]
        for j in range(1, R):
            kept = (1.0 - pause_in) * row[j]
            acc = (1.0 - 2.0 * switch) * kept
            if n > 1:
                lo = j - 1 if j > 1 else j  # reflecting at the slowest and fastest level
                hi = j + 1 if j < R - 1 else j
                acc += switch * (1.0 - pause_in) * (row[lo] + row[hi])
            else:
                acc += 2.0 * switch * kept
            out[g, j] = acc + pause_out * row[0] * resume[j]
        out[g, 0] = (1.0 - pause_out) * row[0] + pause_in * run_total


def filter_work(G: int, R: int) -> np.ndarray:
    """Work space for :func:`filter_evidence` and :func:`filter_weigh` on up to ``G`` rows of
    ``R`` cells, array shape (7, G R): allocated once by the filter's owner (a fresh one per
    update would be a few hundred kilobytes, which the allocator maps and the kernel faults
    in on every call)."""
    return np.empty((7, G * R))


@kernel
def _check_work(work, n):
    """The filter stages' loops do not check their bounds: their work space is checked once."""
    if work.shape[0] < 7 or work.shape[1] < n:
        raise ValueError("filter stage: work space smaller than the rows' cells (filter_work)")


@vector_kernel
def filter_evidence(mean, nu, weight, pos_nv, pos_half_log, pred_v, vel_nv, vel_half_log, x_op, v_op,
                    use_velocity, ev, g0, g1, top, vel_rel2, measured, paces, band_vel2, band_deviation, work):
    """Stage 3: the tempered log-evidence of rows ``g0:g1`` into ``ev`` (G, R); returns the
    running maximum, ``top`` and these rows' (``-inf`` to start). ``mean``, ``nu``,
    ``weight`` from the :class:`FilterTables`, the next five from :func:`filter_terms`, then
    ``vel_rel2``, ``measured``, ``paces``, ``band_vel2`` and ``band_deviation`` from the tables
    (``measured > 0``: the velocity's variance also grows with the measured speed;
    ``band_deviation > 0``: the band term times ``min(1, dx**2 / (band_deviation**2 vp))``, the
    operator's own squared deviation from the mean path in band variances ``vp``, at most 1;
    both computed here per cell).

    The cells' arguments first, then their logarithms in vectorised passes
    (:mod:`teleprim.numerics.vector_math`): two per cell where the velocity's variance is
    per cell, else one and the table's. ``work`` is :func:`filter_work`'s."""
    R = pred_v.shape[2]
    D = x_op.shape[0]
    nb = g1 - g0
    n = nb * R
    c = -0.5 * (nu + 1.0)
    per_cell_band = band_deviation > 0 and band_vel2.shape[1] > 0
    per_cell_var = per_cell_band or measured > 0
    k2 = band_deviation * band_deviation
    _check_work(work, n)
    evf = work[0]  # these rows of ev, copied there at the end (a slice of ev would not vectorise)
    arg = work[1]
    lg = work[2]
    vv = work[3]
    lv = work[4]
    scratch = work[5:7]
    pos = np.zeros(nb)
    scale = np.zeros(nb)
    for d in range(D):
        xd = x_op[d]
        for b in range(nb):
            dx = xd - mean[d, g0 + b]
            arg[b] = dx * dx / pos_nv[d, g0 + b]
        log1p_into(arg, lg, scratch, nb)
        for b in range(nb):
            pos[b] += c * lg[b] - pos_half_log[d, g0 + b]
    for b in range(nb):
        for j in range(R):
            evf[b * R + j] = pos[b]
    if use_velocity:
        for d in range(D):
            xd = x_op[d]
            vd = v_op[d]
            if per_cell_band:
                for b in range(nb):
                    dx = xd - mean[d, g0 + b]
                    scale[b] = min(1.0, dx * dx / (k2 * (pos_nv[d, g0 + b] / nu)))
            measured_extra = vel_rel2 * measured * vd * vd
            for b in range(nb):
                g = g0 + b
                band_g = band_vel2[d, g] * scale[b] if per_cell_band else 0.0
                for j in range(R):
                    i = b * R + j
                    pr = pred_v[d, g, j]
                    dv = vd - pr
                    if per_cell_var:
                        extra = band_g * (paces[j] * paces[j])
                        if measured > 0 and j > 0 and pr * vd >= 0:  # not in a hesitation, nor against
                            extra += measured_extra
                        v2 = vel_nv[d, g, j] / nu + extra
                        vv[i] = v2
                        arg[i] = dv * dv / (nu * v2)
                    else:
                        arg[i] = dv * dv / vel_nv[d, g, j]
            log1p_into(arg, lg, scratch, n)
            if per_cell_var:
                log_into(vv, lv, scratch, n)
                for i in range(n):
                    evf[i] += c * lg[i] - 0.5 * lv[i]
            else:
                for b in range(nb):
                    for j in range(R):
                        i = b * R + j
                        evf[i] += c * lg[i] - vel_half_log[d, g0 + b, j]
    flat = ev.reshape(ev.shape[0] * R)
    o = g0 * R
    for i in range(n):
        e = evf[i] * weight
        flat[o + i] = e
        top = max(top, e)
    return top


@vector_kernel
def filter_weigh(out, ev, top, g0, g1, total, work):
    """Stage 4: rows ``g0:g1`` of the prediction ``out`` times ``exp(ev - top)``, into ``ev``;
    returns the running sum, ``total`` and these rows' (0 to start). The exponentials in a
    vectorised pass (:func:`teleprim.numerics.vector_math.exp_into`); ``work`` is
    :func:`filter_work`'s."""
    R = out.shape[1]
    n = (g1 - g0) * R
    o = g0 * R
    flat = ev.reshape(ev.shape[0] * R)
    prior = out.reshape(out.shape[0] * R)
    _check_work(work, n)
    arg = work[0]
    w = work[1]
    for i in range(n):
        arg[i] = flat[o + i] - top
    exp_into(arg, w, work[5:7], n)
    for i in range(n):
        p = prior[o + i] * w[i]
        flat[o + i] = p
        total += p
    return total


@kernel
def filter_finish(out, ev, total):
    """Stage 5: ``out`` = the weighed ``ev`` / ``total``; where the evidence would empty the
    belief (``total`` 0 or not finite), the prediction ``out`` normalised instead."""
    if total > 0 and math.isfinite(total):
        for g in range(out.shape[0]):
            for j in range(out.shape[1]):
                out[g, j] = ev[g, j] / total
        return
    _normalise(out)


@kernel
def phase_filter_step(belief, t, terms, x_op, v_op, use_velocity, use_evidence, out, work):
    """One predict/update step of the (progress, pace) grid filter into ``out`` (G, R).

    ``belief`` (G, R) is the prior belief, ``t`` a :class:`FilterTables`, ``terms`` its
    :func:`filter_terms`, ``x_op``, ``v_op`` (shape (D,)) the operator's position and velocity
    on the filter's DOFs, ``work`` a :func:`filter_work`. The reference is
    :func:`teleprim.sharing.phase_filter.filter_step`
    with :func:`~teleprim.sharing.phase_filter.filter_predict` and
    :func:`~teleprim.sharing.phase_filter.filter_log_evidence`; arguments as there.

    The stages (:func:`filter_shift`, :func:`filter_mix`, :func:`filter_evidence`,
    :func:`filter_weigh`, :func:`filter_finish`) over the whole grid; a caller that spreads
    one step over several control cycles runs them over parts of it, in this order, with the
    same bits.
    """
    (shifts, diffusion, switch, pause_in, pause_out, resume, circular, mean, var, slope, paces, duration,
     pos_noise2, vel_floor2, vel_rel2, nu, weight, measured, band_vel2, band_deviation, velocity_lag) = t
    pos_nv, pos_half_log, pred_v, vel_nv, vel_half_log = terms
    G, R = belief.shape
    moved = np.empty((G, R))
    filter_shift(belief, shifts, circular, moved, 0, R)
    filter_mix(moved, diffusion, switch, pause_in, pause_out, resume, circular, out, 0, G)
    if not use_evidence:
        _normalise(out)
        return
    ev = np.empty((G, R))
    top = filter_evidence(mean, nu, weight, pos_nv, pos_half_log, pred_v, vel_nv, vel_half_log, x_op, v_op,
                          use_velocity, ev, 0, G, -np.inf, vel_rel2, measured, paces, band_vel2, band_deviation,
                          work)
    total = filter_weigh(out, ev, top, 0, G, 0.0, work)
    filter_finish(out, ev, total)
