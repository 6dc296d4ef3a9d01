"""``learn``: from demonstrations to a :class:`~teleprim.learning.model.Primitive`."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from teleprim import schema as S
from teleprim.data.demos import Demo, check_same_dofs, common_units, load_demos
from teleprim.dmp.phase import (
    MAX_DURATION,
    MIN_DURATION,
    PHASES,
    Phase,
    make_phase,
)
from teleprim.dmp.transform import ALPHA_X, smooth_derivatives
from teleprim.errors import ArgumentError, TeleprimError
from teleprim.learning.async_em import ALIGNERS
from teleprim.learning.features import TrainingSet, prepare
from teleprim.learning.learners import (
    ENCODERS,
    ENCODINGS,
    LEARNERS,
    Fit,
    Problem,
    encode,
)
from teleprim.learning.model import MAX_GAIN, MIN_GAIN, Primitive
from teleprim.learning.record import TrainingRecord, TrainingSettings
from teleprim.numerics.gmm import MAX_COMPONENTS

__all__ = ["ENCODINGS", "LearnArguments", "check_arguments", "count_segments", "default_components",
           "encode", "learn", "regularization", "training_record"]

#: Default samples per demo after re-sampling.
N_SAMPLES = 1000
#: Default cap on EM iterations (alignment and reproduction were the same at 10 and 100).
MAX_ITER = 30
#: Covariance regularisation, relative to each dimension's variance in the data.
REG_RELATIVE = 1e-4
#: Discrete phase: its regularisation relative to the other dimensions' (see regularization).
PHASE_REG_DISCRETE = 1e-2
#: How :func:`learn` records a K it chose itself (:func:`default_components`).
COMPONENTS_RULE = "3.5 per motion segment of the reference, in [10, 100]"


def count_segments(X: np.ndarray, t: np.ndarray, rest: float = 0.2) -> int:
    """Motion segments of a demo: maximal stretches in which some DOF moves one way.

    A DOF's stretch ends where its velocity changes sign or drops below ``rest`` × its peak
    speed; stretches of different DOFs that overlap in time count once per DOF.
    """
    _, xd, _ = smooth_derivatives(t, X, window=0.3)
    total = 0
    for d in range(X.shape[1]):
        v = xd[:, d]
        peak = np.max(np.abs(v))
        if peak <= 0:
            continue
        state = np.where(v > rest * peak, 1, np.where(v < -rest * peak, -1, 0))
        moving = state[state != 0]
        if moving.size:
            total += 1 + int(np.sum(np.diff(moving) != 0) + np.sum(np.diff(np.flatnonzero(state)) > 1))
    return total


def default_components(training: TrainingSet) -> int:
    """Number of GMM components: 3.5 per motion segment of the reference, in [10, 100].

    Each DOF's monotone stretch of motion has a forcing term that accelerates and then
    brakes; three to four Gaussians along the phase follow that shape closely enough for the
    integrated motion to land where the demos did. On ``teleprim synth`` data the reference
    has 22-26 stretches (hesitations split some), so K is about 80. Measured on ``teleprim synth`` data
    (19-20 segments, seeds 0-5, ``bench``-size demos): with K = 20, 30, 40, 50, 60, 80 the
    reproductions collided 13, 4, 6, 8, 2 and 1 times in 6 runs with position feedback.
    """
    r = training.reference
    segs = count_segments(training.positions[r], training.times[r])
    return int(np.clip(round(3.5 * segs), 10, 100))


def regularization(observed: Sequence[np.ndarray], phase: Phase) -> np.ndarray:
    """Covariance regularisation of ``[o, s]``: ``REG_RELATIVE`` × each dimension's variance
    (the discrete phase's further × ``PHASE_REG_DISCRETE``).

    Parameters
    ----------
    observed : sequence of array, each shape (n, n_obs)
        Every demo's observed variables (:attr:`TrainingSet.observed`).
    phase : Phase

    Returns
    -------
    array, shape (n_obs + 1,)
    """
    allobs = np.vstack(observed)
    # A dimension that barely varies (a DOF that does not move) still gets a usable floor.
    var = np.maximum(np.var(allobs, axis=0), 1e-10 * (1.0 + np.mean(allobs, axis=0) ** 2))
    var_s = np.var(phase.from_progress(np.linspace(0, 1, observed[0].shape[0])))
    if not phase.circular:
        # s = s_end ** u packs the movement's second half into s < 0.1: a floor of 1e-4
        # var(s) there is a blur of 3-4 % of the movement (on the LASA shapes, a G drawn
        # 4 times farther from the demos' mean than their DTW average; 1.9 times at 1e-6).
        var_s *= PHASE_REG_DISCRETE
    return REG_RELATIVE * np.append(var, var_s)


#: Most samples per demo after re-sampling. The sequence step's dynamic programme holds an
#: n x n score matrix per demo (200 MB at 5000) and its cost grows as n^2: 4000 samples took
#: 8x the initial-alignment time of 1000 and 5x the time per EM iteration (measured, 4 demos).
MAX_SAMPLES = 5000
#: Most re-sampled samples in one fit (demos x samples per demo): 100x the default 4 x 1000
#: (about 100x its 5 s on 2 cores).
MAX_TOTAL_SAMPLES = 400_000


def _as_demos(demos: object) -> list[Demo]:
    """``demos`` as a list of Demo; file paths among them are loaded (CSV or NPZ)."""
    if isinstance(demos, (str, bytes, os.PathLike, Demo)):
        raise TeleprimError(f"demos must be a list of Demo objects or demo files, got one {type(demos).__name__}")
    try:
        items = list(demos)  # type: ignore[call-overload]
    except TypeError:
        raise TeleprimError(f"demos must be a list of Demo objects or demo files, got {type(demos).__name__}") from None
    for i, d in enumerate(items):
        if not isinstance(d, (str, os.PathLike, Demo)):
            raise TeleprimError(f"demos[{i}] must be a Demo or a demo file's path, got {type(d).__name__}")
    paths = [d for d in items if not isinstance(d, Demo)]
    loaded = iter(load_demos(paths)) if paths else iter(())
    return [d if isinstance(d, Demo) else next(loaded) for d in items]



def _choice(name: str, value: object, registry: dict[str, Any]) -> str:
    """``value`` if it names an entry of ``registry``; else the one-line refusal."""
    if not isinstance(value, str) or value not in registry:
        raise TeleprimError(f"{name} must be one of {', '.join(registry)}, not {value!r}")
    return value


@dataclass(frozen=True)
class LearnArguments:
    """:func:`learn`'s arguments, checked and with their defaults resolved."""

    kind: str
    method: str
    components: int | None
    seed: int
    n_samples: int
    reference: int | None
    alignment: str
    max_iter: int
    tol: float
    window: float
    alpha_x: float
    progress: Callable[[int, float], None] | None
    retimed: bool
    encoding: str


def check_arguments(demos: list[Demo], kind: str, method: str, components: object, seed: object,
                    n_samples: object, reference: object, alignment: str, max_iter: object,
                    tol: object, window: object, alpha_x: object, progress: object,
                    retimed: object, encoding: object) -> LearnArguments:
    """:func:`learn`'s arguments, in the order of its signature, checked against the
    loaded ``demos``; ``kind``, ``method`` and ``alignment`` are checked names already
    (:func:`learn` checks them before it loads the demos).

    Raises
    ------
    TeleprimError
        Naming the parameter.
    """
    if components is not None:
        components = int(S.argument("components", components, S.Number(1, MAX_COMPONENTS, integer=True)))
    n_samples = int(S.argument("n_samples", n_samples, S.Number(20, MAX_SAMPLES, integer=True)))
    if len(demos) * n_samples > MAX_TOTAL_SAMPLES:
        raise ArgumentError(f"{len(demos)} demos x {n_samples} samples is more than the {MAX_TOTAL_SAMPLES} "
                            f"samples one fit may hold: lower n_samples", "n_samples")
    seed = int(S.argument("seed", seed, S.SEED))
    max_iter = int(S.argument("max_iter", max_iter, S.Number(1, 10_000, integer=True)))
    tol = float(S.argument("tol", tol, S.Number(0)))
    window = float(S.argument("window", window, S.Number(0, 1e3, lo_open=True)))
    alpha_x = float(S.argument("alpha_x", alpha_x, S.Number(MIN_GAIN, MAX_GAIN)))
    if reference is not None:
        reference = int(S.argument("reference", reference, S.Number(0, integer=True)))
    if retimed is not None:
        retimed = bool(S.argument("retimed", retimed, S.Boolean()))
    if progress is not None and not callable(progress):
        raise TeleprimError(f"progress must be a callable or None, got {type(progress).__name__}")
    learner, aligner = LEARNERS[method], ALIGNERS[alignment]
    if retimed is None:
        retimed = learner.retimes and aligner.monotone
    if retimed and not learner.retimes:
        raise TeleprimError(f"re-timing is a step of the EM; method {method!r} has its own encoding")
    if retimed and not aligner.monotone:
        raise TeleprimError(f"re-timing needs the sequence alignment: the {alignment} EM's phases "
                            "may run backwards, which defines no re-timing")
    if encoding is None:
        encoding = PHASES[kind].default_encoding
    encoding = _choice("encoding", encoding, ENCODERS)
    refusal = ENCODERS[encoding].refusal(PHASES[kind])
    if refusal:
        raise TeleprimError(refusal)
    if reference is not None and not 0 <= reference < len(demos):
        raise TeleprimError(f"reference must index one of the {len(demos)} demos, not {reference}")
    if not alpha_x > 0:
        raise TeleprimError(f"alpha_x must be positive, not {alpha_x}")
    return LearnArguments(kind, method, components, seed, n_samples, reference, alignment, max_iter,
                          tol, window, alpha_x, cast("Callable[[int, float], None] | None", progress),
                          bool(retimed), encoding)


def _problem(demos: list[Demo], args: LearnArguments) -> Problem:
    """The demos prepared (re-sampled, forcing terms), K, the phase and the regularisation."""
    beta_x = args.alpha_x / 4.0  # critical damping
    training = prepare(demos, args.kind, args.n_samples, args.reference, args.window, args.alpha_x, beta_x)
    K = args.components if args.components is not None else default_components(training)
    if K > args.n_samples // 2:
        raise TeleprimError(f"components {K} is too many for {args.n_samples} samples per demo: at most n_samples / 2")
    duration = float(training.durations[training.reference])
    if not MIN_DURATION <= duration <= MAX_DURATION:
        # The model file could not hold it (see teleprim.dmp.phase).
        raise TeleprimError(f"{demos[training.reference].source}: the reference demo lasts {duration:g} s; "
                            f"a movement must last {MIN_DURATION:g} to {MAX_DURATION:g} s")
    phase = make_phase(args.kind, duration)
    return Problem(training, phase, K, regularization(training.observed, phase), args.alignment,
                   args.retimed, args.encoding, args.max_iter, args.tol, args.progress)


def training_record(demos: Sequence[Demo], training: TrainingSet, fit: Fit, args: LearnArguments,
                    components: int, fit_seconds: float) -> TrainingRecord:
    """What the model records of its learning (:attr:`Primitive.training`)."""
    return TrainingRecord(
        reference=training.reference,
        sources=[d.source for d in demos],
        durations=training.durations.tolist(),
        n_samples=args.n_samples,
        components=components,
        components_rule="given" if args.components is not None else COMPONENTS_RULE,
        alignment=fit.alignment,
        aligned_on=fit.aligned_on,
        log_likelihood=fit.log_likelihood,
        retimed=args.retimed,
        encoding=fit.encoding,
        retimed_log_likelihood=fit.retimed_log_likelihood,
        iterations=fit.iterations,
        converged=fit.converged,
        backward_steps=fit.backward_steps,
        fit_seconds=fit_seconds,
        settings=TrainingSettings(seed=args.seed, tol=args.tol, max_iter=args.max_iter,
                                  window=args.window, reg_relative=REG_RELATIVE),
        progress=[np.asarray(p).tolist() for p in fit.progress],
        times=[t.tolist() for t in training.times],
        clock=None if fit.clock is None else fit.clock.tolist(),
    )


def learn(
    demos: Sequence[Demo | str | os.PathLike[str]],
    kind: str = "rhythmic",
    method: str = "em",
    components: int | None = None,
    seed: int = 0,
    n_samples: int = N_SAMPLES,
    reference: int | None = None,
    alignment: str = "sequence",
    max_iter: int = MAX_ITER,
    tol: float = 1e-3,
    window: float = 0.15,
    alpha_x: float = ALPHA_X,
    progress: Callable[[int, float], None] | None = None,
    retimed: bool | None = None,
    encoding: str | None = None,
) -> Primitive:
    """Learn a motion primitive from demonstrations.

    Checks the arguments (:func:`check_arguments`), prepares the demos, fits them with the
    method's learner (:data:`~teleprim.learning.learners.LEARNERS`) and records how
    (:func:`training_record`).

    Parameters
    ----------
    demos : sequence of Demo or path
        At least two, with the same DOF names; paths are loaded with
        :func:`~teleprim.data.demos.load_demos`.
    kind : {"rhythmic", "discrete"}
        The canonical system (:data:`~teleprim.dmp.phase.PHASES`).
    method : {"em", "dtw-gmr", "dtw-dmp"}
        ``"em"``: the asynchronous EM (align and encode at once). ``"dtw-gmr"`` and
        ``"dtw-dmp"``: the DTW baselines of :mod:`teleprim.learning.baselines`.
    components : int, optional
        GMM components K; default :func:`default_components`.
    seed : int
        Recorded; the EM's initialisation is deterministic (segments of the reference).
    n_samples : int
        Samples per demo after re-sampling.
    reference : int, optional
        Reference demo; default the one with minimum jerk.
    alignment : {"sequence", "literal"}
        Phase update of the EM (see :mod:`teleprim.learning.async_em`).
    max_iter, tol : int, float
        EM stops after ``max_iter`` iterations or when the objective gains less than ``tol``
        per sample. On ``teleprim synth`` data, alignment and reproduction are the same after
        10 and after 100 iterations; 30 leaves a margin.
    window : float
        Savitzky–Golay window for derivatives, seconds.
    alpha_x : float
        Gain of the transformation system; ``beta_x = alpha_x / 4`` (critical damping).
    progress : callable, optional
        ``progress(iteration, objective)`` after each EM iteration.
    retimed : bool, optional
        EM only. Once the EM has estimated the phases, re-time every demo onto the
        reference's clock, compute its forcing terms again in that time
        (:func:`teleprim.learning.features.retime`) and fit the final GMM to them with every
        phase known (``encoding``; with ``"em"``, starting from the EM's GMM for rhythmic
        movements and from segments of the reference for discrete ones, whose re-timed clock
        differs from the EM's). The alignment (the estimated phases) is
        the EM's, except that with ``encoding="tiled"`` its phase step is first run again
        against the tiled model of the current phases
        (:func:`~teleprim.learning.async_em.realign`, recorded in ``training.aligned_on``);
        the forcing terms then carry the demos' shapes rather than their local speeds.
        Discrete movements are re-timed onto the demos' median pace
        (:func:`teleprim.learning.features.common_clock`, recorded as
        ``training.clock``) rather than the reference's, whose own pauses would otherwise
        be learned. Default: True for ``alignment="sequence"``, False
        for ``"literal"`` (whose phases may run backwards and so define no re-timing).
    encoding : {"tiled", "em"}, optional
        The final GMM once every phase is known (the re-timed EM's refit, and the DTW
        baselines' fit; :data:`~teleprim.learning.learners.ENCODERS`). ``"tiled"`` (default
        for discrete movements): :func:`~teleprim.learning.baselines.phase_tiled_gmm`,
        components that tile the movement along the phase and each hold every demo. ``"em"``
        (default, and the only choice, for rhythmic ones): plain EM, from the asynchronous
        EM's GMM or from segments of the reference. On the LASA shapes EM let components
        specialise on single demos and the GMR given the phase wiggled between them
        (docs/lasa.md).

    Returns
    -------
    Primitive

    Raises
    ------
    TeleprimError
        Naming the argument: integers must be integers (``components=2.5`` is refused, not
        truncated), ``components`` at most :data:`~teleprim.numerics.gmm.MAX_COMPONENTS`,
        ``n_samples`` at most :data:`MAX_SAMPLES` (and :data:`MAX_TOTAL_SAMPLES` over all
        demos), ``seed`` in ``[0, 2**32)``.
    """
    kind = _choice("kind", kind, PHASES)
    method = _choice("method", method, LEARNERS)
    alignment = _choice("alignment", alignment, ALIGNERS)
    demos = _as_demos(demos)
    if len(demos) < 2:
        raise TeleprimError(f"learning needs at least two demonstrations, got {len(demos)}")
    check_same_dofs(demos)
    args = check_arguments(demos, kind, method, components, seed, n_samples, reference, alignment,
                           max_iter, tol, window, alpha_x, progress, retimed, encoding)
    t0 = time.perf_counter()
    problem = _problem(demos, args)
    learner = LEARNERS[method]
    fit = learner.fit(problem)
    fit_seconds = time.perf_counter() - t0
    tr = problem.training
    units = common_units(demos)
    return Primitive(
        names=tr.names, phase=problem.phase, gmm=fit.gmm, goal=tr.goal,
        amplitude=tr.amplitude, start=tr.start, scaled=tr.scaled,
        alpha_x=args.alpha_x, beta_x=tr.beta_x, method=learner.method,
        **({} if units is None else {"units": units}),
        training=training_record(demos, tr, fit, args, problem.components, fit_seconds),
    )
