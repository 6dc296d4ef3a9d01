"""One shared-teleoperation run in simulation: operator, agent and MuJoCo slave at 1 kHz.

Each control cycle the operator and the agent see the slave's peg-tip position; their
velocity commands are merged per axis (Eq. 3, ``gamma`` = 1 on the operator's axes) and sent
to the velocity-servoed slave; the slave's contact force is what the operator feels.

Modes:

``agent-sync``
    :class:`~teleprim.sharing.agents.AgentSynchronized` on the non-operator axes.
``human-sync``
    :class:`~teleprim.sharing.agents.HumanSynchronized`: the agent keeps its learned pace.
``autonomous``
    The agent drives every axis at the learned pace; no operator.
``human-only``
    The operator drives every axis; no agent.

A run ends when the operator's replay ends (replay operators), when the reactive operator
has finished its cycle, or, once the agent is autonomous, when its clock has completed the
movement; and in any case after ``max_time``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from teleprim import schema as sch
from teleprim.errors import TeleprimError
from teleprim.sharing.agents import (
    AgentSynchronized,
    HumanSynchronized,
    validate_gamma,
)
from teleprim.sim.operators import ReactiveOperator, ReplayOperator
from teleprim.sim.mujoco.slave import MujocoSlave
from teleprim.task.rig import Rig

MODES = ("agent-sync", "human-sync", "autonomous", "human-only")
#: Default bound on commanded speeds (model units/s); the slave's own limit is a bit higher.
VELOCITY_LIMIT = 250.0
#: Default tracking error (model units) above which the agent's clock halts.
TRACKING_THRESHOLD = 2.0


@dataclass
class SessionResult:
    """What one run recorded, per control cycle, and its outcome.

    Attributes
    ----------
    names : tuple of str
    t : array, shape (n,)
    s : array, shape (n,)
        The agent's clock (rhythmic: unwrapped; NaN without an agent).
    X : array, shape (n, n_dofs)
        Peg-tip position.
    v_operator, v_agent : array, shape (n, n_dofs)
    force : array, shape (n,)
        Peg-plate contact force (N).
    autonomous : array of bool, shape (n,)
    mode : str
    events : SlaveEvents
    execution_time : float
    settings : dict
    """

    names: tuple[str, ...]
    t: np.ndarray
    s: np.ndarray
    X: np.ndarray
    v_operator: np.ndarray
    v_agent: np.ndarray
    force: np.ndarray
    autonomous: np.ndarray
    mode: str
    events: Any
    execution_time: float
    learned_rate: float
    settings: dict = field(default_factory=dict)

    def columns(self) -> tuple[list[str], list[np.ndarray]]:
        """RUN.csv's header and columns: ``t, s, <DOFs>``, the operator's and the agent's
        velocities (``v_op_<DOF>``, ``v_agent_<DOF>``), ``force`` and ``mode``.

        ``s`` is the agent's clock (rhythmic: wrapped into ``[0, 2π)``; empty without an
        agent); ``mode`` is ``shared``, ``autonomous`` or ``human`` per cycle.
        """
        s = self.s
        if np.isfinite(s).any() and self.settings.get("kind") == "rhythmic":
            s = np.mod(s, 2 * np.pi)
        if self.mode == "human-only":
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


#: Most control steps of one session, checked before it starts. A step cost about 37 us on an
#: idle 2-core machine before the loop was made fast (12 % less since, measured under a load of
#: ~15, where it is ~120 us) and its recorded row is about 100 bytes for 3 DOFs: 5 million steps
#: (83 min at 1 kHz) take ~3 min and ~0.5 GB.
MAX_SESSION_STEPS = 5_000_000
#: Shortest control period (s); the slave refuses periods above 10 ms.
MIN_DT = 1e-5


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


def run_session(model, mode: str, rig: Rig, operator: ReplayOperator | ReactiveOperator | None = None,
                operator_axes: tuple[str, ...] = ("y",), autonomous_after: float | None = None,
                dt: float = 1e-3, max_time: float | None = None, seed: int = 0,
                velocity_limit: float = VELOCITY_LIMIT, tracking_threshold: float | None = TRACKING_THRESHOLD,
                agent_options: dict | None = None, start: np.ndarray | None = None) -> SessionResult:
    """Simulate one run.

    Parameters
    ----------
    model : Primitive
    mode : {"agent-sync", "human-sync", "autonomous", "human-only"}
    rig : Rig
    operator : ReplayOperator or ReactiveOperator, optional
        Needed by every mode but ``autonomous``.
    operator_axes : tuple of str
        The operator's DOFs in the shared modes (``human-only``: all of them).
    autonomous_after : float, optional
        Switch the agent to full autonomy after this fraction of the replay's duration (or,
        for a reactive operator, of the learned cycle).
    dt : float
        Control and physics period (s).
    max_time : float, optional
        Default: three times the longer of the replay and the learned cycle.
    seed : int
        Seeds the reactive operator's perception noise.
    velocity_limit : float
        Bound on the agent's and the operator's commanded speeds.
    tracking_threshold : float or None
        Halt the agent's clock while it leads the slave by more than this.
    agent_options : dict, optional
        Extra keyword arguments of the agent (e.g. ``window``, ``step``, ``sigma_s``).
    start : array, shape (n_dofs,), optional
        Initial peg position; default the replay's first position, else the model's start.
    """
    if mode not in MODES:
        raise TeleprimError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    names = tuple(model.names)
    D = len(names)
    if not isinstance(rig, Rig):
        raise TeleprimError(f"rig must be a Rig, got {type(rig).__name__}")
    if operator is not None and not isinstance(operator, (ReplayOperator, ReactiveOperator)):
        raise TeleprimError(f"operator must be a ReplayOperator or a ReactiveOperator, got {type(operator).__name__}")
    if mode != "autonomous" and operator is None:
        raise TeleprimError(f"mode {mode} needs an operator")
    operator_axes = check_operator_axes(operator_axes, names)
    if mode in ("agent-sync", "human-sync") and not operator_axes:
        raise TeleprimError(f"operator_axes must name at least one of the model's DOFs {list(names)}")
    if autonomous_after is not None:
        autonomous_after = float(sch.argument("autonomous_after", autonomous_after, sch.Number(0, 1)))
    dt = float(sch.argument("dt", dt, sch.Number(MIN_DT, 0.01)))
    seed = int(sch.argument("seed (--seed)", seed, sch.SEED))
    velocity_limit = float(sch.argument("velocity_limit", velocity_limit, sch.Number(0, 1e6, lo_open=True)))
    if tracking_threshold is not None:
        tracking_threshold = float(sch.argument("tracking_threshold", tracking_threshold, sch.Number(0, lo_open=True)))
    if max_time is not None:
        max_time = float(sch.argument("max_time", max_time, sch.Number(0, lo_open=True)))
    if agent_options is not None and not isinstance(agent_options, dict):
        raise TeleprimError(f"agent_options must be a dict, got {type(agent_options).__name__}")
    rng = np.random.default_rng(seed)
    learned_T = float(model.phase.duration)
    replay = isinstance(operator, ReplayOperator)
    span = operator.duration if replay else learned_T
    max_time = float(max_time) if max_time is not None else 3.0 * max(span, learned_T) + 5.0
    if not max_time / dt <= MAX_SESSION_STEPS:
        # Checked before anything is allocated: the run's arrays hold max_time / dt rows.
        why = (f"; the replay at speed {operator.speed:g} lasts {span:.3g} s" if replay else "")
        raise TeleprimError(f"the session could last {max_time:.3g} s, {max_time / dt:.3g} control steps at "
                            f"dt {dt:g} s, more than the {MAX_SESSION_STEPS} allowed{why}")
    if start is not None:
        from teleprim.learning.model import argument_range

        x0 = sch.vector("start", start, D, *argument_range(model))
    else:
        x0 = operator.start if replay else np.array(model.start, float)

    slave = MujocoSlave(rig, names, x0, dt=dt, velocity_limit=1.2 * velocity_limit)
    agent = None
    gamma = np.zeros(D)
    if mode == "human-only":
        gamma[:] = 1.0
    elif mode in ("agent-sync", "human-sync"):
        gamma[[names.index(a) for a in operator_axes]] = 1.0
    opts = dict(agent_options or {})
    opts.setdefault("velocity_limit", velocity_limit)
    opts.setdefault("tracking_threshold", tracking_threshold)
    if mode == "agent-sync":
        agent = AgentSynchronized(model, list(operator_axes), **opts)
    elif mode == "human-sync":
        agent = HumanSynchronized(model, list(operator_axes), **opts)
    elif mode == "autonomous":
        agent = HumanSynchronized(model, [], **opts)
        agent.set_autonomous(True)
    if isinstance(operator, ReactiveOperator):
        operator.reset(x0, rng, controls_plane=mode == "human-only", dt=dt)
    elif operator is not None:
        operator.reset(x0, rng)
    if agent is not None:
        agent.reset(x0)
    s0 = agent.s if agent is not None else np.nan
    switch_at = None if autonomous_after is None or agent is None else autonomous_after * span

    n_max = int(np.ceil(max_time / dt))
    S = np.full(n_max, np.nan)
    X = np.empty((n_max, D))
    VO = np.zeros((n_max, D))
    VA = np.zeros((n_max, D))
    FF = np.empty(n_max)
    AU = np.zeros(n_max, dtype=bool)
    end_phase = s0 + 2 * np.pi if model.kind == "rhythmic" else model.phase.s_end
    rhythmic = model.kind == "rhythmic"
    n = 0
    zero = np.zeros(D)
    gamma = validate_gamma(gamma, D)
    gamma_rest, one = 1.0 - gamma, np.ones(D)
    # The loop runs 1000 times per simulated second, and on 3 values a numpy call costs more
    # than the arithmetic: the operator's command, its clamp, Eq. 3 and the slave's command
    # are plain floats; a cycle's position is read straight into its row of X; a replay is
    # interpolated in blocks (ReplayPlan); the slave is stepped without re-checking what
    # this loop built. The same operations as merge() and ReplayOperator.command, in the
    # same order: the same run to the bit (tests/test_simulation.py).
    plan = operator.plan(dt) if replay else None
    g_op, g_ag, g_auto = gamma.tolist(), gamma_rest.tolist(), one.tolist()
    lo, hi = -velocity_limit, velocity_limit
    nothing = zero.tolist()
    v_ag = nothing
    for i in range(n_max):
        t = i * dt
        pos = slave.read_position(X[i])
        p = pos.tolist()
        force = slave.contact_force
        if switch_at is not None and t >= switch_at and not agent.autonomous:
            agent.set_autonomous(True)
        autonomous = agent is not None and agent.autonomous
        if operator is not None and not autonomous:
            cmd = plan.command(i, p) if plan is not None else operator.command(t, pos, force).tolist()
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
        slave.advance([o + r * a for o, r, a in zip(v_op, g_rest, v_ag, strict=True)])
        FF[i] = force
        n = i + 1
        # When is the run over?
        if autonomous:  # agent.step never changes the mode
            done = (agent.s >= end_phase) if rhythmic else (agent.s <= end_phase * 1.0001)
        elif operator is not None:
            done = operator.done(t)
        else:
            done = False
        if done:
            break
    T = np.arange(n) * dt  # i * dt, as in the loop
    ev = slave.events
    settings = {
        "kind": model.kind, "dt": dt, "seed": int(seed), "operator_axes": list(operator_axes) if mode in ("agent-sync", "human-sync") else
        (list(names) if mode == "human-only" else []),
        "operator": ("replay" if replay else "reactive") if operator is not None else None,
        "speed": float(operator.speed) if replay else None,
        "autonomous_after": autonomous_after, "velocity_limit": velocity_limit,
        "tracking_threshold": tracking_threshold,
    }
    if isinstance(agent, AgentSynchronized):
        c = agent.clock
        settings.update({"N": c.window, "delta": c.step, "Delta": c.increment, "N2": c.start_samples,
                         "sigma_s": c.sigma_s, "lookback": c.lookback, "min_gain": c.min_gain,
                         "period": c.period, "average": c.average, "position_noise": c.position_noise,
                         "velocity_evidence": c.velocity_evidence, "velocity_noise": c.velocity_noise,
                         "skip_slack": c.skip_slack, "estimator": c.estimator})
    if agent is not None:
        settings.update({"coupling": agent.coupling, "retry": agent.retry})
    if isinstance(agent, HumanSynchronized):
        settings["wait_for_operator"] = agent.wait_for_operator
    return SessionResult(
        names=names, t=T, s=S[:n], X=X[:n], v_operator=VO[:n], v_agent=VA[:n], force=FF[:n],
        autonomous=AU[:n], mode=mode, events=ev, execution_time=float(T[n - 1] + dt) if n else 0.0,
        learned_rate=abs(float(model.phase.rate(model.phase.start))), settings=settings)


__all__ = ["MAX_SESSION_STEPS", "MODES", "TRACKING_THRESHOLD", "VELOCITY_LIMIT", "SessionResult",
           "check_operator_axes", "run_session"]
