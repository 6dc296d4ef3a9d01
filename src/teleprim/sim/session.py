"""One shared-teleoperation run: operator, agent and slave (MuJoCo by default) at 1 kHz.

:func:`run_session` checks its arguments, builds the slave (:data:`~teleprim.sim.registry.SLAVES`)
and the mode's agent (:data:`~teleprim.sharing.loop.MODES`), runs
:func:`~teleprim.sharing.loop.run_loop` and records the run's settings: the operator, the
agent and its clock each report their own.

A run ends when the operator is done (a replay's end, a reactive operator's finished
cycle), or, once the agent is autonomous, when its clock has completed the movement; and
in any case after ``max_time``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from teleprim import schema as sch
from teleprim.errors import TeleprimError
from teleprim.sharing.agents import session_bores
from teleprim.sharing.loop import (
    MODES,
    TRACKING_THRESHOLD,
    VELOCITY_LIMIT,
    Mode,
    SessionResult,
    check_operator_axes,
    cyclic,
    get_mode,
    movement_end,
    run_loop,
)
from teleprim.sharing.roles import Agent, Operator, SessionContext
from teleprim.sim.registry import SlaveFactory, slave_factory
from teleprim.task.rig import Rig

#: Most control steps of one session, checked before it starts (the run's arrays hold
#: ``max_time / dt`` rows).
MAX_SESSION_STEPS = 5_000_000
#: Shortest control period (s); the slave refuses periods above 10 ms.
MIN_DT = 1e-5
#: The slave's own speed limit, relative to the commands' bound.
SLAVE_SPEED_MARGIN = 1.2


@dataclass(frozen=True)
class _Arguments:
    """run_session's arguments, checked."""

    mode: Mode
    names: tuple[str, ...]
    operator_axes: tuple[str, ...]
    autonomous_after: float | None
    dt: float
    seed: int
    velocity_limit: float
    tracking_threshold: float | None
    max_time: float | None


def _check_operator(operator: object) -> None:
    """An operator implements the protocol's three methods (no type check: any class may)."""
    missing = [m for m in ("reset", "command", "done") if not callable(getattr(operator, m, None))]
    if missing:
        raise TeleprimError(f"operator must implement reset, command and done (teleprim.sharing.roles.Operator), "
                            f"{type(operator).__name__} lacks {', '.join(missing)}")


def _check_arguments(model, mode: str | Mode, rig: Rig, operator: Operator | None, operator_axes: object,
                     autonomous_after: float | None, dt: float, max_time: float | None, seed: int,
                     velocity_limit: float, tracking_threshold: float | None,
                     agent_options: dict | None) -> _Arguments:
    mode = get_mode(mode)
    names = tuple(model.names)
    if not isinstance(rig, Rig):
        raise TeleprimError(f"rig must be a Rig, got {type(rig).__name__}")
    if operator is not None:
        _check_operator(operator)
    if mode.needs_operator and operator is None:
        raise TeleprimError(f"mode {mode.name} needs an operator")
    axes = check_operator_axes(operator_axes, names)
    if mode.needs_operator_axes and not axes:
        raise TeleprimError(f"operator_axes must name at least one of the model's DOFs {list(names)}")
    if autonomous_after is not None:
        autonomous_after = float(sch.argument("autonomous_after", autonomous_after, sch.Number(0, 1)))
    dt = float(sch.argument("dt", dt, sch.Number(MIN_DT, 0.01)))
    seed = int(sch.argument("seed", seed, sch.SEED))
    velocity_limit = float(sch.argument("velocity_limit", velocity_limit, sch.Number(0, 1e6, lo_open=True)))
    if tracking_threshold is not None:
        tracking_threshold = float(sch.argument("tracking_threshold", tracking_threshold, sch.Number(0, lo_open=True)))
    if max_time is not None:
        max_time = float(sch.argument("max_time", max_time, sch.Number(0, lo_open=True)))
    if agent_options is not None and not isinstance(agent_options, dict):
        raise TeleprimError(f"agent_options must be a dict, got {type(agent_options).__name__}")
    return _Arguments(mode=mode, names=names, operator_axes=axes, autonomous_after=autonomous_after, dt=dt,
                      seed=seed, velocity_limit=velocity_limit, tracking_threshold=tracking_threshold,
                      max_time=max_time)


