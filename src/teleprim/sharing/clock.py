"""The agent's clock, re-estimated every cycle from the operator's axes (Sec. 3.2, Table 1).

For each operator DOF ``d`` the model's ``(x_d, s)`` marginal is a mixture of bivariate
Gaussians. At a fixed position each component factorises into a constant (the density of
``x_d`` under the component) times a one-dimensional Gaussian in ``s`` (the conditional of
the phase given ``x_d``). So the likelihood of the whole window of phases costs a few 1-D
Gaussians per *relevant* component, and a component is relevant only if its best value
inside the window is within ``PRUNE_NATS`` of a value the mixture is known to reach there.
Everything is in log space.

Readings of the paper that the code makes explicit (the README lists them too):

- **Prior.** ``N(s; s, sigma_s^2)`` is a constant as printed; it is read as a Gaussian around
  the predicted clock ``s_cur`` with width ``sigma_s``.
- **Behind.** When the best sample lies behind the clock, the text keeps the clock and adds
  ``Delta`` (``s_cur + Delta``); Table 1 writes ``s_samp^o + Delta``, i.e. ``s_cur - delta +
  Delta``. The text's reading is used; the clock never runs backwards.
- **Average increment.** ``Step_sum / l`` is read as the average advance of the estimate
  per cycle ("the average increment of the clock signal values observed from the previous
  time steps"). Table 1's literal ``s_best - s_cur`` (measured from the *predicted* clock)
  converges to half the operator's rate wherever the likelihood is flat; it is available as
  ``average="corrections"``.
- **Control rate.** Table 1 re-estimates once per "time step"; its ``Delta = 1e-3`` rad is
  meaningful only at some rate (at 1 kHz it would be 1 rad/s, three times the learned pace of
  a 20 s cycle). The clock is re-estimated every ``period`` seconds (default 0.02 s, 50 Hz)
  with ``N``, ``delta``, ``Delta`` and ``sigma_s`` as given, and moves on at the predicted
  increment per ``period`` in between, so the motion is smooth at any control rate. At
  0.01 s the creep ``Delta / period`` (0.1 rad/s) let the clock run ahead of a slow operator
  (0.5x replays gave 0.6-0.9 of half the 1x slope); at 0.02 s the slope ratios are 0.51/2.0
  (``tests/test_sharing.py``). ``period=None`` makes every call one iteration of Table 1.
- **Extensions** (each with Table 1's behaviour as a setting): the window also looks
  ``lookback`` samples behind (Table 1: 1, default ``N / 4``), so a clock that ran ahead
  sees the operator behind it; a move away from the prediction needs a log-posterior gain of
  ``min_gain`` nats (Table 1: 0, default 3), so ripples of the likelihood where the
  operator's axes carry little information do not ratchet the clock forward; and
  ``Step_sum``, ``l`` start with ``rate_prior`` updates at the learned pace (Table 1: 0), so
  a clock whose operator rests at the start is not stuck at an average increment of 0.
- **Evidence beyond Table 1** (issue 11; each off gives Table 1's behaviour): the operator's
  *velocity* on its axes, per component (``velocity_evidence``): inside a component ``x_d``
  moves along ``s`` with slope ``cov_xs / var_s``, so lowering and lifting through the same
  height are told apart; *position noise* of the operator itself (``position_noise``), so a
  held-out operator carrying higher than the demos does not pull the clock to where they
  were that high; a predicted rate from the *informative* estimates only (``average="pace"``);
  and no move ahead over more motion on the operator's axes than it made (``skip_slack``),
  so a hovering operator's clock cannot jump over a whole insertion. Diagnosed on held-out
  operators (``bench/sharing_quality.py --settings tune``): the former increments average
  counted the clock's lead again after every ``Delta`` step and ran 1.3-1.7 times a slow
  operator's pace; in the flat travel of y the clock then ran ahead and jumped a hole.
- **Prior width.** ``sigma_s`` is not given in the paper; the default is ``N delta / 8``
  (0.1 rad at the paper's values), wide enough for a jump of 0.3 rad at 4.5 nats of prior
  cost when the operator's axes demand it.
- **Outside the demonstrations.** When every operator DOF is more than ``outside`` standard
  deviations from every component, the likelihood carries no information about the clock,
  and the clock *holds*: an agent that kept advancing would drive its axes on while the
  operator does something it has never seen.
- **Start.** The initial clock is the maximum likelihood over ``N2`` phases using all DOFs;
  phases within ``start_tolerance`` nats of the best are ties, and the earliest wins. A
  repetitive task visits its rest positions several times (the peg is above the first hole at the
  start, after the first insertion and at the end), and a cycle starts at its beginning. On a
  rhythmic clock a tie in the cycle's last ``START_WRAP`` (the way back to the start position)
  counts as just before the start: it wins over the lift out of the first hole, which "lowest
  progress" preferred, 0.1-0.25 of a cycle ahead (docs/held_out_clock.md section 13).
  With ``start_noise`` (Table 1: 0) the start's likelihood adds the operator's own deviation
  from the demos to the model's position variance: an operator resting higher than every
  demo is otherwise matched where the band is widest (the lift out of the first hole), not
  where it is nearest, and a start ahead of the operator cannot be recovered (the clock never
  runs backwards) while one behind it is (the estimate and the lead catch up).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from teleprim.errors import ArgumentError
from teleprim.numerics.compiled import (
    WindowTables,
    all_far_at,
    grid_log_likelihood,
    plain,
    still_progress,
    window_argmax,
)
from teleprim.numerics.constants import COARSE_NATS, LOG_2PI, PRUNE_NATS, TWO_PI
from teleprim.numerics.gmm import wrap_angle


def _lse(a: np.ndarray, axis: int) -> np.ndarray:
    """``log sum exp`` along ``axis``; scipy's costs ~100 µs of overhead per call here."""
    top = a.max(axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    return np.log(np.exp(a - top).sum(axis=axis)) + np.squeeze(top, axis=axis)


class PhaseLikelihood:
    """``sum_d log p(x_d, s)`` over a set of DOFs, fast for many ``s`` at one position.

    Parameters
    ----------
    model : Primitive
    dofs : sequence of int
        DOF indices whose ``(x_d, s)`` marginals enter the product.
    """

    def __init__(self, model, dofs: Sequence[int] | np.ndarray, position_noise: float | np.ndarray = 0.0) -> None:
        self.dofs = np.asarray(list(dofs), dtype=int)
        self.circular = model.phase.circular
        margs = [model.dof_marginal(int(d), with_forcing=False) for d in self.dofs]
        self.log_w = np.stack([np.log(np.maximum(g.priors, 1e-300)) for g in margs])  # (D, K)
        mu = np.stack([g.means for g in margs])  # (D, K, 2): [x, s]
        cov = np.stack([g.covariances for g in margs])  # (D, K, 2, 2)
        self.mu_x, self.mu_s = mu[..., 0], mu[..., 1]
        # Each DOF's spread over the whole movement (the mixture's marginal sd of x_d).
        w = np.exp(self.log_w)
        mean_x = (w * self.mu_x).sum(axis=1, keepdims=True)
        self.spread = np.sqrt((w * (cov[..., 0, 0] + (self.mu_x - mean_x) ** 2)).sum(axis=1))  # (D,)
        # The operator is not one of the demonstrators: its position is the model's plus
        # independent noise of sd `position_noise` (model units), i.e. var_x grows by it.
        noise = np.broadcast_to(np.asarray(position_noise, dtype=float), (self.dofs.size,))
        if not np.all(np.isfinite(noise) & (noise >= 0)):
            raise ArgumentError(f"position_noise must be >= 0, got {position_noise!r}")
        self.position_noise = noise.copy()
        self.var_x = cov[..., 0, 0] + noise[:, None] ** 2
        self.gain = cov[..., 1, 0] / self.var_x  # regression of s on x
        self.var_s = np.maximum(cov[..., 1, 1] - cov[..., 1, 0] ** 2 / self.var_x, 1e-300)
        self.sd_s = np.sqrt(self.var_s)
        self._log_norm_s = -np.log(self.sd_s) - 0.5 * LOG_2PI
        self._log_cx = self.log_w - 0.5 * (LOG_2PI + np.log(self.var_x))
        # Inside a component x_d moves along s with slope dx/ds = cov_xs / var_s (units/rad):
        # the direction and size of the velocity it predicts at a given pace.
        self.slope = cov[..., 0, 1] / np.maximum(cov[..., 1, 1], 1e-300)
        self.pace = np.abs(np.broadcast_to(np.asarray(model.phase.rate(self.mu_s), dtype=float),
                                           self.mu_s.shape)).copy()  # |ds/dt| at the learned pace
        self.direction = 1.0 if self.circular else -1.0  # discrete phases decrease
        self._no_extra = np.zeros_like(self.mu_x)
        c = np.ascontiguousarray
        self.tables = WindowTables(c(self.mu_x), c(self.var_x), c(self._log_cx), c(self.gain), c(self.mu_s),
                                   c(self.sd_s), c(self._log_norm_s), bool(self.circular))
        self._args = plain(self.tables)  # the kernels' argument

    def velocity_factors(self, v: np.ndarray, noise: np.ndarray, fastest: float = 3.0,
                         cap: float = 15.0) -> np.ndarray:
        """Log-evidence of the operator's velocity per DOF and component, shape (D, K).

        A component predicts ``v_d = slope_dk * ds/dt`` with the pace ``ds/dt`` anywhere from
        0 (a pause) to ``fastest`` times the learned pace: the evidence is
        ``-0.5 (distance of v_d to that interval / noise_d)^2``, at most ``cap`` nats below 0.
        A velocity against the direction a component moves in (lifting where the model
        lowers) is penalised; standing still never is.

        Parameters
        ----------
        v : array, shape (n_dofs_total,)
            The operator's velocity (model units/s).
        noise : array, shape (D,)
            Its uncertainty per operator DOF (model units/s).
        """
        vd = np.asarray(v, dtype=float)[self.dofs][:, None]
        far = self.direction * self.slope * fastest * self.pace
        lo, hi = np.minimum(far, 0.0), np.maximum(far, 0.0)
        gap = np.maximum(lo - vd, 0.0) + np.maximum(vd - hi, 0.0)
        z = gap / np.asarray(noise, dtype=float)[:, None]
        return -np.minimum(0.5 * z * z, cap)

    def factors(self, x: np.ndarray, log_extra: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per DOF and component, the log of the constant factor and the phase's conditional mean.

        Parameters
        ----------
        x : array, shape (n_dofs_total,)
        log_extra : array, shape (D, K), optional
            Added to the constant factor (e.g. :meth:`velocity_factors`).

        Returns
        -------
        log_c, m : array, shape (D, K)
            ``log pi_k N(x_d; mu_x, var_x) - log(sd_s sqrt(2 pi))`` and ``E[s | x_d, k]``.
        """
        dx = np.asarray(x, dtype=float)[self.dofs][:, None] - self.mu_x
        log_c = self._log_cx - 0.5 * dx * dx / self.var_x + self._log_norm_s
        if log_extra is not None:
            log_c = log_c + log_extra
        return log_c, self.mu_s + self.gain * dx

    def log_likelihood_pruned(self, x: np.ndarray, s: np.ndarray) -> np.ndarray:
        """:meth:`log_likelihood` by the compiled, pruned kernel
        (:func:`teleprim.numerics.compiled.grid_log_likelihood`): exact near the maximum
        (within :data:`PRUNE_NATS`), a lower bound elsewhere.

        Parameters
        ----------
        x : array, shape (n_dofs_total,)
        s : array, shape (M,)

        Returns
        -------
        array, shape (M,)
        """
        xd = np.ascontiguousarray(np.asarray(x, dtype=float)[self.dofs])
        s = np.ascontiguousarray(s, dtype=float)
        out = np.empty(s.shape[0])
        grid_log_likelihood(xd, self._args, s, out)
        return out

    def log_likelihood(self, x: np.ndarray, s: np.ndarray, log_extra: np.ndarray | None = None) -> np.ndarray:
        """Log-likelihood at position ``x`` of every phase in ``s``, summed over the DOFs.

        Every component enters: the batched reference the pruned kernels
        (:meth:`log_likelihood_pruned`, :meth:`best_in_window`) are tested against.

        Parameters
        ----------
        x : array, shape (n_dofs_total,)
        s : array, shape (M,)
        log_extra : array, shape (D, K), optional
            Per-component evidence added to the constant factors (:meth:`velocity_factors`).

        Returns
        -------
        array, shape (M,)
        """
        log_c, m = self.factors(x, log_extra)
        s = np.asarray(s, dtype=float)
        total = np.zeros(s.shape[0])
        for d in range(self.dofs.size):
            ds = s[:, None] - m[d][None, :]
            if self.circular:
                ds = wrap_angle(ds)
            z = ds / self.sd_s[d][None, :]
            total += _lse(log_c[d][None, :] - 0.5 * z * z, axis=1)
        return total

    def best_in_window(self, x: np.ndarray, s0: float, step: float, lookback: int, ahead: int,
                       forward: bool, prior_sd: float,
                       log_extra: np.ndarray | None = None) -> tuple[int, float, float]:
        """The clock window's best sample, as an offset in steps from ``s0``.

        The window holds ``s0 + sign * step * n`` for ``n = -lookback .. ahead`` (``sign`` +1
        when ``forward``), under the log-prior ``-0.5 (n step / prior_sd)^2``; ``log_extra``
        (shape (D, K)) is per-component evidence added to the likelihood's factors. Found by
        the compiled coarse-to-fine search :func:`teleprim.numerics.compiled.window_argmax`
        (pruned; the same sample as the argmax of :meth:`log_likelihood` plus the prior over
        every sample).

        Returns
        -------
        n : int
            Offset of the best sample, in steps (negative: behind ``s0``).
        f_best, f_zero : float
            Log-posterior at the best sample and at ``s0`` itself.
        """
        xd = np.ascontiguousarray(np.asarray(x, dtype=float)[self.dofs])
        i, f_best, f_zero = window_argmax(
            xd, self._args, float(s0), float(step), int(lookback), int(ahead), bool(forward), float(prior_sd),
            self._no_extra if log_extra is None else np.ascontiguousarray(log_extra, dtype=float))
        return int(i) - int(lookback), float(f_best), float(f_zero)


def first_departure_reference(path: np.ndarray, i: int, n: int, band: np.ndarray, circular: bool) -> int:
    """The first of the ``n`` samples of ``path`` (D, G + 1) from column ``i`` on (rhythmic:
    modulo ``G``) where some axis departs from its value at ``i`` by more than ``band`` (D,);
    ``n`` if none (numpy; the reference of the kernel
    :func:`teleprim.numerics.compiled.first_departure` that the lead's target uses)."""
    G = path.shape[1] - 1
    idx = (i + np.arange(n)) % G if circular else i + np.arange(n)
    far = np.abs(path[:, idx] - path[:, [i]]) > band[:, None]
    return int(np.argmax(far.any(axis=0))) if far.any() else idx.size


def descent_bottom_reference(gate, path: np.ndarray, i: int, k: int, u1: float, band: np.ndarray,
                             allowance: float, circular: bool) -> float | None:
    """The numpy reference of :func:`teleprim.numerics.compiled.descent_bottom` (the lead's
    descent, ``ClockEstimator._still_until``), through the turn gate's
    :meth:`~teleprim.sharing.phase_filter.TurnGate.next_bottom`; None for none."""
    G = path.shape[1] - 1
    j = (i + k) % G if circular else i + k
    out: float | None = None
    for d in range(path.shape[0]):
        if not path[d, j] - path[d, i] < -band[d]:
            continue
        p = gate.next_bottom(d, u1, 0.5)
        if p is None:
            continue
        kk = np.arange(j, j + int(round((p - u1) * G)) + 1)
        run = path[d, kk % G] if circular else path[d, np.minimum(kk, G)]
        # a descent: nowhere on the way higher than the allowance above its lowest so far
        if float(np.max(run - np.minimum.accumulate(run))) <= allowance * band[d]:
            out = p if out is None else max(out, p)
    return out


#: The last fraction of a rhythmic cycle whose start ties count as just before its start: the
#: cycle's end is the way back to its start position (default 42 of the bench tied 0.998 with
#: the lift out of hole 0 at 0.205). Every start that the scan of seeds 0-129 moved there was
#: within 0.018 of the wrap (docs/held_out_clock.md section 13).
START_WRAP = 0.05


def start_likelihood(model, start_noise: float, plain: PhaseLikelihood | None = None) -> PhaseLikelihood:
    """The start's likelihood over all of ``model``'s DOFs, with ``start_noise`` times each
    axis's spread added to the position variance (the operator's own deviation from the demos;
    0: Table 1's, ``plain``, built if not given). Both agents start with it.

    Raises
    ------
    ArgumentError
        If ``start_noise`` is negative or not finite.
    """
    if not (np.isfinite(start_noise) and start_noise >= 0):
        raise ArgumentError(f"start_noise must be >= 0, got {start_noise!r}")
    plain = PhaseLikelihood(model, range(model.n_dofs)) if plain is None else plain
    if start_noise == 0:
        return plain
    return PhaseLikelihood(model, range(model.n_dofs), position_noise=float(start_noise) * plain.spread)


def start_clock(likelihood: PhaseLikelihood, phase, position: np.ndarray, samples: int = 1300,
                tolerance: float = 2.0, wrap: float = START_WRAP) -> float:
    """Initial clock (Table 1): maximum likelihood over ``samples`` phases, earliest tie.

    Parameters
    ----------
    likelihood : PhaseLikelihood
        Over the DOFs that inform the start (Table 1: all of them).
    phase : DiscretePhase or RhythmicPhase
    position : array, shape (n_dofs,)
    samples : int
        ``N2``, spread evenly over the cycle (rhythmic) or the movement (discrete).
    tolerance : float
        Phases within this many nats of the best are ties; the earliest wins.
    wrap : float
        Rhythmic only: a tie within this fraction of a cycle before its end counts as that far
        *before* the start, so that it wins over a later tie further from the start than it
        (the way back to the start position against the lift out of the first hole). A start
        behind the operator is recoverable, one ahead of it is not.
    """
    u = phase.progress_samples(int(samples))
    s = phase.from_progress(u)
    ll = likelihood.log_likelihood_pruned(position, s)
    ties = np.flatnonzero(ll >= ll.max() - tolerance)
    if phase.circular:
        back = 1.0 - u[ties]
        from_start = np.where(back <= wrap, back, u[ties])
        return float(s[ties[int(np.argmin(from_start))]])  # of two as near, the lower progress
    return float(s[ties[0]])  # u ascending: the earliest tie


@dataclass
class ClockState:
    """The estimator's state of Table 1, explicit so that a loop can log or restore it.

    Attributes
    ----------
    s : float
        The clock (unwrapped for rhythmic models).
    step_sum : float
        ``Step_sum``: accumulated advance.
    count : int
        ``l``: re-estimations so far.
    last_best : float or None
        The previous maximum-likelihood sample (for the average of increments).
    held : bool
        The last update held the clock (operator outside the demonstrations).
    behind : bool
        The last update found the best sample behind the clock (``Delta`` branch).
    rate : float
        Predicted advance per ``period`` until the next re-estimation.
    elapsed : float
        Seconds since the last re-estimation.
    """

    s: float
    step_sum: float = 0.0
    count: int = 0
    last_best: float | None = None
    held: bool = False
    behind: bool = False
    rate: float = 0.0
    elapsed: float = 0.0


class ClockEstimator:
    """The clock of the agent-synchronized mode (Table 1).

    Parameters
    ----------
    model : Primitive
    operator_dofs : sequence of int
        DOFs the operator drives.
    window : int
        ``N``: samples ahead of the clock in each re-estimation (paper: 4000).
    step : float
        ``delta``: spacing of the window's samples (paper: 2e-4; phase units: radians for
        rhythmic, the canonical variable for discrete).
    increment : float
        ``Delta``: advance per re-estimation when the estimate falls behind (paper: 1e-3).
    start_samples : int
        ``N2``: phases over the whole range for the initial clock (paper: 1300).
    sigma_s : float, optional
        Width of the prior around the predicted clock; default ``N delta / 8``.
    outside : float
        Standard deviations beyond which a position counts as outside the demonstrations.
    period : float or None
        Seconds between re-estimations (default 0.02); in between the clock advances at the
        predicted increment per ``period``. ``None``: re-estimate at every call.
    average : {"pace", "increments", "corrections"}
        How the clock's rate between re-estimations is predicted (see the module
        docstring): ``"pace"`` (default) the slope of the informative estimates over the last
        ``pace_window`` s; ``"increments"`` the average advance of the estimate since the
        start; ``"corrections"`` Table 1's literal ``Step_sum`` of ``s_best - s_cur``.
    start_tolerance : float
        Log-likelihood (nats) within which start phases count as ties (earliest wins).
    rate_prior : int
        Pseudo-updates at the learned pace that ``Step_sum`` and ``l`` start with (Table 1:
        0). With none, the average increment starts at 0 and a clock whose operator rests
        at the start never moves.
    lookback : int, optional
        Samples behind the clock in the window (Table 1: 1; default ``N // 4``).
    min_gain : float
        Log-posterior gain (nats) a move away from the predicted clock needs (Table 1: 0).
    position_noise : float
        The operator's own deviation from the demonstrations, as a fraction of each operator
        DOF's spread over the movement (Table 1: 0): added to the model's position variance
        in the clock's likelihood, so that an operator who carries the peg a few mm higher
        than the demonstrators does not pull the clock to where the demos were that high.
    velocity_evidence : bool
        Use the operator's velocity on its axes as evidence (Table 1: False); see
        :meth:`PhaseLikelihood.velocity_factors`.
    velocity_noise : float
        Uncertainty of that velocity, as a fraction of each DOF's spread times the learned
        pace (units/s).
    velocity_span : float
        Seconds over which the operator's velocity is measured (from its positions at the
        re-estimations).
    fastest : float
        The fastest operator pace the velocity evidence allows, relative to the learned one.
    pace_window : float
        Seconds of informative estimates whose slope is the predicted pace (``average="pace"``).
    pace_prior : float
        Seconds at the learned pace that the pace estimate starts from (its prior weight).
    skip_slack : float or None
        The clock may not move ahead over more motion on the operator's axes (the path length
        of the model's mean path there) than the operator made in the last ``skip_window`` s
        plus this fraction of the axes' spread; ``None`` (Table 1): no such limit.
    skip_window : float
        Seconds of the operator's own motion that bound a move ahead.
    estimator : {"window", "filter"}
        ``"window"`` (default): Table 1's window search with the options above;
        ``"filter"``: the grid filter over progress and pace of
        :mod:`teleprim.sharing.phase_filter` (the start rule and the "outside" hold as above;
        ``period`` passes on, the window options are unused).
    filter_options : dict, optional
        Keyword arguments of :class:`~teleprim.sharing.phase_filter.PhaseFilter`.
    lead : float or None
        The clock the agent runs on leads the estimate over the stretches ahead where the
        model's mean path on the operator's axes is still (Table 1: ``None``, no lead): up to
        the last phase before that path departs from its value at the estimate by more than
        ``lead`` times an axis's spread, at most at ``lead_pace`` times the learned pace.
        There the operator's axes carry no evidence of its progress, and being early is safe
        for the agent's axes (they wait where the operator's next motion starts) while being
        late is not (the operator may start it at once). The estimate itself is unchanged,
        and keeps following the operator while the agent's clock is halted. With the filter's
        turn gate (``filter_options={"turn_band": ...}``, on by default) the lead stops where
        the gate caps the filter's clock: at the bottom of a hole the operator has not risen
        from (the withdrawal comes back within the lead's band of a height low in the descent,
        so the lead alone carried the agent's clock onto it).
    lead_pace : float
        The fastest the lead advances, relative to the learned pace.
    lead_descent : float or None
        Where the mean path departs *downwards* on an operator axis and goes on down to a
        bottom of the filter's turn gate (a hole) without rising by more than this fraction
        of the lead's band on the way, the lead goes on to that bottom (the gate then holds
        the clock there until the operator has risen from it, as at any gated bottom).
        Demos that carry at heights changing from hole to hole leave a mean path that already
        sinks before the agent's axes reach the hole; an operator carrying above it lowers
        from its own height, and a lead that stopped where the path first sank left the
        agent's axes short of the hole (docs/held_out_clock.md section 16). ``None`` (the
        former lead, and Table 1): the lead ends at the departure.
    start_noise : float
        The operator's own deviation from the demos at the start, as a fraction of each DOF's
        spread over the movement (Table 1: 0), added to the model's position variance in the
        start rule's likelihood (see the module docstring).
    """

    def __init__(self, model, operator_dofs: Sequence[int] | np.ndarray, window: int = 4000, step: float = 2e-4,
                 increment: float = 1e-3, start_samples: int = 1300, sigma_s: float | None = None,
                 outside: float = 5.0, period: float | None = 0.02, average: str = "increments",
                 start_tolerance: float = 2.0, rate_prior: int = 100, lookback: int | None = None,
                 min_gain: float = 3.0, position_noise: float = 0.0, velocity_evidence: bool = False,
                 velocity_noise: float = 0.3, velocity_span: float = 0.04, fastest: float = 3.0,
                 pace_window: float = 4.0, pace_prior: float = 0.5, skip_slack: float | None = None,
                 skip_window: float = 1.0,
                 estimator: str = "window", filter_options: dict | None = None, lead: float | None = None,
                 lead_pace: float = 4.0, lead_descent: float | None = None, start_noise: float = 0.0) -> None:
        if isinstance(window, bool) or int(window) != window or window < 1:
            raise ArgumentError(f"window must be an integer >= 1, got {window!r}")
        if isinstance(start_samples, bool) or int(start_samples) != start_samples or start_samples < 2:
            raise ArgumentError(f"start_samples must be an integer >= 2, got {start_samples!r}")
        for name, v in (("step", step), ("increment", increment), ("outside", outside)):
            if not (np.isfinite(v) and v > 0):
                raise ArgumentError(f"{name} must be a positive number, got {v!r}")
        if period is not None and not (np.isfinite(period) and period > 0):
            raise ArgumentError(f"period must be a positive number or None, got {period!r}")
        if average not in ("pace", "increments", "corrections"):
            raise ArgumentError(f"average must be 'pace', 'increments' or 'corrections', got {average!r}")
        if not (np.isfinite(start_tolerance) and start_tolerance >= 0):
            raise ArgumentError(f"start_tolerance must be >= 0, got {start_tolerance!r}")
        self.model = model
        self.window, self.step, self.increment = int(window), float(step), float(increment)
        self.start_samples = int(start_samples)
        self.outside = float(outside)
        self.period = None if period is None else float(period)
        self.sigma_s = float(sigma_s) if sigma_s is not None else self.window * self.step / 8.0
        if not (np.isfinite(self.sigma_s) and self.sigma_s > 0):
            raise ArgumentError(f"sigma_s must be a positive number, got {sigma_s!r}")
        self.average = average
        self.start_tolerance = float(start_tolerance)
        if isinstance(rate_prior, bool) or int(rate_prior) != rate_prior or rate_prior < 0:
            raise ArgumentError(f"rate_prior must be an integer >= 0, got {rate_prior!r}")
        self.rate_prior = int(rate_prior)
        for name, v in (("position_noise", position_noise), ("velocity_noise", velocity_noise)):
            if not (np.isfinite(v) and v >= 0):
                raise ArgumentError(f"{name} must be >= 0, got {v!r}")
        for name, v in (("velocity_span", velocity_span), ("fastest", fastest)):
            if not (np.isfinite(v) and v > 0):
                raise ArgumentError(f"{name} must be a positive number, got {v!r}")
        spread = PhaseLikelihood(model, operator_dofs).spread
        self.position_noise = float(position_noise)
        self.operator = PhaseLikelihood(model, operator_dofs, position_noise=self.position_noise * spread)
        self.all_dofs = PhaseLikelihood(model, range(model.n_dofs))
        self.start_dofs = start_likelihood(model, start_noise, self.all_dofs)
        self.start_noise = float(start_noise)
        self.velocity_evidence = bool(velocity_evidence)
        self.velocity_noise = float(velocity_noise)
        self.velocity_span = float(velocity_span)
        self.fastest = float(fastest)
        # Floor of 1e-9 units/s: a DOF that never moves in the demos still gives a finite z.
        self._v_noise = np.maximum(self.velocity_noise * spread * abs(float(model.phase.rate(model.phase.start))),
                                   1e-9)
        self._history: deque[tuple[float, np.ndarray]] = deque()
        self._time = 0.0
        self.velocity: np.ndarray | None = None
        if not (np.isfinite(pace_window) and pace_window > 0):
            raise ArgumentError(f"pace_window must be a positive number, got {pace_window!r}")
        if skip_slack is not None and not (np.isfinite(skip_slack) and skip_slack >= 0):
            raise ArgumentError(f"skip_slack must be >= 0 or None, got {skip_slack!r}")
        if not (np.isfinite(skip_window) and skip_window > 0):
            raise ArgumentError(f"skip_window must be a positive number, got {skip_window!r}")
        self.pace_window = float(pace_window)
        if not (np.isfinite(pace_prior) and pace_prior > 0):
            raise ArgumentError(f"pace_prior must be a positive number, got {pace_prior!r}")
        self.pace_prior = float(pace_prior)
        self.skip_slack = None if skip_slack is None else float(skip_slack) * float(spread.sum())
        self.skip_window = float(skip_window)
        self._fixes: deque[tuple[float, float]] = deque()  # (time, informative estimate)
        self._path = 0.0  # the operator's path length on its axes so far
        self._path_log: deque[tuple[float, float]] = deque()
        self._last_op: np.ndarray | None = None
        # Window offsets [-delta, 0, delta, ..., N delta] in units of delta; discrete clocks
        # run towards s_end < 1, so their window extends the other way.
        self._direction = model.phase.direction
        self.lookback = self.window // 4 if lookback is None else int(lookback)
        if self.lookback < 1:
            raise ArgumentError(f"lookback must be >= 1, got {lookback!r}")
        if not (np.isfinite(min_gain) and min_gain >= 0):
            raise ArgumentError(f"min_gain must be >= 0, got {min_gain!r}")
        self.min_gain = float(min_gain)
        if model.phase.circular and (self.window + self.lookback) * self.step >= np.pi:
            raise ArgumentError("the window (N + lookback) * delta must span less than half a cycle (pi)")
        self.state = ClockState(s=float(model.phase.start))
        if lead is not None and not (np.isfinite(lead) and lead > 0):
            raise ArgumentError(f"lead must be a positive number or None, got {lead!r}")
        if not (np.isfinite(lead_pace) and lead_pace > 0):
            raise ArgumentError(f"lead_pace must be a positive number, got {lead_pace!r}")
        self.lead = None if lead is None else float(lead)
        self.lead_pace = float(lead_pace)
        number = isinstance(lead_descent, (int, float)) and not isinstance(lead_descent, bool)
        if lead_descent is not None and not (number and math.isfinite(lead_descent) and lead_descent >= 0):
            raise ArgumentError(f"lead_descent must be None or a number >= 0, got {lead_descent!r}")
        self.lead_descent = None if lead_descent is None else float(lead_descent)
        self._lead_band = None if lead is None else float(lead) * spread  # (D,)
        # The mean path on the operator's axes on a progress grid (the lead's target) and its
        # path length (skip_slack): computed at their first use (_mean_path, _arc_table), ~45 ms
        # of a session's start that Table 1's window clock never needs.
        self._mean_table: tuple[np.ndarray, np.ndarray] | None = None
        self._arc_tables: tuple[np.ndarray, np.ndarray] | None = None
        self._out = self.state.s  # the clock the agent runs on (the estimate, or ahead of it)
        self._target: float | None = None  # the lead's target, recomputed at re-estimations
        # The compiled cycles' filter updates (compiled_update): their buffers and scalars.
        self._update_buffers: np.ndarray | None = None
        self._update_scalars: np.ndarray | None = None
        self._update_given = False  # compiled_update's tuple went to the cycles _end_updates takes back
        self._target_count = -1
        make_filter = ESTIMATORS.get(estimator) if isinstance(estimator, str) else None
        if make_filter is None:
            raise ArgumentError(f"estimator must be one of {', '.join(map(repr, ESTIMATORS))}, got {estimator!r}")
        self.estimator = estimator
        self.filter_options = dict(filter_options or {})
        self.filter = make_filter(self, filter_options)

    def settings(self) -> dict:
        """The estimator's parameters as a run's settings record them (Table 1's names)."""
        return {"N": self.window, "delta": self.step, "Delta": self.increment, "N2": self.start_samples,
                "sigma_s": self.sigma_s, "lookback": self.lookback, "min_gain": self.min_gain,
                "period": self.period, "average": self.average, "position_noise": self.position_noise,
                "velocity_evidence": self.velocity_evidence, "velocity_noise": self.velocity_noise,
                "skip_slack": self.skip_slack, "estimator": self.estimator, "lead": self.lead,
                "lead_pace": self.lead_pace, "lead_descent": self.lead_descent, "start_noise": self.start_noise,
                "filter_options": dict(self.filter_options)}

    # -- helpers ---------------------------------------------------------------------
    def _clip(self, s: float) -> float:
        if self.model.phase.circular:  # a cycle has no range to keep to
            return float(s)
        return float(np.clip(s, self.model.phase.s_end, 1.0))

    @property
    def s(self) -> float:
        """The clock the agent runs on (rhythmic: unwrapped): the estimate, or with ``lead``
        ahead of it."""
        return self._out if self.lead is not None else self.state.s

    @s.setter
    def s(self, value: float) -> None:
        value = float(value)
        if self.lead is not None:
            if value == self._out:  # the agent handing back the clock it was given
                return
            self._out = value  # moved from outside (autonomy, a test): the estimate follows
        self.state.s = value

    @property
    def phase(self) -> float:
        """The clock, wrapped into ``[0, 2π)`` for rhythmic models."""
        return float(self.model.phase.wrap(self.s))

    # -- Table 1 ---------------------------------------------------------------------
    def start(self, position: np.ndarray) -> float:
        """Initial clock: maximum likelihood over ``N2`` phases using all DOFs (Table 1)."""
        s0 = start_clock(self.start_dofs, self.model.phase, position, self.start_samples,
                         self.start_tolerance)
        # Step_sum and l start with `rate_prior` updates at the learned pace.
        self.state = ClockState(s=s0, step_sum=self.rate_prior * self.learned_step(s0),
                                count=int(self.rate_prior))
        self._history.clear()
        self._time, self.velocity = 0.0, None
        self._fixes.clear()
        self._path_log.clear()
        self._path, self._last_op = 0.0, None
        self.state.rate = self.state.step_sum / max(self.state.count, 1)
        if self.filter is not None:
            self.filter.start(s0)
            self.state.s = self.filter.s
        self._out, self._target, self._target_count = self.state.s, None, -1
        return self.state.s

    @staticmethod
    def _mean_path_arc(model, dofs: np.ndarray, samples: int = 2001) -> tuple[np.ndarray, np.ndarray]:
        """Progress grid and the cumulative path length of the model's mean path on ``dofs``."""
        u = np.linspace(0.0, 1.0, samples)
        X = model.envelope_on(model.phase.from_progress(u))[..., 0][dofs]  # (D, G)
        steps = np.abs(np.diff(X, axis=1)).sum(axis=0)
        return u, np.concatenate([[0.0], np.cumsum(steps)])

    def _mean_path(self) -> tuple[np.ndarray, np.ndarray]:
        """The progress grid (1001 samples) and the model's mean path on the operator's axes
        there, shape (D, 1001); computed once, at the first use."""
        if self._mean_table is None:
            model = self.model
            u = np.linspace(0.0, 1.0, 1001)
            mean = model.envelope_on(model.phase.from_progress(u))[..., 0][self.operator.dofs]
            self._mean_table = (u, mean)
        return self._mean_table

    def _arc_table(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_mean_path_arc` on the operator's DOFs, computed once, at the first use."""
        if self._arc_tables is None:
            self._arc_tables = self._mean_path_arc(self.model, self.operator.dofs)
        return self._arc_tables

    def _arc_at(self, s: float) -> float:
        """Path length of the mean path from the cycle's start to phase ``s`` (unwrapped)."""
        if self.model.phase.circular:
            k = np.floor(s / TWO_PI)
            arc_u, arc = self._arc_table()
            return float(np.interp(s / TWO_PI - k, arc_u, arc) + k * arc[-1])
        arc_u, arc = self._arc_table()
        return float(np.interp(self.model.phase.to_progress(np.array([s]))[0], arc_u, arc))

    def _ahead_limit(self, s: float, ahead: int) -> int:
        """Samples ahead of ``s`` the clock may reach: no more motion on the operator's axes
        than the operator's own over the last ``skip_window`` s plus the slack."""
        if self.skip_slack is None:
            return ahead
        log = self._path_log
        made = self._path - log[0][1] if log else 0.0
        s_max = self._phase_at_arc(self._arc_at(s) + made + self.skip_slack)
        n = self._direction * (s_max - s) / self.step
        return int(max(0, min(ahead, np.floor(n + 1e-9))))

    def _still_until(self, s: float, descent: bool = True) -> float:
        """The last phase (rhythmic: unwrapped) ahead of ``s``, within half a cycle, before the
        model's mean path on the operator's axes departs from its value at ``s`` by more than
        the lead's band on some axis; with ``lead_descent`` (and ``descent``), where that
        departure is a descent into a gated bottom, the bottom
        (:func:`~teleprim.numerics.compiled.descent_bottom`). The kernel
        :func:`~teleprim.numerics.compiled.still_progress` (the compiled cycles' too)."""
        ph = self.model.phase
        u0 = float(ph.to_progress(s))  # a scalar: numpy's same operation as on an array of one
        band = self._lead_band
        assert band is not None  # only with lead
        du = still_progress(u0, *self._lead_tables(descent))
        if ph.circular:
            return float(s + TWO_PI * du)
        return float(ph.from_progress(min(u0 + du, 1.0)))

    def _lead_tables(self, descent: bool = True) -> tuple:
        """:func:`~teleprim.numerics.compiled.still_progress`'s arguments after ``u0``: the mean
        path, the lead's band, ``lead_descent`` and whether it applies (with ``descent`` and a
        turn gate), the gate's bottoms, whether rhythmic."""
        gate = None if self.filter is None else self.filter.gate
        use = bool(descent and self.lead_descent is not None and gate is not None)
        if gate is not None:
            bottoms, count = gate.bottoms, gate.bottom_count
        else:
            bottoms, count = np.zeros((1, 1)), np.zeros(1, dtype=np.int64)
        band = self._lead_band if self._lead_band is not None else np.zeros(self.operator.dofs.size)  # no lead
        return (self._mean_path()[1], band, float(self.lead_descent or 0.0), use, bottoms, count,
                bool(self.model.phase.circular))

    def autonomous_start(self, s: float) -> float:
        """The clock an agent that switches to full autonomy at its clock ``s`` goes on from:
        ``s``, but not past where the operator's axes begin the descent the lead went on
        through (``lead_descent``), nor behind the estimate. The agent now drives those axes
        too, from where the operator left them, above the hole: from the bottom it would lift
        at once, and miss the hole (docs/held_out_clock.md section 16)."""
        if self.lead is None or self.lead_descent is None:
            return float(s)
        est = self.state.s
        start = self._still_until(est, descent=False)
        d = self._direction
        if d * (s - start) <= 0:
            return float(s)
        return float(max(est, start) if d > 0 else min(est, start))

    def _phase_at_arc(self, target: float) -> float:
        """The phase (rhythmic: unwrapped) at which the mean path on the operator's axes has
        covered ``target`` of path length since the cycle's start: the last phase before it
        moves on beyond ``target``."""
        if self.model.phase.circular:
            total = self._arc_table()[1][-1]
            k = np.floor(target / total) if total > 0 else 0.0
            return float(TWO_PI * (self._progress_at_arc(target - k * total) + k))
        return float(self.model.phase.from_progress(np.array([self._progress_at_arc(target)]))[0])

    def _progress_at_arc(self, a: float) -> float:
        arc_u, arc = self._arc_table()
        i = int(np.clip(np.searchsorted(arc, a, side="right") - 1, 0, arc.size - 2))
        da = arc[i + 1] - arc[i]
        return float(arc_u[i] + (0.0 if da <= 0 else min((a - arc[i]) / da, 1.0)) * (arc_u[i + 1] - arc_u[i]))

    def _track_operator(self, position: np.ndarray) -> None:
        """Accumulate the operator's path length on its axes (at the re-estimations)."""
        xd = np.asarray(position, dtype=float)[self.operator.dofs]
        if self._last_op is not None:
            self._path += float(np.abs(xd - self._last_op).sum())
        self._last_op = xd
        log = self._path_log
        log.append((self._time, self._path))
        while len(log) > 1 and self._time - log[1][0] >= self.skip_window:
            log.popleft()

    def learned_step(self, s: float) -> float:
        """The clock's advance per ``period`` at the learned pace, at phase ``s``."""
        dt = self.period if self.period is not None else 0.01
        return abs(float(self.model.phase.rate(s))) * dt

    def is_outside(self, position: np.ndarray) -> bool:
        """True when every operator DOF is more than ``outside`` sd from every component."""
        op = self.operator
        return bool(all_far_at(np.asarray(position, dtype=float), op.dofs, op.mu_x, op.var_x, self.outside ** 2))

    def best_sample(self, position: np.ndarray) -> float:
        """The window's maximum-a-posteriori phase around the current clock.

        A move away from the clock is kept only if it raises the log-posterior by at least
        ``min_gain`` (else the clock's own sample is returned).
        """
        return self._best(position)[0]

    def _best(self, position: np.ndarray) -> tuple[float, bool]:
        """:meth:`best_sample`, and whether it is informative (a move that passed ``min_gain``)."""
        st = self.state
        back, ahead = self.lookback, self.window
        if not self.model.phase.circular:
            # Only samples inside [s_end, 1] are phases the model has; the window runs towards
            # s_end, so "ahead" is the distance down to s_end.
            eps = 1e-9 * self.step
            ahead = int(min(ahead, np.floor((st.s - self.model.phase.s_end) / self.step + eps)))
            back = int(min(back, np.floor((1.0 - st.s) / self.step + eps)))
            ahead, back = max(ahead, 0), max(back, 0)
        ahead = self._ahead_limit(st.s, ahead)
        extra = None
        if self.velocity_evidence and self.velocity is not None:
            extra = self.operator.velocity_factors(self.velocity, self._v_noise, self.fastest)
        units, f_best, f_zero = self.operator.best_in_window(
            position, st.s, self.step, back, ahead, self.model.phase.circular, self.sigma_s, log_extra=extra)
        if units == 0 or f_best - f_zero < self.min_gain:
            return st.s, False
        return float(st.s + self._direction * self.step * units), True

    def between_reestimations(self, s: float) -> tuple | None:
        """What a compiled loop needs to run :meth:`update` for the cycles between two
        re-estimations of Table 1's window clock (no filter, no lead, a ``period``), from the
        clock ``s`` (the phase filter's clock: :meth:`_between_updates`): ``(state, dofs, mu_x,
        var_x, outside2, forward, period, circular, s_end, inline, search)`` with ``state = [s,
        rate, elapsed, time, 0, 0, count, step_sum, last_best, has_last_best, behind, inline
        re-estimations]`` (then ``state[12:]`` zero: the filter's fields), which the loop updates
        in place and hands back to :meth:`end_between`. None for the other clocks.

        Such a cycle does what :meth:`update` does (the outside test, ``s += forward rate dt /
        period`` clipped, ``elapsed += dt``); the loop leaves any cycle whose position is
        outside to :meth:`update` itself. At a cycle whose re-estimation is due: with
        ``inline`` (a rhythmic clock, ``average`` "increments" or "corrections", no
        ``velocity_evidence``, no ``skip_slack``: the bench's and Table 1's settings) the loop
        makes it itself, :meth:`_reestimate`'s arithmetic on the same floats
        (``search = (window tables, zero evidence, lookback, ahead, step, sigma_s, min_gain,
        increment, corrections)``, the window search :func:`~teleprim.numerics.compiled.window_argmax`);
        otherwise it stops there (``elapsed = 0``, ``state[5] = 1``) and :meth:`end_between`
        makes it in Python.
        """
        if self.period is None:
            return None
        if self.filter is not None:
            return self._between_updates(s)
        if self.lead is not None:
            return None
        st, ph = self.state, self.model.phase
        # What _reestimate reads and writes beyond these (the velocity's history, the path
        # log) is read only with velocity_evidence or skip_slack, so the inline
        # re-estimations leave it as it was.
        inline = (bool(ph.circular) and self.average != "pace" and not self.velocity_evidence
                  and self.skip_slack is None)
        state = np.array([float(s), st.rate, st.elapsed, self._time, 0.0, 0.0, float(st.count), st.step_sum,
                          0.0 if st.last_best is None else float(st.last_best),
                          0.0 if st.last_best is None else 1.0, 1.0 if st.behind else 0.0, 0.0,
                          *np.zeros(_FILTER_FIELDS)])
        return self._compiled_tuple(state, inline)

    def _compiled_tuple(self, state: np.ndarray, inline: bool) -> tuple:
        op, ph = self.operator, self.model.phase
        search = (op._args, op._no_extra, int(self.lookback), int(self.window), float(self.step),
                  float(self.sigma_s), float(self.min_gain), float(self.increment), self.average == "corrections")
        return (state, op.dofs, op.mu_x, op.var_x, self.outside ** 2, float(self._direction), self.period,
                bool(ph.circular), 0.0 if ph.circular else float(ph.s_end), inline, search)

    def _between_updates(self, s: float) -> tuple | None:
        """:meth:`between_reestimations` for the phase filter's clock (``estimator="filter"``,
        rhythmic, the whole update at once: not ``spread_update``), with or without the lead,
        from the agent's clock ``s``; None where this cycle is Python's (the belief would be
        relocated, the agent's clock is not the one this clock gave it).

        ``state[12:25]`` = ``[1 (the filter), estimate, the filter's progress, rate, elapsed,
        due time, cap, the lead's target, the target is the last update's, the lead's pace
        (phase/s), lead on, an estimate ran, dt]``. The compiled cycle does :meth:`update`'s
        (or, halted, :meth:`observe`'s) arithmetic on the same floats, and stops where a filter
        update is due (``state[5]`` 1; 3 from :meth:`observe`) or the lead's target is stale (2):
        :meth:`end_between` makes that cycle's rest in Python.
        """
        st, f, ph = self.state, self.filter, self.model.phase
        if not ph.circular or f.spread_update or f._pending:
            return None
        if abs(st.s - f.s) > 1e-9 * (1.0 + abs(st.s)):
            return None  # _update_filter relocates the belief: Python's cycle
        if s != (self._out if self.lead is not None else st.s):
            return None  # the agent's clock moved it (the setter): Python's cycle
        fs = f.state
        fresh = self._target is not None and self._target_count == st.count
        lead_rate = 0.0 if self.lead is None else self.lead_pace * abs(float(ph.rate(st.s)))
        state = np.array([float(s), st.rate, st.elapsed, self._time, 0.0, 0.0, float(st.count), st.step_sum, 0.0, 0.0,
                          0.0, 0.0, 1.0, st.s, fs.u, fs.rate, fs.elapsed, f.period * (1.0 - 1e-9), fs.cap,
                          0.0 if self._target is None else float(self._target), 1.0 if fresh else 0.0, lead_rate,
                          0.0 if self.lead is None else 1.0, 0.0, 0.0, 0.0, 0.0])
        return self._compiled_tuple(state, False)

    def compiled_update(self) -> tuple | None:
        """What the compiled cycles need to make the phase filter's updates themselves, with the
        lead's target after each (:func:`teleprim.sim.mujoco.cycles.run_cycles`' ``fu``): the
        filter's scalars and belief, two buffers for the beliefs it makes, the update's tables
        and state (:func:`~teleprim.numerics.compiled_filter.filter_update`'s arguments) and
        :meth:`_lead_tables`. None where the cycles leave the update to Python: other clocks
        than the rhythmic phase filter's whole update with its turn gate. :meth:`_end_updates`
        takes the updates back."""
        f = self.filter
        if f is None or f.spread_update or f.gate is None or not self.model.phase.circular or f.state.gate is None:
            return None
        if f._tables is None:
            # Built here too, not only at the first update, so that a session's compiled cycles
            # need one variant of run_cycles (numba compiles one per argument types), not two.
            # Not when the filter is made: an agent handed between processes stays small.
            f._build_tables()
        st = f.state
        if self._update_buffers is None or self._update_buffers.shape[1:] != st.belief.shape:
            self._update_buffers = np.empty((2, *st.belief.shape))
        self._update_scalars = fs = f._scalars()
        self._update_given = True
        lead = self._lead_tables(self.lead is not None)
        return (fs, self._update_buffers, np.ascontiguousarray(st.belief), f._tables, f._terms, f._work, f._pu, f._box,
                f.gate.tables, st.gate.arrays(), st.history, st.history_meta, st.velocity, f._no_velocity,
                f.velocity_evidence, f.velocity_span, f.period, f.paces, f.grid, f.lead, f.gain, f.fastest,
                f.duration, f.turn_floor, lead)

    def end_between(self, state: np.ndarray, position: np.ndarray) -> float:
        """Take back the state of :meth:`between_reestimations` after the compiled cycles (the
        re-estimations they made inline included) and, where they stopped at a due
        re-estimation, make it at ``position`` (the slave's, that cycle's) as :meth:`update`
        would; returns the clock."""
        if state[12]:
            return self._end_updates(state, position)
        st = self.state
        st.s, st.elapsed, self._time = float(state[0]), float(state[2]), float(state[3])
        if state[11]:
            st.rate, st.count, st.step_sum = float(state[1]), int(state[6]), float(state[7])
            st.last_best = float(state[8]) if state[9] else None
            st.behind, st.held = bool(state[10]), False
        if state[5]:
            self._reestimate(position)
        return st.s

    def _end_updates(self, state: np.ndarray, position: np.ndarray) -> float:
        """:meth:`end_between` for the phase filter's clock (:meth:`_between_updates`): the
        state back, then the rest of the cycle the compiled cycles stopped in, as
        :meth:`_update_filter` and :meth:`_lead_to` (or :meth:`observe`) make it."""
        st, f = self.state, self.filter
        fs = f.state
        made = int(state[25])
        if made > 0:  # the updates the compiled cycles made (compiled_update); u and elapsed below
            assert self._update_buffers is not None and self._update_scalars is not None
            f._take_scalars(self._update_scalars)
            fs.belief = self._update_buffers[(made - 1) % 2].copy()
            fs.velocity_known = bool(state[26])
            st.count, st.behind, st.rate = int(state[6]), bool(state[10]), float(state[1])
        self._time = float(state[3])
        st.s, fs.u, fs.elapsed = float(state[13]), float(state[14]), float(state[16])
        if state[23]:
            st.held = False
        if self.lead is not None:
            self._out = float(state[0])
        if self._update_given and self.lead is not None:  # the lead's target, as the cycles left it
            self._target = float(state[19])
            self._target_count = st.count if state[20] else -1
        self._update_given = False
        due, halted, dt = int(state[5]), bool(state[4]), float(state[24])
        if due == 1:  # _update_filter's update, then (not halted) the lead
            f.update(position, outside=False)
            st.count += 1
            st.behind = fs.behind
            st.rate = fs.rate * f.period
            if self.lead is not None and not halted:
                self._lead_to(st.s, dt)
        elif due == 2:  # the lead, its target recomputed
            self._lead_to(st.s, dt)
        elif due == 3:  # observe's update (halted, no lead)
            f.update(position, outside=False)
        return self.s

    def update(self, position: np.ndarray, dt: float | None = None) -> float:
        """Advance the clock by one control cycle of ``dt`` seconds; returns it.

        With ``period`` set, the clock is re-estimated (Table 1) once per ``period`` and in
        between moves on at the predicted increment per ``period``, so that the motion is
        smooth at any control rate and the paper's ``delta``, ``Delta`` apply as given. With
        ``period=None`` every call is one iteration of Table 1. With ``lead`` the clock
        returned leads the estimate over the still stretches of the operator's axes.
        """
        if self.lead is None:
            return self._estimate(position, dt)
        return self._lead_to(self._estimate(position, dt), dt)

    def _lead_to(self, est: float, dt: float | None) -> float:
        """The agent's clock after one cycle: towards the lead's target (the end of the still
        stretch ahead of the estimate ``est``) at most at ``lead_pace``, never behind the
        estimate, never backwards; it holds while the estimate holds (outside)."""
        st = self.state
        if st.held:
            return self._out
        if self._target is None or self._target_count != st.count:
            self._target = self._still_until(est)
            self._target_count = st.count
        d = self._direction
        dt = dt if dt is not None else (self.period or 0.01)
        step = self.lead_pace * abs(float(self.model.phase.rate(est))) * dt
        out = self._out + d * step
        if d * (out - self._target) > 0:
            out = self._target
        gate_cap = self.filter.state.cap if self.filter is not None else np.inf
        if np.isfinite(gate_cap):  # nor past a turn the operator has not made (the filter's gate)
            cap_s = float(self.model.phase.from_progress(gate_cap))
            if d * (out - cap_s) > 0:
                out = cap_s
        if d * (est - out) > 0:
            out = est
        if d * (out - self._out) > 0:
            self._out = self._clip(out)
        return self._out

    def _estimate(self, position: np.ndarray, dt: float | None) -> float:
        """:meth:`update` without the lead: the estimate after one cycle."""
        st = self.state
        forward = self._direction
        self._time += dt if dt is not None else (self.period or 0.01)
        if self.filter is not None:
            return self._update_filter(position, dt)
        if self.is_outside(position):
            # Checked every cycle, not only at re-estimations: the clock holds at once.
            st.held, st.behind, st.rate = True, False, 0.0
            return st.s
        if self.period is None or dt is None:
            self._reestimate(position)
            st.s = self._clip(st.s + forward * st.rate)
            return st.s
        st.s = self._clip(st.s + forward * st.rate * dt / self.period)
        st.elapsed += dt
        if st.elapsed >= self.period * (1.0 - 1e-9):
            st.elapsed = 0.0
            self._reestimate(position)
        return st.s

    def observe(self, position: np.ndarray, dt: float) -> float:
        """The agent's clock is halted (tracking): the filter follows the operator, the
        clock holds; Table 1's window estimator does nothing, unless the clock leads the
        estimate (``lead``): then the estimate goes on following the operator. Returns the
        clock."""
        st, f = self.state, self.filter
        if self.lead is not None:
            self._estimate(position, dt)
            return self._out
        if f is None:
            return st.s
        self._time += dt
        if abs(st.s - f.s) > 1e-9 * (1.0 + abs(st.s)):
            f.relocate(st.s)
        f.state.elapsed += dt
        if f.state.elapsed >= f.period * (1.0 - 1e-9):
            f.update(position, outside=self.is_outside(position))
        return st.s

    def _update_filter(self, position: np.ndarray, dt: float | None) -> float:
        """``estimator="filter"``: the clock follows :class:`~teleprim.sharing.phase_filter.PhaseFilter`."""
        st, f = self.state, self.filter
        if abs(st.s - f.s) > 1e-9 * (1.0 + abs(st.s)):
            f.relocate(st.s)  # moved from outside (autonomy): the belief follows
        outside = self.is_outside(position)
        if outside:
            # As Table 1's estimator: the clock holds at once; the belief is only predicted.
            st.held, st.behind, st.rate = True, False, 0.0
            f.state.rate = 0.0
        else:
            st.held = False
        step = dt if dt is not None else f.period
        if outside:
            f.state.elapsed += step
        else:
            st.s = f.advance(step)
        if f.state.elapsed >= f.period * (1.0 - 1e-9):
            f.update(position, outside=outside)
            st.count += 1
            st.behind = f.state.behind
            st.rate = f.state.rate * f.period
        return st.s

    def _reestimate(self, position: np.ndarray) -> None:
        """One maximum-likelihood round of Table 1 around the current (predicted) clock."""
        st = self.state
        self._measure_velocity(position)
        self._track_operator(position)
        if self.is_outside(position):
            st.held, st.behind, st.rate = True, False, 0.0
            return
        st.held = False
        best, informative = self._best(position)
        st.count += 1
        st.behind = (best - st.s) * self._direction < 0
        if self.average == "pace":
            if informative:
                fx = self._fixes
                fx.append((self._time, best))
                while len(fx) > 2 and self._time - fx[1][0] >= self.pace_window:
                    fx.popleft()
            if not st.behind:
                st.s = self._clip(best)
            st.rate = self.increment if st.behind else self._pace() * (self.period or 0.01)
            st.step_sum = st.rate * st.count
            st.last_best = best
            return
        if st.behind:
            # The operator is behind the clock: keep it and creep on by Delta.
            st.step_sum += self.increment
            st.rate = self.increment
        else:
            base = st.last_best if (self.average == "increments" and st.last_best is not None) else st.s
            st.step_sum += abs(best - base)
            st.s = self._clip(best)
            st.rate = st.step_sum / st.count
        st.last_best = best

    def _pace(self) -> float:
        """The operator's pace (phase units/s): the slope of the informative estimates over
        the last ``pace_window`` s, with ``pace_prior`` s at the learned pace as prior."""
        r0 = abs(float(self.model.phase.rate(self.state.s)))
        t0 = self.pace_prior
        fx = self._fixes
        if len(fx) < 2:
            return r0
        (ta, sa), (tb, sb) = fx[0], fx[-1]
        advance = max(self._direction * (sb - sa), 0.0)
        return (advance + r0 * t0) / (tb - ta + t0)

    def _measure_velocity(self, position: np.ndarray) -> None:
        """The operator's velocity over the last ``velocity_span`` s, from the positions seen
        at re-estimations (None until two are ``velocity_span`` apart)."""
        h = self._history
        h.append((self._time, np.array(position, dtype=float)))
        while len(h) > 2 and self._time - h[1][0] >= self.velocity_span * (1.0 - 1e-9):
            h.popleft()
        t0, x0 = h[0]
        span = self._time - t0
        self.velocity = (h[-1][1] - x0) / span if span >= 0.5 * self.velocity_span else None

    def advance_learned(self, dt: float, tau: float = 1.0) -> float:
        """Advance at the learned pace (full autonomy); the estimator's state follows."""
        ph = self.model.phase
        st = self.state
        if self.lead is not None:
            st.s = self._out  # the autonomous clock goes on from the one the agent ran on
        new = ph.advance(st.s, dt, tau)
        st.s = float(ph.limit(new))
        self._out = st.s
        self._target = None
        st.last_best = None
        st.elapsed = 0.0
        if self.filter is not None:
            self.filter.state.elapsed = 0.0
        self._history.clear()  # the operator's axes were the agent's: no velocity of its own
        self.velocity = None
        self._fixes.clear()
        self._path_log.clear()
        self._last_op = None
        return st.s


def reference_progress_map(model, reference_times: np.ndarray, reference_progress: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """How a generator's true (nominal) progress maps onto the model's progress.

    The model's clock is its reference demo's normalised time (re-timed onto a common clock
    if the learning did so): the reference's true progress at the times the learning worked
    on, paired with the model's progress there, is that map. Where the reference held its
    progress (a hesitation) the first time it reached the value is used.

    Parameters
    ----------
    model : Primitive
        Learned from demos whose true progress is known.
    reference_times : array, shape (n,)
        Sample times of the model's reference demo (``model.training.recorded("reference")``).
    reference_progress : array, shape (n,)
        Its true progress at those times, non-decreasing in [0, 1].

    Returns
    -------
    nominal : array, shape (m,)
        Strictly increasing true progress values.
    progress : array, shape (m,)
        The model's progress (fraction of its cycle) at each.
    """
    from teleprim.learning.phases import demo_progress, model_progress

    ref = int(model.training.recorded("reference"))
    t_rec = np.asarray(model.training.recorded("times")[ref], dtype=float)
    p_true = np.maximum.accumulate(np.interp(t_rec, np.asarray(reference_times, float),
                                             np.asarray(reference_progress, float)))
    u_model = model_progress(model, demo_progress(model, ref))
    nominal, first = np.unique(p_true, return_index=True)
    return nominal, np.asarray(u_model, dtype=float)[first]


class TrueProgressClock:
    """A diagnostic clock that is handed the operator's true phase (the "oracle").

    Not an estimator (it is not in :data:`ESTIMATORS`, nothing outside a benchmark can know
    the operator's true progress): it answers whether a run's failure is the clock's. The
    agent's behaviour is otherwise unchanged: during a tracking halt the clock holds (the
    agent does not call :meth:`update`) and the next update jumps to the truth; in autonomy
    it runs at the learned pace.

    Parameters
    ----------
    model : Primitive
    times : array, shape (n,)
        The operator recording's own times, from 0.
    phases : array, shape (n,)
        The model's phase (unwrapped) the operator is at, at each of ``times``.
    speed : float
        The replay's speed: session time ``t`` is recording time ``speed * t``.
    """

    def __init__(self, model, times: np.ndarray, phases: np.ndarray, speed: float = 1.0) -> None:
        self.model = model
        self.times = np.asarray(times, dtype=float)
        self.phases = np.asarray(phases, dtype=float)
        if self.times.shape != self.phases.shape or self.times.size < 2 or not np.all(np.isfinite(self.phases)):
            raise ArgumentError("times and phases must be finite arrays of one shape with >= 2 entries")
        if not (np.isfinite(speed) and speed > 0):
            raise ArgumentError(f"speed must be a positive number, got {speed!r}")
        self.speed = float(speed)
        self._time = 0.0
        self.s = float(self.phases[0])

    @classmethod
    def from_truth(cls, model, times: np.ndarray, progress: np.ndarray, nominal: np.ndarray,
                   model_progress: np.ndarray, speed: float = 1.0) -> TrueProgressClock:
        """From the operator recording's true progress at its ``times`` and the map
        (``nominal``, ``model_progress``) of :func:`reference_progress_map`."""
        u = np.interp(np.asarray(progress, dtype=float), nominal, model_progress)
        return cls(model, times, model.phase.from_progress(u), speed)

    def truth(self, t: np.ndarray | float) -> np.ndarray:
        """The operator's true phase at session time(s) ``t``."""
        return np.interp(np.asarray(t, dtype=float) * self.speed, self.times, self.phases)

    def start(self, position: np.ndarray) -> float:
        self._time = 0.0
        self.s = float(self.truth(0.0))
        return self.s

    def update(self, position: np.ndarray, dt: float | None = None) -> float:
        self._time += dt if dt is not None else 0.02
        self.s = float(self.truth(self._time))
        return self.s

    def observe(self, position: np.ndarray, dt: float) -> float:
        self._time += dt
        return self.s

    def advance_learned(self, dt: float, tau: float = 1.0) -> float:
        self._time += dt
        ph = self.model.phase
        self.s = float(ph.limit(ph.advance(self.s, dt, tau)))
        return self.s

    def autonomous_start(self, s: float) -> float:
        return float(s)

    def settings(self) -> dict:
        return {"estimator": "oracle"}


#: The phase filter's fields of the compiled cycles' clock state (ClockEstimator._between_updates).
_FILTER_FIELDS = 13


def _window_search(clock: ClockEstimator, options: dict | None) -> None:
    """Table 1's window search: no belief beside the clock (the factory returns None)."""


def _phase_filter(clock: ClockEstimator, options: dict | None):
    """The grid filter over progress and pace (:class:`~teleprim.sharing.phase_filter.PhaseFilter`)
    on the clock's operator DOFs; ``period`` defaults to the clock's."""
    from teleprim.sharing.phase_filter import PhaseFilter

    opts = dict(options or {})
    opts.setdefault("period", clock.period if clock.period is not None else 0.02)
    return PhaseFilter(clock.model, clock.operator.dofs, **opts)


#: The clock estimators by name (``ClockEstimator(estimator=...)``): each factory takes the
#: clock and its ``filter_options`` and returns the belief that follows the operator beside
#: the clock, or None for Table 1's window search alone.
ESTIMATORS = {"window": _window_search, "filter": _phase_filter}


__all__ = ["COARSE_NATS", "ESTIMATORS", "PRUNE_NATS", "START_WRAP", "ClockEstimator", "ClockState", "PhaseLikelihood",
           "TrueProgressClock", "descent_bottom_reference", "first_departure_reference", "reference_progress_map",
           "start_clock", "start_likelihood"]
