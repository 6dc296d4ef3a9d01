"""Reproduction (Sec. 2.4): start-phase inference and autonomous rollout of Eq. 1.

The forcing term of each DOF comes from GMR conditioned on the phase *and the DOF's current
position*. Position feedback is trusted only inside the demonstrated band: the position that
enters the regression is clipped to the phase-conditional mean ± ``band`` standard deviations
of the demos. Without the clip, a regression slope close to the spring's cancels the DMP's
restoring force, and a rollout that leaves the demonstrated region can drift away; with it,
outside the band the forcing term stops following the position and the spring pulls back.

Discrete goals, as in every DMP formulation since Ijspeert et al.: a new start keeps the
learned goal, a new goal moves it, and translating the whole movement with the start is an
explicit option (``translate=True``). After the movement's end the forcing term fades out
(:func:`end_gate`), so every method's rollout comes to rest at the goal from any start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import numpy as np

from teleprim.dmp.transform import DmpIntegrator, acceleration
from teleprim.errors import ArgumentError
from teleprim.numerics.compiled import ForcingTables, forcing_point, plain

if TYPE_CHECKING:
    from teleprim.dmp.phase import DiscretePhase
    from teleprim.learning.model import Primitive

#: Demonstrated band for position feedback, in standard deviations.
BAND = 2.0
#: Fraction of the DMP's spring that position feedback must leave in place.
STIFFNESS_FLOOR = 0.5
#: Most integration steps of one rollout, checked before it starts
#: (:func:`teleprim.learning.model.check_reproduce_arguments`). Measured on the 2-core
#: machine under a load of 9.5: 140 us and 524 bytes (traced peak) per step, so at most about
#: 30 s and 100 MB. One 12 s cycle at 1 kHz is 12,000 steps.
MAX_ROLLOUT_STEPS = 200_000
#: Discrete: fraction of the duration over which the forcing term fades out after the end.
END_FADE = 0.1
#: Discrete: at rest within this fraction of the movement's extent of the goal.
REST = 1e-3


@dataclass
class Rollout:
    """An autonomous reproduction.

    Attributes
    ----------
    t : array, shape (n,)
    s : array, shape (n,)
        Phase; rhythmic wrapped into ``[0, 2π)``.
    X, V : array, shape (n, n_dofs)
        Positions and velocities ``dx/dt``.
    start_phase : float
    """

    t: np.ndarray
    s: np.ndarray
    X: np.ndarray
    V: np.ndarray
    start_phase: float


@dataclass(frozen=True)
class Frame:
    """Spatial scaling: maps positions between the task frame and the model's frame.

    ``x_model = goal_model + (x - goal) / scale``; the forcing term is then used unchanged,
    multiplied by the new amplitude in Eq. 1.
    """

    goal: np.ndarray
    amplitude: np.ndarray
    scale: np.ndarray

    def to_model(self, model: Primitive, x: np.ndarray) -> np.ndarray:
        return model.goal + (x - self.goal) / self.scale


def make_frame(model: Primitive, start: np.ndarray | None = None, goal: np.ndarray | None = None,
               amplitude: float | np.ndarray = 1.0, translate: bool = False) -> Frame:
    """Goal, amplitude and scale for a new start/goal (discrete) or amplitude (rhythmic).

    Discrete, as in every DMP formulation since Ijspeert et al.: a new start keeps the
    learned goal, and ``goal`` moves it. ``translate=True`` (without ``goal``) instead moves
    the goal with the start, so that the whole movement is translated and keeps its shape.
    """
    D = model.n_dofs
    start = model.start if start is None else np.asarray(start, dtype=float)
    if model.phase.circular:
        # A cycle has no start and goal to scale by: its amplitude scales it about its centre.
        amp = np.broadcast_to(np.asarray(amplitude, dtype=float), (D,)).copy()
        g = model.goal if goal is None else np.asarray(goal, dtype=float)
        return Frame(goal=g, amplitude=model.amplitude * amp, scale=amp)
    if translate and goal is not None:
        raise ArgumentError("translate moves the goal with the start; give a goal or translate, not both")
    g = model.goal if goal is None else np.asarray(goal, dtype=float)
    if translate:
        g = model.goal + (start - model.start)
    new_amp = np.where(model.scaled, g - start, model.amplitude)
    scale = np.where(model.scaled, new_amp / np.where(model.amplitude == 0, 1.0, model.amplitude), 1.0)
    scale = np.where(np.abs(scale) < 1e-9, 1e-9, scale)
    return Frame(goal=g, amplitude=new_amp, scale=scale)


def forcing(model, x_model: np.ndarray, s: np.ndarray, feedback: bool = True) -> np.ndarray:
    """Per-DOF forcing terms at model-frame positions and phases.

    Parameters
    ----------
    x_model : array, shape (N, n_dofs)
    s : array, shape (N,)
    feedback : bool
        Condition on position as well as on the phase (see the module docstring for the
        band and the stiffness floor that keep this feedback stable).

    Returns
    -------
    F : array, shape (N, n_dofs)
    """
    D = model.n_dofs
    N = x_model.shape[0]
    S = np.broadcast_to(np.asarray(s, dtype=float).reshape(1, -1, 1), (D, N, 1))
    if not model.has_position:
        # DMP + DTW baseline: forcing terms from the phase alone.
        return model.forcing_regressor.predict(S)[..., 0].T
    mean, var = model.envelope_regressor.predict(S, return_var=True)
    xbar = mean[..., 0]  # (D, N)
    if not feedback:
        Xin = np.concatenate([xbar[..., None], S], axis=2)
        return model.forcing_regressor.predict(Xin)[..., 0].T
    half = BAND * np.sqrt(var[..., 0])
    xin = np.clip(x_model.T, xbar - half, xbar + half)
    Xin = np.concatenate([xin[..., None], S], axis=2)
    Xc = np.concatenate([xbar[..., None], S], axis=2)
    reg = model.forcing_regressor
    F_at = reg.predict(Xin)[..., 0]
    F_c = reg.predict(Xc)[..., 0]
    return _feedback(model, F_at, F_c, xin - xbar).T


def _feedback(model, F_at: np.ndarray, F_c: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """Forcing term at a clipped offset ``dx`` from the envelope, shapes (D, N)."""
    # Secant slope of F in x, capped so that feedback cancels at most (1 - STIFFNESS_FLOOR)
    # of the spring alpha*beta (and adds at most twice it): the closed loop stays stable.
    ab = model.alpha_x * model.beta_x / np.abs(model.amplitude)[:, None]
    sign = np.sign(model.amplitude)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(np.abs(dx) > 1e-12, (F_at - F_c) / dx, 0.0) * sign
    slope = np.clip(slope, -2.0 * ab, (1.0 - STIFFNESS_FLOOR) * ab)
    return F_c + sign * slope * dx


class ForcingField:
    """:func:`forcing` at one position and phase per call, for control loops and rollouts, by
    the compiled kernel :func:`teleprim.numerics.compiled.forcing_point` (:func:`forcing` is
    its batched reference; the tests compare them).

    Parameters
    ----------
    model : Primitive
    feedback : bool
        Condition on the position as well as on the phase.

    Attributes
    ----------
    tables : ForcingTables
        The kernel's arrays, built once.
    args : tuple
        ``plain(tables)``, the form the kernels take (a control loop passes it on to its own).
    """

    def __init__(self, model, feedback: bool = True) -> None:
        self.model = model
        self.feedback = feedback
        forcing_reg = model.forcing_regressor
        phase_only = not model.has_position
        ab = model.alpha_x * model.beta_x / np.abs(model.amplitude)
        frc = forcing_reg.tables()
        # A phase-only model has no envelope: the forcing tables stand in (same types, unused).
        env = frc if phase_only else model.envelope_regressor.tables()
        self.tables = ForcingTables(env, frc, BAND, np.sign(model.amplitude), -2.0 * ab,
                                    (1.0 - STIFFNESS_FLOOR) * ab, bool(feedback), phase_only)
        self.args = plain(self.tables)

    def __call__(self, x_model: np.ndarray, s: float) -> np.ndarray:
        """Forcing terms, array shape (n_dofs,), at ``x_model`` (shape (n_dofs,)) and phase ``s``."""
        out = np.empty(self.model.n_dofs)
        forcing_point(np.asarray(x_model, dtype=float), float(s), self.args, out)
        return out


def infer_start_phase(model, x0: np.ndarray, v0: np.ndarray | None = None, samples: int = 1300,
                      frame: Frame | None = None, tau: float = 1.0, feedback: bool = True) -> float:
    """Phase at which Eq. 1 is most at rest at ``(x0, v0)`` (least sum of |dv/dt| over DOFs).

    Phases are sampled evenly over a cycle (rhythmic) or over the movement (discrete).
    """
    frame = frame or make_frame(model, x0)
    v0 = np.zeros(model.n_dofs) if v0 is None else np.asarray(v0, dtype=float)
    s = model.phase.from_progress(model.phase.progress_samples(samples))
    if not model.has_forcing:
        # Positions only (dtw-gmr): no dynamics to be at rest in; the phase most likely for
        # x0 (product over DOFs).
        return float(s[int(np.argmax(position_log_likelihood(model, frame.to_model(model, x0), s)))])
    xm = np.broadcast_to(frame.to_model(model, x0), (samples, model.n_dofs))
    F = forcing(model, xm, s, feedback)
    acc = acceleration(x0[None, :], v0[None, :], F, frame.goal, frame.amplitude, tau,
                       model.alpha_x, model.beta_x)
    return float(s[int(np.argmin(np.abs(acc).sum(axis=1)))])


def position_log_likelihood(model, x_model: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``sum_d log p(x_d, s)`` under each DOF's ``(x_d, s)`` marginal, for each phase in ``s``.

    Parameters
    ----------
    x_model : array, shape (n_dofs,)
    s : array, shape (N,)

    Returns
    -------
    array, shape (N,)
    """
    total = np.zeros(len(s))
    for d in range(model.n_dofs):
        g = model.dof_marginal(d, with_forcing=False)
        total += g.log_pdf(np.column_stack([np.full(len(s), x_model[d]), s]))
    return total


