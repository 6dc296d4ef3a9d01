"""The learning methods and the final encodings, as registries of small objects.

:func:`teleprim.learning.learn.learn` checks its arguments, prepares the demos and then
looks the method up in :data:`LEARNERS` (``"em"``, ``"dtw-gmr"``, ``"dtw-dmp"``) and the
final encoding in :data:`ENCODERS` (``"tiled"``, ``"em"``). A learner turns a
:class:`Problem` (the prepared demos, the phase, K, the regularisation and the settings) into
a :class:`Fit` (a GMM and every demo's estimated phases); registering one is one line,
``LEARNERS["name"] = MyLearner()``. Its GMM has the layout of one of the model file's methods
(:data:`teleprim.learning.model.LAYOUTS`), the learner's ``method``, which the model records
and reproduces by.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from teleprim.dmp.phase import Phase
from teleprim.learning.async_em import ALIGNERS, fit_async_em, initial_alignment, realign
from teleprim.learning.baselines import dtw_align, fit_aligned_gmm, phase_tiled_gmm
from teleprim.learning.features import TrainingSet, common_clock, retime
from teleprim.numerics.gmm import GMM

# --- the final encoding, once every phase is known ------------------------------------------


class Encoding(ABC):
    """A GMM over ``[data, s]`` fitted with every sample's phase known.

    Subclasses must implement :meth:`fit` and :meth:`refusal`, and may set
    ``alignment_passes``: how many passes of the EM's phase step the re-timed EM runs
    against this encoding's model before it re-times the demos
    (:func:`~teleprim.learning.async_em.realign`; 0: none), and how those passes fit and
    score (``alignment_once_per_phase``, ``alignment_phase_prior``: realign's
    ``once_per_phase`` and ``phase_prior``).
    """

    alignment_passes: int = 0
    alignment_once_per_phase: bool = True
    alignment_phase_prior: bool = False

    @abstractmethod
    def fit(self, data: list[np.ndarray], progress: list[np.ndarray], reference: int,
            phase: Phase, n_components: int, reg: np.ndarray, max_iter: int, tol: float,
            init: GMM | None = None) -> tuple[GMM, list[float], int]:
        """The GMM, its log-likelihood per iteration and the iterations it took.

        Parameters
        ----------
        data : list of array, each shape (n_j, d)
        progress : list of array, each shape (n_j,)
        reference : int
        phase : Phase
        n_components : int
        reg : array, shape (d + 1,)
        max_iter : int
        tol : float
        init : GMM, optional
            A GMM over the same variables to start from, where the encoding iterates.
        """

    @abstractmethod
    def refusal(self, phase: type[Phase]) -> str | None:
        """Why this encoding cannot encode movements of the phase class ``phase``, or None."""


#: Most passes of the phase step against the tiled model after the asynchronous EM
#: (:func:`~teleprim.learning.async_em.realign`); it usually stops earlier, when no path
#: moves. Measured on the 12 LASA tuning shapes (seeds 0-2): 1, 3 and 6 passes took the
#: re-timed demos' average from 3.45 to 1.92, 1.11 and 1.07 times the DTW average's distance
#: to the demos' mean on the worst pair (docs/lasa.md).
ALIGNMENT_PASSES = 6


class TiledEncoding(Encoding):
    """:func:`~teleprim.learning.baselines.phase_tiled_gmm`: components that tile the
    movement along the phase, each holding every demo; its history is its one
    log-likelihood, and it takes no iterations. Cheap to refit, so the re-timed EM aligns
    against it (``alignment_passes``)."""

    alignment_passes = ALIGNMENT_PASSES

    def fit(self, data: list[np.ndarray], progress: list[np.ndarray], reference: int,
            phase: Phase, n_components: int, reg: np.ndarray, max_iter: int, tol: float,
            init: GMM | None = None) -> tuple[GMM, list[float], int]:
        gmm = phase_tiled_gmm(data, progress, phase, n_components, reg)
        Z = np.vstack([np.column_stack([X, phase.from_progress(u)]) for X, u in zip(data, progress)])
        return gmm, [float(gmm.log_pdf(Z).sum())], 0

    def refusal(self, phase: type[Phase]) -> str | None:
        if phase.circular:
            return ("encoding 'tiled' is for discrete movements (a rhythmic phase's windows "
                    "would have to wrap around the cycle); use 'em'")
        return None


class EMEncoding(Encoding):
    """Plain EM (:func:`~teleprim.learning.baselines.fit_aligned_gmm`), from ``init`` or
    from segments of the reference."""

    def fit(self, data: list[np.ndarray], progress: list[np.ndarray], reference: int,
            phase: Phase, n_components: int, reg: np.ndarray, max_iter: int, tol: float,
            init: GMM | None = None) -> tuple[GMM, list[float], int]:
        return fit_aligned_gmm(data, progress, reference, phase, n_components, reg,
                               max_iter=max_iter, tol=tol, init=init)

    def refusal(self, phase: type[Phase]) -> str | None:
        return None


#: The final encodings by name (``learn(..., encoding=name)``).
ENCODERS: dict[str, Encoding] = {"tiled": TiledEncoding(), "em": EMEncoding()}
#: Their names.
ENCODINGS = tuple(ENCODERS)


def encode(data: list[np.ndarray], progress: list[np.ndarray], reference: int, phase: Phase,
           n_components: int, reg: np.ndarray, encoding: str, max_iter: int, tol: float,
           init: GMM | None = None) -> tuple[GMM, list[float], int]:
    """The final GMM over ``[data, s]`` with every phase known, by the encoding named
    ``encoding`` (:data:`ENCODERS`); see :meth:`Encoding.fit`."""
    return ENCODERS[encoding].fit(data, progress, reference, phase, n_components, reg,
                                  max_iter, tol, init)


# --- the learners ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Problem:
    """What a learner fits: the prepared demos and the checked settings.

    Attributes
    ----------
    training : TrainingSet
    phase : Phase
        At the reference's duration.
    components : int
        K.
    reg : array, shape (2 n_dofs + 1,)
        Covariance regularisation of ``[F, x, s]`` (:func:`teleprim.learning.learn.regularization`).
    alignment : str
        The EM's phase update (a key of :data:`~teleprim.learning.async_em.ALIGNERS`).
    retimed : bool
        Re-time the demos by the estimated phases before the final fit.
    encoding : str
        The final encoding (a key of :data:`ENCODERS`).
    max_iter : int
    tol : float
    callback : callable or None
        ``callback(iteration, objective)`` after each EM iteration.
    """

    training: TrainingSet
    phase: Phase
    components: int
    reg: np.ndarray
    alignment: str
    retimed: bool
    encoding: str
    max_iter: int
    tol: float
    callback: Callable[[int, float], None] | None = None


@dataclass
class Fit:
    """What a learner returns.

    Attributes
    ----------
    gmm : GMM
        In the layout of the model's method.
    progress : list of array, each shape (n,)
        Every demo's estimated progress on the reference's clock at its re-sampled samples.
    log_likelihood : list of float
        The objective per iteration.
    iterations : int
    converged : bool
    backward_steps : list of int
        Per demo, consecutive samples whose estimated phase decreases.
    alignment : str
        As recorded (``"sequence"``, ``"literal"``, ``"dtw"``).
    aligned_on : str
        What the phases were estimated from, in words.
    encoding : str
        The final GMM's encoding.
    retimed_log_likelihood : list of float
        The final fit's objective, when the demos were re-timed first.
    clock : array, shape (n,), optional
        The model's clock against the reference's, when the demos were re-timed onto a
        common clock.
    """

    gmm: GMM
    progress: list[np.ndarray]
    log_likelihood: list[float]
    iterations: int
    converged: bool
    backward_steps: list[int]
    alignment: str
    aligned_on: str
    encoding: str
    retimed_log_likelihood: list[float] = field(default_factory=list)
    clock: np.ndarray | None = None


class Learner(ABC):
    """A learning method: aligns the demos and encodes them in a GMM.

    Subclasses must implement :meth:`fit`, and set ``method``: the model file's method
    whose GMM layout :meth:`fit` returns (a key of :data:`~teleprim.learning.model.LAYOUTS`),
    and ``retimes``, whether they can re-time the demos by their estimated phases.
    """

    method: str
    retimes: bool = False

    @abstractmethod
    def fit(self, problem: Problem) -> Fit:
        """Estimate every demo's phases and the GMM."""