def _operator_span(model, operator: Operator | None) -> tuple[float | None, float]:
    """The operator's own duration (None: it has none) and the run's span: that duration,
    else the learned cycle."""
    duration = getattr(operator, "duration", None)
    return duration, (float(duration) if duration is not None else float(model.phase.duration))


def _time_limit(model, operator: Operator | None, args: _Arguments) -> tuple[float, float]:
    """The run's span and ``max_time``, the latter refused beyond :data:`MAX_SESSION_STEPS`."""
    duration, span = _operator_span(model, operator)
    learned_T = float(model.phase.duration)
    max_time = args.max_time if args.max_time is not None else 3.0 * max(span, learned_T) + 5.0
    dt = args.dt
    if not max_time / dt <= MAX_SESSION_STEPS:
        # Checked before anything is allocated: the run's arrays hold max_time / dt rows.
        describe = getattr(operator, "describe_duration", None)
        why = f"; {describe()} lasts {span:.3g} s" if duration is not None and describe is not None else ""
        raise TeleprimError(f"the session could last {max_time:.3g} s, {max_time / dt:.3g} control steps at "
                            f"dt {dt:g} s, more than the {MAX_SESSION_STEPS} allowed{why}")
    return span, max_time


def _start_position(model, operator: Operator | None, start: np.ndarray | None) -> np.ndarray:
    """The slave's start: ``start``, else the operator's, else the model's."""
    if start is not None:
        from teleprim.learning.model import argument_range

        return sch.vector("start", start, len(model.names), *argument_range(model))
    x0 = getattr(operator, "start", None)
    return x0 if x0 is not None else np.array(model.start, float)


def _agent_options(args: _Arguments, agent_options: dict | None, rig: Rig) -> dict[str, Any]:
    opts = dict(agent_options or {})
    opts.setdefault("velocity_limit", args.velocity_limit)
    opts.setdefault("tracking_threshold", args.tracking_threshold)
    return args.mode.agent_options(opts, bores=session_bores(rig, args.names))


def _settings(model, args: _Arguments, operator: Operator | None, agent: Agent | None) -> dict[str, Any]:
    """What the run records of its settings (M.json's ``settings``), each role its own."""
    op = operator.settings() if operator is not None and hasattr(operator, "settings") else {}
    settings = {
        "kind": model.kind, "dt": args.dt, "seed": int(args.seed),
        "operator_axes": list(args.mode.operator_axes(args.names, args.operator_axes)),
        "operator": op.get("operator", type(operator).__name__ if operator is not None else None),
        "speed": op.get("speed"),
        "autonomous_after": args.autonomous_after, "velocity_limit": args.velocity_limit,
        "tracking_threshold": args.tracking_threshold,
    }
    if agent is not None:
        settings.update(agent.settings())
    return settings


