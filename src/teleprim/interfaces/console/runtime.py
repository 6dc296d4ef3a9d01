"""The console's real-time session: the MuJoCo slave and the learned agent at 1 kHz, paced to
the wall clock, shared with a person whose commands arrive over the network.

:class:`ConsoleSession` is what the server (:mod:`teleprim.interfaces.console.server`) calls,
and only through the API of ``console_protocol.md``: ``names``, ``start``, ``close``,
``operator_command``, ``operator_lost``, ``handle``, ``state``, ``scene``, ``stats``.
Additions to that API (the server may use them; nothing requires it):

- ``operator_present()``: an operator has connected (the loop leaves the "operator absent"
  hold without waiting for the first command; any control message does the same).
- ``last_trial``: the :class:`~teleprim.sharing.loop.SessionResult` of the last trial (so
  that one call can write it as RUN.csv or MCAP).
- ``model``: the loaded :class:`~teleprim.learning.model.Primitive` or None.

Two parts
---------
:class:`LoopCore` is the real-time part: the slave (:data:`teleprim.sim.registry.SLAVES`),
the :class:`~teleprim.sharing.controller.SharedController` (without a model, the operator
alone: human-only), the operator's :class:`~teleprim.interfaces.live.HeldCommand`, the
running trial's rows and the demo being sampled. :class:`ConsoleSession` (the server's
object) holds the workflow (:mod:`~teleprim.interfaces.console.workflow`: demo files, the
learn job, the study) and talks to the core through a link: commands and control calls go
in, snapshots of the loop (every :data:`PUBLISH_EVERY` cycles), finished trials and sampled
demos come out. ``state()`` merges the latest snapshot with the workflow's state, without
waiting for the loop.

Every cycle (:meth:`LoopCore.cycle`)
----------------------------------
1. Control calls (mode, authority, autonomy, trials, a new model) run between two cycles.
2. The operator's command is the HeldCommand's: the latest one, held between the browser's
   messages, zero once older than ``command_timeout`` (as MoveIt Servo's incoming-command
   timeout), stamped when the server received it. While the operator is absent (before the
   first command, after ``operator_lost``) the controller *holds*
   (:meth:`~teleprim.sharing.controller.SharedController.hold`): every axis stops and the
   agent's clock and DMP state wait; the next command goes on from there.
3. The controller merges the operator's and the agent's velocities (Eq. 3) within
   ``velocity_limit``, as ``teleprim simulate``; the slave is built with
   ``teleprim.sim.session.SLAVE_SPEED_MARGIN`` times that limit, as there. An axis whose
   step would leave :func:`console_workspace` (the box the page draws) is zeroed.
4. The slave steps; a running trial records its row (``SessionResult``'s columns: t, s, X,
   v_operator, v_agent, force, autonomous); a recording samples the position.
5. :class:`~teleprim.interfaces.live.Pacer` sleeps until the next cycle is due; a late
   cycle is an overrun, and the loop catches up.

Nothing from outside ends the loop: commands are checked twice (the server's thread
refuses and counts a wrong length or a non-finite value before sending; the core's
HeldCommand again), a control call that fails answers its error, and any exception inside
a cycle is caught, counted (``stats()["errors"]``, with the last message) and that cycle
commands zero.

Trials
------
``trial start`` puts the slave back at rest where the peg is (its events, hence holes and
collisions, count from the trial's start) and restarts the agent's clock there (start-phase
inference). ``trial reset`` puts it back at the start position: a simulated slave can be
put back, and driving it there would cross the plate. Both use the slave's own
``reset(position)`` when it has one (MuJoCo's: 0.1 ms), else build a new slave from the
factory. A trial ends on ``trial stop``, when all holes are inserted and the tip is back
above the plate ("complete"), when an autonomous agent has completed the movement, or after
:data:`MAX_TRIAL_SECONDS`. With a data folder, every finished trial is saved as
``trials/trial_NNN.csv`` (RUN.csv's format) and ``trial_NNN.mcap`` (Foxglove's channels),
both or neither (:func:`~teleprim.interfaces.console.workflow.save_trial`), off the loop.

``state()``'s ``holes_inserted`` and ``collisions`` are the running trial's; while a
recording runs outside a trial, the recording's (it clears the slave's events where the peg
is, the agent untouched); otherwise the last trial's as it ended, none before the first
trial or after a reset (``counts_of`` says whose: ``"trial"``, ``"recording"``,
``"last trial"`` or null).

A process, not a thread
-----------------------
The loop runs in its own process (spawned), under ``SCHED_FIFO`` where the OS allows it
(:data:`LOOP_PRIORITY`). In a thread of the server's process it shares the GIL with the
server's asyncio thread: MuJoCo's ``mj_step`` does not release the GIL (a Python thread
spinning beside a loop of ``mj_step`` calls slows it as a Python loop would), so when the
loop wakes from its sleep it waits until the server's thread lets go of the GIL, at its next
I/O or at the interpreter's switch interval, and a server thread preempted by the OS while
it holds the GIL stalls the loop whatever the loop's priority. With 20 watchers and one
operator on real websockets at 60 Hz, a thread overran a large part of its cycles at normal
priority and a few per cent under SCHED_FIFO, the process far fewer than the 1 % the issue
allows (docs/console.md, "Runtime", has the measurements and how they were made). A command
reaches the loop at its next cycle (``stats()["command_latency"]``).

Every (re)start of the agent (a trial's start or reset, a change of mode or operator axes,
a new model) needs the start-phase inference: tens to hundreds of milliseconds, too long
for a cycle. The loop's controller is *deferred*
(:class:`~teleprim.sharing.controller.SharedController`'s ``deferred``): the loop sends the
start's plain data (``("start_agent", AgentStart, model_id)``) to the session, the session
builds the agent in its own process (a worker thread; the loop's process is never paused
by it) and sends it back (``("agent", ...)``, the model left out), and the loop switches to
it between two cycles. Meanwhile the loop keeps its period: the operator's axes stay live
(their ``gamma`` times the operator's command) and the agent's axes are commanded zero (the
slave holds them), the clock reads NaN. The agent then starts at rest where the slave is,
its clock as inferred where the start was asked for (as after a pause). A stepped session
builds the start at once, so it runs no cycle without its agent.

Faster than real time
---------------------
:class:`SteppedSession` runs the same core in the caller's thread, as fast as it computes
(:meth:`SteppedSession.run`), on simulated time (the command timeout included): for tests
and scripts. The server never builds one.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import multiprocessing
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from teleprim.errors import TeleprimError
from teleprim.interfaces.console.workflow import (
    DemoRecorder,
    DemoSampler,
    LearnJob,
    StudyPlan,
    save_trial,
    start_study,
    write_pooled_study,
    write_study,
)
from teleprim.interfaces.live import OVERRUN_CAUSES, HeldCommand, Pacer, normal_priority, real_time_priority
from teleprim.interrupts import worker_signals
from teleprim.sharing.clocks import check_clock_settings, check_clock_values, clock_options, real_time
from teleprim.sharing.controller import AgentStart, ControlStep, SharedController, dump_agent, load_agent
from teleprim.sharing.loop import MODES, VELOCITY_LIMIT, SessionResult, cyclic
from teleprim.sim.registry import slave_factory
from teleprim.sim.session import SLAVE_SPEED_MARGIN
from teleprim.task.rig import Rig
from teleprim.task.workspace import Workspace

#: Contact force (N) above which the page's force bar turns red.
FORCE_THRESHOLD = 5.0
#: Longest trial (s): its rows are kept in memory (about 100 B a cycle).
MAX_TRIAL_SECONDS = 900.0
#: Height of the default start above the plate (model units), over the first hole.
START_HEIGHT = 30.0
#: How long a control call waits for the loop's answer (s).
CALL_TIMEOUT = 5.0
#: How long :meth:`ConsoleSession.start` waits for the loop process to be ready (s): it
#: imports teleprim, MuJoCo and the compiled kernels first.
START_TIMEOUT = 120.0
#: The clock's rate is its slope over this window (s).
RATE_WINDOW = 0.5
#: Every this many cycles the loop publishes a snapshot (100 Hz at 1 kHz: above the
#: page's 60 Hz).
PUBLISH_EVERY = 10
#: Height above the plate of the peg's reachable space in the scene (model units).
WORKSPACE_HEIGHT = 120.0
#: Peg length of the scene (the MuJoCo slave's default).
PEG_LENGTH = 40.0
#: SCHED_FIFO priority of the loop process where allowed (None: never ask). Low among
#: real-time priorities (1-99): above every normal thread, below the kernel's own.
LOOP_PRIORITY: int | None = 10
#: The loop leaves real-time scheduling when more than this fraction of the cycles of a
#: window of DEMOTE_WINDOW cycles overran (it cannot keep up: catching up back to back would
#: hog a core).
DEMOTE_FRACTION = 0.5
DEMOTE_WINDOW = 1000

#: Cycles of each mode's agent the loop process runs before its first paced cycle
#: (:meth:`LoopCore.warm_up`): enough for the clock filter's spread update (one update per 20
#: cycles, its pieces over the cycles after it) to run whole before autonomy at half-way, so
#: that none of its kernels first loads, or compiles, inside a paced cycle.
WARM_UP_CYCLES = 100

#: Commands over which the command latency's percentiles are taken.
LATENCY_WINDOW = 1000

_TRIAL_BLOCK = 1000  # rows per block of a trial's record (about 100 kB)


class _TrialRecord:
    """A trial's rows, handed out in blocks of :data:`_TRIAL_BLOCK` as they fill (a block
    crosses to the server in a fraction of a millisecond; a whole trial at its end would
    stall the loop).

    Columns: t, s, X (n_dofs), v_operator (n_dofs), v_agent (n_dofs), force, autonomous.
    """

    def __init__(self, n_dofs: int, t0: float, index: int, mode: str, settings: dict[str, Any],
                 study: bool, out: deque) -> None:
        self.D = n_dofs
        self.width = 4 + 3 * n_dofs
        self.block = np.empty((_TRIAL_BLOCK, self.width))
        self.i = 0  # rows in the current block
        self.n = 0
        self.t0 = t0
        self.index = index
        self.mode = mode
        self.settings = settings
        self.study = study  # begun by the study: its end is the study's row
        self.awaiting_agent = False  # its agent is being started: settings completed then
        self._out = out

    def add(self, t: float, s: float, x: list[float], v_op: list[float], v_ag: list[float],
            force: float, autonomous: bool) -> None:
        self.block[self.i] = [t - self.t0, s, *x, *v_op, *v_ag, force, autonomous]
        self.i += 1
        self.n += 1
        if self.i == _TRIAL_BLOCK:
            self.flush()

    def flush(self) -> None:
        """Hand out the rows not handed out yet: ``("rows", index, array (k, width))``."""
        if self.i:
            self._out.append(("rows", self.index, self.block[: self.i].copy()))
            self.i = 0


def dof_names(rig: Rig, model: Any = None) -> tuple[str, ...]:
    """The session's DOF names: the model's, else the rig's axes sorted (x, y, z)."""
    if model is not None:
        return tuple(model.names)
    return tuple(sorted((*rig.plane_axes, rig.insert_axis)))


