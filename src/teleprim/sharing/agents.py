"""Control sharing (Eq. 3) and the two agents of Sec. 3: human- and agent-synchronized.

Both agents keep a DMP state for every DOF, drive the DOFs the operator does not, and expose
the same small interface for a control loop::

    agent.reset(position)            # at the start, at the slave's position
    v_agent = agent.step(position, dt)   # every cycle: velocities, zero on operator axes
    v_slave = merge(gamma, v_operator, v_agent)

``HumanSynchronized`` runs its clock at the learned pace; the operator adapts to it.
``AgentSynchronized`` re-estimates its clock from the operator's axes every 20 ms
(:class:`~teleprim.sharing.clock.ClockEstimator`: by default the (progress, pace) filter with
the agent's clock leading it over the still stretches of the operator's axes; Table 1's window
as a setting) and advances it smoothly in between. Either can be switched to full autonomy
and back at any moment: the clock then advances at the learned rate and the agent drives
every axis; the DMP state is continuous across the switch, so the motion is too.

A step never returns NaN or infinity and never exceeds the velocity limits.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Literal

import numpy as np

from teleprim.dmp.transform import DmpIntegrator
from teleprim.errors import ArgumentError, TeleprimError
from teleprim.learning.reproduce import ForcingField, make_frame
from teleprim.numerics.compiled import (
    LAG_PROGRESS,
    NO_LAG_TEST,
    FrameTables,
    LagTables,
    StepTables,
    agent_step,
    operator_lags,
    plain,
    progress_lags,
)
from teleprim.numerics.constants import TWO_PI
from teleprim.sharing.clock import ClockEstimator, PhaseLikelihood, start_clock, start_likelihood
from teleprim.sharing.lag_tests import (
    GRID,
    NO_SEGMENTS,
    band_segments,
    find_lag_test,
    start_memory,
)
from teleprim.sharing.roles import Clock
from teleprim.task.rig import Rig

#: Both agents' allowance at the start for the operator's own deviation from the demos, a
#: fraction of each axis's spread added to the start likelihood's variance
#: (``ClockEstimator(start_noise=)``; Table 1: 0), so that both begin a cycle at the same phase.
START_NOISE = 0.2

_F64 = np.dtype(np.float64)


def _check_bores(model, bores: Rig | None) -> Rig | None:
    """``bores`` checked: None, or a rig whose three axes are DOFs of the model."""
    if bores is None:
        return None
    if not isinstance(bores, Rig):
        raise ArgumentError(f"bores must be a Rig or None, got {type(bores).__name__}")
    missing = [a for a in (*bores.plane_axes, bores.insert_axis) if a not in model.names]
    if missing:
        raise ArgumentError(f"bores: the rig's axes {missing} are not DOFs of the model {list(model.names)}")
    return bores


def _bore_tables(model, bores: Rig | None) -> tuple:
    """:class:`~teleprim.numerics.compiled.StepTables`' hold fields for ``bores``."""
    if bores is None:
        return -1, 0.0, np.zeros(2, dtype=np.int64), np.zeros((0, 2))
    plane = np.array([model.dof_index(a) for a in bores.plane_axes], dtype=np.int64)
    return (model.dof_index(bores.insert_axis), float(bores.plate_height), plane,
            np.ascontiguousarray(bores.holes, dtype=float))


def session_bores(rig: Rig, names: Sequence[str]) -> Rig | None:
    """The ``bores`` a session passes: its rig, where the DOFs hold the rig's axes."""
    return rig if all(a in names for a in (*rig.plane_axes, rig.insert_axis)) else None


def validate_gamma(gamma: np.ndarray | float, n_dofs: int) -> np.ndarray:
    """Per-axis dominance of the operator, each in [0, 1] (0: agent only, 1: operator only)."""
    g = np.broadcast_to(np.asarray(gamma, dtype=float), (n_dofs,)).copy()
    if not np.all(np.isfinite(g)) or np.any((g < 0) | (g > 1)):
        raise ArgumentError(f"dominance gamma must be in [0, 1] per axis, got {g.tolist()}")
    return g


def merge(gamma: np.ndarray, v_operator: np.ndarray, v_agent: np.ndarray, validate: bool = True) -> np.ndarray:
    """Eq. 3: ``v_slave = gamma v_operator + (1 - gamma) v_agent``, per axis.

    ``validate=False`` skips checking ``gamma`` (a loop that checked it once).
    """
    g = validate_gamma(gamma, np.shape(v_agent)[0]) if validate else gamma
    return g * np.asarray(v_operator, dtype=float) + (1.0 - g) * np.asarray(v_agent, dtype=float)



def _nonnegative_number(value) -> bool:
    """A finite real number >= 0 (numpy's scalars too), not a bool."""
    number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    return bool(number and math.isfinite(value) and value >= 0)