def end_gate(u: float, fade: float) -> float:
    """Weight of the forcing term at unclipped progress ``u`` of a discrete movement.

    1 until the movement's end (``u = 1``), then a cosine fade to 0 over ``fade`` of the
    movement's duration, 0 after: the transformation system is then a critically damped
    spring to the goal, which it reaches from wherever the movement left it. Without it the
    forcing term at the end (the demos' average, or the position feedback's pull towards the
    demos' mean end) would hold the system away from a goal that differs from the demos'.
    """
    if u <= 1.0:
        return 1.0
    if u >= 1.0 + fade:
        return 0.0
    return 0.5 * (1.0 + math.cos(math.pi * (u - 1.0) / fade))


def _settle(model: Primitive, x: np.ndarray, v: np.ndarray, frame: Frame, tau: float, dt: float,
            n_steps: int, span: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Eq. 1 with no forcing term from ``(x, v)`` until at rest at the goal (or ``n_steps``)."""
    integrator = DmpIntegrator(model.alpha_x, model.beta_x, tau, dt)
    zero = np.zeros(model.n_dofs)
    Xs, Vs = [], []
    for _ in range(n_steps):
        if np.max(np.abs(x - frame.goal)) < REST * span and np.max(np.abs(v)) < 10 * REST * span:
            break
        x, v = integrator.step(x, v, zero, frame.goal, frame.amplitude)
        Xs.append(x.copy())
        Vs.append(v * tau)
    return Xs, Vs


def _gmr_rollout(model: Primitive, x0: np.ndarray, frame: Frame, s0: float, tau: float, dt: float,
                 cycles: float, max_steps: int = 0) -> Rollout:
    """DTW + GMM/GMR baseline: positions are the GMR mean given the phase, open loop.

    Discrete: the GMR ends where the demos' mean does; from there a spring (Eq. 1 without a
    forcing term) takes it to the goal, so that it too converges wherever the goal is.
    """
    ph = model.phase
    T = ph.duration / tau
    if ph.circular:
        n = round(cycles * T / dt) + 1
        t = np.arange(n) * dt
        s = ph.advance(s0, t, tau)
    else:
        ph = cast("DiscretePhase", ph)
        # From the start phase to the movement's end.
        t_end = max(math.log(max(s0, ph.s_end) / ph.s_end) / (tau * ph.alpha_s), dt)
        n = round(t_end / dt) + 1
        t = np.arange(n) * dt
        s = np.maximum(s0 * np.exp(-tau * ph.alpha_s * t), ph.s_end)
    S = np.broadcast_to(np.asarray(s, dtype=float).reshape(1, -1, 1), (model.n_dofs, n, 1))
    Xm = model.envelope_regressor.predict(S)[..., 0].T  # model frame
    X = frame.goal + (Xm - model.goal) * frame.scale
    V = np.gradient(X, dt, axis=0)
    if ph.circular:
        return Rollout(t, ph.wrap(s), X, V, float(s0))
    span = np.ptp(np.vstack([frame.goal, x0]), axis=0).max() or 1.0
    Xt, Vt = _settle(model, X[-1].copy(), V[-1] / tau, frame, tau, dt, max_steps, span)
    if Xt:
        k = len(Xt)
        t = np.concatenate([t, t[-1] + dt * np.arange(1, k + 1)])
        s = np.concatenate([s, np.full(k, ph.end(s0))])  # discrete: s_end
        X, V = np.vstack([X, Xt]), np.vstack([V, Vt])
    return Rollout(t, np.asarray(s), X, V, float(s0))


def rollout(model: Primitive, start: np.ndarray | None = None, goal: np.ndarray | None = None,
            amplitude: float | np.ndarray = 1.0, tau: float = 1.0,
            dt: float = 0.01, cycles: float = 1.0, start_phase: float | None = None,
            feedback: bool = True, start_samples: int = 1300,
            max_duration: float | None = None, translate: bool = False,
            fade: float = END_FADE) -> Rollout:
    """Integrate the primitive from ``start``.

    Parameters
    ----------
    start : array, shape (n_dofs,), optional
        Initial position (default: the reference demo's first position); starts at rest.
        Discrete: a new start keeps the learned goal (see ``translate``).
    goal : array, shape (n_dofs,), optional
        Discrete: new goal. Rhythmic: new centre.
    amplitude : float
        Rhythmic amplitude scaling.
    tau : float
        Temporal scaling; ``tau = 2`` runs twice as fast along the same path.
    dt : float
        Integration and output step, seconds.
    cycles : float
        Rhythmic: number of cycles from the start phase.
    start_phase : float, optional
        Default: inferred (:func:`infer_start_phase`).
    feedback : bool
        Condition the forcing terms on the current position.
    max_duration : float, optional
        Discrete: stop after this long even if the goal is not reached
        (default 3 × the learned duration / tau).
    translate : bool
        Discrete, without ``goal``: move the goal with the start (the whole movement is
        translated) instead of keeping the learned goal.
    fade : float
        Discrete: the forcing term fades out over this fraction of the duration after the
        movement's end (:func:`end_gate`), and the rollout converges to the goal.

    Returns
    -------
    Rollout
        Discrete: ends at rest within ``1e-3`` of the extent of the goal and the start
        (unless ``max_duration`` ran out first); the phase holds at its end value.
    """
    if not (dt > 0 and tau > 0):
        raise ArgumentError("dt and tau must be positive")
    x = np.array(model.start if start is None else start, dtype=float)
    frame = make_frame(model, x, goal, amplitude, translate)
    v = np.zeros(model.n_dofs)
    s = (infer_start_phase(model, x, v, start_samples, frame, tau, feedback) if start_phase is None
         else float(start_phase))
    ph = model.phase
    T = ph.duration / tau
    if ph.circular:
        n_steps = round(cycles * T / dt)
    else:
        n_steps = int(np.ceil((max_duration if max_duration else 3.0 * T) / dt))
    span = np.ptp(np.vstack([frame.goal, x]), axis=0).max() or 1.0
    if not model.has_forcing:
        # Positions by GMR, no dynamics to integrate.
        return _gmr_rollout(model, x, frame, s, tau, dt, cycles, n_steps)
    integrator = DmpIntegrator(model.alpha_x, model.beta_x, tau, dt)
    field = ForcingField(model, feedback)
    discrete = not ph.circular
    u_raw = float(ph.to_progress(s)) if discrete else 0.0
    step_u = tau * dt / ph.duration  # progress per step at the learned pace
    ts, ss, Xs, Vs = [0.0], [s], [x.copy()], [v * tau]
    for i in range(1, n_steps + 1):
        F = field(frame.to_model(model, x), s)
        if discrete:
            F = F * end_gate(u_raw, fade)
        x, v = integrator.step(x, v, F, frame.goal, frame.amplitude)
        s = ph.advance(s, dt, tau)
        if discrete:
            # The clock stops at the movement's end (the GMM has no data beyond s_end);
            # the progress past it only drives the fade of the forcing term.
            u_raw += step_u
            s = ph.limit(s)
        ts.append(i * dt)
        ss.append(s)
        Xs.append(x.copy())
        Vs.append(v * tau)
        # At rest in the clock's own time (v, not v * tau): the rule, like the dynamics, is
        # then the same for every tau, step for step.
        if (discrete and u_raw >= 1.0 + fade
                and np.max(np.abs(x - frame.goal)) < REST * span and np.max(np.abs(v)) < 10 * REST * span):
            break
    return Rollout(np.asarray(ts), ph.wrap(np.asarray(ss)), np.asarray(Xs), np.asarray(Vs), float(ss[0]))


__all__ = ["ForcingField", "Frame", "Rollout", "end_gate", "forcing", "infer_start_phase", "make_frame",
           "rollout"]