def default_start(rig: Rig, names: tuple[str, ...], model: Any = None) -> np.ndarray:
    """Where the peg starts: the model's start, else :data:`START_HEIGHT` above the first hole.

    Returns
    -------
    array, shape (n_dofs,)
    """
    if model is not None:
        return np.array(model.start, float)
    x = np.zeros(len(names))
    x[names.index(rig.plane_axes[0])] = rig.holes[0, 0]
    x[names.index(rig.plane_axes[1])] = rig.holes[0, 1]
    x[names.index(rig.insert_axis)] = rig.plate_height + START_HEIGHT
    return x


class _OperatorOnly:
    """The control law without a model (human-only): the operator's command clipped to
    ``velocity_limit`` on every axis, in the call shape of
    :class:`~teleprim.sharing.controller.SharedController` (which needs a model for its DOF
    names and agents), so the loop does not ask which one it has."""

    def __init__(self, names: tuple[str, ...], velocity_limit: float) -> None:
        self.names = names
        self.velocity_limit = float(velocity_limit)
        self.gamma = np.ones(len(names))
        self.operator_axes = names
        self.autonomous = False
        self.s = math.nan
        self.mode = MODES["human-only"]
        self.pending = False  # never an agent to start
        self.generation = 0
        self._zero = np.zeros(len(names))

    def reset(self, position: Sequence[float]) -> None:
        """Nothing to start: there is no agent."""

    def restart(self) -> None:
        """Nothing to start: there is no agent."""

    def step(self, position: Sequence[float], v_operator: Sequence[float], dt: float) -> ControlStep:
        v = np.asarray(v_operator, dtype=float)
        if not (np.isfinite(v).all() and np.isfinite(np.asarray(position, dtype=float)).all()):
            raise TeleprimError("console: non-finite position or command")
        v = np.minimum(np.maximum(v, -self.velocity_limit), self.velocity_limit)
        return ControlStep(v, v, self._zero.copy(), math.nan, False)

    def hold(self, position: Sequence[float] | None = None) -> ControlStep:
        return ControlStep(self._zero.copy(), self._zero.copy(), self._zero.copy(), math.nan, False)

    def finished(self) -> bool:
        return False

    def configure(self, *, mode: Any = None, operator_axes: Any = None, gamma: Any = None) -> None:
        if mode is not None and mode != "human-only":
            raise TeleprimError(f"mode {mode} needs a model (learn one, or teleprim console --model)")
        if gamma is not None:
            raise TeleprimError("authority: without a model the operator drives every axis")

    def set_autonomous(self, autonomous: bool) -> None:
        raise TeleprimError("autonomy needs a model (learn one, or teleprim console --model)")

    def settings(self) -> dict[str, Any]:
        return {"mode": "human-only", "operator_axes": list(self.names), "gamma": self.gamma.tolist(),
                "velocity_limit": self.velocity_limit}


