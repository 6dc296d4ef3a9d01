"""``teleprim serve --ros2``: shared control of a ROS 2 robot, one merged twist per cycle.

Each cycle reads the robot's pose and the operator's twist (each held in a
:class:`~teleprim.interfaces.live.HeldCommand`), runs the control law
(:class:`~teleprim.sharing.controller.SharedController`: the agent's step and Eq. 3's merge),
clips the result to the velocity limit and the workspace box, and publishes it on the command
topic, stamped with the pose it was computed from. Safety, as a robot needs it:

- no command at all before the first pose;
- a pose older than 2 cycles, an operator's twist older than 100 ms (as MoveIt Servo's
  incoming-command timeout) or an engaged e-stop: zero twist, the agent held (its clock
  waits), the fault named in the status; the e-stop holds until a reset message;
- a command that would carry the robot out of the workspace box is zeroed on that axis.

Units: ROS 2 speaks metres (REP 103); the model its own units (mm for the peg-in-hole
models). Poses and twists are converted on the way in, commands on the way out.

The agent's start (its clock inferred from the robot's pose, start-phase inference: tens to
hundreds of milliseconds) never runs inside a cycle: it is built in a worker process
(:class:`AgentStarter`, spawned when the server runs, its kernels warmed then) and switched to
between two cycles. Until then, after the first pose, the loop runs on: the operator's axes
live, the agent's commanded zero (the status says ``"agent_pending": true``); the agent
then starts at rest where the robot is, its clock as inferred from the first pose.

A cycle runs when a new pose arrives (the robot's cycle is the loop's, as a ros2_control
controller runs in its hardware's read/update/write cycle): the command answers that pose at
once, with no wait for a slot of a schedule of serve's own. The agent advances by the
pose's stamp in whole periods (:class:`PoseClock`: one period per pose from a robot at the
rate, two when a pose was lost; from a robot faster than the rate, a pose the agent's time is
already past is answered by the command already sent). A timer is the watchdog: when no pose has come for 2 cycles it
runs the cycle that sends the zero twist, and again every period while the pose is stale. An
e-stop or a stale operator, with poses arriving, zeroes the next pose's command.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from teleprim.errors import ArgumentError
from teleprim.interfaces.ros2 import messages as msgs
from teleprim.interfaces.ros2.node import PoseInput, Ros2Node, Ros2Operator, Ros2Slave, TwistInput
from teleprim.interfaces.ros2.qos import SERVE_QOS
from teleprim.interrupts import worker_signals
from teleprim.sharing.clocks import check_clock_settings, check_clock_values, clock_options, real_time
from teleprim.sharing.controller import AgentStart, ControlStep, SharedController, dump_agent, load_agent
from teleprim.sharing.loop import TRACKING_THRESHOLD, VELOCITY_LIMIT
from teleprim.task.rig import Rig
from teleprim.task.workspace import Workspace

#: Model units per metre, by the model's unit.
UNITS = msgs.UNITS
#: Bounds of ``rate`` (Hz).
RATE_RANGE = (10.0, 2000.0)
#: A pose older than this many cycles is stale.
POSE_TIMEOUT_CYCLES = 2
#: An operator's twist older than this (s) is stale (MoveIt Servo's incoming_command_timeout default).
OPERATOR_TIMEOUT = 0.1
#: Seconds between two status messages.
STATUS_PERIOD = 0.1
#: Seconds past the pose's timeout at which the watchdog wakes (it then finds the pose stale).
WATCHDOG_MARGIN = 1e-4
#: Cycles of the control law run before serving (every kernel of the agent's step called).
WARM_UP_CYCLES = 60
#: Seconds of delay between a command and the pose that shows it which the agent's tracking
#: check allows for: a robot over DDS shows a command a cycle or two later (and more when a
#: loop is late), where the simulated slave shows it at once.
LATENCY_ALLOWANCE = 0.01


@dataclass(frozen=True)
class Topics:
    """The ROS 2 topics of a served robot (absolute names; remap with the options)."""

    pose: str = "/teleprim/slave_pose"
    operator: str = "/teleprim/operator_twist"
    command: str = "/teleprim/slave_twist"
    status: str = "/teleprim/status"
    estop: str = "/teleprim/estop"
    reset: str = "/teleprim/reset"

    def check(self) -> Topics:
        """Each a valid absolute ROS 2 name, no two the same (:class:`ArgumentError` else)."""
        names = [self.pose, self.operator, self.command, self.status, self.estop, self.reset]
        for name in names:
            msgs.dds_topic(name)
        if len(set(names)) != len(names):
            raise ArgumentError(f"topics must differ from each other, got {', '.join(names)}", parameter="topics")
        return self


@dataclass(frozen=True)
class ServeOptions:
    """How ``teleprim serve --ros2`` runs.

    Attributes
    ----------
    mode, operator_axes
        As in ``teleprim simulate`` (:data:`teleprim.sharing.loop.MODES`).
    rate : float
        Control cycles per second.
    domain_id : int
        ROS_DOMAIN_ID.
    topics : Topics
    frame : str
        ``frame_id`` of the commands.
    units : str
        The model's unit (a key of :data:`UNITS`).
    workspace : Workspace or None
        The box commands are clipped to (model units); None: no box.
    velocity_limit : float
        Bound on every axis of a command, model units/s.
    tracking_threshold : float or None
        Lag of the robot behind the agent (model units) beyond which the agent's clock halts;
        None: the simulation's :data:`~teleprim.sharing.loop.TRACKING_THRESHOLD` plus what
        :data:`LATENCY_ALLOWANCE` at the velocity limit adds.
    clock : str or None
        The agent-synchronized clock setting (:data:`teleprim.sharing.clocks.CLOCKS`); None:
        the agent's default.
    clock_settings : dict or None
        The clock's own settings over that one's (``--clock-option``), checked by name here and
        by value when the server is built on its model; the real-time loop's
        (:func:`~teleprim.sharing.clocks.real_time`) go over them.
    bores : Rig or None
        The task's rig (``--rig``, model units): the agent-synchronized agent does not drag a
        peg the operator holds in one of its bores out sideways, as in a simulated session
        (:class:`~teleprim.sharing.controller.SharedController`'s ``bores``). None: no such hold.
    """

    mode: str = "agent-sync"
    operator_axes: tuple[str, ...] = ("y",)
    rate: float = 500.0
    domain_id: int = 0
    topics: Topics = field(default_factory=Topics)
    frame: str = "base_link"
    units: str = "mm"
    workspace: Workspace | None = None
    velocity_limit: float = VELOCITY_LIMIT
    tracking_threshold: float | None = None
    clock: str | None = None
    clock_settings: dict | None = None
    bores: Rig | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.rate, (int, float)) and RATE_RANGE[0] <= self.rate <= RATE_RANGE[1]):
            raise ArgumentError(f"rate must be in [{RATE_RANGE[0]:g}, {RATE_RANGE[1]:g}] Hz, got {self.rate!r}",
                                parameter="rate")
        if self.units not in UNITS:
            raise ArgumentError(f"units must be one of {', '.join(UNITS)}, got {self.units!r}", parameter="units")
        if not (math.isfinite(self.velocity_limit) and self.velocity_limit > 0):
            raise ArgumentError(f"velocity_limit must be a positive number, got {self.velocity_limit!r}",
                                parameter="velocity_limit")
        if self.tracking_threshold is not None and not (math.isfinite(self.tracking_threshold)
                                                        and self.tracking_threshold > 0):
            raise ArgumentError(f"tracking_threshold must be a positive number, got {self.tracking_threshold!r}",
                                parameter="tracking_threshold")
        if self.clock is not None:
            clock_options(self.clock)
        check_clock_settings(self.clock_settings)
        if self.bores is not None and not isinstance(self.bores, Rig):
            raise ArgumentError(f"bores must be a Rig or None, got {type(self.bores).__name__}", parameter="bores")
        self.topics.check()

    @property
    def threshold(self) -> float:
        """The agent's tracking threshold (model units)."""
        if self.tracking_threshold is not None:
            return self.tracking_threshold
        return TRACKING_THRESHOLD + self.velocity_limit * LATENCY_ALLOWANCE

    @property
    def period(self) -> float:
        return 1.0 / self.rate

    @property
    def scale(self) -> float:
        """Model units per metre."""
        return UNITS[self.units]


class Fault(Protocol):
    """A reason to command zero: :meth:`active` is checked every cycle."""

    @property
    def name(self) -> str:
        """How the status names it."""
        ...

    def active(self, server: Ros2Server, now: float) -> bool:
        ...


@dataclass(frozen=True)
class _PoseStale:
    name: str = "pose_stale"

    def active(self, server: Ros2Server, now: float) -> bool:
        return not server.slave.fresh(now)


@dataclass(frozen=True)
class _OperatorStale:
    name: str = "operator_stale"

    def active(self, server: Ros2Server, now: float) -> bool:
        # Full autonomy needs no operator; every other mode with an agent or none does.
        return server.needs_operator() and not server.operator.fresh(now)


@dataclass(frozen=True)
class _EStop:
    name: str = "estop"

    def active(self, server: Ros2Server, now: float) -> bool:
        return server.estopped


#: The faults, in the order the status lists them.
FAULTS: tuple[Fault, ...] = (_PoseStale(), _OperatorStale(), _EStop())


def _drivers(controller: SharedController) -> dict[str, str]:
    """Who drives each axis: ``operator`` (gamma 1), ``agent`` (gamma 0), ``shared``, ``none``."""
    if controller.autonomous:
        return {a: "agent" for a in controller.names}
    has_agent = controller.agent is not None
    out = {}
    for a, g in zip(controller.names, controller.gamma):
        out[a] = "operator" if g >= 1.0 else ("shared" if g > 0.0 else ("agent" if has_agent else "none"))
    return out


class PoseClock:
    """The agent's time from the poses' stamps, in whole control periods.

    A robot publishing at the rate advances the agent one period per pose, jitter or not; a
    pose that comes 1.5 periods or more after the agent's time (one lost) advances it two.
    Only steps of one and two periods are taken, so that the agent's integrator (an exact
    discretisation per step length) stays the two it has cached; the agent's time then stays
    within half a period behind and 1.5 periods ahead of the stamps. A pose stamped more than
    half a period before the agent's time (a robot faster than the rate) advances nothing
    (:meth:`advance` returns 0: the command already sent answers it). A jump of more than
    :data:`POSE_TIMEOUT_CYCLES` + 1/2 periods either way (a robot restarted, a clock set)
    re-anchors the agent's time at the stamp, one period taken.

    Parameters
    ----------
    period : float
        Seconds per control period.
    """

    def __init__(self, period: float) -> None:
        self.period = float(period)
        self._t: float | None = None

    @property
    def time(self) -> float | None:
        """The agent's time on the stamps' clock (s; None before a pose)."""
        return self._t

    def reset(self) -> None:
        """The next pose starts the count again (after a fault held the agent)."""
        self._t = None

    def advance(self, stamp: float) -> int:
        """Periods the agent advances for a pose stamped ``stamp`` (s): 0, 1 or 2."""
        if not math.isfinite(stamp):
            self._t = None
            return 1
        P, t = self.period, self._t
        if t is None or abs(stamp - t) > (POSE_TIMEOUT_CYCLES + 0.5) * P:
            self._t = stamp
            return 1
        ahead = stamp - t
        if ahead < -0.5 * P:
            return 0
        k = 2 if ahead >= 1.5 * P else 1
        self._t = t + k * P
        return k


_WORKER_MODEL: Any = None  # the model of an AgentStarter's worker process


def _starter_init(model: Any) -> None:
    global _WORKER_MODEL
    worker_signals()  # the server handles Ctrl-C and ends us
    _WORKER_MODEL = model


def _build_start(start: AgentStart) -> bytes:
    return dump_agent(start.build(_WORKER_MODEL), _WORKER_MODEL)


class AgentStarter:
    """Builds the agent's starts (:class:`~teleprim.sharing.controller.AgentStart`) in a
    worker process of its own, off the control loop's process: in a thread of it, the
    start's compiled calls would hold the GIL for milliseconds at a time.

    Parameters
    ----------
    model : Primitive
        The model the starts are for (sent to the worker once).
    """

    def __init__(self, model: Any) -> None:
        self.model = model
        self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_starter_init, initargs=(model,))

    def submit(self, start: AgentStart) -> Future:
        """The start built in the worker: a future of :func:`~teleprim.sharing.controller.dump_agent`'s bytes."""
        return self._pool.submit(_build_start, start)

    def close(self) -> None:
        """End the worker (a start being built is dropped)."""
        self._pool.shutdown(wait=False, cancel_futures=True)


