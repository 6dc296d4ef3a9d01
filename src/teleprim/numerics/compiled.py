"""Compiled kernels for the 1 kHz control step (numba).

A control step evaluates a few hundred small Gaussians. In numpy each of the ~150 array
operations that takes costs a microsecond or two of call overhead, far more than its
arithmetic: a step measured 130 µs without and 400-600 µs with a clock re-estimation
(``bench/agent_step.py``), against a budget of 250 µs at p99. These kernels do the same
arithmetic in loops. Each has a numpy twin that stays the reference (tests compare them):

- :func:`gmr_point`: :meth:`teleprim.numerics.stacked.StackedRegressor.predict_point` for
  one output dimension; :func:`forcing_point`: :class:`teleprim.learning.reproduce.ForcingField`;
- :func:`agent_motion`: the motion part of a control step (``_Agent._motion``);
  :func:`agent_step`: that and the operator-axis update before it, in one call;
  :func:`operator_lags`: ``HumanSynchronized.operator_lags`` (its GMR and its test);
- :func:`window_argmax`: :meth:`teleprim.sharing.clock.PhaseLikelihood.argmax_window`;
- :func:`grid_log_likelihood`: :meth:`teleprim.sharing.clock.PhaseLikelihood.log_likelihood`
  near its maximum (start-clock inference); :func:`all_far`, :func:`all_far_at`: the
  clock's "outside" test;
- :func:`phase_filter_step`: :func:`teleprim.sharing.phase_filter.filter_step` (the
  default clock's predict/update over progress and pace).

Compiled on first use and cached on disk where numba can (:func:`teleprim.numerics.jit.kernel`).
"""

from __future__ import annotations

import math

import numpy as np

from teleprim.numerics.constants import GMR_PRUNE, TWO_PI
from teleprim.numerics.jit import kernel


@kernel
def _nearest(du, circular):  # pragma: no cover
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


@kernel
def gmr_point(xin, log_const, mu_in, prec, mu_out, gain, var_out, circ_in, var_last, mean, var):  # pragma: no cover
    """GMR of one output given ``I`` inputs, per stack entry, for ``P`` input rows.

    Parameters
    ----------
    xin : array, shape (P, D, I)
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
        Each component's variance of the last input (the phase). A Gaussian's quadratic
        form is at least that dimension's alone, which bounds every log-weight cheaply:
        components bounded ``GMR_PRUNE`` below a weight reached are skipped (as the pruned
        E-step does), a few of the K are evaluated in full.
    mean, var : array, shape (P, D)
        Filled with the conditional mean and variance.
    """
    P, D, n_in = xin.shape
    K = log_const.shape[1]
    last = n_in - 1
    lg = np.empty(K)
    cm = np.empty(K)
    bound = np.empty(K)
    diff = np.empty(n_in)
    xw = np.empty(n_in)
    for p in range(P):
        for d in range(D):
            # Angles wrapped once into [0, 2pi): then a comparison per component finds the
            # nearest copy (means lie in [0, 2pi) too), cheaper than rounding every time.
            for i in range(n_in):
                xw[i] = xin[p, d, i]
                if circ_in[i]:
                    xw[i] -= TWO_PI * math.floor(xw[i] / TWO_PI)
            b = 0
            for k in range(K):
                v = _nearest(xw[last] - mu_in[d, k, last], circ_in[last])
                bound[k] = log_const[d, k] - 0.5 * v * v / var_last[d, k]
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
def _all_components(D, K):  # pragma: no cover
    """Index lists that keep every one of K components for each of D DOFs (no pruning)."""
    all_k = np.empty((D, K), dtype=np.int64)
    for d in range(D):
        for k in range(K):
            all_k[d, k] = k
    return all_k, np.full(D, K, dtype=np.int64)


@kernel
def _log_likelihood_at(u, log_c, rel, sd, keep, n_keep, circular):  # pragma: no cover
    """The kept components' log-likelihood at window position ``u``, summed over DOFs."""
    total = 0.0
    for d in range(log_c.shape[0]):
        top = -np.inf
        for n in range(n_keep[d]):
            k = keep[d, n]
            z = _nearest(u - rel[d, k], circular) / sd[d, k]
            t = log_c[d, k] - 0.5 * z * z
            top = max(top, t)
        acc = 0.0
        for n in range(n_keep[d]):
            k = keep[d, n]
            z = _nearest(u - rel[d, k], circular) / sd[d, k]
            acc += math.exp(log_c[d, k] - 0.5 * z * z - top)
        total += top + math.log(acc)
    return total