class LoopCore:
    """The real-time part of a console session: one :meth:`cycle` per control period.

    Built from plain data (a process boundary lies between it and the server): the rig and
    model as their file dicts. Other threads or processes reach it only through
    :meth:`command`, :meth:`absent` and :meth:`call` (the control calls of :data:`CALLS`).

    Parameters
    ----------
    config : dict
        ``rig`` (dict), ``model`` (dict or None), ``dt``, ``velocity_limit``,
        ``command_timeout``, ``slave`` (a SLAVES name), ``start`` (list), ``operator_axes``.
    clock : callable() -> float, optional
        The time base of commands (default :func:`time.monotonic`, shared by every process
        of the machine; :class:`SteppedSession`: simulated time).
    """

    def __init__(self, config: dict[str, Any], clock: Callable[[], float] | None = None) -> None:
        from teleprim.learning.model import Primitive

        self.rig = Rig.from_dict(config["rig"])
        model = Primitive.from_dict(config["model"]) if config.get("model") is not None else None
        self.names = dof_names(self.rig, model)
        self.dt = float(config["dt"])
        self.velocity_limit = float(config["velocity_limit"])
        self.command_timeout = float(config["command_timeout"])
        self.start_position = np.asarray(config["start"], dtype=float)
        self.operator_axes: tuple[str, ...] = tuple(config["operator_axes"])
        self.agent_clock: str | None = config.get("agent_clock")
        self.agent_clock_settings: dict[str, Any] = real_time(config.get("agent_clock_settings"))
        self._make_slave = slave_factory(config["slave"])
        self.cycles = 0
        self.now = clock if clock is not None else time.monotonic
        D = len(self.names)
        self._held = HeldCommand(D, timeout=self.command_timeout, clock=self.now)
        self._applied: dict | None = None  # the stamp of the command the last cycle applied
        self._zero = [0.0] * D
        self._pos = np.empty(D)
        self._iy = self.names.index(self.rig.insert_axis)
        self.workspace = console_workspace(self.rig, self.names)
        self.slave = self._build_slave(self.start_position)
        self.model: Any = None
        self.model_id = -1
        self._warm = False  # the agents' kernels loaded (warm_up)
        self.controller: Any = _OperatorOnly(self.names, self.velocity_limit)
        self._requested: tuple[int, int] | None = None  # (model_id, generation) of the last start asked for
        self._requested_at = 0  # the cycle it was asked at
        self.starts: dict[str, Any] = {"requested": 0, "installed": 0, "stale": 0, "failed": 0, "last_wait": None}
        self.outbox: deque[tuple] = deque()  # finished trials, demos stopped at their limit, starts
        if model is not None:
            self._install(model, 0)
        self.absent_operator = True  # no operator yet: hold until the first command
        self.trial: _TrialRecord | None = None
        self.trials = 0
        self.sampler = DemoSampler()
        self.counts = {"stale_cycles": 0, "absent_cycles": 0, "errors": 0, "nonfinite_steps": 0,
                       "unknown_messages": 0, "workspace_clips": 0}
        self.last_error: str | None = None
        self.scheduling = "none"
        self.pacer: Pacer | None = None
        self._last: tuple = (0.0, self.start_position.tolist(), self._zero, self._zero, self._zero, 0.0,
                             math.nan, False)
        self._events = self.slave.events
        # The counts state() shows when neither a trial nor a recording runs: the last
        # trial's as it ended (none yet: no holes, no collisions), and whose they are.
        self._idle_counts: tuple[list[int], int, str | None] = ([], 0, None)
        self._record_base = (0, 0)  # the slave's holes and collisions when the recording began
        self._clock_samples: deque[tuple[float, float]] = deque(
            maxlen=int(RATE_WINDOW / (PUBLISH_EVERY * self.dt)) + 1)
        self._latency: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._latency_cache: dict[str, float | None] | None = None
        self._latency_at = 0

    # --- the slave and the controller --------------------------------------------------------

    def _build_slave(self, position: np.ndarray) -> Any:
        return self._make_slave(self.rig, self.names, np.asarray(position, float), self.dt,
                                SLAVE_SPEED_MARGIN * self.velocity_limit)

    def _read(self) -> np.ndarray:
        read = getattr(self.slave, "read_position", None)
        if read is not None:
            return read(self._pos)
        self._pos[:] = self.slave.position
        return self._pos

    def _put_slave(self, position: np.ndarray | Sequence[float]) -> None:
        """The slave at rest at ``position``, its events cleared (its own reset, else a new
        one); the agent restarted there."""
        reset = getattr(self.slave, "reset", None)
        if reset is not None:
            reset(np.asarray(position, float))
        else:
            self.slave = self._build_slave(np.asarray(position, float))
        pos = self._read().copy()
        self.controller.restart()
        self._events = self.slave.events
        self._record_base = (0, 0)  # a recording across this goes on counting from here
        self._clock_samples.clear()
        t = self._last[0]
        self._last = (t, pos.tolist(), self._zero, self._zero, self._zero, 0.0, float(self.controller.s), False)

    def _begin_recording_counts(self) -> None:
        """A recording counts its own holes and collisions: outside a trial the slave's
        events are cleared where the peg is (its own ``reset``, the agent untouched; a hole
        inserted before counts again when inserted again); inside one the trial's go on and
        the recording's are those since now."""
        reset = getattr(self.slave, "reset", None)
        if self.trial is None and reset is not None:
            reset(self._read().copy())
        ev = self._events = self.slave.events
        self._record_base = (len(ev.holes_inserted), int(ev.collisions))

    def segment_counts(self) -> tuple[list[int], int, str | None]:
        """The holes inserted (in order), collisions, and whose they are: the running
        trial's (``"trial"``), else the running recording's (``"recording"``), else the last
        trial's as it ended (``"last trial"``; None before the first trial or after a
        reset)."""
        ev = self._events
        if self.trial is not None:
            return [int(h) for h in ev.holes_inserted], int(ev.collisions), "trial"
        if self.sampler.recording:
            n, c = self._record_base
            return [int(h) for h in ev.holes_inserted[n:]], int(ev.collisions) - c, "recording"
        return self._idle_counts

    def _install(self, model: Any, model_id: int) -> None:
        """A controller for ``model`` (the session's ``model_id`` for it): the previous
        controller's mode if it had a model (else agent-sync), its agent's start asked for
        where the slave is."""
        if tuple(model.names) != self.names:
            raise TeleprimError(f"console: the model's DOFs {list(model.names)} differ from the session's "
                                f"{list(self.names)}")
        # The first model replaces the operator-only law with agent-sync; a later one keeps
        # the mode the person chose.
        mode = self.controller.mode.name if self.model is not None else "agent-sync"
        ctl = SharedController(model, mode, self.operator_axes, velocity_limit=self.velocity_limit,
                               clock=self.agent_clock, clock_settings=self.agent_clock_settings, bores=self.rig,
                               deferred=True)
        self.controller = ctl
        self.model, self.model_id = model, int(model_id)
        self._request_start()

    # --- the agent's start, built outside the loop ---------------------------------------------

    def warm_up(self, cycles: int = WARM_UP_CYCLES) -> None:
        """Run every mode's agent (and full autonomy) for ``cycles`` cycles on the model,
        from its start, sending nothing: the compiled kernels load in this process on their
        first calls (tens to hundreds of milliseconds each), which must not happen inside a
        paced cycle. Once per process: a later model uses the kernels loaded."""
        if self._warm or self.model is None:
            return
        start, zero = [float(v) for v in self.model.start], [0.0] * len(self.names)
        for mode in MODES.values():
            if mode.operator_only:
                continue
            ctl = SharedController(self.model, mode, self.operator_axes, velocity_limit=self.velocity_limit,
                                   clock=self.agent_clock, clock_settings=self.agent_clock_settings, bores=self.rig)
            ctl.reset(start)
            for k in range(cycles):
                if k == cycles // 2 and not ctl.autonomous:
                    ctl.set_autonomous(True)
                ctl.step(start, zero, self.dt)
        self._warm = True

    def _request_start(self) -> None:
        """Ask for the controller's pending start (once per configuration): its plain data to
        the outbox, ``("start_agent", AgentStart, model_id)``."""
        ctl = self.controller
        if not ctl.pending or self._requested == (self.model_id, ctl.generation):
            return
        self._requested, self._requested_at = (self.model_id, ctl.generation), self.cycles
        self.starts["requested"] += 1
        self.outbox.append(("start_agent", ctl.start_request(self._read().copy(), self.dt), self.model_id))

    def install_agent(self, start: AgentStart, model_id: int, payload: bytes | None,
                      error: str | None = None) -> bool:
        """Switch to the agent built for ``start`` (:func:`~teleprim.sharing.controller.dump_agent`'s
        ``payload``), between two cycles; False if it is stale (another model or
        configuration since) or failed to build (``error``: counted, the agent's axes stay at
        zero until the next start)."""
        if error is not None:
            self.starts["failed"] += 1
            self.counts["errors"] += 1
            self.last_error = error
            return False
        ctl = self.controller
        if model_id != self.model_id or not ctl.pending or start.generation != ctl.generation:
            self.starts["stale"] += 1
            return False
        agent = load_agent(payload, self.model) if payload is not None else None
        if not ctl.install(start, agent, self._read().copy()):
            self.starts["stale"] += 1
            return False
        self.starts["installed"] += 1
        self.starts["last_wait"] = (self.cycles - self._requested_at) * self.dt
        trial = self.trial
        if trial is not None and trial.awaiting_agent:  # its settings as a directly started agent's
            trial.settings = {**trial.settings, **ctl.settings()}
            trial.awaiting_agent = False
        return True

    # --- from outside ------------------------------------------------------------------------

    def command(self, values: Sequence[float], received: float | None = None, stamp: dict | None = None) -> bool:
        """Hold the operator's command (the server's receive time ``received``; the page's
        own ``stamp``, echoed in the state while the loop applies the command)."""
        ok = self._held.put(values, received, stamp)
        if ok:
            self.absent_operator = False
            if received is not None:
                self._latency.append(self.now() - received)
        return ok

    def _latency_stats(self) -> dict[str, float | None]:
        """From the server's receipt of a command to the loop taking it (s): median and
        99th percentile of the last :data:`LATENCY_WINDOW` commands, recomputed once a
        second."""
        if (self.cycles - self._latency_at) * self.dt >= 1.0 or self._latency_cache is None:
            lat = np.fromiter(self._latency, float)
            self._latency_cache = ({"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))}
                                   if lat.size else {"p50": None, "p99": None})
            self._latency_at = self.cycles
        return self._latency_cache

    def absent(self, absent: bool) -> None:
        """The operator is gone (``operator_lost``: the command dropped, every axis held) or
        back."""
        if absent:
            self._held.clear()
        self.absent_operator = bool(absent)

    def call(self, name: str, *args: Any) -> Any:
        """Run the control call ``name`` (:data:`CALLS`) between two cycles."""
        fn = CALLS.get(name)
        if fn is None:
            raise TeleprimError(f"console: unknown control call {name!r}")
        try:
            return fn(self, *args)
        finally:  # a call that changed the configuration asks for the agent's start now
            self._request_start()

    # --- the cycle ---------------------------------------------------------------------------

    def cycle(self) -> None:
        """One control cycle; never raises."""
        try:
            self._control()
        except Exception as exc:  # never let one cycle end the loop
            self.counts["errors"] += 1
            self.last_error = f"{type(exc).__name__}: {exc}".splitlines()[0]
            self._applied = None
            with contextlib.suppress(Exception):
                self.slave.step(self._zero, self.dt)
        self.cycles += 1

    def _control(self) -> None:
        slave, ctl, dt = self.slave, self.controller, self.dt
        t = self.cycles * dt
        pos = self._read()
        force = float(slave.contact_force)
        if self.absent_operator:
            self._applied = None
            step = ctl.hold(pos)
            self.counts["absent_cycles"] += 1
        else:
            now = self.now()
            if not self._held.fresh(now):
                self.counts["stale_cycles"] += 1
            command, self._applied = self._held.get_tagged(now)
            step = ctl.step(pos, command, dt)
        velocity = step.velocity
        if not np.all(np.isfinite(velocity)):  # the controller guarantees it; the slave gets only finite
            self.counts["nonfinite_steps"] += 1
            velocity = np.zeros(len(self._zero))
        # No command carries the peg out of the box the page draws (as `teleprim serve`'s).
        kept = self.workspace.clip(pos, velocity, dt)
        if not np.array_equal(kept, velocity):
            self.counts["workspace_clips"] += 1
        v = kept.tolist()
        p = pos.tolist()
        slave.step(v, dt)
        s, autonomous = float(step.s), bool(step.autonomous)
        v_op, v_ag = step.v_operator.tolist(), step.v_agent.tolist()
        if self.trial is not None:
            self.trial.add(t, s, p, v_op, v_ag, force, autonomous)
        if self.sampler.recording and not self.sampler.sample(t, p):
            self.outbox.append(("demo", *self.sampler.stop(), "length limit"))
        self._last = (t, p, v, v_op, v_ag, force, s, autonomous)
        if self.cycles % PUBLISH_EVERY == 0:
            self._every_publish(t, p, s)

    def _every_publish(self, t: float, p: list[float], s: float) -> None:
        ev = self.slave.events
        self._events = ev
        if math.isfinite(s):
            self._clock_samples.append((t, s))
        trial = self.trial
        if trial is None:
            return
        ctl = self.controller
        if (not ev.missed_holes and p[self._iy] > self.rig.plate_height) or (ctl.autonomous and ctl.finished()):
            self._end_trial(True)
        elif trial.n * self.dt >= MAX_TRIAL_SECONDS:
            self._end_trial(False)

    def _end_trial(self, finished: bool) -> dict[str, Any]:
        trial = self.trial
        if trial is None:
            raise TeleprimError("trial: no trial is running")
        self.trial = None
        trial.flush()
        ev = self._events = self.slave.events
        self._idle_counts = ([int(h) for h in ev.holes_inserted], int(ev.collisions), "last trial")
        self.outbox.append(("trial", {"index": trial.index, "mode": trial.mode, "settings": trial.settings,
                                      "study": trial.study, "finished": finished, "n": trial.n,
                                      "events": self.slave.events}))
        return {"trial": trial.index, "finished": finished}

    # --- what it publishes -------------------------------------------------------------------

    def snapshot(self) -> dict[str, Any]:
        """The loop's part of ``state()`` (plain data)."""
        t, p, v, v_op, v_ag, force, s, autonomous = self._last
        names, ctl, trial = self.names, self.controller, self.trial
        holes, collisions, counted = self.segment_counts()
        samples = self._clock_samples
        rate = None
        if len(samples) >= 2 and samples[-1][0] > samples[0][0]:
            rate = (samples[-1][1] - samples[0][1]) / (samples[-1][0] - samples[0][0])
        return {
            "t": t, "trial_time": (t - trial.t0) if trial is not None else None,
            "position": dict(zip(names, p, strict=True)), "velocity": dict(zip(names, v, strict=True)),
            "v_operator": dict(zip(names, v_op, strict=True)), "v_agent": dict(zip(names, v_ag, strict=True)),
            "force": force, "mode": ctl.mode.name,
            "gamma": dict(zip(names, np.asarray(ctl.gamma, float).tolist(), strict=True)),
            "operator_axes": list(ctl.operator_axes), "autonomous": autonomous,
            "clock": {"s": s if math.isfinite(s) else None, "rate": rate},
            "holes_inserted": holes, "collisions": collisions, "counts_of": counted,
            "recording": self.sampler.recording,
            "trial": {"running": trial is not None, "index": trial.index if trial is not None else self.trials},
            "operator_present": not self.absent_operator,
            # The stamp of the operator's command the cycle of `position` applied (None: none
            # fresh): the page's own clock, so that it can tell how old its state is.
            "command": self._applied,
            "stats": self.stats(),
        }

    def stats(self) -> dict[str, Any]:
        p = self.pacer
        paced = p.cycles if p is not None else 0
        return {"cycles": int(self.cycles), "overruns": int(p.overruns) if p is not None else 0,
                "overrun_fraction": p.overruns / paced if p is not None and paced else 0.0,
                "real_time_factor": float(p.real_time_factor()) if p is not None and paced else None,
                "lateness": float(p.lateness()) if p is not None else 0.0,
                "max_lateness": float(p.max_lateness) if p is not None else 0.0,
                "skipped": float(p.skipped) if p is not None else 0.0,
                # Episodes of overrun cycles by what made their first cycle late (Pacer.causes):
                # only "cpu" is the loop's own cost.
                "overrun_causes": dict(p.causes) if p is not None else dict.fromkeys(OVERRUN_CAUSES, 0),
                "max_work_cpu": float(p.max_work_cpu) if p is not None else 0.0,
                "rejected_commands": int(self._held.rejected), "accepted_commands": int(self._held.accepted),
                **self.counts, "last_error": self.last_error, "scheduling": self.scheduling,
                "command_latency": self._latency_stats(),
                "agent_starts": {**self.starts, "pending": bool(self.controller.pending)}}


# --- the control calls (run between two cycles) -------------------------------------------------

def _call_mode(core: LoopCore, mode: str) -> dict:
    axes = core.operator_axes if MODES[mode].needs_operator_axes else None
    core.controller.configure(mode=mode, operator_axes=axes)
    return {}


def _call_authority(core: LoopCore, gamma: dict[str, float]) -> dict:
    ctl = core.controller
    merged = dict(zip(core.names, np.asarray(ctl.gamma, float).tolist(), strict=True))
    merged.update({a: float(g) for a, g in gamma.items()})
    # gamma 1 hands an axis to the operator (its clock evidence, in agent-sync); the others
    # stay the agent's, the operator's command blended in by their gamma.
    axes = tuple(n for n in core.names if merged[n] == 1.0)
    if ctl.mode.needs_operator_axes:
        if not axes:
            raise TeleprimError(f"authority: mode {ctl.mode.name} needs at least one operator axis (gamma 1)")
        ctl.configure(operator_axes=axes, gamma=merged)
        core.operator_axes = axes
    else:
        ctl.configure(gamma=merged)
    return {}


def _call_autonomy(core: LoopCore, on: bool) -> dict:
    core.controller.set_autonomous(bool(on))
    return {"autonomous": bool(on)}


def _call_trial_start(core: LoopCore, study: bool = False, mode: str | None = None) -> dict:
    """A trial from where the peg is (``mode``: first switch to it, autonomy off; the
    study's trials also start at the start position)."""
    if core.trial is not None:
        raise TeleprimError("trial: a trial is running; stop it first")
    if mode is not None:
        ctl = core.controller
        if ctl.autonomous:
            ctl.set_autonomous(False)
        _call_mode(core, mode)
    core._put_slave(core.start_position if study else core._read().copy())
    core.trials += 1
    settings = {"dt": core.dt, "velocity_limit": core.velocity_limit, "command_timeout": core.command_timeout,
                "operator": "console", **core.controller.settings()}
    core.trial = _TrialRecord(len(core.names), core.cycles * core.dt, core.trials, core.controller.mode.name,
                              settings, study, core.outbox)
    core.trial.awaiting_agent = bool(core.controller.pending)
    return {"trial": core.trials}


def _call_trial_stop(core: LoopCore) -> dict:
    return core._end_trial(False)


def _call_trial_end_quietly(core: LoopCore) -> dict:
    return core._end_trial(False) if core.trial is not None else {}


def _call_trial_reset(core: LoopCore) -> dict:
    if core.trial is not None:
        core._end_trial(False)
    core._put_slave(core.start_position)
    core._idle_counts = ([], 0, None)
    return {"position": core.start_position.tolist()}


def _call_record_start(core: LoopCore) -> dict:
    core.sampler.start(core.cycles * core.dt)
    core._begin_recording_counts()
    return {"recording": True}


def _call_record_stop(core: LoopCore) -> tuple[np.ndarray, np.ndarray, list[int], int]:
    """The sampled demo (t, X) and the recording's holes and collisions."""
    holes, collisions, _ = core.segment_counts()
    return (*core.sampler.stop(), holes, collisions)


def _call_record_drop(core: LoopCore) -> bool:
    """Drop a running recording; whether there was one."""
    if not core.sampler.recording:
        return False
    core.sampler.stop()
    return True


def _call_model(core: LoopCore, model_dict: dict, model_id: int) -> dict:
    from teleprim.learning.model import Primitive

    core._install(Primitive.from_dict(model_dict), model_id)
    # The first model of a session begun without one: its kernels load now, once (the
    # loop pauses for it here, between two cycles, as it did before the first start).
    core.warm_up()
    return {}


#: The control calls by name: what a link may ask of the core between two cycles.
CALLS: dict[str, Callable[..., Any]] = {
    "mode": _call_mode, "authority": _call_authority, "autonomy": _call_autonomy,
    "trial_start": _call_trial_start, "trial_stop": _call_trial_stop, "trial_end": _call_trial_end_quietly,
    "trial_reset": _call_trial_reset, "record_start": _call_record_start, "record_stop": _call_record_stop,
    "record_drop": _call_record_drop, "model": _call_model,
}


# --- links: how the session reaches its core ------------------------------------------------------

def _one_line(exc: BaseException) -> str:
    """A refusal's own message; anything else as ``Type: message`` on one line."""
    return str(exc) if isinstance(exc, TeleprimError) else f"{type(exc).__name__}: {exc}".splitlines()[0]


class _LoopClosed(Exception):
    """The session asked the loop process to end."""


def _loop_handlers(core: LoopCore, send: Callable[[tuple], None]) -> dict[str, Callable[[tuple], None]]:
    """What the loop process does with each kind of message from the session."""

    def command(msg: tuple) -> None:
        core.command(msg[1], msg[2], msg[3])

    def absent(msg: tuple) -> None:
        core.absent(msg[1])

    def call(msg: tuple) -> None:
        try:
            reply = ("reply", msg[1], True, core.call(msg[2], *msg[3]))
        except Exception as exc:  # answered to the caller; the loop goes on
            reply = ("reply", msg[1], False, _one_line(exc))
        # What the call put out (a trial it ended) reaches the session before the reply
        # does, so the caller finds it handled; and the state after the call.
        while core.outbox:
            send(core.outbox.popleft())
        send(("snap", core.snapshot()))
        send(reply)

    def agent(msg: tuple) -> None:
        core.install_agent(*msg[1:])

    def close(msg: tuple) -> None:
        raise _LoopClosed

    return {"command": command, "absent": absent, "call": call, "agent": agent, "close": close}


def _loop_process(config: dict[str, Any], conn: Any) -> None:
    """The loop process: a :class:`LoopCore` paced at its period until told to close.

    Messages in (``conn``): ``("command", values, received)``, ``("absent", bool)``,
    ``("call", id, name, args)``, ``("agent", start, model_id, payload, error)``,
    ``("close",)``. Out: ``("ready", snapshot)`` or ``("failed", message)``, ``("snap",
    snapshot)`` every :data:`PUBLISH_EVERY` cycles, ``("reply", id, ok, value)``, and the
    core's outbox (``("rows", index, block)``, ``("trial", info)``, ``("demo", t, X, why)``,
    ``("start_agent", start, model_id)``).
    """
    worker_signals()  # the server handles Ctrl-C and closes us
    try:
        core = LoopCore(config)
    except Exception as exc:
        conn.send(("failed", _one_line(exc)))
        return
    core.warm_up()
    core.scheduling = real_time_priority(LOOP_PRIORITY)
    pacer = Pacer(core.dt)
    core.pacer = pacer
    conn.send(("ready", core.snapshot()))
    while core.outbox:  # the first model's start
        conn.send(core.outbox.popleft())
    poll, recv, send = conn.poll, conn.recv, conn.send
    handlers = _loop_handlers(core, send)
    pacer.start()
    window_start, overruns_before = 0, 0
    while True:
        try:
            while poll():
                msg = recv()
                handler = handlers.get(msg[0]) if isinstance(msg, tuple) and msg else None
                if handler is None:  # counted, never fatal
                    core.counts["unknown_messages"] += 1
                    continue
                handler(msg)
        except _LoopClosed:
            return
        core.cycle()
        while core.outbox:
            send(core.outbox.popleft())
        if core.cycles % PUBLISH_EVERY == 0:
            send(("snap", core.snapshot()))
        pacer.wait()
        if pacer.cycles - window_start >= DEMOTE_WINDOW:
            # A real-time process that cannot keep up would catch up back to back and
            # starve the rest of its core: back to normal scheduling then.
            if pacer.overruns - overruns_before > DEMOTE_FRACTION * DEMOTE_WINDOW and core.scheduling == "fifo":
                core.scheduling = normal_priority()
            window_start, overruns_before = pacer.cycles, pacer.overruns


class _ProcessLink:
    """The core in a spawned process, over a pipe; a reader thread hands what comes out to
    ``deliver(message)``."""

    def __init__(self, config: dict[str, Any], deliver: Callable[[tuple], None]) -> None:
        self._deliver = deliver
        # spawn: a forked child of the server would inherit its threads' locks in whatever
        # state they were, and its asyncio loop.
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self._process = ctx.Process(target=_loop_process, args=(config, child), daemon=True,
                                    name="teleprim-console-loop")
        self._send_lock = threading.Lock()
        self._ids = itertools.count()
        self._replies: dict[int, Future] = {}
        self._ready: Future = Future()
        self.errors = 0  # messages from the loop that could not be handled
        self.last_error: str | None = None
        self._process.start()
        child.close()
        self._reader = threading.Thread(target=self._read, name="teleprim-console-reader", daemon=True)
        self._reader.start()
        try:
            first = self._ready.result(timeout=START_TIMEOUT)
        except TimeoutError:
            self.close()
            raise TeleprimError(f"console: the loop process did not start within {START_TIMEOUT:g} s") from None
        except TeleprimError:
            self.close()
            raise
        deliver(("snap", first))

    def _read(self) -> None:
        own: dict[str, Callable[[tuple], None]] = {
            "reply": self._on_reply, "ready": self._on_ready, "failed": self._on_failed}
        try:
            while True:
                msg = self._conn.recv()
                try:
                    own.get(msg[0], self._deliver)(msg)
                except Exception as exc:  # one bad message must not end the reader
                    self.errors += 1
                    self.last_error = _one_line(exc)
        except (EOFError, OSError):
            pass
        finally:
            if not self._ready.done():
                self._ready.set_exception(TeleprimError("console: the loop process ended before it was ready"))
            for fut in list(self._replies.values()):
                if not fut.done():
                    fut.set_result((False, "console: the loop process has ended"))

    def _on_reply(self, msg: tuple) -> None:
        fut = self._replies.pop(msg[1], None)
        if fut is not None:
            fut.set_result(msg[2:])

    def _on_ready(self, msg: tuple) -> None:
        self._ready.set_result(msg[1])

    def _on_failed(self, msg: tuple) -> None:
        self._ready.set_exception(TeleprimError(f"console: the loop could not start: {msg[1]}"))

    def _send(self, msg: tuple) -> None:
        with self._send_lock:
            try:
                self._conn.send(msg)
            except (OSError, ValueError):
                raise TeleprimError("console: the loop process has ended") from None

    def command(self, values: list[float], received: float, stamp: dict | None = None) -> None:
        self._send(("command", values, received, stamp))

    def absent(self, absent: bool) -> None:
        self._send(("absent", absent))

    def install_agent(self, start: AgentStart, model_id: int, payload: bytes | None, error: str | None) -> None:
        self._send(("agent", start, model_id, payload, error))

    def call(self, name: str, *args: Any) -> Any:
        key = next(self._ids)
        fut: Future = Future()
        self._replies[key] = fut
        self._send(("call", key, name, args))
        try:
            ok, value = fut.result(timeout=CALL_TIMEOUT)
        except TimeoutError:
            self._replies.pop(key, None)
            raise TeleprimError("console: the control loop did not answer in time") from None
        if not ok:
            raise TeleprimError(value)
        return value

    @property
    def alive(self) -> bool:
        return self._process.is_alive()

    def close(self) -> None:
        with contextlib.suppress(TeleprimError):
            self._send(("close",))
        self._process.join(timeout=5)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout=5)
        with contextlib.suppress(OSError):
            self._conn.close()
        self._reader.join(timeout=5)


