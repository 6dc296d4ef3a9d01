"""The shared-control law one cycle at a time, for loops that are fed from outside.

:func:`~teleprim.sharing.loop.run_loop` runs a whole session from an operator and a slave
it calls. A live loop (the browser console's 1 kHz thread, ``teleprim serve --ros2``) gets
the slave's position and the operator's command from the outside every cycle, and the person
may change the mode, the authority per axis or autonomy between two cycles.
:class:`SharedController` is that loop's body: the same arithmetic as ``run_loop`` (the
operator's command clipped and weighted by ``gamma``, the agent's step, Eq. 3's merge), so a
controller driven cycle by cycle reproduces ``run_loop``'s record to the bit
(``tests/test_controller.py``).

A change of mode or of the operator's axes builds the new mode's agent at the next cycle
and starts its clock there, from the slave's position (start-phase inference, as a session's
start does): the agent joins the movement where the slave is. A change of ``gamma`` alone
changes only the merge.

Starting an agent takes tens to hundreds of milliseconds (the start-phase inference): too
long for one cycle of a real-time loop. A controller built with ``deferred=True`` never
starts one inside :meth:`~SharedController.step`: while a (re)start is pending the agent's
axes are commanded zero and the operator's stay live (``gamma`` times the operator's
command), the loop asks for an :class:`AgentStart` (:meth:`~SharedController.start_request`,
plain data), builds it elsewhere (:meth:`AgentStart.build`, in another thread or process;
:func:`dump_agent` / :func:`load_agent` carry the started agent across a pipe without its
model), and hands it in between two cycles (:meth:`~SharedController.install`): the switch is
atomic, and the agent's DMP state starts at rest where the slave is then, its clock as
inferred at the request (as :meth:`~SharedController.resume` after a pause).
"""

from __future__ import annotations

import io
import math
import pickle
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from teleprim import schema as sch
from teleprim.errors import ArgumentError, TeleprimError
from teleprim.sharing.agents import session_bores, validate_gamma
from teleprim.sharing.clocks import clock_options
from teleprim.sharing.loop import (
    TRACKING_THRESHOLD,
    VELOCITY_LIMIT,
    Mode,
    check_operator_axes,
    get_mode,
    movement_end,
)
from teleprim.sharing.roles import Agent
from teleprim.task.rig import Rig


class ControlStep(NamedTuple):
    """What one cycle commands.

    Attributes
    ----------
    velocity : array, shape (n_dofs,)
        The merged command to send to the slave (Eq. 3): finite, each within the velocity
        limit.
    v_operator : array, shape (n_dofs,)
        The operator's contribution, ``gamma * clip(v_operator)``.
    v_agent : array, shape (n_dofs,)
        The agent's command (zeros without an agent, or while held).
    s : float
        The agent's clock (NaN without an agent; rhythmic: unwrapped).
    autonomous : bool
    """

    velocity: np.ndarray
    v_operator: np.ndarray
    v_agent: np.ndarray
    s: float
    autonomous: bool


def _finite_vector(name: str, value: object, n: int) -> np.ndarray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (n,):
        raise ArgumentError(f"{name} must have {n} entries, got {v.size}", parameter=name)
    if not math.isfinite(float(v.sum())):
        raise ArgumentError(f"{name} must be finite, got {v.tolist()}", parameter=name)
    return v


@dataclass(frozen=True)
class AgentStart:
    """Everything a (re)start of the agent needs but the model, as plain data (picklable).

    Attributes
    ----------
    generation : int
        The controller's configuration this start is for; :meth:`SharedController.install`
        refuses a start of an older one.
    mode : Mode
    operator_axes : tuple of str
    agent_options : dict
    autonomous : bool
        Full autonomy was asked for when the start was requested.
    position : tuple of float
        The slave's position the clock is inferred from, length n_dofs.
    dt : float or None
        The loop's period: the agent is prepared for it (``Agent.prepare``), so that its
        first step costs what the next do. None: not prepared (the first step does it).
    clock : str or None
        The clock setting (:data:`~teleprim.sharing.clocks.CLOCKS`) of a mode whose agent
        follows the operator; None: the agent's default.
    clock_settings : dict or None
        That clock's own options over the setting's (:meth:`Mode.agent_options`).
    bores : Rig or None
        The rig whose bores the agent does not drag a held peg out of (:meth:`Mode.agent_options`).
    """

    generation: int
    mode: Mode
    operator_axes: tuple[str, ...]
    agent_options: dict[str, Any]
    autonomous: bool
    position: tuple[float, ...]
    dt: float | None = None
    clock: str | None = None
    clock_settings: dict[str, Any] | None = None
    bores: Rig | None = None

    def build(self, model) -> Agent | None:
        """The mode's agent for ``model``, its clock started at :attr:`position` (the
        start-phase inference: the slow part); None for a mode without an agent."""
        options = self.mode.agent_options(self.agent_options, self.clock, self.clock_settings, self.bores)
        agent = self.mode.agent(model, self.operator_axes, options)
        if agent is not None:
            if self.autonomous and not agent.autonomous:
                agent.set_autonomous(True)
            agent.reset(np.array(self.position, dtype=float))
            if self.dt is not None:
                agent.prepare(self.dt)
        return agent


