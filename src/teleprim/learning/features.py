"""From demonstrations to the EM's data: re-sampling, smoothed derivatives, forcing terms.

Each demo is re-sampled to ``n`` samples over its own duration (equal weight in EM, Sec. 2.2)
and its derivatives are rescaled to the reference demo's duration: a demo that is slower *as
a whole* then does not carry systematically smaller forcing terms. Local differences in
timing are what the EM aligns.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from teleprim.data.demos import Demo
from teleprim.dmp.phase import phase_class
from teleprim.dmp.transform import ALPHA_X, BETA_X, forcing_terms, smooth_derivatives
from teleprim.errors import ArgumentError
from teleprim.numerics.series import at_progress, interp_columns, savgol_filter

#: Fraction of a DOF's range below which its start-to-goal distance does not scale it
#: (measured on the LASA shapes: 0.1 and 0.3 gave the same reproductions; 0.01, with each
#: demo's own amplitude, reproduced a C 82 times farther from the demos' mean than DTW did).
AMPLITUDE_FLOOR = 0.1


@dataclass
class TrainingSet:
    """Demos in the form the EM consumes.

    Attributes
    ----------
    names : tuple of str
    kind : str
    times : list of array, each shape (n,)
        Each demo's own times at its re-sampled samples.
    positions, velocities, forcing : array, shape (n_demos, n, n_dofs)
        Velocities are in the reference's time (rescaled by duration).
    durations : array, shape (n_demos,)
    reference : int
    goal, amplitude, start : array, shape (n_dofs,)
        The DMP parameters taken from the reference (goal of a rhythmic DMP: the mean).
    goals, amplitudes : array, shape (n_demos, n_dofs)
        Each demo's own goal and the amplitude (one for all demos, see
        :func:`dmp_parameters`) with which its forcing terms were computed.
    scaled : array of bool, shape (n_dofs,)
        Discrete DOFs whose amplitude is the demos' mean ``g - x0`` (False: ``a = 1``).
    """

    names: tuple[str, ...]
    kind: str
    times: list[np.ndarray]
    positions: np.ndarray
    velocities: np.ndarray
    forcing: np.ndarray
    durations: np.ndarray
    reference: int
    goal: np.ndarray
    amplitude: np.ndarray
    start: np.ndarray
    scaled: np.ndarray
    goals: np.ndarray
    amplitudes: np.ndarray
    window: float
    alpha_x: float
    beta_x: float

    @property
    def alignment_features(self) -> list[np.ndarray]:
        """Per demo, ``[x_1..x_D, xd_1..xd_D]``, shape (n, 2 D)."""
        return [np.hstack([X, V]) for X, V in zip(self.positions, self.velocities)]

    @property
    def observed(self) -> list[np.ndarray]:
        """Per demo, ``[F_1..F_D, x_1..x_D]``, shape (n, 2 D)."""
        return [np.hstack([F, X]) for F, X in zip(self.forcing, self.positions)]


def normalised_jerk(demo: Demo, n: int = 500) -> float:
    """Mean squared third derivative in normalised time (duration 1), DOFs scaled by range.

    Normalising time makes the measure compare the *shape* of the motion, not its speed.
    """
    u = np.linspace(0.0, 1.0, n)
    tu = demo.t[0] + u * demo.duration
    span = np.ptp(demo.X, axis=0)
    span[span <= 0] = 1.0
    X = interp_columns(tu, demo.t, demo.X) / span
    win = max(7, (n // 50) | 1)
    jerk = savgol_filter(X, win, 4, deriv=3, delta=u[1] - u[0], axis=0, mode="interp")
    return float(np.mean(np.sum(jerk**2, axis=1)))


def choose_reference(demos: Sequence[Demo]) -> int:
    """Index of the demo with the least normalised jerk (the paper's recommendation)."""
    return int(np.argmin([normalised_jerk(d) for d in demos]))


def dmp_parameters(kind: str, ends: list[tuple[np.ndarray, np.ndarray]], all_positions: np.ndarray,
                   span: np.ndarray, still: np.ndarray | None = None,
                   ) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Goal and amplitude per demo.

    Rhythmic: ``g`` is the mean position over all demos and ``a = 1`` (amplitude scaling
    multiplies it at reproduction). Discrete: each demo's own goal (last position) and, for
    every demo, one amplitude ``a``: the demos' mean ``g - x0``. A demo's own ``g - x0``
    would divide its forcing terms by its own start-to-goal distance, and the GMM would then
    average shapes rescaled by how far each demo happened to travel, not the demos' shapes;
    with one ``a`` for all, the GMM's mean is the demos' mean and a new start or goal
    rescales it as a whole. DOFs whose start-to-goal distance is below ``AMPLITUDE_FLOOR`` of
    their range in some demo, or changes sign between demos, get ``a = 1`` and do not scale:
    there ``g - x0`` says little about the motion (a C's x returns near where it began) and
    scaling by it would blow the shape up or mirror it.
    """
    D = all_positions.shape[-1]
    if still is None:
        still = np.zeros(D, dtype=bool)
    if phase_class(kind).circular:
        # A cycle's goal is its centre (the anchor of Eq. 1), its amplitude scales it.
        g = all_positions.reshape(-1, D).mean(axis=0)
        return [g] * len(ends), [np.ones(D)] * len(ends), np.zeros(D, dtype=bool)
    delta = np.array([g - x0 for x0, g in ends])
    same_sign = np.all(np.sign(delta) == np.sign(delta[0]), axis=0)
    scaled = np.all(np.abs(delta) > AMPLITUDE_FLOOR * span, axis=0) & same_sign & ~still
    goals = [g for _, g in ends]
    amps = [np.where(scaled, delta.mean(axis=0), 1.0)] * len(ends)
    return goals, amps, scaled


def prepare(demos: Sequence[Demo], kind: str, n: int, reference: int | None = None,
            window: float = 0.15, alpha_x: float = ALPHA_X, beta_x: float = BETA_X) -> TrainingSet:
    """Smooth, re-sample and compute forcing terms of every demo (Eq. 2).

    Parameters
    ----------
    demos : sequence of Demo
    kind : {"rhythmic", "discrete"}
    n : int
        Samples per demo after re-sampling.
    reference : int, optional
        Reference demo; default the one with minimum normalised jerk.
    window : float
        Savitzky–Golay window in seconds.
    """
    if reference is None:
        reference = choose_reference(demos)
    T_ref = demos[reference].duration
    smoothed = []
    for d in demos:
        x, xd, xdd = smooth_derivatives(d.t, d.X, window)
        tt = np.linspace(d.t[0], d.t[-1], n)
        c = d.duration / T_ref  # time scaling onto the reference's duration
        smoothed.append((tt, interp_columns(tt, d.t, x), interp_columns(tt, d.t, xd) * c,
                         interp_columns(tt, d.t, xdd) * c * c))
    positions = np.stack([s[1] for s in smoothed])
    flat = positions.reshape(-1, positions.shape[-1])
    span = np.ptp(flat, axis=0)
    # Smoothing leaves a constant DOF with a spread of ~1e-15, not 0: treat that as no motion.
    still = span <= 1e-9 * (1.0 + np.abs(flat).max(axis=0))
    span[still] = 1.0
    ends = [(s[1][0], s[1][-1]) for s in smoothed]
    goals, amps, scaled = dmp_parameters(kind, ends, positions, span, still)
    forcing = np.stack([
        forcing_terms(x, xd, xdd, g, a, 1.0, alpha_x, beta_x)
        for (_, x, xd, xdd), g, a in zip(smoothed, goals, amps)
    ])
    return TrainingSet(
        names=demos[0].names,
        kind=kind,
        times=[s[0] for s in smoothed],
        positions=positions,
        velocities=np.stack([s[2] for s in smoothed]),
        forcing=forcing,
        durations=np.array([d.duration for d in demos]),
        reference=reference,
        goal=goals[reference],
        amplitude=amps[reference],
        start=np.array(demos[reference].X[0], dtype=float),  # the file's first row, as recorded
        scaled=scaled,
        goals=np.stack(goals),
        amplitudes=np.stack(amps),
        window=window,
        alpha_x=alpha_x,
        beta_x=beta_x,
    )


def retime(training: TrainingSet, progress: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Each demo's observed variables re-timed onto the reference's clock by its alignment.

    ``prepare`` computes a demo's forcing terms in the demo's own time (rescaled only as a
    whole), so they carry the demo's *local* speed: where a demo moved 1.5 times faster than
    the reference, its velocities are 1.5 times and its accelerations 2.25 times larger at the
    same phase. A GMM over those forcing terms averages speeds, not shapes, and the DMP, which
    integrates them at the reference's pace, then leaves the demos' mean path (on ``teleprim
    synth`` data, by twice as much as it needs to; see the README). Once the phases are
    estimated, the timing is known: each demo's positions are sampled where its estimated
    progress crosses the reference's evenly spaced clock (a hesitation, where the progress
    stands still, drops out), and its derivatives and forcing terms (Eq. 2) are computed
    again in the reference's time, with the demo's own goal and amplitude. The reference goes
    through the same filter (its clock is the identity), so that every demo is smoothed alike.

    Parameters
    ----------
    training : TrainingSet
    progress : sequence of array, each shape (n,)
        Each demo's estimated progress at its re-sampled samples, non-decreasing, in [0, 1]
        (the reference's: evenly spaced).

    Returns
    -------
    list of array, each shape (n, 2 D)
        Per demo, ``[F_1..F_D, x_1..x_D]`` at the reference's clock ``linspace(0, 1, n)``,
        the same layout as :attr:`TrainingSet.observed`.
    """
    n = training.positions.shape[1]
    u = np.linspace(0.0, 1.0, n)
    t_ref = u * training.durations[training.reference]
    out = []
    for j, (X, p) in enumerate(zip(training.positions, progress)):
        p = np.asarray(p, dtype=float)
        if p.shape != (n,) or not np.all(np.isfinite(p)) or np.any(np.diff(p) < 0):
            raise ArgumentError(f"demo {j}: progress must be finite and non-decreasing, shape ({n},)")
        x, xd, xdd = smooth_derivatives(t_ref, at_progress(u, p, X), training.window)
        F = forcing_terms(x, xd, xdd, training.goals[j], training.amplitudes[j], 1.0,
                          training.alpha_x, training.beta_x)
        out.append(np.hstack([F, x]))
    return out


def common_clock(progress: Sequence[np.ndarray]) -> np.ndarray:
    """A clock without any one demo's hesitations: the demos' median pace, on the reference's.

    The reference's clock carries the reference's own pauses and slow stretches: while the
    reference stands still, the estimated progress of every other demo either stands still
    too or crosses the stretch anywhere in it, so re-timed onto that clock the demos pause
    at different points of the pause and the GMM, at those phases, averages demos that are
    at different places. On this clock, progress ``u`` of the reference is reached at
    normalised time ``tau(u)``: the median over the demos of the normalised time at which
    each demo reaches ``u``. A pause of one demo (the reference included) barely moves the
    median; a pause that most demos make stays.

    Parameters
    ----------
    progress : sequence of array, each shape (n,)
        Each demo's estimated progress on the reference's clock at its ``n`` re-sampled
        (evenly spaced in its own time) samples, non-decreasing, in [0, 1].

    Returns
    -------
    array, shape (n,)
        ``tau`` at ``u = linspace(0, 1, n)``: non-decreasing from 0 to 1. A demo's progress
        on the common clock is ``np.interp(p, u, tau)``.
    """
    n = len(progress[0])
    u = np.linspace(0.0, 1.0, n)
    own = np.linspace(0.0, 1.0, n)[:, None]  # each demo's normalised time at its samples
    reach = np.array([at_progress(u, np.asarray(p, dtype=float), own)[:, 0] for p in progress])
    tau = np.maximum.accumulate(np.median(reach, axis=0))
    span = tau[-1] - tau[0]
    return (tau - tau[0]) / span if span > 0 else u