@kernel
def window_argmax(x_op, mu_x, var_x, log_cx, gain, mu_s, sd_s, log_norm_s, circular, s0, step,
                  lookback, n_ahead, forward, prior_sd, prune, coarse_nats, log_extra):  # pragma: no cover
    """Best sample of the clock window, by the coarse-to-fine search of ``argmax_window``.

    ``log_extra`` (shape (D, K)) is added to each component's constant factor: evidence that does
    not depend on the phase inside a component (the operator's velocity, see
    :meth:`teleprim.sharing.clock.PhaseLikelihood.velocity_factors`); zeros for none.

    The window's samples are ``s0 + sign * step * (i - lookback)`` for ``i = 0 .. lookback +
    n_ahead`` (``sign`` +1 if ``forward``); the log-prior is ``-0.5 ((i - lookback) step /
    prior_sd)^2``. See :meth:`teleprim.sharing.clock.PhaseLikelihood.argmax_window` for the
    argument that the coarse pass cannot miss the best sample.

    Returns
    -------
    best : int
        Index ``i`` of the best sample.
    f_best, f_zero : float
        Log-posterior at the best sample and at the clock itself (``i = lookback``).
    """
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
    reached = -np.inf
    for d in range(D):
        b = 0
        for k in range(1, K):
            if peak[d, k] > peak[d, b]:
                b = k
        pos = min(max(rel[d, b], 0.0), width)
        j = round(pos / step)
        j = min(max(j, 0), M - 1)
        v = prior(j) + _log_likelihood_at(step * j, log_c, rel, sd_s, all_k, n_all, circular)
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
            v = prior(j) + _log_likelihood_at(step * j, log_c, rel, sd_s, keep, n_keep, circular)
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
            fc[n] = prior(cj[n]) + _log_likelihood_at(step * cj[n], log_c, rel, sd_s, keep, n_keep, circular)
            f_max = max(f_max, fc[n])
        eps = curvature * (c * step) ** 2 / 8.0 + 1e-9 * (1.0 + abs(f_max))
        done_to = -1  # refined positions are contiguous runs: skip what is already done
        for n in range(cj.size):
            if fc[n] < f_max - eps:
                continue
            lo_j = max(cj[n] - c, done_to + 1)
            hi_j = min(cj[n] + c, M - 1)
            for j in range(lo_j, hi_j + 1):
                v = prior(j) + _log_likelihood_at(step * j, log_c, rel, sd_s, keep, n_keep, circular)
                if v > f_best:
                    f_best, best_j = v, j
            done_to = max(done_to, hi_j)
    f_zero = prior(j_zero) + _log_likelihood_at(step * j_zero, log_c, rel, sd_s, keep, n_keep, circular)
    best_i = best_j if forward else M - 1 - best_j
    return best_i, f_best, f_zero


@kernel
def forcing_point(x_model, s, env, frc, band, sign, slope_lo, slope_hi, feedback, out):  # pragma: no cover
    """:class:`teleprim.learning.reproduce.ForcingField` in one call.

    ``env`` and ``frc`` are the argument tuples of :func:`gmr_point` (without ``xin`` and
    the outputs) for the envelope regression ``x_d | s`` and the forcing regression
    ``F_d | x_d, s``; ``out`` (shape (D,)) receives the forcing terms.
    """
    D = x_model.shape[0]
    s_in = np.empty((1, D, 1))
    s_in[:] = s
    xbar = np.empty((1, D))
    var = np.empty((1, D))
    gmr_point(s_in, env[0], env[1], env[2], env[3], env[4], env[5], env[6], env[7], xbar, var)
    n = 2 if feedback else 1
    both = np.empty((n, D, 2))
    xc = np.empty(D)
    for d in range(D):
        half = band * math.sqrt(var[0, d])
        xc[d] = min(max(x_model[d], xbar[0, d] - half), xbar[0, d] + half)
        both[0, d, 0] = xc[d] if feedback else xbar[0, d]
        both[0, d, 1] = s
        if feedback:
            both[1, d, 0] = xbar[0, d]
            both[1, d, 1] = s
    F = np.empty((n, D))
    Fv = np.empty((n, D))
    gmr_point(both, frc[0], frc[1], frc[2], frc[3], frc[4], frc[5], frc[6], frc[7], F, Fv)
    for d in range(D):
        if not feedback:
            out[d] = F[0, d]
            continue
        dx = xc[d] - xbar[0, d]
        slope = 0.0
        if abs(dx) > 1e-12:
            slope = min(max((F[0, d] - F[1, d]) / dx * sign[d], slope_lo[d]), slope_hi[d])
        out[d] = F[1, d] + sign[d] * slope * dx