class _Agent:
    """State and motion generation shared by both agents."""

    #: The command's correction toward the DMP's position (1/s) where ``tracking_gain`` is
    #: not given; each agent has its own.
    TRACKING_GAIN: float = 10.0

    def __init__(self, model, operator_axes: Sequence[str], tau: float = 1.0,
                 velocity_limit: float | Sequence[float] | None = None,
                 tracking_threshold: float | None = None, tracking_gain: float | None = None,
                 feedback: bool = True, coupling: bool = False,
                 retry: float = 0.5, bores: Rig | None = None) -> None:
        self.model = model
        self.operator_dofs = np.array(sorted(model.dof_index(a) for a in operator_axes), dtype=int)
        if len(set(self.operator_dofs.tolist())) != len(self.operator_dofs):
            raise TeleprimError(f"operator_axes {list(operator_axes)} repeat an axis")
        self.agent_mask = np.ones(model.n_dofs, dtype=bool)
        self.agent_mask[self.operator_dofs] = False
        self._follow = ~self.agent_mask
        self._has_follow = bool(self._follow.any())
        self._all = np.ones(model.n_dofs, dtype=bool)
        if not tau > 0:
            raise ArgumentError("tau must be positive")
        self.tau = float(tau)
        self.velocity_limit = (None if velocity_limit is None else
                               np.broadcast_to(np.asarray(velocity_limit, dtype=float), (model.n_dofs,)).copy())
        if self.velocity_limit is not None and not np.all(self.velocity_limit > 0):
            raise ArgumentError("velocity limits must be positive")
        self.tracking_threshold = tracking_threshold
        gain = self.TRACKING_GAIN if tracking_gain is None else tracking_gain
        if not _nonnegative_number(gain):
            raise ArgumentError(f"tracking_gain must be a number >= 0, got {tracking_gain!r}")
        self.tracking_gain = float(gain)
        self.feedback = feedback
        self._field = ForcingField(model, feedback)
        self.autonomous = False
        self._integrators: dict[float, DmpIntegrator] = {}
        self.x = np.array(model.start, dtype=float)
        self.v = np.zeros(model.n_dofs)
        self.s = float(model.phase.start)
        self.halted = False
        self._last: np.ndarray | None = None
        self._limit: np.ndarray | None = None
        self._cmd = np.zeros(model.n_dofs)
        if not (math.isfinite(retry) and retry > 0):
            raise ArgumentError("retry must be a positive number of seconds")
        self.coupling = bool(coupling)
        self.retry = float(retry)
        self.bores = _check_bores(model, bores)
        self._bore_tables = _bore_tables(model, self.bores)
        self.coupled = False
        self._coupled_for = 0.0
        self._over_for = 0.0  # seconds the tracking error has been past the threshold
        self._anchor = np.zeros(model.n_dofs)
        # Bound once for the compiled step (reset, first step): see _step_compiled.
        self._none = np.zeros(model.n_dofs, dtype=bool)
        self._shape = (model.n_dofs,)
        self._kernel: Callable[..., float] | None = None
        self._frame_tables: tuple | None = None  # plain(FrameTables)
        self._dt: float | None = None
        self._step_tables: tuple | None = None  # plain(StepTables)

    # --- clock hooks, specialised by the two agents ----------------------------------
    def _start_clock(self, position: np.ndarray) -> None:
        raise NotImplementedError

    def _advance_clock(self, position: np.ndarray, dt: float) -> None:
        raise NotImplementedError

    def _observe_clock(self, position: np.ndarray, dt: float) -> None:
        """While the clock is halted: an estimator may go on following the operator."""

    def _halts(self) -> bool:
        """Whether a tracking error past the threshold (for ``_over_for`` s now) halts the
        clock this cycle (an agent on its own clock: always)."""
        return True

    def _learned_rate(self, dt: float) -> None:
        ph = self.model.phase
        self.s = ph.limit(ph.advance(self.s, dt, self.tau))

    # --- public interface --------------------------------------------------------------
    @property
    def phase(self) -> float:
        """The agent's clock (rhythmic: wrapped into ``[0, 2π)``)."""
        return float(self.model.phase.wrap(self.s))

    def set_autonomous(self, autonomous: bool) -> None:
        """Switch full autonomy on or off; takes effect at the next step."""
        if bool(autonomous) != self.autonomous:
            self._over_for = 0.0
        self.autonomous = bool(autonomous)

    def settings(self) -> dict:
        """What a run's settings record of the agent (``coupling``, ``retry``,
        ``tracking_gain``, ``bores``; each agent adds its own)."""
        bores = None if self.bores is None else {"insert_axis": self.bores.insert_axis,
                                                 "plate_height": self.bores.plate_height,
                                                 "holes": self.bores.holes.tolist()}
        return {"coupling": self.coupling, "retry": self.retry, "tracking_gain": self.tracking_gain, "bores": bores}

    def reset(self, position: np.ndarray) -> float:
        """Start at the slave's ``position`` (at rest); returns the initial clock."""
        position = self._check_position(position)
        self.x = position.copy()
        self.v = np.zeros(self.model.n_dofs)
        self.frame = make_frame(self.model, self.model.start)
        self._last = position.copy()
        self.halted = False
        self.coupled = False
        self._over_for = 0.0
        self._bind_frame()
        self._start_clock(position)
        return self.phase

    def resume(self, position: np.ndarray) -> None:
        """Go on after a pause in which the slave stopped: the DMP state starts again at rest
        at the slave's ``position``, array shape (n_dofs,), and the clock keeps its value.

        Without it, the first step after the pause would command the velocity the DMP had
        when the pause began, a jump from the slave's rest.
        """
        position = self._check_position(position)
        self.x = position.copy()
        self.v = np.zeros(self.model.n_dofs)
        self._last = position.copy()
        self.halted = False
        self.coupled = False
        self._over_for = 0.0

    def prepare(self, dt: float) -> None:
        """Compute now what the first :meth:`step` with this ``dt`` would (its integrator),
        so that a real-time loop's first step after a start is as fast as the next; the
        state and the commands are unchanged."""
        self._integrator(float(dt))

    def _bind_frame(self) -> None:
        """The compiled step's frame, fixed from one reset to the next."""
        frame = self.frame
        self._frame_tables = plain(FrameTables(frame.goal, frame.scale, frame.amplitude, self.model.goal))

    def _integrator(self, dt: float) -> DmpIntegrator:
        integ = self._integrators.get(dt)
        if integ is None:
            if len(self._integrators) > 8:
                self._integrators.clear()
            integ = self._integrators[dt] = DmpIntegrator(self.model.alpha_x, self.model.beta_x, self.tau, dt)
        return integ

    def _check_position(self, position: np.ndarray) -> np.ndarray:
        # A control loop passes a float array of the right shape every cycle: no conversion.
        if type(position) is np.ndarray and position.shape == self._shape and position.dtype is _F64:
            return position
        p = np.asarray(position, dtype=float).reshape(-1)
        if p.shape != (self.model.n_dofs,):
            raise ArgumentError(f"position must have {self.model.n_dofs} entries")
        return p

    def step(self, position: np.ndarray, dt: float) -> np.ndarray:
        """One control cycle.

        Parameters
        ----------
        position : array, shape (n_dofs,)
            The slave's current position.
        dt : float
            Seconds since the last step.

        Returns
        -------
        v : array, shape (n_dofs,)
            Commanded velocities: the agent's axes (every axis when autonomous), zero
            elsewhere; finite and within the velocity limits.
        """
        if self._last is None:
            raise RuntimeError("call reset(position) before step()")
        position = self._check_position(position)
        if not (dt > 0 and math.isfinite(dt)):
            raise ArgumentError("dt must be positive")
        if not math.isfinite(position.sum()):
            # A broken sensor reading: stop, and keep the state for when it recovers.
            return np.zeros(self.model.n_dofs)
        driven = self._all if self.autonomous else self.agent_mask
        lead_max = self._step_compiled(position, dt, driven)
        self._after_motion(position, dt, driven, lead_max)
        return self._cmd.copy()

    def _after_motion(self, position: np.ndarray, dt: float, driven: np.ndarray, lead_max: float) -> None:
        """:meth:`step` after the motion (whose tracking error is ``lead_max``): the halt, the
        coupling and the clock. Also the rest of a cycle that compiled cycles left half done
        (:meth:`HumanSynchronized.end_compiled`)."""
        cmd = self._cmd
        # Clock: halted while the slave cannot follow (Schaal et al. 2007), else advanced.
        over = self.tracking_threshold is not None and lead_max > self.tracking_threshold
        self._over_for = self._over_for + dt if over else 0.0
        self.halted = bool(over and self._halts())
        if self.coupling:
            self._couple(position, dt, driven, cmd)
        if not self.halted:
            if self.autonomous:
                self._learned_rate(dt)
            else:
                self._advance_clock(position, dt)
        elif not self.autonomous:
            self._observe_clock(position, dt)

    def _motion_args(self, dt: float) -> tuple | None:
        """The motion's part of a compiled loop's arguments for cycles of ``dt`` (``x, v, last,
        follow, driven, dt tau, frame, forcing, step, cmd, threshold``: arrays the loop updates
        in place, :func:`teleprim.numerics.compiled.agent_step`'s, and the tracking threshold,
        NaN for none); None while autonomous or before a step with this ``dt`` (the tables
        are bound at the first)."""
        if self.autonomous or self._dt != dt or self._step_tables is None or self._last is None:
            return None
        threshold = math.nan if self.tracking_threshold is None or not self._halts() else float(self.tracking_threshold)
        return (self.x, self.v, self._last, self._follow, self.agent_mask, dt * self.tau, self._frame_tables,
                self._field.args, self._step_tables, self._cmd, threshold)

    def _couple(self, position: np.ndarray, dt: float, driven: np.ndarray, cmd: np.ndarray) -> None:
        """Coupling to the slave during a tracking halt (after Schaal et al. 2007).

        A halt means the slave cannot follow (a wall, the operator holding the peg in a
        hole). Instead of pressing on, the DMP's state on the driven axes is set to the
        slave's position at rest and the command to zero; the halt lasts until the operator's
        axes move by more than the tracking threshold (the operator acts: lifts the peg out)
        or for ``retry`` s, after which the agent tries again from where the slave is.
        """
        if self.halted and not self.coupled:
            self.coupled, self._coupled_for = True, 0.0
            self._anchor = position.copy()
        if not self.coupled:
            return
        self._coupled_for += dt
        moved = float(np.abs(position - self._anchor)[self._follow].max()) if self._follow.any() else 0.0
        if self._coupled_for >= self.retry or (not self.autonomous and self.tracking_threshold is not None
                                               and moved > self.tracking_threshold):
            self.coupled = False
            return
        self.x[driven] = position[driven]
        self.v[driven] = 0.0
        cmd[driven] = 0.0
        self.halted = True

    def _step_compiled(self, position: np.ndarray, dt: float, driven: np.ndarray) -> float:
        """One compiled call (:func:`teleprim.numerics.compiled.agent_step`): the operator's
        axes are where the operator puts them (the DMP state follows, so that a switch to
        autonomy starts from the slave's real position and velocity), ``_last`` (reset's copy)
        receives ``position`` in place, then the motion: forcing terms at the clock, Eq. 1
        over ``dt`` and the velocity command (the DMP's velocity plus a correction towards its
        position, which keeps a slave that lags from drifting away from the primitive)."""
        if self._kernel is None:
            self._kernel = agent_step
            self._limit = (np.zeros(self.model.n_dofs) if self.velocity_limit is None
                           else np.ascontiguousarray(self.velocity_limit))
            self._cmd = np.zeros(self.model.n_dofs)
        if dt != self._dt:
            integ = self._integrator(dt)
            self._dt = dt
            limit = self._limit
            assert limit is not None  # bound with the kernel above
            self._step_tables = plain(StepTables(integ.phi_flat, integ._k, self.tau, self.tracking_gain, limit,
                                                 *self._bore_tables))
        follow = self._none if self.autonomous else self._follow
        return self._kernel(self.x, self.v, self._last, position, follow, dt * self.tau, driven, float(self.s),
                            self._frame_tables, self._field.args, self._step_tables, self._cmd)