class AsyncEMLearner(Learner):
    """``"em"``: the asynchronous EM (:func:`~teleprim.learning.async_em.fit_async_em`),
    then, if ``problem.retimed``, the final encoding of the re-timed demos."""

    method = "em"
    retimes = True

    def fit(self, problem: Problem) -> Fit:
        tr, phase, K = problem.training, problem.phase, problem.components
        aligner = ALIGNERS[problem.alignment]
        init = initial_alignment(tr.alignment_features, tr.reference) if aligner.warm_start else None
        result = fit_async_em(tr.observed, tr.reference, phase, K, alignment=problem.alignment,
                              initial_progress=init, max_iter=problem.max_iter, tol=problem.tol,
                              reg=problem.reg, callback=problem.callback)
        fit = Fit(result.gmm, result.progress, result.log_likelihood, result.iterations,
                  result.converged, result.backward_steps, problem.alignment,
                  f"asynchronous EM ({problem.alignment})", "em")  # the asynchronous EM's own GMM
        if problem.retimed:
            self._refit_retimed(problem, fit)
        return fit

    @staticmethod
    def _refit_retimed(problem: Problem, fit: Fit) -> None:
        """Re-time every demo by its estimated phases and fit the final GMM to them (in
        place: ``fit``'s GMM, encoding, refit history and clock)."""
        tr, phase = problem.training, problem.phase
        n = tr.positions.shape[1]
        u = np.linspace(0.0, 1.0, n)
        encoder = ENCODERS[problem.encoding]
        if encoder.alignment_passes and not phase.circular:
            # The phase step again, against the final encoding's model of the current
            # phases rather than the EM's (whose components may hold single demos).
            def model(data: list[np.ndarray], progress: list[np.ndarray]) -> GMM:
                return encoder.fit(data, progress, tr.reference, phase, problem.components,
                                   problem.reg, problem.max_iter, problem.tol)[0]

            fit.progress, passes = realign(tr.observed, fit.progress, tr.reference, phase, model,
                                           encoder.alignment_passes,
                                           once_per_phase=encoder.alignment_once_per_phase,
                                           phase_prior=encoder.alignment_phase_prior)
            fit.aligned_on += f", then {passes} pass(es) against the {problem.encoding} encoding"
        on_clock = fit.progress
        if not phase.circular:
            # Re-time onto the demos' median pace, not the reference's own (its pauses).
            fit.clock = common_clock(fit.progress)
            on_clock = [np.interp(p, u, fit.clock) for p in fit.progress]
        # A re-timed clock differs from the EM's: its GMM is no start for the refit.
        fit.gmm, fit.retimed_log_likelihood, _ = encode(
            retime(tr, on_clock), [u] * len(tr.times), tr.reference, phase, problem.components,
            problem.reg, problem.encoding, problem.max_iter, problem.tol,
            init=fit.gmm if fit.clock is None else None)
        fit.encoding = problem.encoding