@kernel
def grid_log_likelihood(x_op, mu_x, var_x, log_cx, gain, mu_s, sd_s, log_norm_s, circular, s_grid,
                        prune, out):  # pragma: no cover
    """``sum_d log p(x_d, s)`` at every phase of ``s_grid`` (start-clock inference).

    Components whose constant factor (their best value at any phase) cannot lift a phase to
    within ``prune`` nats of a value reached on the grid are skipped, as in
    :func:`window_argmax`; values are exact near the maximum, lower bounds elsewhere.
    """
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
def all_far(x_op, mu_x, var_x, threshold2):  # pragma: no cover
    """True when every DOF ``d`` has ``(x_d - mu_dk)^2 / var_dk > threshold2`` for every ``k``."""
    D, K = mu_x.shape
    for d in range(D):
        for k in range(K):
            dx = x_op[d] - mu_x[d, k]
            if dx * dx <= threshold2 * var_x[d, k]:
                return False
    return True


@kernel
def all_far_at(position, dofs, mu_x, var_x, threshold2):  # pragma: no cover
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
def agent_motion(x, v, position, driven, s, frame_goal, frame_scale, frame_amp, model_goal, env, frc,
                 band, sign, slope_lo, slope_hi, feedback, phi, inv_ab, tau, gain, limit, cmd):  # pragma: no cover
    """One motion step of an agent: forcing terms at the clock, Eq. 1 over ``dt``, command.

    The compiled twin of the motion part of ``teleprim.sharing.agents._Agent.step``:
    ``x``, ``v`` (the DMP state, shape (D,)) are updated in place on the ``driven`` axes
    (unless the step is not finite), and ``cmd`` receives ``tau v + gain (x - position)`` on
    those axes, 0 elsewhere, clipped to ``±limit`` (``limit <= 0``: no limit). ``phi`` is the
    exact step matrix (4 values, row-major), ``inv_ab`` = 1 / (alpha_x beta_x).

    Returns
    -------
    float
        The largest ``|x - position|`` over the driven axes (the tracking error).
    """
    D = x.shape[0]
    xm = np.empty(D)
    for d in range(D):
        xm[d] = model_goal[d] + (x[d] - frame_goal[d]) / frame_scale[d]
    F = np.empty(D)
    forcing_point(xm, s, env, frc, band, sign, slope_lo, slope_hi, feedback, F)
    xn = np.empty(D)
    vn = np.empty(D)
    finite = True
    for d in range(D):
        x_eq = frame_goal[d] + frame_amp[d] * F[d] * inv_ab
        e = x[d] - x_eq
        xn[d] = x_eq + phi[0] * e + phi[1] * v[d]
        vn[d] = phi[2] * e + phi[3] * v[d]
        if not (math.isfinite(xn[d]) and math.isfinite(vn[d])):
            finite = False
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
def agent_step(x, v, last, position, follow, dt_tau, driven, s, frame_goal, frame_scale, frame_amp, model_goal,
               env, frc, band, sign, slope_lo, slope_hi, feedback, phi, inv_ab, tau, gain, limit,
               cmd):  # pragma: no cover
    """A control step's state update and motion in one call (``_Agent.step`` between its checks
    and its clock).

    First the operator's axes (``follow``; all False when autonomous): ``v = (position -
    last) / dt_tau``, ``x = position`` there, as the numpy step's masked assignments; then
    ``last`` receives ``position``; then :func:`agent_motion` with the other arguments.
    The numpy twin is the same sequence in ``_Agent.step`` with ``compiled=False``.

    Returns
    -------
    float
        The largest ``|x - position|`` over the driven axes (the tracking error).
    """
    D = x.shape[0]
    for d in range(D):
        if follow[d]:
            v[d] = (position[d] - last[d]) / dt_tau
            x[d] = position[d]
    for d in range(D):
        last[d] = position[d]
    return agent_motion(x, v, position, driven, s, frame_goal, frame_scale, frame_amp, model_goal, env, frc,
                        band, sign, slope_lo, slope_hi, feedback, phi, inv_ab, tau, gain, limit, cmd)


