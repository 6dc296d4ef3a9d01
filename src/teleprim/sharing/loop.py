"""The shared-control loop: operator, agent and slave, one velocity command per cycle.

Each cycle the operator and the agent see the slave's position; their velocity commands
are merged per axis (Eq. 3, ``gamma`` = 1 on the operator's axes) and sent to the slave;
the slave's contact force is what the operator feels. The loop knows the three only by
their protocols (:mod:`teleprim.sharing.roles`): it runs a simulated operator and the
MuJoCo slave (:func:`teleprim.sim.session.run_session`) as it would a person at a browser
and a robot over ROS 2. It sits in ``sharing``, below ``sim``, for that reason.

Modes (:data:`MODES`, name -> :class:`Mode`) say who drives which axis and build the agent:

``agent-sync``
    :class:`~teleprim.sharing.agents.AgentSynchronized` on the non-operator axes.
``human-sync``
    :class:`~teleprim.sharing.agents.HumanSynchronized`: the agent keeps its learned pace.
``autonomous``
    The agent drives every axis at the learned pace; no operator.
``human-only``
    The operator drives every axis; no agent.

A run ends when the operator is done, or, once the agent is autonomous, when its clock has
completed the movement; and in any case after the number of steps it was given.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from teleprim import schema as sch
from teleprim.errors import TeleprimError
from teleprim.numerics.constants import TWO_PI
from teleprim.sharing.agents import AgentSynchronized, HumanSynchronized, validate_gamma
from teleprim.sharing.roles import Agent, Operator, Slave
from teleprim.task.rig import Rig

#: Default bound on commanded speeds (model units/s); the slave's own limit is a bit higher.
VELOCITY_LIMIT = 250.0
#: Default tracking error (model units) above which the agent's clock halts.
TRACKING_THRESHOLD = 2.0

#: An agent factory: ``(model, operator_axes, agent_options) -> agent or None``.
AgentFactory = Callable[[Any, tuple[str, ...], dict[str, Any]], Agent | None]


def _shared_axes(names: tuple[str, ...], axes: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(axes)


def _every_axis(names: tuple[str, ...], axes: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(names)


def _no_axis(names: tuple[str, ...], axes: tuple[str, ...]) -> tuple[str, ...]:
    return ()


def _agent_synchronized(model, axes: tuple[str, ...], options: dict[str, Any]) -> Agent:
    return AgentSynchronized(model, list(axes), **options)


def _human_synchronized(model, axes: tuple[str, ...], options: dict[str, Any]) -> Agent:
    return HumanSynchronized(model, list(axes), **options)


def _autonomous(model, axes: tuple[str, ...], options: dict[str, Any]) -> Agent:
    agent = HumanSynchronized(model, [], **options)
    agent.set_autonomous(True)
    return agent


def _no_agent(model, axes: tuple[str, ...], options: dict[str, Any]) -> None:
    return None


@dataclass(frozen=True)
class Mode:
    """Who drives which axis, and which agent shares the control.

    Attributes
    ----------
    name : str
    agent : callable(model, operator_axes, agent_options) -> agent or None
        Builds the mode's agent (None: the operator alone).
    operator_axes : callable(names, operator_axes) -> tuple of str
        The axes the operator drives (``gamma`` = 1), from the model's DOF names and the
        axes asked for.
    needs_operator : bool
        The mode cannot run without an operator.
    needs_operator_axes : bool
        The operator and the agent share the axes: at least one must be the operator's.
    follows_operator : bool
        The agent estimates its clock from the operator's axes (the clock's options apply).
    """

    name: str
    agent: AgentFactory
    operator_axes: Callable[[tuple[str, ...], tuple[str, ...]], tuple[str, ...]]
    needs_operator: bool = True
    needs_operator_axes: bool = False
    follows_operator: bool = False

    def agent_options(self, options: dict | None = None, clock: str | None = None,
                      clock_settings: dict | None = None, bores: Rig | None = None) -> dict[str, Any]:
        """The options of this mode's agent: ``options`` and, where the agent estimates its
        clock from the operator (:attr:`follows_operator`), the clock's: the setting named
        ``clock`` (:data:`~teleprim.sharing.clocks.CLOCKS`), then ``clock_settings`` over it,
        and ``bores`` unless ``options`` name their own. Modes whose agent keeps its own
        clock take none of them (a name is still checked): that agent has its tracking halt
        and coupling where the operator holds the peg in a bore.

        Parameters
        ----------
        options : dict, optional
            The agent's own options (``velocity_limit``, ``tracking_threshold``, ...).
        clock : str, optional
            A name in :data:`~teleprim.sharing.clocks.CLOCKS` (default: the agent's default).
        clock_settings : dict, optional
            The clock estimator's options over the named setting's (``window``, ``step``, ...).
        bores : Rig, optional
            The rig whose bores the agent does not drag a held peg out of
            (:class:`~teleprim.sharing.agents.AgentSynchronized`'s ``bores``; the session's
            rig, :func:`~teleprim.sharing.agents.session_bores`; docs/held_out_clock.md
            section 18).

        Returns
        -------
        dict
        """
        from teleprim.sharing.clocks import clock_options

        chosen = clock_options(clock) if clock is not None else {}
        if not self.follows_operator:
            return dict(options or {})
        out = {**chosen, **(clock_settings or {}), **(options or {})}
        if bores is not None:
            out.setdefault("bores", bores)
        return out

    @property
    def operator_only(self) -> bool:
        """No agent: RUN.csv's ``mode`` column says ``human``; a reactive operator steers the plane."""
        return self.agent is _no_agent

    def gamma(self, names: tuple[str, ...], axes: tuple[str, ...]) -> np.ndarray:
        """Eq. 3's per-axis dominance of the operator, array shape (n_dofs,)."""
        gamma = np.zeros(len(names))
        driven = self.operator_axes(names, axes)
        if driven:
            gamma[[names.index(a) for a in driven]] = 1.0
        return gamma


#: The modes by name (the CLI's ``--mode`` choices, in this order).
MODES: dict[str, Mode] = {m.name: m for m in (
    Mode("agent-sync", _agent_synchronized, _shared_axes, needs_operator_axes=True, follows_operator=True),
    Mode("human-sync", _human_synchronized, _shared_axes, needs_operator_axes=True),
    Mode("autonomous", _autonomous, _no_axis, needs_operator=False),
    Mode("human-only", _no_agent, _every_axis),
)}


def get_mode(mode: str | Mode) -> Mode:
    """The :class:`Mode` of a name in :data:`MODES` (or ``mode`` itself)."""
    if isinstance(mode, Mode):
        return mode
    if not isinstance(mode, str) or mode not in MODES:
        raise TeleprimError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    return MODES[mode]


def check_operator_axes(operator_axes: object, names: tuple[str, ...]) -> tuple[str, ...]:
    """The operator's axes as a tuple of distinct DOF names of the model.

    Raises
    ------
    TeleprimError
        If it is not a sequence of strings, repeats an axis or names one the model lacks.
    """
    if isinstance(operator_axes, str) or not isinstance(operator_axes, (list, tuple)):
        raise TeleprimError(f"operator_axes must be a list of DOF names, got {sch.describe_value(operator_axes)}")
    axes = tuple(operator_axes)
    if not all(isinstance(a, str) for a in axes):
        raise TeleprimError(f"operator_axes must hold DOF names (strings), got {list(axes)}")
    if len(set(axes)) != len(axes):
        raise TeleprimError(f"operator_axes {list(axes)} repeat an axis")
    unknown = [a for a in axes if a not in names]
    if unknown:
        raise TeleprimError(f"operator axes {list(axes)} must be among the model's DOFs {list(names)}")
    return axes


def cyclic(model) -> bool:
    """The model's clock runs in cycles (wraps at 2π): its phase object is circular."""
    return bool(model.phase.circular)


def movement_end(model, s0: float) -> Callable[[float], bool]:
    """``finished(s)``: an autonomous clock that started at ``s0`` has completed the
    movement (one cycle, or the discrete phase's end)."""
    if cyclic(model):
        end = s0 + TWO_PI
        return lambda s: s >= end
    end = model.phase.s_end * 1.0001
    return lambda s: s <= end


@dataclass
class LoopRecord:
    """The rows :func:`run_loop` recorded (``n`` cycles).

    Attributes
    ----------
    t : array, shape (n,)
    s : array, shape (n,)
        The agent's clock (rhythmic: unwrapped; NaN without an agent).
    X : array, shape (n, n_dofs)
        The slave's position.
    v_operator, v_agent : array, shape (n, n_dofs)
        What the operator and the agent contributed (Eq. 3's terms before the merge).
    force : array, shape (n,)
        Contact force (N).
    autonomous : array of bool, shape (n,)
    """

    t: np.ndarray
    s: np.ndarray
    X: np.ndarray
    v_operator: np.ndarray
    v_agent: np.ndarray
    force: np.ndarray
    autonomous: np.ndarray


@dataclass
class SessionResult(LoopRecord):
    """What one run recorded, per control cycle (:class:`LoopRecord`), and its outcome.

    Attributes
    ----------
    names : tuple of str
    mode : str
    events : SlaveEvents
    execution_time : float
    learned_rate : float
    settings : dict
    operator_only : bool
        No agent shared the control (RUN.csv's ``mode`` column: ``human``).
    cyclic : bool
        The clock wraps at 2π (RUN.csv's ``s`` is wrapped).
    """

    names: tuple[str, ...] = ()
    mode: str = ""
    events: Any = None
    execution_time: float = 0.0
    learned_rate: float = 0.0
    settings: dict = field(default_factory=dict)
    operator_only: bool = False
    cyclic: bool = False

    def columns(self) -> tuple[list[str], list[np.ndarray]]:
        """RUN.csv's header and columns: ``t, s, <DOFs>``, the operator's and the agent's
        velocities (``v_op_<DOF>``, ``v_agent_<DOF>``), ``force`` and ``mode``.

        ``s`` is the agent's clock (rhythmic: wrapped into ``[0, 2π)``; empty without an
        agent); ``mode`` is ``shared``, ``autonomous`` or ``human`` per cycle.
        """
        s = self.s
        if np.isfinite(s).any() and self.cyclic:
            s = np.mod(s, TWO_PI)
        if self.operator_only:
            mode = np.full(self.t.size, "human")
        else:
            mode = np.where(self.autonomous, "autonomous", "shared")
        header = ["t", "s", *self.names, *(f"v_op_{n}" for n in self.names),
                  *(f"v_agent_{n}" for n in self.names), "force", "mode"]
        cols = [self.t, s, *self.X.T, *self.v_operator.T, *self.v_agent.T, self.force, mode]
        return header, cols

    def clock_summary(self) -> dict[str, Any]:
        """Start, end and slope of the clock, also relative to the learned pace."""
        if not np.isfinite(self.s).any():
            return {"start": None, "end": None, "slope": None, "relative_slope": None}
        slope = float((self.s[-1] - self.s[0]) / max(self.t[-1] - self.t[0], 1e-9))
        return {
            "start": float(self.s[0]),
            "end": float(self.s[-1]),
            "slope": slope,
            "relative_slope": slope / self.learned_rate if self.learned_rate else None,
            "autonomous_fraction": float(np.mean(self.autonomous)),
        }

    def metrics(self) -> dict[str, Any]:
        """The run's measures: execution time, holes, collisions, missed holes, clock."""
        ev = self.events
        return {
            "mode": self.mode,
            "execution_time": float(self.execution_time),
            "holes_inserted": [int(h) for h in ev.holes_inserted],
            "n_inserted": int(ev.n_inserted),
            "missed_holes": [int(h) for h in ev.missed_holes],
            "collisions": int(ev.collisions),
            "max_contact_force": float(ev.max_contact_force),
            "success": bool(ev.success),
            "clock": self.clock_summary(),
            "settings": self.settings,
        }


def _slave_io(slave: Slave, dt: float) -> tuple[Callable[[np.ndarray], np.ndarray], Callable[[list[float]], None]]:
    """The slave's position reader and stepper: its fast interface
    (:class:`~teleprim.sharing.roles.FastSlave`) when it has one, else the protocol's."""
    read = getattr(slave, "read_position", None)
    if read is None:
        def read(out: np.ndarray) -> np.ndarray:
            out[:] = slave.position
            return out
    advance = getattr(slave, "advance", None)
    if advance is None:
        def advance(velocity: list[float]) -> None:
            slave.step(velocity, dt)
    return read, advance


def _compiled_cycles(plan: Any, operator: Operator | None, slave: Slave, agent: Agent | None, dt: float, merge: tuple,
                     log: tuple) -> Callable[[int, int], tuple[int, bool]] | None:
    """The loop's compiled path, where the three roles offer it: an operator plan with
    ``compiled_block`` (:class:`~teleprim.sim.operators.ReplayPlan`), or an operator with
    ``compiled_block`` and ``end_block`` (:class:`~teleprim.sim.operators.ReactiveOperator`,
    whose state goes to the compiled cycles and back), an agent with
    ``compiled_cycles`` (:meth:`~teleprim.sharing.agents.AgentSynchronized.compiled_cycles`,
    :meth:`~teleprim.sharing.agents.HumanSynchronized.compiled_cycles`) and
    a slave with ``run_cycles`` (:meth:`~teleprim.sim.mujoco.slave.MujocoSlave.run_cycles`); see
    :class:`~teleprim.sharing.roles.CompiledSlave`. None otherwise: the Python loop.

    The returned ``run(i, n_steps) -> (next cycle, the Python loop's next)`` runs cycles from
    ``i`` in one compiled call, with every log row, until a cycle it leaves to the Python loop
    (a contact's bookkeeping, the clock's re-estimation where the kernel does not make it
    itself, the phase filter's updates, a human-synchronized agent's coupled halt, ...), and
    brings the agent's clock back; it runs none where the agent has no
    compiled cycles now (before its first step).
    """
    source = plan if hasattr(plan, "compiled_block") else operator
    block = getattr(source, "compiled_block", None)
    end_block = getattr(source, "end_block", None)
    run_cycles = getattr(slave, "run_cycles", None)
    ready = getattr(slave, "ready_for_cycles", None)
    agent_cycles = getattr(agent, "compiled_cycles", None)
    if block is None or run_cycles is None or (agent is not None and agent_cycles is None):
        return None

    def run(i: int, n_steps: int) -> tuple[int, bool]:
        if ready is not None and not ready(dt):
            return i, True  # (a contact: the operator's state is not handed over for nothing)
        parts = agent_cycles(dt) if agent_cycles is not None else (None, (None, None, None))  # None: no agent
        if parts is None:
            return i, True
        ag, ck = parts
        hi, op = block(i)
        end = min(hi, n_steps)
        try:
            j, why = run_cycles(i, end, dt, op, ag, ck, merge, log)
            while why == _REESTIMATE:  # cycle j is half done: its clock's re-estimation (or step's rest), then the rest
                assert agent is not None and agent_cycles is not None  # only an agent's clock stops there
                agent.end_compiled(ck, log[0][j])  # type: ignore[attr-defined]
                parts = agent_cycles(dt)
                assert parts is not None  # nothing changed the agent's mode since
                ag, ck = parts
                j, why = run_cycles(j, end, dt, op, ag, ck, merge, log, resume=True)
        finally:
            if end_block is not None:
                end_block()
        if agent is not None:
            agent.end_compiled(ck, log[0][min(j, n_steps - 1)])  # type: ignore[attr-defined]
        return j, why != _RANGE_END

    return run


#: run_cycles' answers "the range is done" and "a re-estimation is due" (RANGE_END and
#: REESTIMATE of teleprim.sim.mujoco.cycles).
_RANGE_END, _REESTIMATE = 1, 4


def run_loop(operator: Operator | None, slave: Slave, agent: Agent | None, gamma: np.ndarray, *, dt: float,
             n_steps: int, velocity_limit: float, switch_at: float | None = None,
             finished: Callable[[float], bool] | None = None) -> LoopRecord:
    """Run the control loop for at most ``n_steps`` cycles of ``dt`` s.

    Parameters
    ----------
    operator : Operator or None
        Reset by the caller. None: the agent is autonomous throughout.
    slave : Slave
        At its start position.
    agent : Agent or None
        Reset by the caller.
    gamma : array, shape (n_dofs,)
        Eq. 3's dominance of the operator per axis, each in [0, 1].
    dt : float
    n_steps : int
    velocity_limit : float
        Bound on the operator's command (the agent bounds its own).
    switch_at : float, optional
        Session time (s) at which the agent becomes autonomous.
    finished : callable(s) -> bool, optional
        True once an autonomous agent's clock ``s`` has completed the movement.
    """
    D = int(np.shape(gamma)[0])
    S = np.full(n_steps, np.nan)
    X = np.empty((n_steps, D))
    VO = np.zeros((n_steps, D))
    VA = np.zeros((n_steps, D))
    FF = np.empty(n_steps)
    AU = np.zeros(n_steps, dtype=bool)
    n = 0
    gamma = validate_gamma(gamma, D)
    gamma_rest, one = 1.0 - gamma, np.ones(D)
    # The loop runs 1000 times per simulated second, and on 3 values a numpy call costs more
    # than the arithmetic: the operator's command, its clamp, Eq. 3 and the slave's command
    # are plain floats; a cycle's position is read straight into its row of X; an operator
    # that is a function of time commands from a plan (ReplayPlan); the slave is stepped
    # without re-checking what this loop built. The same operations as merge() and the
    # operator's command, in the same order: the same run to the bit (tests/test_simulation.py;
    # a slave's generic path against its fast one: tests/test_session.py). Where the operator's
    # plan, the agent and the slave offer it (_compiled_cycles: a replay, Table 1's window
    # clock, the default phase filter's or the human-synchronized agent's own, MuJoCo), whole
    # cycles run compiled, the same run to the bit again
    # (tests/test_compiled_session.py); this loop is their reference and runs what they leave.
    make_plan = getattr(operator, "plan", None)
    plan = make_plan(dt) if make_plan is not None else None
    read_position, advance = _slave_io(slave, dt)
    g_op, g_ag, g_auto = gamma.tolist(), gamma_rest.tolist(), one.tolist()
    lo, hi = -velocity_limit, velocity_limit
    nothing = np.zeros(D).tolist()
    v_ag = nothing
    # (arrays, not lists: numba unboxes and reflects a list on every call)
    fast = _compiled_cycles(plan, operator, slave, agent, dt, (gamma.copy(), gamma_rest.copy(), lo, hi,
                                                     np.inf if switch_at is None else switch_at), (X, S, VO, VA, FF))
    i = 0
    while i < n_steps:
        if fast is not None and not (agent is not None and agent.autonomous):
            # Compiled cycles (the same operations, see _compiled_cycles) up to the next one
            # they leave to this loop; then, unless it was a block's end, that cycle here.
            j, python_next = fast(i, n_steps)
            if j > i:
                n = i = j
                if operator is not None and operator.done((j - 1) * dt):
                    break
                if not python_next or i >= n_steps:
                    continue
        t = i * dt
        pos = read_position(X[i])
        p = pos.tolist()
        force = slave.contact_force
        if switch_at is not None and agent is not None and t >= switch_at and not agent.autonomous:
            agent.set_autonomous(True)
        autonomous = agent is not None and agent.autonomous
        if operator is not None and not autonomous:
            cmd = (plan.command(i, p) if plan is not None
                   else np.asarray(operator.command(t, pos, force), float).tolist())
            v_op = [g * min(max(v, lo), hi) for g, v in zip(g_op, cmd, strict=True)]  # what it contributes
            VO[i] = v_op
        else:
            v_op = nothing  # VO's row stays 0
        if agent is not None:
            va = agent.step(pos, dt)
            VA[i] = va
            v_ag = va.tolist()
            S[i] = agent.s
            AU[i] = agent.autonomous
        # Eq. 3 (merge), gamma checked once above; autonomous: gamma = 0.
        g_rest = g_auto if autonomous else g_ag
        advance([o + r * a for o, r, a in zip(v_op, g_rest, v_ag, strict=True)])
        FF[i] = force
        n = i + 1
        i += 1
        # When is the run over?
        if autonomous and agent is not None:  # agent.step never changes the mode
            done = finished is not None and finished(agent.s)
        elif operator is not None:
            done = operator.done(t)
        else:
            done = False
        if done:
            break
    T = np.arange(n) * dt  # i * dt, as in the loop
    return LoopRecord(t=T, s=S[:n], X=X[:n], v_operator=VO[:n], v_agent=VA[:n], force=FF[:n], autonomous=AU[:n])


__all__ = ["MODES", "TRACKING_THRESHOLD", "VELOCITY_LIMIT", "LoopRecord", "Mode", "SessionResult",
           "check_operator_axes", "cyclic", "get_mode", "movement_end", "run_loop"]