class _LocalLink:
    """The core in this process, run by :meth:`SteppedSession.run` in its caller's thread.
    A call from another thread (the learn job's monitor) waits for the next cycle."""

    def __init__(self, core: LoopCore, deliver: Callable[[tuple], None]) -> None:
        self.core = core
        self._deliver = deliver
        self._owner = threading.get_ident()
        self._queued: deque[tuple[Callable[[], Any], Future]] = deque()
        self.alive = True
        self.errors = 0
        self.last_error: str | None = None

    def command(self, values: list[float], received: float, stamp: dict | None = None) -> None:
        self.core.command(values, received, stamp)

    def absent(self, absent: bool) -> None:
        self.core.absent(absent)

    def install_agent(self, start: AgentStart, model_id: int, payload: bytes | None, error: str | None) -> None:
        self.core.install_agent(start, model_id, payload, error)

    def call(self, name: str, *args: Any) -> Any:
        if threading.get_ident() == self._owner:
            out = self.core.call(name, *args)
            self.flush()
            return out
        fut: Future = Future()
        self._queued.append((lambda: self.core.call(name, *args), fut))
        try:
            return fut.result(timeout=60)
        except TimeoutError:
            raise TeleprimError("console: the stepped session was not run") from None

    def cycle(self) -> None:
        while self._queued:
            fn, fut = self._queued.popleft()
            try:
                fut.set_result(fn())
            except Exception as exc:
                fut.set_exception(exc)
        core = self.core
        if core.outbox:  # a start a queued call asked for is built before the cycle
            self.flush()
        core.cycle()
        if core.cycles % PUBLISH_EVERY == 0 or core.outbox:
            self.flush()

    def flush(self) -> None:
        core = self.core
        while core.outbox:
            self._deliver(core.outbox.popleft())
        self._deliver(("snap", core.snapshot()))

    def close(self) -> None:
        self.alive = False


