"""The EM that aligns and encodes at once (Pervez et al., Sec. 2.3).

Every sample is a vector ``z = [o, s]``: the observed part ``o`` (all DOFs' forcing terms and
positions) and the phase ``s``. The reference demonstration is the *complete* data set, its
phase known and evenly spaced; the phases of the other demonstrations are *missing*. One
clock per time sample is shared by all DOFs, so the alignment uses all of them at once.

Two phase updates are implemented.

``alignment="literal"`` is the algorithm as printed: the E-step computes responsibilities of
both data sets on all variables (the incomplete set's with its current phase guesses), each
component's prediction of every missing phase and the first and second moments of Ghahramani
& Jordan (1994); the M-step updates weights, means (circular mean of the phase for rhythmic
models) and covariances with the ``A_l`` blocks; then each missing phase is replaced by its
GMR prediction with responsibilities computed on all variables. Two readings were needed:
the M-step's ``a_22`` uses the expected second moment (conditional variance plus squared
prediction), as Ghahramani & Jordan's derivation has it, and the incomplete set's phase in
the means is each component's prediction. The tracked log-likelihood is the observed-data
one, ``sum log p(z_ref) + sum log p(o_other)``.

Measured on ``teleprim synth`` data, the literal update barely moves a demo whose timing
differs from the reference's. The reason: with the current phase inside the responsibilities,
the update ``s <- sum_m r_m(o, s) shat_m(o)`` is a mean-shift step towards the nearest mode of
``p(o, s)`` in ``s``; it cannot leave the basin of its initial guess, and teleoperated demos
start far from their true alignment.

``alignment="sequence"`` (the default) keeps the model and the objective and replaces the
phase update by a step that can: for each incomplete demo it finds the monotone phase path
(the clock may stop — a hesitation — but never runs backwards) that maximises
``sum_t log p(o_t, s_t)`` by dynamic programming over a phase grid, with ``p(o | s)``
approximated by a Gaussian with the GMM's conditional mean and diagonal variance at each grid
phase. The path is then polished sample by sample with the precision-weighted form of the
paper's own GMR update (an exact ascent step on ``log p(o_t, s_t)``), projected back onto
non-decreasing sequences by isotonic regression, and every proposal is accepted only if it
raises the exact ``sum_t log p(o_t, s_t)``. With the M-step of complete-data EM on the
completed data, the tracked objective ``sum_i log p(o_i, s_i)`` cannot decrease.

Why a clock that runs backwards is projected away: a DMP's canonical system is monotone,
so a phase sequence that decreases within a demo would ask reproduction to traverse a piece of
path twice; an operator who undoes a motion is making a new motion, not rewinding time.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from teleprim.dmp.phase import Phase
from teleprim.errors import ArgumentError
from teleprim.numerics.compiled_em import isotonic_increasing, phase_update
from teleprim.numerics.compiled_em import monotone_path as _monotone_path
from teleprim.numerics.constants import TWO_PI
from teleprim.numerics.gmm import (
    GMM,
    Conditioner,
    estep,
    mstep,
    regularize,
    wrap_angle,
    wrap_phase,
)
from teleprim.numerics.series import at_progress


@dataclass
class EMResult:
    """What the asynchronous EM returns.

    Attributes
    ----------
    gmm : GMM
        Over ``[o, s]``; the phase is the last dimension.
    progress : list of array, each shape (n_samples,)
        Estimated progress (phase as a fraction of the reference's clock, in [0, 1]) of each
        demo's samples; the reference's is the evenly spaced truth.
    log_likelihood : list of float
        Objective at each iteration (see module docstring for which one).
    iterations : int
    converged : bool
    backward_steps : list of int
        Per demo, how many consecutive samples had a decreasing phase in the final estimate
        (always 0 for ``"sequence"``).
    """

    gmm: GMM
    progress: list[np.ndarray]
    log_likelihood: list[float]
    iterations: int
    converged: bool
    backward_steps: list[int] = field(default_factory=list)


def initial_gmm(Zref: np.ndarray, n_components: int, reg: np.ndarray, circular: bool) -> GMM:
    """Initialise by cutting the reference into ``n_components`` equal time segments.

    Parameters
    ----------
    Zref : array, shape (n_samples, n_dims)
        Reference data with its known phase in the last column.
    """
    n, d = Zref.shape
    segments = np.array_split(np.arange(n), n_components)
    means = np.stack([Zref[seg].mean(axis=0) for seg in segments])
    covs = np.stack([np.atleast_2d(np.cov(Zref[seg].T, bias=True)) if len(seg) > 1
                     else np.zeros((d, d)) for seg in segments])
    priors = np.array([len(seg) for seg in segments], dtype=float)
    covs = regularize(covs, reg)
    return GMM(priors / priors.sum(), means, covs, [d - 1] if circular else [])


def _phase_values(phase: Phase, u: np.ndarray) -> np.ndarray:
    s = phase.from_progress(u)
    return wrap_phase(s) if phase.circular else s


def _grid_observation_model(
    gmm: GMM, s_grid: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gaussian approximation of ``p(o | s)`` at each grid phase, and ``log p(s)``.

    Returns
    -------
    mean, var : array, shape (G, n_obs)
    log_prior : array, shape (G,)
    """
    d = gmm.n_dims
    cond = gmm.conditioner([d - 1])
    Sg = s_grid[:, None]
    w = np.exp(cond.log_weights(Sg))  # (G, K)
    cm = cond.component_means(Sg)  # (G, K, n_obs)
    mean = np.einsum("gk,gko->go", w, cm)
    cvar = np.diagonal(cond.cond_cov, axis1=1, axis2=2)  # (K, n_obs)
    second = w @ cvar + np.einsum("gk,gko->go", w, cm * cm)
    var = np.maximum(second - mean * mean, 1e-12 * (1.0 + second))
    log_prior = gmm.marginal([d - 1]).log_pdf(Sg)
    return mean, var, log_prior


def monotone_path(log_score: np.ndarray, anchored: bool = True) -> np.ndarray:
    """Grid index per sample of the non-decreasing path of highest total score.

    Solves ``max sum_t log_score[t, g_t]`` subject to ``g_0 <= g_1 <= ...`` by dynamic
    programming; each row needs only a running maximum, so the cost is O(n G). (DTW libraries
    take series, not a probabilistic local score, hence this small routine.) Compiled
    (:func:`teleprim.numerics.compiled_em.monotone_path`); the tests check it against a numpy
    reference and an exhaustive search.

    Parameters
    ----------
    log_score : array, shape (n_samples, G)
    anchored : bool
        Force the path to start at grid index 0 and end at ``G - 1``.

    Returns
    -------
    path : array of int, shape (n_samples,)
    """
    return _monotone_path(np.ascontiguousarray(log_score, dtype=float), bool(anchored))


def _propose_sequence(O: np.ndarray, u_grid: np.ndarray, obs_model: tuple) -> np.ndarray:
    mean, var, log_prior = obs_model
    inv = 1.0 / var
    # log N(o_t; mean_g, diag var_g) for all (t, g) by two matrix products, the (n, G)
    # arithmetic in place (n = G = 1000: each temporary is 8 MB of fresh pages).
    cross = (2.0 * O) @ (mean * inv).T
    score = (O * O) @ inv.T
    score -= cross
    del cross
    score += np.sum(mean * mean * inv, axis=1)[None, :]
    score *= 0.5
    log_norm = -0.5 * np.sum(np.log(TWO_PI * var), axis=1)
    np.subtract(log_norm[None, :], score, out=score)
    score += log_prior[None, :]
    return u_grid[monotone_path(score, anchored=True)]


def _phase_posterior_parts(gmm: GMM, O: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each component's GMR prediction of the phase from ``o``, and its variance.

    Returns
    -------
    shat : array, shape (n, K)
    v : array, shape (K,)
    """
    d = gmm.n_dims
    cond = gmm.conditioner(list(range(d - 1)), [d - 1])
    shat = cond.component_means(O)[..., 0]
    return shat, cond.cond_cov[:, 0, 0]


def _refine(gmm: GMM, O: np.ndarray, u: np.ndarray, phase: Phase, steps: int,
            resp: np.ndarray | None = None, cond: Conditioner | None = None) -> np.ndarray:
    """Precision-weighted GMR update of each sample's phase
    (:func:`teleprim.numerics.compiled_em.phase_update`), then isotonic projection.

    ``resp`` are the responsibilities at the current phases, if already known; ``cond`` the
    GMM's conditioner of the phase on ``o``, if already built.

    Parameters
    ----------
    O : array, shape (n, d - 1)
        The demo's observations.
    u : array, shape (n,)
        Their current progress.
    resp : array, shape (n, K), optional

    Returns
    -------
    array, shape (n,): the refined progress, non-decreasing, in [0, 1].
    """
    d = gmm.n_dims
    if cond is None:
        cond = gmm.conditioner(list(range(d - 1)), [d - 1])
    v = np.maximum(cond.cond_cov[:, 0, 0], 1e-12)
    for step in range(steps):
        s = _phase_values(phase, u)
        r = resp if (step == 0 and resp is not None) else gmm.responsibilities(np.column_stack([O, s]))
        upd = phase_update(np.ascontiguousarray(O, dtype=float), s, np.ascontiguousarray(r),
                           np.ascontiguousarray(cond.mean_in), cond.mean_out[:, 0].copy(),
                           np.ascontiguousarray(cond.gain[:, 0, :]), v, phase.circular)
        if phase.circular:
            u = u + upd / TWO_PI
        else:
            u = phase.to_progress(np.clip(upd, phase.from_progress(1.0), 1.0))
    u = isotonic_increasing(np.clip(u, 0.0, 1.0))
    return np.clip(u, 0.0, 1.0)


def realign(observed: list[np.ndarray], progress: list[np.ndarray], reference: int,
            phase: Phase, model: Callable[[list[np.ndarray], list[np.ndarray]], GMM],
            max_passes: int, once_per_phase: bool = True, phase_prior: bool = False,
            ) -> tuple[list[np.ndarray], int]:
    """Alternate the sequence step with a model refitted to the current phases.

    Each pass fits ``model(data, progress)`` (a GMM over ``[o, s]`` with every phase known)
    and moves every incomplete demo onto its monotone path of highest ``sum_t log p(o_t | s_t)``
    under it (the dynamic programme of ``alignment="sequence"``, on a grid of one phase per
    sample); it stops when no path moves by more than two grid steps, or after
    ``max_passes``. This is the EM's own phase step with a different M-step: the
    asynchronous EM's GMM lets components specialise on single demos (see
    :func:`teleprim.learning.baselines.phase_tiled_gmm`), and its ``p(o | s)`` then ranks
    phases by the demo a component holds, not by where the demos are at that phase.

    What the model is fitted to (``once_per_phase``, the default): every demo's observations
    sampled at the grid's phases through its current progress (where a path stands still,
    only its first sample counts, as in :func:`teleprim.learning.features.retime` and the DTW
    average), each at its grid phase. Fitted to the samples as they fall instead, a demo
    whose path stands still at a phase while the demo moves puts that whole stretch into the
    phase's window: the window's mean becomes the stretch's, its variance the stretch's
    extent, and the stretch is then explained best where it already sits, so the
    misalignment holds itself in place and grows pass by pass (measured on LASA Line seed 4:
    one demo's path stood still at 0.70 over 232 of its 1000 samples, 80 % of that window).

    What a path is scored by (``phase_prior=False``, the default): ``log p(o | s)``, not
    ``log p(o, s)``. The model's ``p(s)`` is the density of the current paths' phases (each
    window's prior is its share of the samples, which rewards a path for dwelling where the
    last ones dwelled) times the discrete phase's Jacobian ``|du/ds| ∝ 1/s``, a pull
    towards late phases of ``ln(s(0)/s(1))`` (4.6) nats per unit of progress and sample;
    neither says where the demo is. The monotone, anchored path is the prior on timing.

    Parameters
    ----------
    observed : list of array, each shape (n, n_obs)
    progress : list of array, each shape (n,)
        Starting phases (as progress), e.g. the asynchronous EM's, non-decreasing; the
        reference's is kept.
    reference : int
    phase : Phase
        Discrete.
    model : callable
        ``model(data, progress) -> GMM`` over ``[o, s]``: one array of observations and
        one of their progress per demo.
    max_passes : int
    once_per_phase : bool
        Fit the model to each demo sampled once per grid phase (default), or to its
        samples at their current phases (the behaviour before; see above).
    phase_prior : bool
        Score paths by ``log p(o, s)`` (the behaviour before) rather than ``log p(o | s)``.

    Returns
    -------
    progress : list of array, each shape (n,)
        Non-decreasing, in [0, 1], anchored at 0 and 1.
    passes : int
        Passes run.
    """
    n = observed[reference].shape[0]
    u_grid = np.linspace(0.0, 1.0, n)
    s_grid = _phase_values(phase, u_grid)
    progress = [np.asarray(p, dtype=float) for p in progress]
    passes = 0
    while passes < max_passes:
        passes += 1
        if once_per_phase:
            gmm = model([at_progress(u_grid, p, O) for p, O in zip(progress, observed)],
                        [u_grid] * len(observed))
        else:
            gmm = model(list(observed), progress)
        mean, var, log_prior = _grid_observation_model(gmm, s_grid)
        obs_model = (mean, var, log_prior if phase_prior else np.zeros_like(log_prior))
        moved = 0.0
        for j, O in enumerate(observed):
            if j == reference:
                continue
            prop = _propose_sequence(O, u_grid, obs_model)
            moved = max(moved, float(np.max(np.abs(prop - progress[j]))))
            progress[j] = prop
        if moved <= 2.0 / n:
            break
    return progress, passes


def initial_alignment(features: list[np.ndarray], reference: int) -> list[np.ndarray]:
    """Progress of every demo aligned to the reference on offset-robust features.

    The features are each DOF's position and velocity, standardised over all demos; the
    alignment is the monotone path of least squared distance (:func:`monotone_path`).
    Velocities matter here: teleoperated demos differ by large offsets (travel height, say)
    that a reference-only model takes for misalignment, while their velocities agree.

    Parameters
    ----------
    features : list of array, each shape (n_samples, n_features)
    reference : int

    Returns
    -------
    list of array, each shape (n_samples,)
        Progress in [0, 1]; the reference's is evenly spaced.
    """
    allf = np.vstack(features)
    scale = allf.std(axis=0)
    scale[scale <= 0] = 1.0
    B = features[reference] / scale
    n_ref = B.shape[0]
    out = []
    for j, A in enumerate(features):
        if j == reference:
            out.append(np.linspace(0.0, 1.0, n_ref))
            continue
        A = A / scale
        # -||a - b||^2 expanded: one matrix product instead of an (n, n, d) array, the rest
        # in place.
        score = (2.0 * A) @ B.T
        score -= np.sum(A * A, 1)[:, None]
        score -= np.sum(B * B, 1)[None, :]
        out.append(monotone_path(score) / (n_ref - 1.0))
    return out


@dataclass
class EMStart:
    """What both alignments start from (:func:`initialize`).

    Attributes
    ----------
    n : int
        Samples per demo.
    others : list of int
        The incomplete demos (every one but the reference).
    u_lin : array, shape (n,)
        The reference's progress, evenly spaced.
    progress : list of array, each shape (n,)
        Every demo's starting progress: evenly spaced, as the paper initialises them.
    Zref : array, shape (n, n_obs + 1)
        The reference's observed variables and its known phase.
    reg : array, shape (n_obs + 1,)
    gmm : GMM
        From segments of the reference (:func:`initial_gmm`).
    """

    n: int
    others: list[int]
    u_lin: np.ndarray
    progress: list[np.ndarray]
    Zref: np.ndarray
    reg: np.ndarray
    gmm: GMM


@dataclass(frozen=True)
class EMOptions:
    """The iteration's settings (see :func:`fit_async_em`)."""

    max_iter: int = 100
    tol: float = 1e-4
    grid_size: int | None = None
    refine_steps: int = 1
    callback: Callable[[int, float], None] | None = None
    initial_progress: list[np.ndarray] | None = None


def initialize(observed: list[np.ndarray], reference: int, phase: Phase, n_components: int,
               reg: np.ndarray | float) -> EMStart:
    """The shared initialisation: evenly spaced missing phases, a GMM from the reference.

    Parameters
    ----------
    observed : list of array, each shape (n_samples, n_obs)
    reference : int
    phase : Phase
    n_components : int
    reg : float or array, shape (n_obs + 1,)

    Raises
    ------
    ValueError
        If the demos differ in shape.
    """
    k = len(observed)
    n = observed[reference].shape[0]
    if any(O.shape != observed[reference].shape for O in observed):
        raise ArgumentError("all demos must have the same shape after re-sampling")
    others = [j for j in range(k) if j != reference]
    u_lin = np.linspace(0.0, 1.0, n)
    # Missing phases start evenly spaced in progress: linear in s for rhythmic, exponential
    # in s for discrete, as the paper initialises them.
    progress = [u_lin.copy() for _ in range(k)]
    Zref = np.column_stack([observed[reference], _phase_values(phase, u_lin)])
    reg = np.broadcast_to(np.asarray(reg, dtype=float), (Zref.shape[1],)).copy()
    gmm = initial_gmm(Zref, n_components, reg, phase.circular)
    return EMStart(n, others, u_lin, progress, Zref, reg, gmm)


class Alignment(ABC):
    """One way of estimating the missing phases inside the EM.

    Subclasses must implement :meth:`fit`, and say whether the phases they estimate never
    decrease within a demo (``monotone``: only such phases define a re-timing) and whether
    the incomplete demos start from :func:`initial_alignment` (``warm_start``) rather than
    from evenly spaced phases.
    """

    monotone: bool
    warm_start: bool

    @abstractmethod
    def fit(self, observed: list[np.ndarray], phase: Phase, start: EMStart,
            options: EMOptions) -> EMResult:
        """Iterate from ``start`` until converged or ``options.max_iter``."""


class SequenceAlignment(Alignment):
    """``alignment="sequence"``: a monotone path by dynamic programming, polished by the GMR
    update, each proposal kept only if it raises the demo's exact objective."""

    monotone = True
    warm_start = True

    def fit(self, observed: list[np.ndarray], phase: Phase, start: EMStart,
            options: EMOptions) -> EMResult:
        k, n = len(observed), start.n
        progress, reg, gmm = start.progress, start.reg, start.gmm
        circ = gmm.circular_mask
        G = options.grid_size or n
        u_grid = np.linspace(0.0, 1.0, G)
        s_grid = _phase_values(phase, u_grid)
        if phase.circular:
            s_grid[-1] = TWO_PI - 1e-9  # the grid's end is the cycle's end, not its start
        rows = [slice(j * n, (j + 1) * n) for j in range(k)]
        N = k * n
        PD = start.Zref.shape[1] - 1  # the phase localises components: prune the E-step by it
        if options.initial_progress is not None:
            for j in start.others:
                progress[j] = np.asarray(options.initial_progress[j], dtype=float).copy()
        Z = np.vstack([np.column_stack([observed[j], _phase_values(phase, progress[j])])
                       for j in range(k)])
        # E-step results of the current parameters on the current data, kept up to date so
        # that every sample's density is computed once per change.
        resp, ll = gmm.estep(Z, PD)
        history: list[float] = []
        converged = False
        run_dp = True
        refine_steps = options.refine_steps
        it = 0
        for it in range(1, options.max_iter + 1):
            # M-step on the completed data. The first one turns the reference-only
            # initialisation into a model of all demos, so that the phase step sees the
            # spread between demos before it judges an alignment.
            priors, means, covs = mstep(Z, resp, reg, circ, sparse=True)
            candidate = GMM(priors, means, covs, gmm.circular)
            c_resp, c_ll = candidate.estep(Z, PD)
            # Circular means and regularisation make the M-step approximate; never accept a
            # step that lowers the objective.
            if it > 1 and c_ll.sum() < history[-1]:
                converged = True
                break
            gmm, resp, ll = candidate, c_resp, c_ll
            # Phase step for every incomplete demo; a proposal is kept only if it raises
            # that demo's exact sum of log p(o_t, s_t).
            changed = False
            obs_model = _grid_observation_model(gmm, s_grid) if run_dp else None
            cond = gmm.conditioner(list(range(PD)), [PD]) if refine_steps else None
            for j in start.others:
                O = observed[j]
                if obs_model is not None:  # the global search runs this iteration
                    prop = _propose_sequence(O, u_grid, obs_model)
                    moved = np.max(np.abs(prop - progress[j])) > 2.0 / G
                    changed |= self._accept(gmm, O, prop, phase, PD, j, rows[j], progress, Z, resp, ll) and moved
                if refine_steps:
                    prop = _refine(gmm, O, progress[j], phase, refine_steps, resp[rows[j]], cond)
                    self._accept(gmm, O, prop, phase, PD, j, rows[j], progress, Z, resp, ll)
            # The global search is only needed until it stops moving the paths.
            run_dp = run_dp and changed
            history.append(float(ll.sum()))
            if options.callback is not None:
                options.callback(it, history[-1])
            if len(history) > 1 and not run_dp and history[-1] - history[-2] <= options.tol * N:
                converged = True
                break
        return EMResult(gmm, progress, history, it, converged, [0] * k)

    @staticmethod
    def _accept(gmm: GMM, O: np.ndarray, prop: np.ndarray, phase: Phase, PD: int, j: int,
                rows: slice, progress: list[np.ndarray], Z: np.ndarray, resp: np.ndarray,
                ll: np.ndarray) -> bool:
        """Keep demo ``j``'s proposed progress if it raises its exact objective; the data
        and E-step results are updated in place. Returns whether it was kept."""
        zj = np.column_stack([O, _phase_values(phase, prop)])
        rj, llj = gmm.estep(zj, PD)
        if not llj.sum() > ll[rows].sum():
            return False
        progress[j] = prop
        Z[rows] = zj
        resp[rows], ll[rows] = rj, llj
        return True


class LiteralAlignment(Alignment):
    """``alignment="literal"``: the algorithm as printed (Ghahramani & Jordan's moments,
    the GMR phase update with responsibilities on all variables)."""

    monotone = False
    warm_start = False

    def fit(self, observed: list[np.ndarray], phase: Phase, start: EMStart,
            options: EMOptions) -> EMResult:
        k, n, others = len(observed), start.n, start.others
        reference = next(j for j in range(k) if j not in others)
        progress, reg, gmm = start.progress, start.reg, start.gmm
        circ = gmm.circular_mask
        Oc = observed[reference]
        sc = _phase_values(phase, start.u_lin)
        Oi = np.vstack([observed[j] for j in others])
        si = np.concatenate([_phase_values(phase, progress[j]) for j in others])
        d = start.Zref.shape[1]
        history: list[float] = []
        converged = False
        it = 0
        for it in range(1, options.max_iter + 1):
            Zc = np.column_stack([Oc, sc])
            Zi = np.column_stack([Oi, si])
            h, llc = estep(Zc, gmm.priors, gmm.means, gmm._prec_chol, circ)
            r, _ = estep(Zi, gmm.priors, gmm.means, gmm._prec_chol, circ)
            shat, v = _phase_posterior_parts(gmm, Oi)  # (n2, K), (K,)
            lli = gmm.marginal(list(range(d - 1))).log_pdf(Oi)
            history.append(float(llc.sum() + lli.sum()))
            if options.callback is not None:
                options.callback(it, history[-1])
            if len(history) > 1 and abs(history[-1] - history[-2]) <= options.tol * Zi.shape[0] * k / (k - 1):
                converged = True
                break
            gmm = _mstep_missing_phase(Oc, sc, h, Oi, r, shat, v, reg, phase.circular)
            si = self._phase_update(gmm, Oi, si, phase)
        # Report progress; rhythmic phases are unwrapped along each demo for that.
        backward = [0] * k
        for a, j in enumerate(others):
            u = phase.progress_along(si[a * n:(a + 1) * n])
            backward[j] = int(np.sum(np.diff(u) < 0))
            progress[j] = u
        return EMResult(gmm, progress, history, it, converged, backward)

    @staticmethod
    def _phase_update(gmm: GMM, Oi: np.ndarray, si: np.ndarray, phase: Phase) -> np.ndarray:
        """GMR of every missing phase with responsibilities on all variables (the current
        phase guesses among them)."""
        r2 = gmm.responsibilities(np.column_stack([Oi, si]))
        shat2, _ = _phase_posterior_parts(gmm, Oi)
        if phase.circular:
            return wrap_phase(np.arctan2(np.sum(r2 * np.sin(shat2), 1), np.sum(r2 * np.cos(shat2), 1)))
        return np.clip(np.sum(r2 * shat2, axis=1), 1e-12, 1.0)


#: The phase updates of the EM by name (``fit_async_em(..., alignment=name)``).
ALIGNERS: dict[str, Alignment] = {"sequence": SequenceAlignment(), "literal": LiteralAlignment()}
#: Their names.
ALIGNMENTS = tuple(ALIGNERS)


def fit_async_em(
    observed: list[np.ndarray],
    reference: int,
    phase: Phase,
    n_components: int,
    alignment: str = "sequence",
    max_iter: int = 100,
    tol: float = 1e-4,
    reg: np.ndarray | float = 1e-6,
    grid_size: int | None = None,
    refine_steps: int = 1,
    callback: Callable[[int, float], None] | None = None,
    initial_progress: list[np.ndarray] | None = None,
) -> EMResult:
    """Fit a GMM over ``[o, s]`` while estimating the missing phases of non-reference demos.

    Looks ``alignment`` up in :data:`ALIGNERS`, initialises (:func:`initialize`) and runs it.

    Parameters
    ----------
    observed : list of array, each shape (n_samples, n_obs)
        Each demo's observed variables (forcing terms and positions), re-sampled to the same
        number of samples.
    reference : int
        Index of the complete (reference) demo.
    phase : DiscretePhase or RhythmicPhase
        The canonical system; rhythmic phases are circular.
    n_components : int
    alignment : {"sequence", "literal"}
        Phase update; see the module docstring.
    max_iter : int
    tol : float
        Stop when the objective's gain per sample falls below ``tol`` (as scikit-learn's
        ``GaussianMixture`` does with its lower bound).
    reg : float or array, shape (n_obs + 1,)
        Covariance regularisation added to the diagonal.
    grid_size : int, optional
        Phase grid of the sequence step (default: the number of samples).
    refine_steps : int
        GMR refinement steps per iteration in the sequence alignment.
    callback : callable, optional
        Called as ``callback(iteration, objective)`` after every iteration.
    initial_progress : list of array, each shape (n_samples,), optional
        Starting phases (as progress) of the incomplete demos for the sequence alignment,
        e.g. from :func:`initial_alignment`; default evenly spaced, as the paper has it.

    Returns
    -------
    EMResult
    """
    if alignment not in ALIGNERS:
        raise ArgumentError(f"alignment must be one of {ALIGNMENTS}, not {alignment!r}")
    start = initialize(observed, reference, phase, n_components, reg)
    options = EMOptions(max_iter, tol, grid_size, refine_steps, callback, initial_progress)
    return ALIGNERS[alignment].fit(observed, phase, start, options)


def _mstep_missing_phase(
    Oc: np.ndarray, sc: np.ndarray, h: np.ndarray,
    Oi: np.ndarray, r: np.ndarray, shat: np.ndarray, v: np.ndarray,
    reg: np.ndarray, circular: bool,
) -> GMM:
    """M-step with the incomplete set's phase replaced by its expected moments (the A_l blocks)."""
    d = Oc.shape[1] + 1
    nk = h.sum(0) + r.sum(0) + 10.0 * np.finfo(float).eps
    priors = nk / nk.sum()
    mu_o = (h.T @ Oc + r.T @ Oi) / nk[:, None]
    if circular:
        c = h.T @ np.cos(sc) + np.sum(r * np.cos(shat), axis=0)
        s = h.T @ np.sin(sc) + np.sum(r * np.sin(shat), axis=0)
        mu_s = wrap_phase(np.arctan2(s, c))
    else:
        mu_s = (h.T @ sc + np.sum(r * shat, axis=0)) / nk
    means = np.column_stack([mu_o, mu_s])
    K = means.shape[0]
    covs = np.empty((K, d, d))
    for m in range(K):
        dc = np.column_stack([Oc - mu_o[m], sc - mu_s[m]])
        di = np.column_stack([Oi - mu_o[m], shat[:, m] - mu_s[m]])
        if circular:
            dc[:, -1] = wrap_angle(dc[:, -1])
            di[:, -1] = wrap_angle(di[:, -1])
        C = (dc * h[:, m, None]).T @ dc + (di * r[:, m, None]).T @ di
        C[-1, -1] += r[:, m].sum() * v[m]  # E[s^2] = var + mean^2 in a_22
        covs[m] = C / nk[m]
    return GMM(priors, means, regularize(covs, reg), [d - 1] if circular else [])