#: The blocks of :attr:`TrainingSet.observed`, in its order (``[F, x]``).
OBSERVED_BLOCKS = ("forcing", "positions")


class DTWLearner(Learner):
    """A DTW baseline: DTW pre-alignment on one block of the observed variables, then the
    final encoding of that block and the phase, every phase known.

    Parameters
    ----------
    method : str
        The model's method: ``"dtw-gmr"`` (positions) or ``"dtw-dmp"`` (forcing terms).
    variables : {"forcing", "positions"}
        The :class:`TrainingSet` attribute aligned and encoded (one of :data:`OBSERVED_BLOCKS`).
    aligned_on : str
        What DTW aligns, in words (recorded).
    """

    def __init__(self, method: str, variables: str, aligned_on: str) -> None:
        self.method = method
        self.variables = variables
        self.block = OBSERVED_BLOCKS.index(variables)
        self.aligned_on = aligned_on

    def fit(self, problem: Problem) -> Fit:
        tr = problem.training
        D = len(tr.names)
        dims = slice(self.block * D, (self.block + 1) * D)
        data = list(getattr(tr, self.variables))
        progress = dtw_align(data, tr.reference)
        gmm, history, iterations = encode(
            data, progress, tr.reference, problem.phase, problem.components,
            np.append(problem.reg[dims], problem.reg[-1]), problem.encoding, problem.max_iter,
            problem.tol)
        return Fit(gmm, progress, history, iterations, iterations < problem.max_iter,
                   [0] * len(data), "dtw", self.aligned_on, problem.encoding)


#: The learning methods by name (``learn(..., method=name)``); each built-in one produces the
#: model file's method of the same name.
LEARNERS: dict[str, Learner] = {
    "em": AsyncEMLearner(),
    "dtw-gmr": DTWLearner("dtw-gmr", "positions", "DTW on positions"),
    "dtw-dmp": DTWLearner("dtw-dmp", "forcing", "DTW on forcing terms"),
}