# --- the session -----------------------------------------------------------------------------------

class ConsoleSession:
    """A live shared-teleoperation session: slave, agent, operator commands, trials,
    recording, learning and the user study.

    Parameters
    ----------
    rig : Rig
    model : Primitive, optional
        The agent's model; without one the operator drives every axis (human-only) until a
        model is learned.
    data_dir : Path, optional
        Where demos, the learned model and study results are written; without one, recording,
        learning and the study are refused.
    dt : float
        Control period (s), also the physics step.
    velocity_limit : float
        Bound on commanded speeds (model units/s), as ``teleprim simulate``'s.
    command_timeout : float
        Age (s) beyond which the operator's held command counts as zero.
    slave : str
        A name of :data:`teleprim.sim.registry.SLAVES`.
    start : array, shape (n_dofs,), optional
        Where the peg starts (and returns on ``trial reset``); default :func:`default_start`.
    agent_clock : str, optional
        The agent-synchronized mode's clock setting, a name in
        :data:`teleprim.sharing.clocks.CLOCKS` (default: the agent's own).
    agent_clock_settings : dict, optional
        The clock's own settings over that one's (``--clock-option``), checked by name, and by
        value on ``model`` when one is given; the real-time loop's
        (:func:`~teleprim.sharing.clocks.real_time`) go over them.

    Raises
    ------
    TeleprimError
        If the model's DOFs are not the rig's axes, or an argument is out of range.
    """

    def __init__(self, rig: Rig, model: Any = None, data_dir: Path | None = None, *, dt: float = 1e-3,
                 velocity_limit: float = VELOCITY_LIMIT, command_timeout: float = 0.1, slave: str = "mujoco",
                 start: np.ndarray | None = None, agent_clock: str | None = None,
                 agent_clock_settings: dict[str, Any] | None = None) -> None:
        if not isinstance(rig, Rig):
            raise TeleprimError(f"console: rig must be a Rig, got {type(rig).__name__}")
        for name, value, hi in (("dt", dt, 0.01), ("velocity_limit", velocity_limit, 1e6),
                                ("command_timeout", command_timeout, 10.0)):
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value)
                                               and 0 < value <= hi):
                raise TeleprimError(f"console: {name} must be a number in (0, {hi:g}], got {value!r}")
        if not isinstance(slave, str):
            raise TeleprimError(f"console: slave must be a name, got {type(slave).__name__}")
        slave_factory(slave)  # an unknown name is refused here
        if agent_clock is not None:
            clock_options(agent_clock)  # so is an unknown clock setting
        agent_clock_settings = check_clock_settings(agent_clock_settings)
        self.rig = rig
        self.names: tuple[str, ...] = dof_names(rig, model)
        axes = sorted((*rig.plane_axes, rig.insert_axis))
        if sorted(self.names) != axes:
            raise TeleprimError(f"console: the model's DOFs {list(self.names)} are not the rig's axes {axes}")
        D = len(self.names)
        if start is None:
            self.start_position = default_start(rig, self.names, model)
        else:
            self.start_position = np.asarray(start, dtype=float).reshape(-1)
            if self.start_position.shape != (D,) or not np.isfinite(self.start_position).all():
                raise TeleprimError(f"console: start must be {D} finite numbers, got {start!r}")
        self.data_dir = Path(data_dir) if data_dir is not None else None
        self.dt = float(dt)
        self.velocity_limit = float(velocity_limit)
        self.command_timeout = float(command_timeout)
        self.model: Any = model
        self._config = {"rig": rig.to_dict(), "model": _model_dict(model), "dt": self.dt,
                        "velocity_limit": self.velocity_limit, "command_timeout": self.command_timeout,
                        "slave": slave, "start": self.start_position.tolist(),
                        "operator_axes": ["y"] if "y" in self.names else [self.names[0]],
                        "agent_clock": agent_clock, "agent_clock_settings": agent_clock_settings}
        if model is not None:  # the settings' values, before the loop builds an agent with them
            check_clock_values(model, self._config["operator_axes"], agent_clock, agent_clock_settings)
        # The server's side of the command check (the loop checks again): refused commands
        # are counted here, before they cross to the loop.
        self._check = HeldCommand(D, timeout=self.command_timeout)
        self._snap: dict[str, Any] | None = None
        self.last_trial: SessionResult | None = None
        self._last_trial: dict[str, Any] | None = None
        self.recorder = DemoRecorder(self.data_dir, rig, self.names)
        self._demos = self.recorder.count
        self._record_note: str | None = None
        self.learn = LearnJob(self._model_learned)
        self.study: StudyPlan | None = None
        self._jobs = ThreadPoolExecutor(max_workers=1, thread_name_prefix="teleprim-console-job")
        self._pending: list[Future] = []
        # The agents' starts are built here, off the loop (its process never pauses for
        # one), for the loop's copy of each model: the model as the loop rebuilt it from
        # its dict, so that both sides hold the same numbers.
        self._starter: Any = ThreadPoolExecutor(max_workers=1, thread_name_prefix="teleprim-console-start")
        self._start_models: dict[int, Any] = {}
        self._model_ids = itertools.count(1)
        if model is not None:
            self._start_models[0] = _loop_model(_model_dict(model))
        self._latest_start: tuple[int, int] | None = None
        self._link: Any = None
        self._closed = False
        self._rows: dict[int, list[np.ndarray]] = {}  # the running trial's blocks, by trial index
        self._delivered: dict[str, Callable[[tuple], None]] = {
            "snap": self._on_snap, "rows": self._on_rows, "trial": self._on_trial_ended,
            "demo": self._on_demo_limit, "start_agent": self._on_start_agent}
        self._handlers: dict[str, Callable[[dict], dict]] = {
            "mode": self._on_mode, "authority": self._on_authority, "autonomy": self._on_autonomy,
            "trial": self._on_trial, "record": self._on_record, "learn": self._on_learn,
            "study": self._on_study, "ping": self._on_ping}
        self._trial_actions: dict[str, Callable[[], dict]] = {
            "start": self._trial_start, "stop": self._trial_stop, "reset": self._trial_reset}
        self._record_actions: dict[str, Callable[[], dict]] = {
            "start": self._record_start, "stop": self._record_stop, "discard": self._record_discard}
        self._study_actions: dict[str, Callable[[dict], dict]] = {
            "start": self._study_start, "next": self._study_next, "abort": self._study_abort}

    # --- the loop ----------------------------------------------------------------------------

    def _deliver(self, msg: tuple) -> None:
        """What the loop sends out (the link's reader thread, or the stepped run)."""
        self._delivered[msg[0]](msg)

    def start(self) -> None:
        """Start the real-time loop (its own process); returns once it runs.

        Raises
        ------
        TeleprimError
            If the session was closed or started already, or the loop could not start.
        """
        if self._closed:
            raise TeleprimError("console: the session is closed")
        if self._link is not None:
            raise TeleprimError("console: the session's loop is running already")
        self._link = _ProcessLink(self._config, self._deliver)

    def close(self) -> None:
        """Stop the loop (and a running learn job) and wait for them; idempotent. A Ctrl-C
        while it runs (the second of a user who pressed it twice) is ignored: the loop
        process and the workers are stopped whatever."""
        if self._closed:
            return
        self._closed = True
        with _sigint_ignored():
            self.learn.cancel()
            self._starter.shutdown(wait=True, cancel_futures=True)
            if self._link is not None:
                self._link.close()
            self._jobs.shutdown(wait=True)

    def __enter__(self) -> ConsoleSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _core(self) -> Any:
        if self._closed:
            raise TeleprimError("console: the session is closed")
        if self._link is None:
            raise TeleprimError("console: the session's loop is not started")
        return self._link

    def _call(self, name: str, *args: Any) -> Any:
        return self._core().call(name, *args)

    # --- commands from the server ------------------------------------------------------------

    def operator_command(self, velocity: Sequence[float], stamp: dict | None = None) -> bool:
        """Hold the operator's velocity command (model units/s per DOF, in :attr:`names`
        order) until the next one or until it is ``command_timeout`` old. Thread-safe.
        ``stamp`` (the page's ``{"seq", "sent"}``, plain data) is the state's ``command``
        while the loop applies this command.

        Returns
        -------
        bool
            False (and counted) if it is not ``len(names)`` finite numbers, or no loop runs.
        """
        received = time.monotonic()
        if not self._check.put(velocity, received):
            return False
        link = self._link
        if link is None or self._closed:
            return False
        try:
            link.command([float(v) for v in velocity], self._stamp(received), stamp)
        except TeleprimError:
            return False
        return True

    def _stamp(self, received: float) -> float:
        """The time base of the loop's commands (the machine's monotonic clock)."""
        return received

    def operator_present(self) -> None:
        """An operator has connected: its (stale, hence zero) command drives its axes from
        now on, and the agent steps again."""
        with contextlib.suppress(TeleprimError):
            self._core().absent(False)

    def operator_lost(self) -> None:
        """The operator's connection closed: the held command is dropped, every axis stops
        and the agent's clock holds until the next command."""
        with contextlib.suppress(TeleprimError):
            self._core().absent(True)

    def handle(self, message: dict) -> dict:
        """Carry out a validated control message (every type but ``command``).

        Returns
        -------
        dict
            ``{"ok": True, ...}``.

        Raises
        ------
        TeleprimError
            If the message is not possible now (the server sends it back).
        """
        kind = message.get("type") if isinstance(message, dict) else None
        handler = self._handlers.get(kind) if isinstance(kind, str) else None
        if handler is None:
            raise TeleprimError(f"console: unknown message type {kind!r}")
        if kind != "ping":
            self.operator_present()  # only the operator sends control messages
        return {"ok": True, **handler(message)}

    # --- handlers ----------------------------------------------------------------------------

    def _on_ping(self, message: dict) -> dict:
        return {"t": message.get("t")}

    def _no_study(self, what: str) -> None:
        if self.study is not None and not self.study.done:
            raise TeleprimError(f"{what}: the study sets it; abort the study first")

    def _on_mode(self, message: dict) -> dict:
        self._no_study("mode")
        mode = message.get("mode")
        if not isinstance(mode, str) or mode not in MODES:
            raise TeleprimError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        self._call("mode", mode)
        return {"mode": mode}

    def _on_authority(self, message: dict) -> dict:
        self._no_study("authority")
        gamma = message.get("gamma")
        if not isinstance(gamma, dict) or not gamma:
            raise TeleprimError("authority: gamma must be an object {axis: value in [0, 1]}")
        for axis, g in gamma.items():
            if axis not in self.names:
                raise TeleprimError(f"authority: {axis!r} is not one of the DOFs {list(self.names)}")
            if isinstance(g, bool) or not isinstance(g, (int, float)) or not 0.0 <= g <= 1.0:
                raise TeleprimError(f"authority: gamma of {axis} must be a number in [0, 1], got {g!r}")
        self._call("authority", {a: float(g) for a, g in gamma.items()})
        return {"gamma": {a: float(g) for a, g in gamma.items()}}

    def _on_autonomy(self, message: dict) -> dict:
        on = message.get("on")
        if not isinstance(on, bool):
            raise TeleprimError(f"autonomy: on must be true or false, got {on!r}")
        return self._call("autonomy", on)

    def _action(self, table: dict[str, Callable], message: dict, what: str) -> Callable:
        action = message.get("action")
        fn = table.get(action) if isinstance(action, str) else None
        if fn is None:
            raise TeleprimError(f"{what}: action must be one of {', '.join(table)}, got {action!r}")
        return fn

    def _on_trial(self, message: dict) -> dict:
        return self._action(self._trial_actions, message, "trial")()

    def _on_record(self, message: dict) -> dict:
        return self._action(self._record_actions, message, "record")()

    def _on_study(self, message: dict) -> dict:
        return self._action(self._study_actions, message, "study")(message)

    def _on_learn(self, message: dict) -> dict:
        kind, components = message.get("kind"), message.get("components")
        if kind is not None and kind not in ("rhythmic", "discrete"):
            raise TeleprimError(f"learn: kind must be rhythmic or discrete, got {kind!r}")
        if components is not None and (isinstance(components, bool) or not isinstance(components, int)):
            raise TeleprimError(f"learn: components must be an integer, got {components!r}")
        if self._snap is not None and self._snap["recording"]:
            raise TeleprimError("learn: stop the recording first")
        return self.learn.start(self.data_dir, kind, components)

    # --- trials ------------------------------------------------------------------------------

    def _trial_start(self) -> dict:
        return self._call("trial_start")

    def _trial_stop(self) -> dict:
        out = self._call("trial_stop")
        self._wait_jobs()
        return {**out, "metrics": self.last_trial.metrics() if self.last_trial is not None else None}

    def _trial_reset(self) -> dict:
        out = self._call("trial_reset")
        self._wait_jobs()
        return out

    def _on_rows(self, msg: tuple) -> None:
        self._rows.setdefault(msg[1], []).append(msg[2])

    def _on_trial_ended(self, msg: tuple) -> None:
        """(The link's reader.) A trial has ended: its record and study row, off the reader."""
        info = msg[1]
        blocks = self._rows.pop(info["index"], [])
        self._submit(lambda: self._finish_trial(info, blocks))

    def _finish_trial(self, info: dict[str, Any], blocks: list[np.ndarray]) -> None:
        D, model = len(self.names), self.model
        R = np.concatenate(blocks) if blocks else np.empty((0, 4 + 3 * D))
        if R.shape[0] != info["n"]:
            raise TeleprimError(f"console: trial {info['index']} lost rows ({R.shape[0]} of {info['n']})")
        result = SessionResult(
            t=R[:, 0].copy(), s=R[:, 1].copy(), X=R[:, 2:2 + D].copy(), v_operator=R[:, 2 + D:2 + 2 * D].copy(),
            v_agent=R[:, 2 + 2 * D:2 + 3 * D].copy(), force=R[:, 2 + 3 * D].copy(),
            autonomous=R[:, 3 + 3 * D].astype(bool), names=self.names, mode=info["mode"], events=info["events"],
            execution_time=float(R.shape[0] * self.dt), settings=info["settings"],
            learned_rate=abs(float(model.phase.rate(model.phase.start))) if model is not None else 0.0,
            operator_only=info["mode"] == "human-only", cyclic=bool(model is not None and cyclic(model)))
        self.last_trial = result
        ev = result.events
        self._last_trial = {"index": info["index"], "mode": result.mode, "execution_time": result.execution_time,
                            "holes_inserted": [int(h) for h in ev.holes_inserted], "collisions": int(ev.collisions),
                            "success": bool(ev.success), "finished": bool(info["finished"])}
        if self.data_dir is not None and result.t.size:
            try:
                csv_path, mcap_path = save_trial(self.data_dir, result, self.rig)
                self._last_trial["files"] = [str(csv_path), str(mcap_path)]
            except TeleprimError as exc:  # shown on the page; the trial stays in last_trial
                self._last_trial["save_error"] = str(exc)
        plan = self.study
        if plan is not None and not plan.done and info["study"]:
            plan.record(result, bool(info["finished"]))
            if plan.done and self.data_dir is not None:
                try:
                    plan.output = write_study(plan, self.rig, self.data_dir)
                    plan.pooled = write_pooled_study(self.data_dir, self.rig)
                except TeleprimError as exc:  # shown on the page; and the caller's reply
                    plan.error = str(exc)
                    raise

    def _submit(self, fn: Callable[[], Any]) -> None:
        self._pending = [f for f in self._pending if not f.done()]
        self._pending.append(self._jobs.submit(fn))

    def _wait_jobs(self) -> None:
        """Wait for the work handed off the loop (trials' records, the study's files), after
        a call that may have ended a trial; re-raise what failed."""
        while self._pending:
            self._pending.pop(0).result(timeout=120)

    # --- recording ---------------------------------------------------------------------------

    def _record_start(self) -> dict:
        if self.learn.running:
            raise TeleprimError("record: a learn job is running")
        self.recorder.check_start()
        self._record_note = None
        return self._call("record_start")

    def _record_stop(self) -> dict:
        t, X, holes, collisions = self._call("record_stop")
        path = self.recorder.save(t, X)
        self._demos = self.recorder.count
        return {"recording": False, "demo": str(path), "demos": self._demos, "holes_inserted": holes,
                "collisions": collisions}

    def _on_demo_limit(self, msg: tuple) -> None:
        """(The link's reader.) The loop stopped a recording at its length limit: save it."""
        def save() -> None:
            try:
                path = self.recorder.save(msg[1], msg[2])
                self._record_note = f"{path.name} saved: {msg[3]}"
            except TeleprimError as exc:
                self._record_note = str(exc)
            self._demos = self.recorder.count
        self._submit(save)

    def _record_discard(self) -> dict:
        if self._call("record_drop"):
            return {"recording": False, "discarded": None, "demos": self._demos}
        path = self.recorder.discard()
        self._demos = self.recorder.count
        return {"recording": False, "discarded": str(path), "demos": self._demos}

    # --- models ------------------------------------------------------------------------------

    def _model_learned(self, model: Any) -> None:
        """(The learn job's monitor thread.) The new model into the loop, then the session."""
        if tuple(model.names) != self.names:
            raise TeleprimError(f"learn: the model's DOFs {list(model.names)} differ from the session's "
                                f"{list(self.names)}")
        data = _model_dict(model)
        model_id = next(self._model_ids)
        self._start_models = {model_id: _loop_model(data)}  # an older model's start is stale now
        self._call("model", data, model_id)
        self.model = model

    # --- the agent's starts ------------------------------------------------------------------

    def _on_start_agent(self, msg: tuple) -> None:
        """(The link's reader.) The loop asks for an agent's start: built here, sent back."""
        start, model_id = msg[1], msg[2]
        self._latest_start = (model_id, start.generation)
        self._starter.submit(self._build_start, start, model_id)

    def _build_start(self, start: AgentStart, model_id: int) -> None:
        if self._latest_start != (model_id, start.generation) or self._closed:
            return  # a newer start was asked for: this one would be refused
        link = self._link
        model = self._start_models.get(model_id)
        if model is None or link is None:
            return
        try:
            payload, error = dump_agent(start.build(model), model), None
        except Exception as exc:  # the loop counts it; its agent axes stay at zero
            payload, error = None, f"console: the agent could not start: {_one_line(exc)}"
        with contextlib.suppress(TeleprimError):
            link.install_agent(start, model_id, payload, error)

    # --- the study ---------------------------------------------------------------------------

    def _available(self, mode: str) -> bool:
        return self.model is not None or mode == "human-only"

    def _study_start(self, message: dict) -> dict:
        if self.study is not None and not self.study.done:
            raise TeleprimError("study: a study is running; abort it first")
        plan = start_study(self.data_dir, message.get("subject"), message.get("trials"),
                           message.get("modes", ["human-only", "human-sync", "agent-sync"]), self._available)
        snap = self._snap or {}
        plan.operator_axes = tuple(a for a, g in snap.get("gamma", {}).items() if g == 1.0) or ("y",)
        self._call("trial_end")
        self._wait_jobs()
        self.study = plan
        self._begin_study_trial(plan)
        return {"study": plan.to_state()}

    def _begin_study_trial(self, plan: StudyPlan) -> None:
        self._call("trial_start", True, plan.mode)

    def _study_next(self, message: dict) -> dict:
        plan = self.study
        if plan is None:
            raise TeleprimError("study: no study is running")
        if plan.done:
            raise TeleprimError(f"study: done; the results are in {plan.output}")
        self._call("trial_end")
        self._wait_jobs()
        if not plan.done:
            self._begin_study_trial(plan)
        return {"study": plan.to_state()}

    def _study_abort(self, message: dict) -> dict:
        if self.study is None:
            raise TeleprimError("study: no study is running")
        self.study = None
        self._call("trial_end")
        self._wait_jobs()
        return {"study": None}

    # --- what the page reads -----------------------------------------------------------------

    def _on_snap(self, msg: tuple) -> None:
        self._snap = msg[1]

    def state(self) -> dict[str, Any]:
        """A JSON-able snapshot of the session (the fields of ``console_protocol.md``);
        answers at once, from the loop's latest snapshot."""
        snap = self._snap
        if snap is None:
            raise TeleprimError("console: the session's loop is not started")
        model, study = self.model, self.study
        learned = abs(float(model.phase.rate(model.phase.start))) if model is not None else None
        return {
            **snap,
            "force_threshold": FORCE_THRESHOLD,
            "clock": {**snap["clock"], "learned_rate": learned},
            "n_holes": self.rig.n_holes,
            "demos": self._demos, "record_note": self._record_note,
            "trial": {**snap["trial"], "last": self._last_trial},
            "learn": self.learn.status.to_dict(),
            "study": study.to_state() if study is not None else None,
            "operator_connected": snap["operator_present"], "watchers": 0,
            "stats": self.stats(),
        }

    def stats(self) -> dict[str, Any]:
        """Loop health: cycles, overruns (and their fraction), real-time factor, the latest
        and largest lateness (s), time skipped after a stall, refused commands (here and in
        the loop), stale and absent cycles, caught errors, the loop's scheduling policy,
        the command latency (the server's receipt of a command to the loop taking it,
        ``command_latency.p50``/``p99`` in s), whether the loop is alive, and messages from
        the loop this side could not handle."""
        snap, link = self._snap, self._link
        base = dict(snap["stats"]) if snap is not None else {}
        return {**base, "refused_commands": int(self._check.rejected),
                "loop_alive": bool(link is not None and link.alive and not self._closed),
                "session_errors": int(link.errors) if link is not None else 0}

    def scene(self) -> dict[str, Any]:
        """What the page draws, fixed per rig: plate, holes, peg, workspace, start, cameras
        (coordinates in :attr:`names` order, model units)."""
        return scene(self.rig, self.names, self.start_position, self.velocity_limit, self.model)