class HumanSynchronized(_Agent):
    """Sec. 3.1: the agent runs on its own clock at the learned pace; the human adapts.

    Parameters
    ----------
    model : Primitive
    operator_axes : sequence of str
        DOF names the operator drives.
    tau : float
        Temporal scaling of the agent's pace.
    velocity_limit : float or sequence of float, optional
        Per-axis bound on commanded speed (the model's units per second).
    tracking_threshold : float, optional
        Halt the clock while an agent axis is farther than this from the DMP's position.
    tracking_gain : float, optional
        Gain (1/s) of the command's correction toward the DMP's position. Default
        :attr:`TRACKING_GAIN`: 10 here, 30 for :class:`AgentSynchronized`.
    feedback : bool
        Condition the forcing terms on the current position (Sec. 2.4).
    coupling : bool
        During a tracking halt the DMP's state follows the slave and the agent stops
        commanding (see ``_couple``); ``False``: the agent keeps pressing towards the DMP's
        position while its clock is halted (the former behaviour). Default True here, False
        for :class:`AgentSynchronized` (its retries multiplied contact episodes, README).
    retry : float
        Seconds a coupled halt lasts at most before the agent tries again.
    bores : Rig, optional
        A peg-in-hole rig whose axes are the model's: while the operator has its insertion
        axis and the slave is below the plate's surface (the peg in a bore), the agent's
        axes hold where the slave is whenever their command would move the peg away from the
        bore's centre (:func:`~teleprim.numerics.compiled.hold_in_bore`); not in full
        autonomy. Default None: never. :func:`~teleprim.sim.session.run_session` passes its
        rig to the agent-synchronized mode (:func:`session_bores`).
    lag_test : str
        How :meth:`operator_lags` decides that the operator lags (:mod:`teleprim.sharing.lag_tests`):
        ``"progress"`` (default), by how far along the band's current segment (down into a
        hole, up out of it) the operator is against the band, remembering an operator who
        was there ahead; ``"band"`` (stops 11-22), by the band's sd at the phase.
    wait_for_operator : float or None
        The human-synchronized clock also halts while an operator axis lags the primitive
        (see :meth:`operator_lags`): the operator still has the peg in a hole the agent would
        leave. The lag test's threshold: with ``"progress"`` the fraction of a segment by
        which the band is ahead (default 0.4), with ``"band"`` the number of sd beyond the
        band plus half the axis's spread over the movement (default 3). ``None``: the clock
        never waits (Sec. 3.1 literally).
    max_wait : float
        Seconds the clock waits at most for one lag before it goes on.
    start_phase : float, optional
        Default: inferred from the start position, by maximum likelihood over all DOFs with
        the earliest of tied phases, as the agent-synchronized clock starts.
    start_noise : float
        The start likelihood's allowance for the operator's own deviation from the demos, as
        the agent-synchronized default's (:data:`START_NOISE`); 0: Table 1's start. Without it
        a model whose cycle begins in a descent, started above the demos' mean path, began at
        the lift out of the first hole and left it at once (study data seed 8: the first hole
        missed in every trial; docs/study.md).
    """

    def __init__(self, model, operator_axes: Sequence[str], start_phase: float | None = None,
                 wait_for_operator: float | None | Literal["default"] = "default", max_wait: float = 2.0,
                 start_noise: float = START_NOISE, lag_test: str = "progress", **kwargs) -> None:
        kwargs.setdefault("coupling", True)  # measured: the reactive operator's trials (README)
        super().__init__(model, operator_axes, **kwargs)
        self.start_phase = start_phase
        if not (math.isfinite(start_noise) and start_noise >= 0):  # now, not at the first reset
            raise ArgumentError(f"start_noise must be >= 0, got {start_noise!r}")
        self.start_noise = float(start_noise)
        self._start_likelihood: PhaseLikelihood | None = None
        test = find_lag_test(lag_test)
        self.lag_test = test.name
        if isinstance(wait_for_operator, str) and wait_for_operator == "default":
            wait_for_operator = test.default
        self.wait_for_operator = None if wait_for_operator is None else test.check(wait_for_operator)
        self._lag_code = NO_LAG_TEST if self.wait_for_operator is None else test.code
        if not (math.isfinite(max_wait) and max_wait > 0):
            raise ArgumentError("max_wait must be a positive number of seconds")
        self.max_wait = float(max_wait)
        self.waiting = False
        self._waited = 0.0
        self._gave_up = False
        self._lag_args: tuple | None = None  # the compiled operator_lags' fixed arguments (per frame)
        self._segments: tuple | None = None  # (frame, the progress test's tables)
        self._lag_memory = np.zeros((model.n_dofs, 7))  # the progress test's (start_memory)
        self._half_done = False  # compiled cycles left a cycle half done (end_compiled): its rest is theirs
        # Each DOF's spread over the movement: operators carry higher or lower than the demos
        # did by a fair part of it, which is not lagging.
        self._spread = np.zeros(model.n_dofs)
        if model.has_position:
            g = model.gmm
            pos = list(model.layout["position"])
            mu, var = g.means[:, pos], g.covariances[:, pos, pos]
            mean = g.priors @ mu
            self._spread = np.sqrt(g.priors @ (var + (mu - mean) ** 2))

    def _start_clock(self, position: np.ndarray) -> None:
        self._pick_start(position)
        self._start_lag_test(position)

    def _pick_start(self, position: np.ndarray) -> None:
        if self.start_phase is not None:
            self.s = float(self.start_phase)
            return
        # The same rule as the agent-synchronized default's start (Table 1's, with the same
        # allowance for the operator's deviation), so both modes begin a cycle at its beginning.
        if self._start_likelihood is None:
            self._start_likelihood = start_likelihood(self.model, self.start_noise)
        self.s = start_clock(self._start_likelihood, self.model.phase, position)

    def _start_lag_test(self, position: np.ndarray) -> None:
        """The progress test's tables (per frame) and its memory, at the start clock."""
        if self._lag_code != LAG_PROGRESS:
            return
        segments = self._segment_tables()
        self._lag_memory = start_memory(segments, self._progress(), position)

    def operator_lags(self, position: np.ndarray) -> bool:
        """True when an operator axis lags the primitive (still low in a hole the primitive
        is lifting out of, still high above one it is lowering into), by :attr:`lag_test`:

        ``"progress"``
            the band has come more than ``wait_for_operator`` of the way further along its
            current segment than the operator, who has not been at the segment's end ahead
            of the clock (:func:`teleprim.numerics.compiled.progress_lags`). Each call is an
            observation: the test counts the operator's visits to the band's extremes.
        ``"band"``
            the operator is more than ``wait_for_operator`` sd plus half its spread from the
            band at the current phase, on the side the band moves away from
            (:func:`teleprim.numerics.compiled.operator_lags`).
        """
        if self._lag_code == NO_LAG_TEST or not self._has_follow:
            return False
        if self._lag_code == LAG_PROGRESS:
            return bool(progress_lags(self._progress(), position, self._follow, self._segment_tables(),
                                      self._lag_memory, self.wait_for_operator))
        ph = self.model.phase
        s = float(ph.wrap(self.s))
        return self._lags_compiled(position, s, s + self._lag_step(s))

    def _progress(self) -> float:
        """The clock's progress through the movement, ``[0, 1)`` (the progress test's axis)."""
        ph = self.model.phase
        u = float(ph.to_progress(ph.wrap(self.s)))
        return u % 1.0 if ph.circular else min(max(u, 0.0), 1.0)

    def _segment_tables(self) -> tuple:
        """:func:`teleprim.sharing.lag_tests.band_segments` of the band in this reset's frame
        (plain), built once a frame."""
        bound = self._segments
        if bound is None or bound[0] is not self.frame:
            model, frame = self.model, self.frame
            ph = model.phase
            u = ph.progress_samples(GRID)
            mean = model.envelope_on(np.asarray(ph.from_progress(u), dtype=float))[..., 0]  # (D, G)
            band = frame.goal[:, None] + (mean - model.goal[:, None]) * frame.scale[:, None]
            bound = self._segments = (frame, plain(band_segments(band, self._follow, ph.circular)))
        return bound[1]

    def _lag_step(self, s: float) -> float:
        """How far on (phase, 10 ms at the learned pace) :meth:`operator_lags` looks for the
        direction the band moves in, at the wrapped phase ``s``."""
        ph = self.model.phase
        return 0.01 * abs(float(ph.rate(s))) * ph.direction

    def _lag_tables(self) -> tuple:
        """:func:`teleprim.numerics.compiled.operator_lags`' arguments but the phases and the
        position, bound once a reset (the frame): ``(frame, xin, env, mean, var, lag)``."""
        bound = self._lag_args
        if bound is None or bound[0] is not self.frame:
            frame, D = self.frame, self.model.n_dofs
            abs_scale = np.abs(frame.scale)
            lag = plain(LagTables(self.model.goal, frame.goal, frame.scale, abs_scale, 0.5 * self._spread * abs_scale))
            bound = self._lag_args = (frame, np.empty((2, D, 1)), plain(self.model.envelope_regressor.tables()),
                                      np.empty((2, D)), np.empty((2, D)), lag)
        return bound

    def _lags_compiled(self, position: np.ndarray, s: float, s_next: float) -> bool:
        """:meth:`operator_lags` in one compiled call
        (:func:`teleprim.numerics.compiled.operator_lags`), its fixed arguments bound once a
        reset (the frame)."""
        _, xin, env, mean, var, lag = self._lag_tables()
        xin[0], xin[1] = s, s_next
        return bool(operator_lags(xin, env, mean, var, position, self._follow, lag, self.wait_for_operator))

    def compiled_cycles(self, dt: float) -> tuple[tuple, tuple] | None:
        """What a compiled loop needs to run :meth:`step` for cycles of ``dt``
        (:class:`~teleprim.sharing.roles.CompiledAgent`, as
        :meth:`AgentSynchronized.compiled_cycles`): ``(ag, (None, own, None))``, the motion's state
        and tables (:meth:`_Agent._motion_args`) and this clock's: ``own = (state, xin, env,
        mean, var, lag, wait, rate, lag_step, max_wait, coupling, code, segments, memory)``,
        ``state = [s, halted, waited, gave up, waiting, half done, tracking error, coupled]``,
        which the loop updates in place and hands back to :meth:`end_compiled`; ``xin .. lag``
        :meth:`_lag_tables`' arrays, ``rate`` the learned pace (phase/s,
        :meth:`~teleprim.dmp.phase.Phase.steady_rate`), ``lag_step`` :meth:`_lag_step`,
        ``code`` the lag test's branch (:data:`~teleprim.sharing.lag_tests.LAG_TESTS`' codes),
        ``segments`` and ``memory`` the progress test's tables and memory (the agent's own
        array, updated in place).

        Such a cycle does :meth:`_advance_clock`'s arithmetic on the same floats (the lag test
        by the same kernel: the band's at ``np.mod(s, 2π)`` and that plus ``lag_step``, the
        progress test's at ``np.mod(s, 2π) / 2π``; the wait's bookkeeping, ``s + rate dt``).
        It leaves a cycle half done, after the motion, where the slave cannot follow and
        ``coupling`` is on (``state[5]`` set, the tracking error in ``state[6]``):
        :meth:`end_compiled` makes the rest (:meth:`_after_motion`), the loop the cycle's
        second half, then the Python loop the cycles while the agent is coupled.

        None where the step is not only that: autonomy, a coupled halt (but the second half of
        the cycle it began in), a clock whose rate depends on the phase (discrete movements),
        or no step with this ``dt`` yet.
        """
        if self.coupled and not self._half_done:
            return None
        rate = self.model.phase.steady_rate(self.tau)
        ag = self._motion_args(dt) if rate is not None else None
        if ag is None:
            return None
        _, xin, env, mean, var, lag = self._lag_tables()
        code = self._lag_code if self._has_follow else NO_LAG_TEST
        segments = self._segment_tables() if code == LAG_PROGRESS else NO_SEGMENTS
        state = np.array([float(self.s), 1.0 if self.halted else 0.0, self._waited, 1.0 if self._gave_up else 0.0,
                          1.0 if self.waiting else 0.0, 0.0, 0.0, 1.0 if self.coupled else 0.0])
        wait = float(self.wait_for_operator) if self.wait_for_operator is not None else 0.0
        # (the steady rate is the same at every phase: so is the lag step)
        lag_step = float(self._lag_step(float(self.model.phase.wrap(self.s))))
        own = (state, xin, env, mean, var, lag, wait, float(rate), lag_step, self.max_wait, self.coupling, code,
               segments, self._lag_memory)
        return ag, (None, own, None)

    def end_compiled(self, ck: tuple, position: np.ndarray) -> None:
        """Take back the clock's state after compiled cycles (:meth:`compiled_cycles`); where
        they left a cycle half done, make its rest (:meth:`_after_motion`) at ``position``."""
        state = ck[1][0]
        self.s, self.halted = float(state[0]), bool(state[1])
        self._waited, self._gave_up, self.waiting = float(state[2]), bool(state[3]), bool(state[4])
        self._half_done = bool(state[5])
        if self._half_done:
            assert self._dt is not None  # compiled cycles ran: a step with this dt was made
            self._after_motion(position, self._dt, self.agent_mask, float(state[6]))

    def settings(self) -> dict:
        """:meth:`_Agent.settings`, ``lag_test``, ``wait_for_operator`` and ``start_noise``."""
        return {**super().settings(), "lag_test": self.lag_test, "wait_for_operator": self.wait_for_operator,
                "start_noise": self.start_noise}

    def set_autonomous(self, autonomous: bool) -> None:
        """:meth:`_Agent.set_autonomous`; back from autonomy (whose clock the operator did not
        follow) the progress test's memory starts again at the clock and the slave's last
        position."""
        back = self.autonomous and not autonomous
        super().set_autonomous(autonomous)
        if back and self._last is not None:
            self._start_lag_test(self._last)

    def _advance_clock(self, position: np.ndarray, dt: float) -> None:
        # The agent waits for an operator who is not where the primitive is now (still in a
        # hole, not yet down); otherwise its clock runs at the learned pace.
        lags = self.operator_lags(position)
        if not lags:
            self._waited, self._gave_up = 0.0, False
        elif not self._gave_up:
            self._waited += dt
            # An operator who waits for the agent in turn (a lag that is a difference in
            # style, not in progress) would wait forever: after max_wait the agent goes on.
            self._gave_up = self._waited > self.max_wait
        self.waiting = lags and not self._gave_up
        if not self.waiting:
            self._learned_rate(dt)