def run_session(model, mode: str | Mode, rig: Rig, operator: Operator | None = None,
                operator_axes: tuple[str, ...] = ("y",), autonomous_after: float | None = None,
                dt: float = 1e-3, max_time: float | None = None, seed: int = 0,
                velocity_limit: float = VELOCITY_LIMIT, tracking_threshold: float | None = TRACKING_THRESHOLD,
                agent_options: dict | None = None, start: np.ndarray | None = None, *,
                slave: str | SlaveFactory = "mujoco", agent: Agent | None = None) -> SessionResult:
    """Run one session.

    Parameters
    ----------
    model : Primitive
    mode : str or Mode
        A name of :data:`~teleprim.sharing.loop.MODES` (``agent-sync``, ``human-sync``,
        ``autonomous``, ``human-only``) or a :class:`~teleprim.sharing.loop.Mode`.
    rig : Rig
    operator : Operator, optional
        Any :class:`~teleprim.sharing.roles.Operator` (:class:`~teleprim.sim.operators.ReplayOperator`,
        :class:`~teleprim.sim.operators.ReactiveOperator`, ...); needed by every mode but
        ``autonomous``.
    operator_axes : tuple of str
        The operator's DOFs in the shared modes (``human-only``: all of them).
    autonomous_after : float, optional
        Switch the agent to full autonomy after this fraction of the operator's duration (or,
        for an operator without one, of the learned cycle).
    dt : float
        Control and physics period (s).
    max_time : float, optional
        Default: three times the longer of the operator's duration and the learned cycle,
        plus 5 s.
    seed : int
        Seeds the session's random stream (the reactive operator's perception noise).
    velocity_limit : float
        Bound on the agent's and the operator's commanded speeds.
    tracking_threshold : float or None
        Halt the agent's clock while it leads the slave by more than this.
    agent_options : dict, optional
        Extra keyword arguments of the mode's agent (e.g. ``window``, ``step``, ``sigma_s``,
        ``estimator``, ``clock``).
    start : array, shape (n_dofs,), optional
        Initial position; default the operator's start, else the model's.
    slave : str or callable, keyword-only
        A name of :data:`~teleprim.sim.registry.SLAVES` (default ``"mujoco"``) or a factory
        ``(rig, names, start, dt, velocity_limit) -> Slave``.
    agent : Agent, optional, keyword-only
        Replaces the mode's agent (which ``agent_options`` configure): any
        :class:`~teleprim.sharing.roles.Agent`, built for this model and operator axes.

    Returns
    -------
    SessionResult
    """
    args = _check_arguments(model, mode, rig, operator, operator_axes, autonomous_after, dt, max_time, seed,
                            velocity_limit, tracking_threshold, agent_options)
    make_slave = slave_factory(slave)
    rng = np.random.default_rng(args.seed)
    span, max_time = _time_limit(model, operator, args)
    x0 = _start_position(model, operator, start)
    the_slave = make_slave(rig, args.names, x0, args.dt, SLAVE_SPEED_MARGIN * args.velocity_limit)
    mode = args.mode
    gamma = mode.gamma(args.names, args.operator_axes)
    if agent is None:
        agent = mode.agent(model, args.operator_axes, _agent_options(args, agent_options, rig))
    if operator is not None:
        context = SessionContext(dt=args.dt, rng=rng, names=args.names,
                                 operator_axes=mode.operator_axes(args.names, args.operator_axes),
                                 operator_only=mode.operator_only)
        operator.reset(x0, context)
    if agent is not None:
        agent.reset(x0)
    s0 = agent.s if agent is not None else np.nan
    switch_at = None if args.autonomous_after is None or agent is None else args.autonomous_after * span
    record = run_loop(operator, the_slave, agent, gamma, dt=args.dt, n_steps=int(np.ceil(max_time / args.dt)),
                      velocity_limit=args.velocity_limit, switch_at=switch_at,
                      finished=movement_end(model, s0) if agent is not None else None)
    n = record.t.size
    return SessionResult(
        **{f.name: getattr(record, f.name) for f in fields(record)}, names=args.names, mode=mode.name,
        events=the_slave.events, execution_time=float(record.t[n - 1] + args.dt) if n else 0.0,
        learned_rate=abs(float(model.phase.rate(model.phase.start))),
        settings=_settings(model, args, operator, agent), operator_only=mode.operator_only,
        cyclic=cyclic(model))


__all__ = ["MAX_SESSION_STEPS", "MODES", "TRACKING_THRESHOLD", "VELOCITY_LIMIT", "SessionResult",
           "check_operator_axes", "run_session"]