@contextlib.contextmanager
def _sigint_ignored() -> Any:
    """SIGINT ignored inside (in the main thread; elsewhere signals do not arrive anyway)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _loop_model(data: dict[str, Any] | None) -> Any:
    """The model the loop process builds from ``data`` (:func:`_model_dict`)."""
    from teleprim.learning.model import Primitive

    return Primitive.from_dict(data) if data is not None else None


class _AtOnce:
    """An executor that runs what it is given at once, in the caller's thread (a stepped
    session's agent starts: no cycle runs without its agent)."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> None:
        fn(*args)

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        """Nothing runs in the background."""


def _model_dict(model: Any) -> dict[str, Any] | None:
    from teleprim.io import json_ready

    return json_ready(model.to_dict()) if model is not None else None


def console_workspace(rig: Rig, names: tuple[str, ...]) -> Workspace:
    """The box the console keeps its slave in and the page draws: the simulated plate's
    extent in the plane, from the holes' bottom up to :data:`WORKSPACE_HEIGHT` above the
    plate."""
    from teleprim.sim.mujoco.slave import PLATE_MARGIN

    return Workspace.around_holes(rig, names, 1.5 * rig.hole_radius + PLATE_MARGIN, WORKSPACE_HEIGHT)


def scene(rig: Rig, names: tuple[str, ...], start: np.ndarray, velocity_limit: float, model: Any = None
          ) -> dict[str, Any]:
    """The page's scene (``console_protocol.md``): plate, holes, peg, workspace, start,
    the model, a default camera and the paper's oblique one (Sec. 4.3), coordinates in
    ``names`` order."""
    from teleprim.sim.mujoco.slave import BOTTOM_THICKNESS

    ia, ib, iy = names.index(rig.plane_axes[0]), names.index(rig.plane_axes[1]), names.index(rig.insert_axis)
    box = console_workspace(rig, names)  # the slave is kept in it (LoopCore._control)
    lo_plane, hi_plane = box.lo[[ia, ib]], box.hi[[ia, ib]]  # in the plane: the simulated plate's extent
    thickness = rig.hole_depth + BOTTOM_THICKNESS

    def vec(a: float, b: float, y: float) -> list[float]:
        v = [0.0] * 3
        v[ia], v[ib], v[iy] = float(a), float(b), float(y)
        return v

    centre, size = (lo_plane + hi_plane) / 2, hi_plane - lo_plane
    extent = float(max(size))
    target = vec(centre[0], centre[1], rig.plate_height)
    return {
        "names": list(names), "units": rig.units,
        "plate": {"size": vec(size[0], size[1], thickness),
                  "centre": vec(centre[0], centre[1], rig.plate_height - thickness / 2)},
        "holes": [{"centre": vec(a, b, rig.plate_height), "radius": rig.hole_radius, "depth": rig.hole_depth}
                  for a, b in rig.holes],
        "peg": {"radius": rig.peg_radius, "length": PEG_LENGTH},
        "workspace": {"lo": vec(box.lo[ia], box.lo[ib], box.lo[iy]), "hi": vec(box.hi[ia], box.hi[ib], box.hi[iy])},
        "start": np.asarray(start, float).tolist(), "velocity_limit": float(velocity_limit),
        "model": ({"kind": model.kind, "learned_period": float(model.phase.duration)} if model is not None else None),
        "camera_default": {"position": vec(centre[0], centre[1] + 1.2 * extent, rig.plate_height + 0.9 * extent),
                           "target": target, "up": vec(0, 0, 1), "fov": 45.0},
        # Sec. 4.3: the operator saw the plate obliquely, with perspective distortion: a low
        # camera close to the plate, off to one side, with a wide angle.
        "oblique_camera": {"position": vec(centre[0] - 0.6 * extent, centre[1] + 0.9 * extent,
                                           rig.plate_height + 0.35 * extent),
                           "target": target, "up": vec(0, 0, 1), "fov": 70.0},
    }