@kernel
def operator_lags(xin, log_const, mu_in, prec, mu_out, gain, var_out, circ_in, var_last, mean, var, position,
                  follow, model_goal, frame_goal, frame_scale, abs_scale, wait, slack):  # pragma: no cover
    """The compiled twin of ``HumanSynchronized.operator_lags`` after its phases.

    :func:`gmr_point` of the envelope at the phases ``xin`` (shape (2, D, 1): now and 10 ms
    on) into ``mean``, ``var`` (2, D), then per operator axis (``follow``) the same arithmetic
    in the same order as the numpy method: the band's centre and sd in the slave's frame,
    where it moves, and whether ``position`` is more than ``wait sd + slack`` from the centre
    on the side the band moves away from (``abs_scale`` = ``|frame_scale|``, ``slack`` = half
    the axis's spread times it).

    Returns
    -------
    bool
        True when some operator axis lags.
    """
    gmr_point(xin, log_const, mu_in, prec, mu_out, gain, var_out, circ_in, var_last, mean, var)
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
def _shift_col(b, j, bins, circular, out):  # pragma: no cover
    """Column ``j`` of ``b`` moved ``bins`` (>= 0) along axis 0 into ``out[:, j]``
    (:func:`teleprim.sharing.phase_filter._shift`)."""
    G = b.shape[0]
    k = math.floor(bins)
    f = bins - k
    for g in range(G):
        out[g, j] = 0.0
    for kk, w in ((k, 1.0 - f), (k + 1, f)):
        if w == 0.0:
            continue
        if circular:
            for g in range(G):
                out[(g + kk) % G, j] += w * b[g, j]
        else:
            for g in range(G):
                t = g + kk
                out[t if t < G else G - 1, j] += w * b[g, j]


@kernel
def _normalise(out):  # pragma: no cover
    """Scale a 2-D belief in place to sum to one."""
    total = 0.0
    for g in range(out.shape[0]):
        for j in range(out.shape[1]):
            total += out[g, j]
    for g in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[g, j] /= total


@kernel
def phase_filter_step(belief, shifts, diffusion, switch, pause_in, pause_out, resume, circular, x_op, v_op,
                      use_velocity, use_evidence, mean, var, slope, paces, duration, pos_noise2, vel_floor2,
                      vel_rel2, nu, weight, out):  # pragma: no cover
    """One predict/update step of the (progress, pace) grid filter into ``out`` (G, R).

    The numpy twin is :func:`teleprim.sharing.phase_filter.filter_step` with
    :func:`~teleprim.sharing.phase_filter.filter_predict` and
    :func:`~teleprim.sharing.phase_filter.filter_log_evidence`; arguments as there.
    """
    G, R = belief.shape
    D = x_op.shape[0]
    moved = np.empty((G, R))
    for j in range(R):
        _shift_col(belief, j, shifts[j], circular, moved)
    if diffusion > 0:
        sm = np.empty((G, R))
        for g in range(G):
            if circular:
                gu, gd = (g - 1) % G, (g + 1) % G
            else:
                gu, gd = max(g - 1, 0), min(g + 1, G - 1)
            for j in range(R):
                sm[g, j] = (1.0 - 2.0 * diffusion) * moved[g, j] + diffusion * (moved[gu, j] + moved[gd, j])
        moved = sm
    n = R - 1
    for g in range(G):
        run_total = 0.0
        for j in range(1, R):
            run_total += moved[g, j]
        for j in range(1, R):
            kept = (1.0 - pause_in) * moved[g, j]
            acc = (1.0 - 2.0 * switch) * kept
            if n > 1:
                lo = j - 1 if j > 1 else j  # reflecting at the slowest and fastest level
                hi = j + 1 if j < R - 1 else j
                acc += switch * (1.0 - pause_in) * (moved[g, lo] + moved[g, hi])
            else:
                acc += 2.0 * switch * kept
            out[g, j] = acc + pause_out * moved[g, 0] * resume[j]
        out[g, 0] = (1.0 - pause_out) * moved[g, 0] + pause_in * run_total
    if not use_evidence:
        _normalise(out)
        return
    c = -0.5 * (nu + 1.0)
    ev = np.empty((G, R))
    top = -np.inf
    for g in range(G):
        pos = 0.0
        for d in range(D):
            vp = var[d, g] + pos_noise2[d]
            dx = x_op[d] - mean[d, g]
            pos += c * math.log1p(dx * dx / (nu * vp)) - 0.5 * math.log(vp)
        for j in range(R):
            e = pos
            if use_velocity:
                for d in range(D):
                    pred = slope[d, g] * (paces[j] / duration)
                    vv = vel_floor2[d] + vel_rel2 * pred * pred
                    dv = v_op[d] - pred
                    e += c * math.log1p(dv * dv / (nu * vv)) - 0.5 * math.log(vv)
            e *= weight
            ev[g, j] = e
            top = max(top, e)
    total = 0.0
    for g in range(G):
        for j in range(R):
            p = out[g, j] * math.exp(ev[g, j] - top)
            ev[g, j] = p
            total += p
    if total > 0 and math.isfinite(total):
        for g in range(G):
            for j in range(R):
                out[g, j] = ev[g, j] / total
        return
    _normalise(out)  # the evidence would empty the belief: keep the prediction