class _ModelRef(pickle.Pickler):
    # The model is the largest part of a started agent and both sides hold it already: it is
    # pickled as a reference (pickle's persistent IDs) and put back as the receiver's own.
    def __init__(self, file: io.BytesIO, model: object) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self._model = model

    def persistent_id(self, obj: object) -> str | None:
        return "model" if obj is self._model else None


class _ModelUnref(pickle.Unpickler):
    def __init__(self, file: io.BytesIO, model: object) -> None:
        super().__init__(file)
        self._model = model

    def persistent_load(self, pid: object) -> object:
        if pid != "model":
            raise pickle.UnpicklingError(f"unknown reference {pid!r}")
        return self._model


def dump_agent(agent: Agent | None, model) -> bytes:
    """``agent`` as bytes, ``model`` (the one it was built for) left out as a reference."""
    buf = io.BytesIO()
    _ModelRef(buf, model).dump(agent)
    return buf.getvalue()


def load_agent(data: bytes, model) -> Agent | None:
    """The agent of :func:`dump_agent`, on ``model`` (the receiver's copy of the same model)."""
    return _ModelUnref(io.BytesIO(data), model).load()


class SharedController:
    """Eq. 3 between an operator and the learned agent, one cycle per :meth:`step`.

    Parameters
    ----------
    model : Primitive
    mode : str or Mode
        A name of :data:`~teleprim.sharing.loop.MODES` or a :class:`~teleprim.sharing.loop.Mode`.
    operator_axes : sequence of str
        The operator's DOFs in the shared modes (``human-only``: all; ``autonomous``: none).
    gamma : array, shape (n_dofs,), or mapping of str to float, optional
        The operator's dominance per axis, each in [0, 1]; default the mode's (1 on the
        operator's axes, 0 elsewhere). A mapping names some axes; the rest keep the mode's.
    velocity_limit : float
        Bound on the operator's command and on the agent's (units/s).
    tracking_threshold : float or None
        Halt the agent's clock while it leads the slave by more than this.
    agent_options : dict, optional
        Extra keyword arguments of the mode's agent (``window``, ``estimator``, ...).
    clock : str, optional
        The agent-synchronized mode's clock setting, a name in
        :data:`~teleprim.sharing.clocks.CLOCKS` (``"window"``: Table 1's); it applies in that
        mode only, whichever mode the controller is switched to. Default: the agent's own.
    clock_settings : dict, optional
        The clock estimator's own options over the named setting's, in that mode only (a
        real-time loop: :data:`~teleprim.sharing.clocks.REAL_TIME`).
    deferred : bool
        Never start an agent inside :meth:`step` (a real-time loop): while a start is
        pending the agent's axes get zero, and the loop hands the started agent in with
        :meth:`install` (see the module's docstring). Default False: :meth:`step` starts it,
        as a simulated session does.
    bores : Rig, optional
        The task's rig: a mode whose agent follows the operator does not drag a peg the
        operator holds in a bore out sideways, as in a simulated session
        (:func:`~teleprim.sharing.agents.session_bores`; ignored where the model lacks the
        rig's axes). Default None: no such hold (a robot without a rig file).
    """

    def __init__(self, model, mode: str | Mode = "agent-sync", operator_axes: Sequence[str] = ("y",), *,
                 gamma: np.ndarray | Mapping[str, float] | None = None, velocity_limit: float = VELOCITY_LIMIT,
                 tracking_threshold: float | None = TRACKING_THRESHOLD, agent_options: dict | None = None,
                 clock: str | None = None, clock_settings: dict | None = None, deferred: bool = False,
                 bores: Rig | None = None) -> None:
        self.model = model
        self.names: tuple[str, ...] = tuple(model.names)
        self.bores = None if bores is None else session_bores(bores, self.names)
        self.velocity_limit = float(sch.argument("velocity_limit", velocity_limit,
                                                 sch.Number(0, 1e6, lo_open=True)))
        if agent_options is not None and not isinstance(agent_options, dict):
            raise ArgumentError(f"agent_options must be a dict, got {type(agent_options).__name__}",
                                parameter="agent_options")
        self._agent_options = dict(agent_options or {})
        self._agent_options.setdefault("velocity_limit", self.velocity_limit)
        self._agent_options.setdefault("tracking_threshold", tracking_threshold)
        if clock is not None:
            clock_options(clock)  # a wrong name fails here, not at an agent's start in a loop
        self.clock = clock
        self.clock_settings = dict(clock_settings or {})
        self.mode: Mode = get_mode(mode)
        self._axes: tuple[str, ...] = ()
        self.operator_axes: tuple[str, ...] = ()
        self.gamma = np.zeros(len(self.names))
        self._set_authority(self.mode, operator_axes, gamma)
        self.agent: Agent | None = None
        self._rebuild = True
        self._wants_autonomy = False
        self._finished: Callable[[float], bool] | None = None
        self._zero = np.zeros(len(self.names))
        self.deferred = bool(deferred)
        self._generation = 0  # counts the (re)starts asked for; AgentStart.generation

    # --- configuration ------------------------------------------------------------------
    def _set_authority(self, mode: Mode, operator_axes: Sequence[str],
                       gamma: np.ndarray | Mapping[str, float] | None) -> None:
        axes = check_operator_axes(tuple(operator_axes) if isinstance(operator_axes, list) else operator_axes,
                                   self.names)
        if mode.needs_operator_axes and not axes:
            raise ArgumentError(f"mode {mode.name} needs at least one operator axis among {list(self.names)}",
                                parameter="operator_axes")
        g = mode.gamma(self.names, axes)
        if isinstance(gamma, Mapping):
            unknown = [a for a in gamma if a not in self.names]
            if unknown:
                raise ArgumentError(f"gamma names axes {unknown} the model lacks ({list(self.names)})",
                                    parameter="gamma")
            for axis, value in gamma.items():
                g[self.names.index(axis)] = value
            g = validate_gamma(g, len(self.names))
        elif gamma is not None:
            g = validate_gamma(np.asarray(gamma, dtype=float), len(self.names))
        self.mode, self._axes = mode, axes
        self.operator_axes = mode.operator_axes(self.names, axes)
        self.gamma = g

    def configure(self, *, mode: str | Mode | None = None, operator_axes: Sequence[str] | None = None,
                  gamma: np.ndarray | Mapping[str, float] | None = None) -> None:
        """Change who drives what, from the next :meth:`step`.

        A new mode or new operator axes build the mode's agent at the next step, its clock
        started from that step's position; ``gamma`` alone changes only the merge. Every value
        is checked here (:class:`~teleprim.errors.TeleprimError`), and nothing changes if one
        is refused.
        """
        new_mode = self.mode if mode is None else get_mode(mode)
        new_axes = self._axes if operator_axes is None else operator_axes
        rebuild = new_mode is not self.mode or tuple(new_axes) != self._axes
        keep_gamma = gamma is None and not rebuild
        self._set_authority(new_mode, new_axes, self.gamma if keep_gamma else gamma)
        if rebuild:
            self._restart()

    def _restart(self) -> None:
        self._rebuild = True
        self._generation += 1

    def set_autonomous(self, autonomous: bool) -> None:
        """Full autonomy on or off from the next step (the agent drives every axis)."""
        if self.mode.operator_only:
            raise TeleprimError(f"mode {self.mode.name} has no agent to hand over to")
        self._wants_autonomy = bool(autonomous)
        if self.agent is not None:
            self.agent.set_autonomous(self._wants_autonomy)

    @property
    def autonomous(self) -> bool:
        return self.agent is not None and bool(self.agent.autonomous)

    @property
    def s(self) -> float:
        """The agent's clock (NaN without an agent)."""
        return float(self.agent.s) if self.agent is not None else math.nan

    # --- the cycle --------------------------------------------------------------------------
    def reset(self, position: Sequence[float]) -> None:
        """Build the mode's agent and start its clock at ``position``, array shape (n_dofs,)."""
        self._start_agent(_finite_vector("position", position, len(self.names)))

    def _start_agent(self, position: np.ndarray) -> None:
        start = self._start(position)
        self._use(start.build(self.model))

    def _start(self, position: np.ndarray) -> AgentStart:
        return AgentStart(self._generation, self.mode, self._axes, dict(self._agent_options),
                          self._wants_autonomy, tuple(float(v) for v in position), clock=self.clock,
                          clock_settings=dict(self.clock_settings), bores=self.bores)

    def _use(self, agent: Agent | None) -> None:
        if agent is not None:
            if self._wants_autonomy and not agent.autonomous:
                agent.set_autonomous(True)
            self._wants_autonomy = bool(agent.autonomous)
            self._finished = movement_end(self.model, agent.s)
        else:
            self._wants_autonomy = False
            self._finished = None
        self.agent = agent
        self._rebuild = False

    # --- a start built outside the loop (deferred) ------------------------------------------
    @property
    def pending(self) -> bool:
        """A (re)start of the agent is due (a deferred controller waits for :meth:`install`)."""
        return self._rebuild

    @property
    def generation(self) -> int:
        """Counts the (re)starts asked for; a pending start's :attr:`AgentStart.generation`."""
        return self._generation

    def restart(self) -> None:
        """Start the agent anew (a deferred controller: wait for :meth:`install`; otherwise at
        the next :meth:`step`), as :meth:`reset` does without starting it here."""
        self._restart()
        if self.deferred:
            self.agent, self._finished = None, None

    def start_request(self, position: Sequence[float], dt: float | None = None) -> AgentStart:
        """What the pending start needs, its clock to be inferred at ``position``, array shape
        (n_dofs,), the agent prepared for steps of ``dt`` s; build it with
        :meth:`AgentStart.build` and hand it to :meth:`install`."""
        start = self._start(_finite_vector("position", position, len(self.names)))
        return start if dt is None else replace(start, dt=float(dt))

    def install(self, start: AgentStart, agent: Agent | None, position: Sequence[float]) -> bool:
        """Switch to ``agent`` (``start`` built) between two cycles, the slave now at
        ``position``, array shape (n_dofs,): its DMP state at rest there, its clock as
        started. False, and nothing changes, if ``start`` is not the pending one (the
        configuration changed since it was requested)."""
        pos = _finite_vector("position", position, len(self.names))
        if not self._rebuild or start.generation != self._generation:
            return False
        self._use(agent)
        if agent is not None:
            agent.resume(pos)
        return True

    def step(self, position: Sequence[float], v_operator: Sequence[float], dt: float) -> ControlStep:
        """One control cycle.

        Parameters
        ----------
        position : array, shape (n_dofs,)
            The slave's position now.
        v_operator : array, shape (n_dofs,)
            The operator's velocity command (units/s); ignored while the agent is autonomous.
        dt : float
            Seconds since the last cycle.

        Returns
        -------
        ControlStep
        """
        n = len(self.names)
        pos = _finite_vector("position", position, n)
        cmd = _finite_vector("v_operator", v_operator, n)
        if not (dt > 0 and math.isfinite(dt)):
            raise ArgumentError(f"dt must be a positive number of seconds, got {dt}", parameter="dt")
        if self._rebuild:
            if not self.deferred or self.mode.operator_only:  # nothing slow to start
                self._start_agent(pos)
            else:  # the agent's axes wait at zero for install(); the operator's stay live
                self.agent, self._finished = None, None
        agent = self.agent
        # run_loop's cycle, in its order and with its operations (the same bits).
        autonomous = agent is not None and agent.autonomous
        if not autonomous:
            lim = self.velocity_limit
            v_op = self.gamma * np.minimum(np.maximum(cmd, -lim), lim)
        else:
            v_op = self._zero.copy()
        if agent is not None:
            v_ag = np.array(agent.step(pos, dt), dtype=float)
            s = float(agent.s)
            rest = np.ones(n) if autonomous else 1.0 - self.gamma
        else:
            v_ag, s, rest = self._zero.copy(), math.nan, 1.0 - self.gamma
        return ControlStep(v_op + rest * v_ag, v_op, v_ag, s, bool(autonomous))

    def hold(self, position: Sequence[float] | None = None) -> ControlStep:
        """The operator is absent (stale or lost): zero command on every axis; the agent is
        not stepped, so its clock and its DMP state hold until the next :meth:`step` (after
        :meth:`resume` if the slave stopped meanwhile)."""
        zero = self._zero
        return ControlStep(zero.copy(), zero.copy(), zero.copy(), self.s, self.autonomous)

    def resume(self, position: Sequence[float]) -> None:
        """Go on after :meth:`hold`: the slave stopped at ``position``, array shape (n_dofs,);
        the agent's DMP state starts again at rest there and its clock keeps its value, so the
        first command after the pause grows from zero instead of jumping to the velocity the
        agent had when the pause began."""
        pos = _finite_vector("position", position, len(self.names))
        if self.agent is not None and not self._rebuild:
            self.agent.resume(pos)

    def finished(self) -> bool:
        """The agent is autonomous and its clock has completed the movement begun at the
        last (re)start of the agent (one cycle, or the discrete phase's end), as a session's
        autonomous run ends."""
        return self.autonomous and self._finished is not None and bool(self._finished(self.s))

    def settings(self) -> dict[str, Any]:
        """The mode, the authority and the agent's settings, as a run records them."""
        settings: dict[str, Any] = {"mode": self.mode.name, "operator_axes": list(self.operator_axes),
                                    "gamma": self.gamma.tolist(), "velocity_limit": self.velocity_limit,
                                    "tracking_threshold": self._agent_options.get("tracking_threshold")}
        if self.agent is not None:
            settings.update(self.agent.settings())
        return settings


__all__ = ["AgentStart", "ControlStep", "SharedController", "dump_agent", "load_agent"]