class SteppedSession(ConsoleSession):
    """A :class:`ConsoleSession` whose loop runs in the caller's thread, faster than real
    time, on simulated time (the command timeout too): for tests and scripts; the server
    never builds one.

    The loop exists from construction; :meth:`run` advances it. Commands given between two
    runs are stamped with the simulated time they arrive at.
    """

    def __init__(self, rig: Rig, model: Any = None, data_dir: Path | None = None, **kwargs: Any) -> None:
        super().__init__(rig, model, data_dir, **kwargs)
        self._starter.shutdown(wait=False)
        self._starter = _AtOnce()
        self._stepped = LoopCore(self._config, clock=self._sim_time)
        self._link = _LocalLink(self._stepped, self._deliver)
        self._link.flush()

    def _sim_time(self) -> float:
        return self._stepped.cycles * self._stepped.dt

    def _stamp(self, received: float) -> float:
        return self._sim_time()

    def start(self) -> None:
        raise TeleprimError("console: a SteppedSession runs in its caller's thread; call run(seconds)")

    def run(self, seconds: float, until: Callable[[ConsoleSession], bool] | None = None) -> int:
        """Run ``seconds`` of control cycles, or until ``until(self)`` is true (checked
        every :data:`PUBLISH_EVERY` cycles); returns the cycles run."""
        link = self._core()
        n = int(round(seconds / self.dt))
        for k in range(n):
            link.cycle()
            if until is not None and (k + 1) % PUBLISH_EVERY == 0 and until(self):
                return k + 1
        link.flush()
        return n


__all__ = ["CALLS", "FORCE_THRESHOLD", "LOOP_PRIORITY", "MAX_TRIAL_SECONDS", "ConsoleSession", "LoopCore",
           "SteppedSession", "default_start", "dof_names", "scene"]