class Ros2Server:
    """The shared-control loop over ROS 2 topics.

    Parameters
    ----------
    model : Primitive
        The learned model (3 DOFs: the robot's x, y, z in the model's units).
    options : ServeOptions
    node : Ros2Node, optional
        The DDS participant (default: a new one on ``options.domain_id``).
    starter : AgentStarter, optional
        Where the agent's starts are built (default: one of its own, made when first needed
        and ended with :meth:`run` or :meth:`close`).
    """

    def __init__(self, model, options: ServeOptions, node: Ros2Node | None = None,
                 starter: AgentStarter | None = None) -> None:
        if len(model.names) != 3:
            raise ArgumentError(f"a ROS 2 pose has 3 axes; the model has {len(model.names)} DOFs "
                                f"({', '.join(model.names)})", parameter="model")
        self.options = options
        check_clock_values(model, options.operator_axes, options.clock, options.clock_settings)
        self.controller = SharedController(model, options.mode, options.operator_axes,
                                           velocity_limit=options.velocity_limit,
                                           tracking_threshold=options.threshold, clock=options.clock,
                                           clock_settings=real_time(options.clock_settings), deferred=True,
                                           bores=options.bores)
        self._starter = starter
        self._own_starter = starter is None
        self._start: tuple[AgentStart, Future] | None = None  # the start being built
        self.start_error: str | None = None
        self.node = node if node is not None else Ros2Node(options.domain_id)
        clock = self.node.clock
        scale, topics = options.scale, options.topics
        self.pose = PoseInput(scale, POSE_TIMEOUT_CYCLES * options.period, clock)
        self.twist = TwistInput(scale, OPERATOR_TIMEOUT, clock)
        self.slave = Ros2Slave(self.pose, self.node.writer(topics.command, msgs.TwistStamped_, SERVE_QOS["command"]),
                               scale, options.frame, options.velocity_limit)
        self.operator = Ros2Operator(self.twist)
        self._status = self.node.writer(topics.status, msgs.String_, SERVE_QOS["status"])
        self.estopped = False
        self.counters = {"cycles": 0, "commands": 0, "zero_commands": 0, "workspace_clips": 0, "estops": 0,
                         "resets": 0, "agent_starts": 0, "agent_start_errors": 0, "pose_cycles": 0,
                         "watchdog_cycles": 0, "poses_early": 0, "overruns": 0, "max_cycle_us": 0}
        #: When set to a list, :meth:`run` appends one row per command: the pose's stamp and
        #: the wall times (s, :func:`time.time`) at which the loop woke, had taken the samples,
        #: had computed the command and had written it (bench/ros2.py's breakdown).
        self.trace: list[tuple[float, float, float, float, float]] | None = None
        self._computed = 0.0
        self.faults: list[str] = ["no_pose"]
        #: A fault held the agent last cycle: the robot stopped, the agent resumes from rest.
        self._paused = False
        #: Cycles each fault was active in.
        self.fault_cycles = {f.name: 0 for f in FAULTS}
        self.started = False
        self._last: ControlStep | None = None
        self._stop = threading.Event()
        self._pose_sub = self.node.subscribe(topics.pose, msgs.PoseStamped_, SERVE_QOS["pose"], self.pose.on_message)
        # Polled every cycle, in this order: a reset and an e-stop in one cycle leave it stopped.
        self._subscriptions = (
            self._pose_sub,
            self.node.subscribe(topics.operator, msgs.TwistStamped_, SERVE_QOS["operator"], self.twist.on_message),
            self.node.subscribe(topics.reset, msgs.Empty_, SERVE_QOS["reset"], self._on_reset),
            self.node.subscribe(topics.estop, msgs.Bool_, SERVE_QOS["estop"], self._on_estop),
        )

    # --- events ---------------------------------------------------------------------------
    def _on_estop(self, msg: msgs.Bool_, received: float) -> None:
        if msg.data:  # false is no command: only a reset releases the stop
            self.estopped = True
            self.counters["estops"] += 1

    def _on_reset(self, msg: msgs.Empty_, received: float) -> None:
        if self.estopped:
            self.counters["resets"] += 1
        self.estopped = False

    def needs_operator(self) -> bool:
        """The current mode takes a command from the operator."""
        return not self.controller.autonomous

    def stop(self) -> None:
        """End :meth:`run` after the current cycle (thread-safe)."""
        self._stop.set()

    def close(self) -> None:
        """End the starter's worker if this server made it."""
        if self._own_starter and self._starter is not None:
            self._starter.close()
            self._starter = None

    @property
    def starter(self) -> AgentStarter:
        if self._starter is None:
            self._starter = AgentStarter(self.controller.model)
        return self._starter

    # --- the agent's start, built off the loop ---------------------------------------------------
    def _advance_start(self, now: float) -> None:
        """Between two cycles: ask for the pending start (from the robot's pose), or switch
        to it once built (the robot's pose fresh)."""
        ctl = self.controller
        if not ctl.pending:
            return
        job = self._start
        if job is not None and job[0].generation != ctl.generation:
            job = self._start = None
        if job is None:
            start = ctl.start_request(self.pose.held.get(now).tolist(), self.options.period)
            try:
                self._start = (start, self.starter.submit(start))
            except RuntimeError as exc:  # the worker is gone: a new one next cycle
                self._start_failed(f"agent start: {exc}")
                self.close()
            return
        start, future = job
        if not future.done() or not self.slave.fresh(now):
            return
        self._start = None
        try:
            agent = load_agent(future.result(), ctl.model)
        except Exception as exc:  # asked for again next cycle; the agent's axes stay at zero
            self._start_failed(f"agent start: {type(exc).__name__}: {exc}".splitlines()[0])
            return
        if ctl.install(start, agent, self.pose.held.get(now).tolist()):
            self.counters["agent_starts"] += 1

    def _start_failed(self, message: str) -> None:
        self.counters["agent_start_errors"] += 1
        self.start_error = message

    # --- one cycle --------------------------------------------------------------------------
    def cycle(self, now: float | None = None, dt: float | None = None) -> ControlStep | None:
        """One control cycle at ``now`` (default: the node's clock once the topics are read),
        the agent advanced by ``dt`` (default: one period): the command sent, or None before
        the first pose (nothing is sent then)."""
        self._take()
        return self._compute(now, dt)

    def _take(self) -> int:
        """Hand every waiting sample to its handler; returns how many new poses were accepted."""
        before = self.pose.held.accepted
        for sub in self._subscriptions:
            sub.poll()
        return self.pose.held.accepted - before

    def _compute(self, now: float | None, dt: float | None) -> ControlStep | None:
        """The command for the samples taken, sent (None before the first pose)."""
        now = self.node.clock() if now is None else now
        if not self.started:
            if not self.slave.fresh(now):
                return None
            self.controller.restart()  # the agent starts from this pose (_advance_start)
            self.started = True
        self._advance_start(now)
        dt = self.options.period if dt is None else dt
        self.faults = [f.name for f in FAULTS if f.active(self, now)]
        for name in self.faults:
            self.fault_cycles[name] += 1
        if self.faults:
            step = self.controller.hold()
            velocity = step.velocity
            self._paused = True
        else:
            position = self.pose.held.get(now)
            if self._paused:  # the robot stood still: no jump back to the velocity of before
                self.controller.resume(position.tolist())
                self._paused = False
            step = self.controller.step(position.tolist(), self.operator.command(now, position).tolist(), dt)
            velocity = step.velocity
            box = self.options.workspace
            if box is not None:
                clipped = box.clip(position, velocity, dt)
                if not np.array_equal(clipped, velocity):
                    self.counters["workspace_clips"] += 1
                velocity = clipped
        if self.trace is not None:
            self._computed = time.time()
        self.slave.step(velocity)
        self.counters["commands"] += 1
        if not np.any(velocity):
            self.counters["zero_commands"] += 1
        self._last = step
        return step._replace(velocity=velocity)

    def status(self) -> dict[str, Any]:
        """What the status topic says now (JSON-ready)."""
        c = self.controller
        s = c.s
        return {
            "mode": c.mode.name, "autonomous": bool(c.autonomous), "clock": s if math.isfinite(s) else None,
            "drivers": _drivers(c), "gamma": c.gamma.tolist(), "faults": list(self.faults),
            "estop": self.estopped, "started": self.started, "agent_pending": bool(c.pending),
            "agent_start_error": self.start_error, "units": self.options.units,
            "rate": self.options.rate,
            "workspace": None if self.options.workspace is None else self.options.workspace.to_dict(),
            "counters": {**self.counters, "published": self.slave.published,
                         "poses": self.pose.held.accepted, "poses_rejected": self.pose.held.rejected,
                         "operator": self.twist.held.accepted, "operator_rejected": self.twist.held.rejected,
                         "handler_errors": self.node.handler_errors},
            "fault_cycles": dict(self.fault_cycles),
        }

    def publish_status(self) -> None:
        self._status.write(msgs.String_(json.dumps(self.status(), separators=(",", ":"))))

    # --- the loop ------------------------------------------------------------------------------
    def warm_up(self, cycles: int = WARM_UP_CYCLES) -> None:
        """Run the control law from the model's start for ``cycles`` cycles, sending nothing.

        The agent's compiled kernels load (or compile) on their first calls, which can take
        seconds: that must happen before a robot is waiting on the first command. The first
        pose's :meth:`cycle` builds the agent anew from the robot's pose. The starter's worker
        process is launched, and builds a start, meanwhile (its imports and kernels too).
        """
        if self.started:
            return
        start = [float(v) for v in self.controller.model.start]
        self.starter.submit(self.controller.start_request(start, self.options.period))
        self.controller.reset(start)
        for _ in range(cycles):
            self.controller.step(start, [0.0] * len(start), self.options.period)

    def _watchdog(self, now: float) -> float:
        """Seconds the loop may wait for a pose: until the held one turns stale (then the
        watchdog's cycle sends the zero twist), or one period before the first pose and while
        the pose is stale (the e-stop and reset are read, the status sent, meanwhile)."""
        if not self.started or not self.slave.fresh(now):
            return self.options.period
        held = self.pose.held
        return max(held.timeout - held.age(now), 0.0) + WATCHDOG_MARGIN

    def run(self, duration: float | None = None) -> dict[str, Any]:
        """Run cycles until :meth:`stop` (or ``duration`` seconds, or an interrupt); returns
        the last status. On the way out a final zero twist is sent (if any command was).

        A cycle per new pose (:class:`PoseClock` says how far the agent advances), and the
        watchdog's cycle once the pose is stale; a cycle whose work, from the pose's arrival
        to its command's write, took longer than a period is counted as an overrun."""
        period = self.options.period
        clock = self.node.clock
        agent_time = PoseClock(period)
        c = self.counters
        self.warm_up()
        t0 = next_status = clock()
        try:
            while not self._stop.is_set() and (duration is None or clock() - t0 < duration):
                self._pose_sub.wait(self._watchdog(clock()))
                woke, woke_wall = time.perf_counter(), time.time()
                new = self._take()
                taken = time.time()
                now = clock()
                ran = False
                if new:
                    stamp = self.pose.stamp
                    k = agent_time.advance(msgs.seconds(stamp)) if stamp is not None else 1
                    if k:
                        self._compute(now, k * period)
                        c["pose_cycles"] += 1
                        ran = True
                    else:  # the command already sent answers it
                        c["poses_early"] += 1
                elif self.started and not self.slave.fresh(now):
                    self._compute(now, None)
                    c["watchdog_cycles"] += 1
                    ran = True
                if ran:
                    c["cycles"] += 1
                    if self._paused:  # held by a fault: the agent's time restarts at the next pose
                        agent_time.reset()
                    took = time.perf_counter() - woke
                    c["overruns"] += took > period
                    c["max_cycle_us"] = max(c["max_cycle_us"], round(took * 1e6))
                    if self.trace is not None and new and self.pose.stamp is not None:
                        self.trace.append((msgs.seconds(self.pose.stamp), woke_wall, taken, self._computed,
                                           time.time()))
                if now >= next_status:
                    self.publish_status()
                    next_status = now + STATUS_PERIOD
        finally:
            if self.started:
                self.slave.step(np.zeros(3))
            self.publish_status()
            self.close()
        return self.status()


def serve(model, options: ServeOptions, duration: float | None = None) -> dict[str, Any]:
    """Serve ``model`` over ROS 2 until interrupted (or for ``duration`` s); the last status."""
    return Ros2Server(model, options).run(duration)


__all__ = ["FAULTS", "AgentStarter", "LATENCY_ALLOWANCE", "OPERATOR_TIMEOUT", "POSE_TIMEOUT_CYCLES", "RATE_RANGE",
           "STATUS_PERIOD", "UNITS", "WARM_UP_CYCLES", "WATCHDOG_MARGIN", "Fault", "PoseClock", "Ros2Server",
           "ServeOptions", "Topics", "Workspace", "serve"]