class AgentSynchronized(_Agent):
    """Sec. 3.2, Table 1: the agent re-estimates its clock from the operator's axes.

    Parameters
    ----------
    model : Primitive
    operator_axes : sequence of str
    window : int
        ``N`` (paper: 4000).
    step : float
        ``delta`` (paper: 2e-4).
    increment : float
        ``Delta`` (paper: 1e-3).
    start_samples : int
        ``N2`` (paper: 1300).
    sigma_s : float, optional
        Width of the prior around the predicted clock (default ``N delta / 8``).
    **kwargs
        ``tau``, ``velocity_limit``, ``tracking_threshold``, ``tracking_gain``, ``feedback``,
        ``coupling``, ``retry``, ``bores`` as for :class:`HumanSynchronized` (but a tracking halt holds
        the clock only in full autonomy, unless ``shared_halt``, and there for at most
        ``retry`` s: then the clock goes on at the learned pace until the slave is back within
        the threshold; a slave blocked where the DMP's state at the held phase lies beyond
        the block held it for ever, pressing into the block); the rest (``period``, ``lookback``,
        ``min_gain``, ``rate_prior``, ``average``, ``outside``, ``start_tolerance``,
        ``estimator``, ``filter_options``, ...) go to
        :class:`~teleprim.sharing.clock.ClockEstimator`. With ``estimator="filter"`` the
        clock is :class:`~teleprim.sharing.phase_filter.PhaseFilter`, which keeps following
        the operator while the clock is halted.
    clock : Clock, optional
        The clock to run on (:class:`~teleprim.sharing.roles.Clock`), built for this
        model and these operator axes; then the clock's own options above are not taken.
        Default: a :class:`~teleprim.sharing.clock.ClockEstimator` with them, and with
        :attr:`CLOCK_DEFAULTS` where they are not given (Table 1's window alone:
        ``estimator="window", lead=None, start_noise=0``).
    shared_halt : bool
        Whether a tracking halt (the slave more than ``tracking_threshold`` from the DMP's
        state on the agent's axes) holds the clock while the operator shares control. Default
        False: the clock is the operator's, estimated; holding it lets the operator run on
        without the agent. A fast operator's lead outruns the rig's velocity limit on the
        agent's axes; the halt then held the clock 0.34 s while the operator went 0.13 of a
        cycle on, and the released clock sent the agent's axes after the operator too late
        (docs/held_out_clock.md section 17). In full autonomy the halt holds the clock either
        way (the clock is then the agent's own), for at most ``retry`` s (above). True: the
        halt of stops 1-24 while shared.
    autonomous_match : float or None
        mm. Into full autonomy the agent drives the operator's axes too, from where the
        operator left them; where the mean path at the clock's autonomous start
        (:meth:`~teleprim.sharing.roles.Clock.autonomous_start`) is more than this far from
        the DMP's state on some axis, the clock goes back, a quarter of a cycle at most, to the
        latest phase where the mean path on every axis is within :attr:`MATCH_SLACK` of its
        closest to that state (:meth:`_matching_start`). The lead had the clock, and the
        estimate with it, in the descent while the operator's y was still at its carry, 20-50
        mm above the path: the DMP's descent from there came too late for the withdrawal,
        which lifted it before the peg was in (hard 203, 599, 607). The gate keeps a peg
        already in the hole where it is (hard 598). Default 5 (from stop 30: on never-run
        seeds 2 fixed and none lost of 180 runs with autonomy, docs/held_out_clock.md
        section 21); None: the start of stops 24-29.
    """

    #: The agent's own keyword arguments; the others are the clock estimator's.
    AGENT_KEYS = ("tau", "velocity_limit", "tracking_threshold", "tracking_gain", "feedback", "coupling",
                  "retry", "bores")
    #: The clock's options this agent defaults to (chosen on the ``tune`` and ``default``
    #: settings of ``bench/sharing_quality.py``, docs/held_out_clock.md): the (progress,
    #: pace) filter, and the agent's clock leading it over the still stretches of the
    #: operator's axes, where being early is safe for the agent's axes and being late is not;
    #: and a start rule that allows for the operator's own deviation from the demos (a start
    #: behind the operator is recoverable, one ahead of it is not). The lead's band is 0.6 of
    #: an axis's spread (0.25 until stop 20): demos that carry at heights changing from hole
    #: to hole leave a mean path that slopes over a travel, and a narrower band stopped the
    #: lead over the last hole while the operator travelled flat (docs/held_out_clock.md
    #: section 12; chosen on the tuning seeds, adopted on held-out seeds by a rule fixed first).
    #: The lead runs at up to 16 times the learned pace (4 until stop 21, 8 until stop 29):
    #: at 4 a fast operator's flat travel left the agent 0.13 of a cycle behind when it
    #: lowered (section 14); at 8 one who hovers 0.25 s between two holes at 2x still did
    #: (section 19). Where the mean path sinks on its way into a hole, the lead goes on through the
    #: descent to the hole's gated bottom (``lead_descent``, since stop 24: hard demos' changing
    #: carrying heights made the path sink before the agent's axes reached the hole; section 16).
    CLOCK_DEFAULTS: dict = {"estimator": "filter", "lead": 0.6, "lead_pace": 16.0, "lead_descent": 0.25,
                            "start_noise": START_NOISE}
    #: The command closes on the DMP's position at 30/s (10 until stop 29). When the lead
    #: moves the agent's clock ahead faster than the rig's velocity limit lets its axes
    #: follow, the slave falls behind the DMP; at 10/s it then closed the last 20 mm with a
    #: 0.1 s time constant and met the plate 4-11 mm short of the hole at 2x (section 19).
    TRACKING_GAIN = 30.0

    def __init__(self, model, operator_axes: Sequence[str], window: int = 4000, step: float = 2e-4,
                 increment: float = 1e-3, start_samples: int = 1300, sigma_s: float | None = None,
                 clock: Clock | None = None, shared_halt: bool = False, autonomous_match: float | None = 5.0,
                 **kwargs) -> None:
        clock_kwargs = {k: kwargs.pop(k) for k in list(kwargs) if k not in self.AGENT_KEYS}
        super().__init__(model, operator_axes, **kwargs)
        if not isinstance(shared_halt, (bool, np.bool_)):
            raise ArgumentError(f"shared_halt must be true or false, got {shared_halt!r}")
        self.shared_halt = bool(shared_halt)
        if autonomous_match is not None and not _nonnegative_number(autonomous_match):
            raise ArgumentError(f"autonomous_match must be a number of mm >= 0 or null, got {autonomous_match!r}")
        self.autonomous_match = None if autonomous_match is None else float(autonomous_match)
        if self.operator_dofs.size == 0:
            raise ArgumentError("the agent-synchronized mode needs at least one operator axis")
        if clock is None:
            clock = ClockEstimator(model, self.operator_dofs, window=window, step=step, increment=increment,
                                   start_samples=start_samples, sigma_s=sigma_s,
                                   **{**self.CLOCK_DEFAULTS, **clock_kwargs})
        elif clock_kwargs:
            raise TeleprimError(f"AgentSynchronized: options {sorted(clock_kwargs)} are the "
                                "default clock's; a given clock has its own")
        self.clock: Clock = clock

    def settings(self) -> dict:
        """The clock's settings, then :meth:`_Agent.settings`, ``shared_halt`` and ``autonomous_match``."""
        return {**self.clock.settings(), **super().settings(), "shared_halt": self.shared_halt,
                "autonomous_match": self.autonomous_match}

    def _halts(self) -> bool:
        # While shared the clock is the operator's; in autonomy it is the agent's own, but a
        # halt ends after `retry` s: a slave blocked where the DMP's state at the held phase
        # lies beyond the block would hold it for ever.
        if not self.autonomous:
            return self.shared_halt
        return self._over_for <= self.retry

    def _start_clock(self, position: np.ndarray) -> None:
        self.s = self.clock.start(position)

    def compiled_cycles(self, dt: float) -> tuple[tuple, tuple] | None:
        """What a compiled loop needs to run :meth:`step` for cycles of ``dt``
        (:class:`~teleprim.sharing.roles.CompiledAgent`): ``(ag, (ck, None, fu))``, the motion's
        state and tables (``x, v, last, follow, driven, dt tau, frame, forcing, step, cmd,
        threshold``; arrays the loop updates in place, :meth:`_Agent._motion_args`) and the
        clock's (:meth:`~teleprim.sharing.clock.ClockEstimator.between_reestimations`; the
        triple's second is the human-synchronized clock's place, see
        :meth:`HumanSynchronized.compiled_cycles`, its third the filter's updates the cycles
        make, :meth:`~teleprim.sharing.clock.ClockEstimator.compiled_update`); hand the
        triple back to :meth:`end_compiled`.
        None where the step is not only that: autonomy, coupling, a clock without compiled
        cycles now (other than Table 1's window or the rhythmic phase filter's, see
        ``between_reestimations``), or no step with this ``dt`` yet (the tables are bound at
        the first).
        """
        if self.coupling:
            return None
        ag = self._motion_args(dt)
        if ag is None:
            return None
        between = getattr(self.clock, "between_reestimations", None)
        ck = between(self.s) if between is not None else None
        if ck is None:
            return None
        ck[0][4] = 1.0 if self.halted else 0.0
        update = getattr(self.clock, "compiled_update", None)
        return ag, (ck, None, update() if update is not None else None)

    def end_compiled(self, ck: tuple, position: np.ndarray) -> None:
        """Take back the clock's state after compiled cycles (:meth:`compiled_cycles`); where
        they stopped at a due re-estimation, the clock makes it at ``position``."""
        ck = ck[0]
        state = ck[0]
        self.s = self.clock.end_between(state, position)  # type: ignore[attr-defined]
        self.halted = bool(state[4])

    def set_autonomous(self, autonomous: bool) -> None:
        """:meth:`_Agent.set_autonomous`; into autonomy the agent goes on from the clock's
        :meth:`~teleprim.sharing.roles.Clock.autonomous_start` (the axes it now drives are
        where the operator left them)."""
        if autonomous and not self.autonomous:
            self.s = float(self.clock.autonomous_start(self.s))
            if self.autonomous_match is not None:
                self.s = self._matching_start(self.s, self.autonomous_match)
        super().set_autonomous(autonomous)

    #: mm: into autonomy, the clock goes back to the latest phase whose mean path is within this
    #: of its closest to the DMP's state (``autonomous_match``).
    MATCH_SLACK = 1.0
    #: The mean path the match reads, in bins over the cycle (movement), interpolated; read
    #: once per model (:meth:`~teleprim.learning.model.Primitive.envelope_on` keeps it), so a
    #: switch costs no prediction in the control loop.
    MATCH_BINS = 1000

    def _matching_start(self, s: float, gap: float) -> float:
        """``s``, or where the DMP's state (at the switch the slave's position) is more than ``gap``
        from the mean path at ``s`` on some axis, the latest phase back from ``s`` (a quarter of a
        cycle or movement at most) where the mean path on every axis is within
        :attr:`MATCH_SLACK` of its closest to that state. Before the first :meth:`reset` (no
        DMP state yet) ``s``."""
        if self._last is None:
            return s
        phase = self.model.phase
        G = self.MATCH_BINS
        grid = np.arange(G) / G if phase.circular else np.linspace(0.0, 1.0, G)
        table = self.model.envelope_on(phase.from_progress(grid))[:, :, 0]  # (D, G)
        back = np.linspace(0.0, 0.25, 251)  # progress, from s back
        if phase.circular:
            phases = s - TWO_PI * back
            u = np.mod(phases / TWO_PI, 1.0)
        else:
            u = np.maximum(float(phase.to_progress(s)) - back, 0.0)
            phases = phase.from_progress(u)
        mean = np.array([np.interp(u, grid, row, period=1.0 if phase.circular else None) for row in table])
        f = self.frame
        world = f.goal[:, None] + f.scale[:, None] * (mean - self.model.goal[:, None])
        dist = np.abs(world - self.x[:, None]).max(axis=0)
        if dist[0] <= gap:
            return s
        j = int(np.flatnonzero(dist <= dist.min() + self.MATCH_SLACK)[0])
        return float(phases[j])

    def _advance_clock(self, position: np.ndarray, dt: float) -> None:
        # After autonomy, the estimator continues from where the clock is now.
        clock = self.clock
        clock.s = self.s
        self.s = clock.update(position, dt)

    def _learned_rate(self, dt: float) -> None:
        self.clock.s = self.s
        self.s = self.clock.advance_learned(dt, self.tau)

    def _observe_clock(self, position: np.ndarray, dt: float) -> None:
        # With shared_halt, the filter keeps following the operator through a tracking halt
        # (the clock holds), so the clock does not lose the time of the halt (Table 1's window
        # does).
        self.clock.s = self.s
        self.clock.observe(position, dt)
