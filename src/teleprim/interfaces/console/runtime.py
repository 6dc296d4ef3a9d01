"""The console's real-time session: the MuJoCo slave and the learned agent at 1 kHz, paced to
the wall clock, shared with a person whose commands arrive over the network.

:class:`ConsoleSession` is what the server (:mod:`teleprim.interfaces.console.server`) calls,
and only through the API of ``console_protocol.md``: ``start``, ``close``,
``operator_command``, ``operator_lost``, ``handle``, ``state``, ``scene``, ``stats``.
Additions to that API (the server may use them; nothing requires it):

- ``operator_present()``: an operator has connected (the session leaves the "operator
  absent" hold without waiting for the first command).
- ``last_trial``: the :class:`~teleprim.sharing.loop.SessionResult` of the last trial (so
  that one call can write it as RUN.csv or MCAP).
- ``model``: the loaded :class:`~teleprim.learning.model.Primitive` or None.

Every cycle
-----------
1. Changes asked for from other threads (mode, authority, autonomy, trials, a new model, a
   rebuilt slave) run here, between two cycles: they are queued as calls and the asking
   thread waits for their result (:meth:`ConsoleSession._call`), so the controller is only
   ever touched by the loop's thread.
2. The operator's command is the :class:`~teleprim.interfaces.live.HeldCommand`'s (the
   latest one, held between the browser's messages; zero once older than
   ``command_timeout``, as MoveIt Servo's incoming-command timeout). While the operator is
   absent (before the first command, after ``operator_lost``) the controller *holds*
   (:meth:`~teleprim.sharing.controller.SharedController.hold`): every axis stops and the
   agent's clock and DMP state wait; the next command goes on from there.
3. The :class:`~teleprim.sharing.controller.SharedController` merges the operator's and the
   agent's velocities (Eq. 3) within ``velocity_limit``, as ``teleprim simulate`` does; the
   slave is built with ``teleprim.sim.session.SLAVE_SPEED_MARGIN`` times that limit, as
   there. Without a model the operator drives every axis (human-only), clipped likewise.
4. The slave steps; a running trial records its row; a running recording samples the
   position; the published snapshot (what :meth:`ConsoleSession.state` reads) is replaced.
5. :class:`~teleprim.interfaces.live.Pacer` sleeps until the next cycle is due; a late
   cycle is an overrun, and the loop catches up.

Nothing that arrives from outside can end the loop: commands are checked by the
HeldCommand (wrong length, non-finite: refused and counted), and any exception inside a
cycle is caught, counted (``stats()["errors"]``, with the last message) and followed by a
hold of that cycle.

Trials
------
``trial start`` rebuilds the slave where the peg is (the events, hence holes and collisions,
count from the trial's start; the peg at rest) and restarts the agent's clock there (start-
phase inference); the trial's rows are recorded like a session's (``SessionResult``: t, s,
X, v_operator, v_agent, force, autonomous). ``trial reset`` rebuilds the slave at the start
position: a simulated slave can be put back, and driving it there would cross the plate.
The new slave is built in the asking thread (compiling the MuJoCo model takes tens of
milliseconds) and swapped in between two cycles. A trial ends on ``trial stop``, when all
holes are inserted and the tip is back above the plate, when an autonomous agent has
completed the movement, or after :data:`MAX_TRIAL_SECONDS`.

Thread, not process
-------------------
The loop is a thread of the server's process. MuJoCo's ``mj_step`` does not release the GIL
(a thread spinning in Python beside a loop of ``mj_step`` calls slows it as a Python loop
would), so the loop shares the GIL with the server's asyncio thread: when the loop wakes
from its sleep it waits for the GIL until the server's thread releases it at its next I/O
or at the interpreter's switch interval (5 ms by default: five missed cycles).
:meth:`ConsoleSession.start` therefore lowers the switch interval to
:data:`SWITCH_INTERVAL` (process-wide; restored by ``close``). What was measured, and why a
separate process was not needed to meet the targets, is in docs/console.md ("Runtime").

Faster than real time
---------------------
:class:`SteppedSession` runs the same cycle without a thread, in the caller's thread, as
fast as it computes (:meth:`SteppedSession.run`), on simulated time (the command timeout
included): for tests and scripts. The server never builds one.
"""

from __future__ import annotations

import contextlib
import math
import sys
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
    LearnJob,
    StudyPlan,
    start_study,
    write_study,
)
from teleprim.interfaces.live import HeldCommand, Pacer
from teleprim.sharing.controller import ControlStep, SharedController
from teleprim.sharing.loop import MODES, VELOCITY_LIMIT, SessionResult, cyclic
from teleprim.sim.registry import slave_factory
from teleprim.sim.session import SLAVE_SPEED_MARGIN
from teleprim.task.rig import Rig

#: The interpreter's switch interval (s) while the loop runs: how long the loop's thread
#: may wait for the GIL when it wakes up.
SWITCH_INTERVAL = 2e-4
#: Contact force (N) above which the page's force bar turns red.
FORCE_THRESHOLD = 5.0
#: Longest trial (s): its rows are kept in memory (about 100 B a cycle).
MAX_TRIAL_SECONDS = 900.0
#: Height of the default start above the plate (model units), over the first hole.
START_HEIGHT = 30.0
#: How long a thread waits for the loop to run its call (s).
CALL_TIMEOUT = 2.0
#: The clock's rate is its slope over this window (s).
RATE_WINDOW = 0.5
#: Every this many cycles the loop publishes the slave's events and samples the clock.
PUBLISH_EVERY = 10
#: Height above the plate of the peg's reachable space in the scene (model units).
WORKSPACE_HEIGHT = 120.0

_TRIAL_BLOCK = 10_000  # rows per block of a trial's record


class _TrialRecord:
    """A trial's rows, in blocks of :data:`_TRIAL_BLOCK` (no reallocation while it runs).

    Columns: t, s, X (n_dofs), v_operator (n_dofs), v_agent (n_dofs), force, autonomous.
    """

    def __init__(self, n_dofs: int, t0: float, index: int, mode: str, settings: dict[str, Any],
                 study: bool = False) -> None:
        self.D = n_dofs
        self.width = 4 + 3 * n_dofs
        self.blocks: list[np.ndarray] = []
        self.n = 0
        self.t0 = t0
        self.index = index
        self.mode = mode
        self.settings = settings
        self.study = study  # begun by the study: its end is the study's row

    def add(self, t: float, s: float, x: list[float], v_op: Sequence[float], v_ag: Sequence[float],
            force: float, autonomous: bool) -> None:
        i = self.n % _TRIAL_BLOCK
        if i == 0:
            self.blocks.append(np.empty((_TRIAL_BLOCK, self.width)))
        row = self.blocks[-1][i]
        D = self.D
        row[0] = t - self.t0
        row[1] = s
        row[2:2 + D] = x
        row[2 + D:2 + 2 * D] = v_op
        row[2 + 2 * D:2 + 3 * D] = v_ag
        row[2 + 3 * D] = force
        row[3 + 3 * D] = autonomous
        self.n += 1

    def rows(self) -> np.ndarray:
        """All rows, array shape (n, 4 + 3 n_dofs)."""
        if not self.blocks:
            return np.empty((0, self.width))
        return np.concatenate(self.blocks)[: self.n]


class _Snapshot:
    """What the loop publishes every cycle for :meth:`ConsoleSession.state` (replaced whole:
    a reader never sees half a cycle)."""

    __slots__ = ("autonomous", "force", "position", "s", "t", "v_agent", "v_operator", "velocity")

    def __init__(self, t: float, position: list[float], velocity: list[float], v_operator: list[float],
                 v_agent: list[float], force: float, s: float, autonomous: bool) -> None:
        self.t, self.position, self.velocity = t, position, velocity
        self.v_operator, self.v_agent, self.force, self.s, self.autonomous = v_operator, v_agent, force, s, autonomous


def _dof_names(rig: Rig, model: Any) -> tuple[str, ...]:
    if model is not None:
        return tuple(model.names)
    return tuple(sorted((*rig.plane_axes, rig.insert_axis)))


def _check_names(rig: Rig, names: tuple[str, ...]) -> None:
    axes = sorted((*rig.plane_axes, rig.insert_axis))
    if sorted(names) != axes:
        raise TeleprimError(f"console: the model's DOFs {list(names)} are not the rig's axes {axes}")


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
    ``velocity_limit`` on every axis. The same call shape as
    :class:`~teleprim.sharing.controller.SharedController` (which needs a model for its DOF
    names and agents), so the loop does not ask which one it has."""

    def __init__(self, names: tuple[str, ...], velocity_limit: float) -> None:
        self.names = names
        self.velocity_limit = float(velocity_limit)
        self.gamma = np.ones(len(names))
        self.operator_axes = names
        self.autonomous = False
        self.s = math.nan
        self._zero = np.zeros(len(names))

    @property
    def mode(self) -> Any:
        return MODES["human-only"]

    def reset(self, position: np.ndarray) -> None:
        pass

    def step(self, position: np.ndarray, v_operator: np.ndarray, dt: float) -> ControlStep:
        if not (np.isfinite(v_operator).all() and np.isfinite(position).all()):
            raise TeleprimError("console: non-finite position or command")
        v = np.clip(v_operator, -self.velocity_limit, self.velocity_limit)
        return ControlStep(v, v, self._zero, math.nan, False)

    def hold(self, position: np.ndarray) -> ControlStep:
        return ControlStep(self._zero, self._zero, self._zero, math.nan, False)

    def finished(self) -> bool:
        return False

    def configure(self, *, mode: Any = None, operator_axes: Any = None, gamma: Any = None) -> None:
        if mode is not None and getattr(mode, "name", mode) != "human-only":
            raise TeleprimError(f"mode {getattr(mode, 'name', mode)} needs a model (learn one, or teleprim "
                                "console --model)")
        if gamma is not None:
            raise TeleprimError("authority: without a model the operator drives every axis")

    def set_autonomous(self, autonomous: bool) -> None:
        raise TeleprimError("autonomy needs a model (learn one, or teleprim console --model)")

    def settings(self) -> dict[str, Any]:
        return {"mode": "human-only", "operator_axes": list(self.names), "gamma": self.gamma.tolist(),
                "velocity_limit": self.velocity_limit}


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
        Where the peg starts (and returns on ``trial reset``); default
        :func:`default_start`.

    Raises
    ------
    TeleprimError
        If the model's DOFs are not the rig's axes, or an argument is out of range.
    """

    def __init__(self, rig: Rig, model: Any = None, data_dir: Path | None = None, *, dt: float = 1e-3,
                 velocity_limit: float = VELOCITY_LIMIT, command_timeout: float = 0.1, slave: str = "mujoco",
                 start: np.ndarray | None = None) -> None:
        if not isinstance(rig, Rig):
            raise TeleprimError(f"console: rig must be a Rig, got {type(rig).__name__}")
        for name, value, hi in (("dt", dt, 0.01), ("velocity_limit", velocity_limit, 1e6),
                                ("command_timeout", command_timeout, 10.0)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= hi):
                raise TeleprimError(f"console: {name} must be a number in (0, {hi:g}], got {value!r}")
        self.rig = rig
        self.names: tuple[str, ...] = _dof_names(rig, model)
        _check_names(rig, self.names)
        self.data_dir = Path(data_dir) if data_dir is not None else None
        self.dt = float(dt)
        self.velocity_limit = float(velocity_limit)
        self.command_timeout = float(command_timeout)
        self._make_slave = slave_factory(slave)
        D = len(self.names)
        if start is None:
            self.start_position = default_start(rig, self.names, model)
        else:
            self.start_position = np.asarray(start, dtype=float).reshape(-1)
            if self.start_position.shape != (D,) or not np.isfinite(self.start_position).all():
                raise TeleprimError(f"console: start must be {D} finite numbers, got {start!r}")
        self.model: Any = None
        self._controller: Any = _OperatorOnly(self.names, self.velocity_limit)
        self._operator_axes: tuple[str, ...] = ("y",) if "y" in self.names else (self.names[0],)
        self._slave = self._build_slave(self.start_position)
        self._held = HeldCommand(D, timeout=self.command_timeout, clock=self._now)
        self._calls: deque[tuple[Callable[[], Any], Future]] = deque()
        self._lock = threading.Lock()
        self._cycle = 0
        self._absent = True  # no operator yet: hold until the first command
        self._zero = np.zeros(D)
        self._pos = np.empty(D)
        self._snapshot = _Snapshot(0.0, self.start_position.tolist(), [0.0] * D, [0.0] * D, [0.0] * D, 0.0,
                                   math.nan, False)
        self._events = self._slave.events
        self._clock_samples: deque[tuple[float, float]] = deque(maxlen=int(RATE_WINDOW / (PUBLISH_EVERY * self.dt)) + 1)
        self._trial: _TrialRecord | None = None
        self._trial_count = 0
        self._trial_done_reason: str | None = None
        self.last_trial: SessionResult | None = None
        self._last_trial_finished = False
        self._counts = {"stale_cycles": 0, "absent_cycles": 0, "errors": 0, "nonfinite_steps": 0, "refused_inputs": 0}
        self._max_lateness = 0.0
        self._last_error: str | None = None
        self.recorder = DemoRecorder(self.data_dir, rig, self.names)
        self._demos = self.recorder.count
        self.learn = LearnJob(self._model_learned)
        self.study: StudyPlan | None = None
        self._jobs = ThreadPoolExecutor(max_workers=1, thread_name_prefix="teleprim-console-job")
        self._pending_jobs: list[Future] = []
        self._pacer = Pacer(self.dt)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False
        self._switch_interval: float | None = None
        self._handlers: dict[str, Callable[[dict], dict]] = {
            "mode": self._on_mode, "authority": self._on_authority, "autonomy": self._on_autonomy,
            "trial": self._on_trial, "record": self._on_record, "learn": self._on_learn,
            "study": self._on_study, "ping": self._on_ping,
        }
        self._trial_actions: dict[str, Callable[[], dict]] = {
            "start": self._trial_start, "stop": self._trial_stop, "reset": self._trial_reset}
        self._record_actions: dict[str, Callable[[], dict]] = {
            "start": self._record_start, "stop": self._record_stop, "discard": self._record_discard}
        self._study_actions: dict[str, Callable[[dict], dict]] = {
            "start": self._study_start, "next": self._study_next, "abort": self._study_abort}
        if model is not None:
            self._install_model(model)

    # --- time and the loop -------------------------------------------------------------------

    def _now(self) -> float:
        """The clock of the operator's commands (monotonic wall time)."""
        return time.monotonic()

    def _build_slave(self, position: np.ndarray) -> Any:
        return self._make_slave(self.rig, self.names, np.asarray(position, float), self.dt,
                                SLAVE_SPEED_MARGIN * self.velocity_limit)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Start the real-time loop in its own thread.

        Raises
        ------
        TeleprimError
            If the session was closed, or its loop is running already.
        """
        if self._closed:
            raise TeleprimError("console: the session is closed")
        if self._thread is not None:
            raise TeleprimError("console: the session's loop is running already")
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(SWITCH_INTERVAL, self._switch_interval))
        self._thread = threading.Thread(target=self._run, name="teleprim-console-loop", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        pacer = self._pacer
        pacer.start()
        while not self._stop.is_set():
            self._one_cycle()
            pacer.wait()
            late = pacer.lateness()
            if late > self._max_lateness:
                self._max_lateness = late

    def close(self) -> None:
        """Stop the loop (and a running learn job) and wait for them; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self._fail_calls()
        self.learn.cancel()
        self._jobs.shutdown(wait=True)
        if self._switch_interval is not None:
            sys.setswitchinterval(self._switch_interval)
            self._switch_interval = None

    def __enter__(self) -> ConsoleSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _fail_calls(self) -> None:
        while self._calls:
            _, fut = self._calls.popleft()
            if not fut.done():
                fut.set_exception(TeleprimError("console: the session is closed"))

    def _call(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` in the loop's thread between two cycles and return its result (or raise
        its exception) here; directly when no loop thread runs."""
        if self._closed:
            raise TeleprimError("console: the session is closed")
        if not self.running or threading.current_thread() is self._thread:
            return fn()
        fut: Future = Future()
        self._calls.append((fn, fut))
        try:
            return fut.result(timeout=CALL_TIMEOUT)
        except TimeoutError:
            raise TeleprimError("console: the control loop did not answer in time") from None

    def _post(self, fn: Callable[[], Any]) -> Future:
        """Queue ``fn`` for the loop's thread (its next cycle) without waiting."""
        fut: Future = Future()
        self._calls.append((fn, fut))
        return fut

    def _run_calls(self) -> None:
        while self._calls:
            fn, fut = self._calls.popleft()
            try:
                fut.set_result(fn())
            except BaseException as exc:  # handed to the asking thread
                fut.set_exception(exc)

    def _one_cycle(self) -> None:
        """One control cycle (the loop's thread, or :meth:`SteppedSession.run`)."""
        try:
            if self._calls:
                self._run_calls()
            self._control()
        except Exception as exc:  # never let one cycle end the loop
            self._counts["errors"] += 1
            self._last_error = f"{type(exc).__name__}: {exc}".splitlines()[0]
            with contextlib.suppress(Exception):
                self._slave.step(self._zero.tolist(), self.dt)
        self._cycle += 1

    def _control(self) -> None:
        slave, ctl, dt = self._slave, self._controller, self.dt
        t = self._cycle * dt
        pos = self._read_position(slave)
        force = float(slave.contact_force)
        if self._absent:
            step = ctl.hold(pos)
            self._counts["absent_cycles"] += 1
        else:
            now = self._now()
            if not self._held.fresh(now):
                self._counts["stale_cycles"] += 1
            step = ctl.step(pos, self._held.get(now), dt)
        v = step.velocity.tolist()
        if not all(map(math.isfinite, v)):  # the controller guarantees it; a slave is moved only so
            self._counts["nonfinite_steps"] += 1
            v = self._zero.tolist()
        slave.step(v, dt)
        p = pos.tolist()
        s = float(step.s)
        trial = self._trial
        if trial is not None:
            trial.add(t, s, p, step.v_operator.tolist(), step.v_agent.tolist(), force, bool(step.autonomous))
        if self.recorder.recording and not self.recorder.sample(t, p):
            self._jobs_submit(self._stop_recording_job)
        self._snapshot = _Snapshot(t, p, v, step.v_operator.tolist(), step.v_agent.tolist(), force, s,
                                   bool(step.autonomous))
        if self._cycle % PUBLISH_EVERY == 0:
            self._publish(t, p, s, ctl)

    def _read_position(self, slave: Any) -> np.ndarray:
        read = getattr(slave, "read_position", None)
        if read is not None:
            return read(self._pos).copy()
        return np.asarray(slave.position, float).copy()

    def _publish(self, t: float, p: list[float], s: float, ctl: Any) -> None:
        ev = self._slave.events
        self._events = ev
        if math.isfinite(s):
            self._clock_samples.append((t, s))
        trial = self._trial
        if trial is None:
            return
        reason = None
        if not ev.missed_holes and p[self.names.index(self.rig.insert_axis)] > self.rig.plate_height:
            reason = "complete"
        elif ctl.autonomous and ctl.finished():
            reason = "complete"
        elif trial.n * self.dt >= MAX_TRIAL_SECONDS:
            reason = "time limit"
        if reason is not None:
            self._end_trial(reason == "complete")

    # --- commands from the server ------------------------------------------------------------

    def operator_command(self, velocity: Sequence[float]) -> bool:
        """Hold the operator's velocity command (model units/s per DOF, in :attr:`names`
        order) until the next one or until it is ``command_timeout`` old. Thread-safe.

        Returns
        -------
        bool
            False (and counted) if it is not ``len(names)`` finite numbers.
        """
        try:
            ok = self._held.put(velocity)
        except Exception:  # whatever arrived: refused, counted, the loop goes on
            self._counts["refused_inputs"] += 1
            return False
        if ok:
            self._absent = False
        return ok

    def operator_present(self) -> None:
        """An operator has connected: its (stale, hence zero) command drives its axes from
        now on, and the agent steps again."""
        self._absent = False

    def operator_lost(self) -> None:
        """The operator's connection closed: the held command is dropped, every axis stops
        and the agent's clock holds until the next command."""
        self._held.clear()
        self._absent = True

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
            self._absent = False  # only the operator sends control messages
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

        def apply() -> dict:
            axes = self._operator_axes if MODES[mode].needs_operator_axes else None
            self._controller.configure(mode=mode, operator_axes=axes)
            return self._settings()
        return self._call(apply)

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

        def apply() -> dict:
            ctl = self._controller
            merged = {n: float(v) for n, v in zip(self.names, np.asarray(ctl.gamma, float).tolist(), strict=True)}
            merged.update({a: float(g) for a, g in gamma.items()})
            # gamma 1 hands an axis to the operator (its clock evidence, in agent-sync); the
            # others stay the agent's, blended in by their gamma.
            axes = tuple(n for n in self.names if merged[n] == 1.0)
            if ctl.mode.needs_operator_axes:
                if not axes:
                    raise TeleprimError(f"authority: mode {ctl.mode.name} needs at least one operator axis "
                                        "(gamma 1)")
                ctl.configure(operator_axes=axes, gamma=merged)
                self._operator_axes = axes
            else:
                ctl.configure(gamma=merged)
            return self._settings()
        return self._call(apply)

    def _on_autonomy(self, message: dict) -> dict:
        on = message.get("on")
        if not isinstance(on, bool):
            raise TeleprimError(f"autonomy: on must be true or false, got {on!r}")

        def apply() -> dict:
            self._controller.set_autonomous(on)
            return {"autonomous": bool(on)}
        return self._call(apply)

    def _on_trial(self, message: dict) -> dict:
        action = self._trial_actions.get(message.get("action"))  # type: ignore[arg-type]
        if action is None:
            raise TeleprimError(f"trial: action must be one of {', '.join(self._trial_actions)}, "
                                f"got {message.get('action')!r}")
        return action()

    def _on_record(self, message: dict) -> dict:
        action = self._record_actions.get(message.get("action"))  # type: ignore[arg-type]
        if action is None:
            raise TeleprimError(f"record: action must be one of {', '.join(self._record_actions)}, "
                                f"got {message.get('action')!r}")
        return action()

    def _on_learn(self, message: dict) -> dict:
        kind, components = message.get("kind"), message.get("components")
        if kind is not None and kind not in ("rhythmic", "discrete"):
            raise TeleprimError(f"learn: kind must be rhythmic or discrete, got {kind!r}")
        if components is not None and (isinstance(components, bool) or not isinstance(components, int)):
            raise TeleprimError(f"learn: components must be an integer, got {components!r}")
        if self.recorder.recording:
            raise TeleprimError("learn: stop the recording first")
        return self.learn.start(self.data_dir, kind, components)

    def _on_study(self, message: dict) -> dict:
        action = self._study_actions.get(message.get("action"))  # type: ignore[arg-type]
        if action is None:
            raise TeleprimError(f"study: action must be one of {', '.join(self._study_actions)}, "
                                f"got {message.get('action')!r}")
        return action(message)

    # --- trials ------------------------------------------------------------------------------

    def _trial_settings(self) -> dict[str, Any]:
        return {"dt": self.dt, "velocity_limit": self.velocity_limit, "command_timeout": self.command_timeout,
                "operator": "console", **self._controller.settings()}

    def _begin_trial(self, slave: Any, study: bool = False) -> dict:
        """(Loop thread.) The new slave in place, the agent restarted there, a trial begun."""
        if self._trial is not None:
            raise TeleprimError("trial: a trial is running; stop it first")
        self._swap_slave(slave)
        self._trial_count += 1
        self._trial = _TrialRecord(len(self.names), self._cycle * self.dt, self._trial_count,
                                   self._controller.mode.name, self._trial_settings(), study)
        return {"trial": self._trial_count}

    def _swap_slave(self, slave: Any) -> None:
        self._slave = slave
        pos = self._read_position(slave)
        self._controller.reset(pos)
        self._events = slave.events
        self._clock_samples.clear()

    def _trial_start(self) -> dict:
        if self._trial is not None:
            raise TeleprimError("trial: a trial is running; stop it first")
        slave = self._build_slave(np.array(self._snapshot.position))
        return self._call(lambda: self._begin_trial(slave))

    def _trial_stop(self) -> dict:
        def stop() -> dict:
            if self._trial is None:
                raise TeleprimError("trial: no trial is running")
            return self._end_trial(False)
        out = self._call(stop)
        self._wait_jobs()
        return {**out, "metrics": self.last_trial.metrics() if self.last_trial is not None else None}

    def _trial_reset(self) -> dict:
        slave = self._build_slave(self.start_position)

        def reset() -> dict:
            if self._trial is not None:
                self._end_trial(False)
            self._swap_slave(slave)
            return {"position": self.start_position.tolist()}
        out = self._call(reset)
        self._wait_jobs()
        return out

    def _end_trial(self, finished: bool) -> dict:
        """(Loop thread.) End the running trial; its record is built off the loop."""
        trial = self._trial
        assert trial is not None
        self._trial = None
        events = self._slave.events
        model = self.model
        self._jobs_submit(lambda: self._finish_trial(trial, events, model, finished))
        return {"trial": trial.index, "finished": finished}

    def _finish_trial(self, trial: _TrialRecord, events: Any, model: Any, finished: bool) -> None:
        """(Job thread.) The trial's :class:`SessionResult`; the study's row."""
        R = trial.rows()
        D = trial.D
        n = R.shape[0]
        result = SessionResult(
            t=R[:, 0].copy(), s=R[:, 1].copy(), X=R[:, 2:2 + D].copy(), v_operator=R[:, 2 + D:2 + 2 * D].copy(),
            v_agent=R[:, 2 + 2 * D:2 + 3 * D].copy(), force=R[:, 2 + 3 * D].copy(),
            autonomous=R[:, 3 + 3 * D].astype(bool), names=self.names, mode=trial.mode, events=events,
            execution_time=float(n * self.dt), settings=trial.settings,
            learned_rate=abs(float(model.phase.rate(model.phase.start))) if model is not None else 0.0,
            operator_only=trial.mode == "human-only", cyclic=bool(model is not None and cyclic(model)))
        self.last_trial = result
        self._last_trial_finished = finished
        plan = self.study
        if plan is not None and not plan.done and trial.study:
            plan.record(result, finished)
            if plan.done and self.data_dir is not None:
                plan.output = write_study(plan, self.rig, self.data_dir)

    def _jobs_submit(self, fn: Callable[[], Any]) -> None:
        self._pending_jobs = [f for f in self._pending_jobs if not f.done()]
        self._pending_jobs.append(self._jobs.submit(fn))

    def _wait_jobs(self) -> None:
        """Wait for the work handed off the loop (a trial's record, the study's files);
        re-raise what failed."""
        for fut in list(self._pending_jobs):
            fut.result(timeout=60)

    # --- recording ---------------------------------------------------------------------------

    def _record_start(self) -> dict:
        if self.learn.running:
            raise TeleprimError("record: a learn job is running")
        self.recorder.start(self._cycle * self.dt)
        return {"recording": True}

    def _record_stop(self) -> dict:
        path = self.recorder.stop()
        self._demos = self.recorder.count
        return {"recording": False, "demo": str(path), "demos": self._demos}

    def _stop_recording_job(self) -> None:
        with contextlib.suppress(TeleprimError):
            self._record_stop()

    def _record_discard(self) -> dict:
        path = self.recorder.discard()
        self._demos = self.recorder.count
        return {"recording": False, "discarded": str(path), "demos": self._demos}

    # --- models ------------------------------------------------------------------------------

    def _install_model(self, model: Any) -> None:
        """(Loop thread, or before the loop starts.) A new controller for ``model``, in the
        mode of the previous one when it had an agent (else agent-sync), started at the
        slave's position."""
        names = tuple(model.names)
        if names != self.names:
            raise TeleprimError(f"console: the model's DOFs {list(names)} differ from the session's {list(self.names)}")
        previous = self._controller.mode.name
        mode = previous if previous != "human-only" or self.model is not None else "agent-sync"
        ctl = SharedController(model, mode, self._operator_axes, velocity_limit=self.velocity_limit)
        ctl.reset(self._read_position(self._slave))
        self._controller = ctl
        self.model = model
        self._clock_samples.clear()

    def _model_learned(self, model: Any) -> None:
        """(The learn job's monitor thread.) Install ``model`` at the loop's next cycle."""
        if tuple(model.names) != self.names:
            raise TeleprimError(f"learn: the model's DOFs {list(model.names)} differ from the session's "
                                f"{list(self.names)}")
        fut = self._post(lambda: self._install_model(model))
        if self.running:
            fut.result(timeout=CALL_TIMEOUT)

    # --- the study ---------------------------------------------------------------------------

    def _available(self, mode: str) -> bool:
        return self.model is not None or mode == "human-only"

    def _study_start(self, message: dict) -> dict:
        if self.study is not None and not self.study.done:
            raise TeleprimError("study: a study is running; abort it first")
        plan = start_study(self.data_dir, message.get("subject"), message.get("trials"),
                           message.get("modes", ["human-only", "human-sync", "agent-sync"]), self._available)
        plan.operator_axes = self._operator_axes
        self._trial_stop_quietly()
        self.study = plan
        self._begin_study_trial(plan)
        return {"study": plan.to_state()}

    def _trial_stop_quietly(self) -> None:
        def stop() -> None:
            if self._trial is not None:
                self._end_trial(False)
        self._call(stop)
        self._wait_jobs()

    def _begin_study_trial(self, plan: StudyPlan) -> None:
        mode = plan.mode
        assert mode is not None
        slave = self._build_slave(self.start_position)

        def begin() -> dict:
            ctl = self._controller
            if ctl.autonomous:
                ctl.set_autonomous(False)
            axes = self._operator_axes if MODES[mode].needs_operator_axes else None
            ctl.configure(mode=mode, operator_axes=axes)
            return self._begin_trial(slave, study=True)
        self._call(begin)

    def _study_next(self, message: dict) -> dict:
        plan = self.study
        if plan is None:
            raise TeleprimError("study: no study is running")
        if plan.done:
            raise TeleprimError(f"study: done; the results are in {plan.output}")
        self._trial_stop_quietly()
        if not plan.done:
            self._begin_study_trial(plan)
        return {"study": plan.to_state()}

    def _study_abort(self, message: dict) -> dict:
        if self.study is None:
            raise TeleprimError("study: no study is running")
        self.study = None
        self._trial_stop_quietly()
        return {"study": None}

    # --- what the page reads -----------------------------------------------------------------

    def _settings(self) -> dict[str, Any]:
        ctl = self._controller
        return {"mode": ctl.mode.name, "gamma": dict(zip(self.names, np.asarray(ctl.gamma, float).tolist(), strict=True)),
                "operator_axes": list(ctl.operator_axes), "autonomous": bool(ctl.autonomous)}

    def _clock(self, snap: _Snapshot) -> dict[str, Any]:
        samples = list(self._clock_samples)
        rate = None
        if len(samples) >= 2 and samples[-1][0] > samples[0][0]:
            rate = (samples[-1][1] - samples[0][1]) / (samples[-1][0] - samples[0][0])
        model = self.model
        learned = abs(float(model.phase.rate(model.phase.start))) if model is not None else None
        return {"s": snap.s if math.isfinite(snap.s) else None, "rate": rate, "learned_rate": learned}

    def state(self) -> dict[str, Any]:
        """A JSON-able snapshot of the session (the fields of ``console_protocol.md``)."""
        snap, ev, names, trial = self._snapshot, self._events, self.names, self._trial
        study = self.study
        return {
            "t": snap.t,
            "trial_time": (snap.t - trial.t0) if trial is not None else None,
            "position": dict(zip(names, snap.position, strict=True)),
            "velocity": dict(zip(names, snap.velocity, strict=True)),
            "v_operator": dict(zip(names, snap.v_operator, strict=True)),
            "v_agent": dict(zip(names, snap.v_agent, strict=True)),
            "force": snap.force, "force_threshold": FORCE_THRESHOLD,
            **self._settings(),
            "clock": self._clock(snap),
            "holes_inserted": [int(h) for h in ev.holes_inserted], "n_holes": self.rig.n_holes,
            "collisions": int(ev.collisions),
            "recording": self.recorder.recording, "demos": self._demos,
            "trial": {"running": trial is not None, "index": trial.index if trial is not None else self._trial_count,
                      "last": self._last_trial_summary()},
            "learn": self.learn.status.to_dict(),
            "study": study.to_state() if study is not None else None,
            "operator_connected": not self._absent, "watchers": 0,
            "stats": self.stats(),
        }

    def _last_trial_summary(self) -> dict[str, Any] | None:
        r = self.last_trial
        if r is None:
            return None
        ev = r.events
        return {"execution_time": r.execution_time, "holes_inserted": [int(h) for h in ev.holes_inserted],
                "collisions": int(ev.collisions), "success": bool(ev.success), "finished": self._last_trial_finished,
                "mode": r.mode}

    def stats(self) -> dict[str, Any]:
        """Loop health: cycles, overruns (and their fraction), real-time factor, the
        latest and largest lateness (s), refused commands, stale and absent cycles, caught
        errors."""
        p = self._pacer
        paced = int(p.cycles)
        return {"cycles": int(self._cycle), "overruns": int(p.overruns),
                "overrun_fraction": p.overruns / paced if paced else 0.0,
                "real_time_factor": float(p.real_time_factor()) if paced else None,
                "lateness": float(p.lateness()), "max_lateness": float(self._max_lateness),
                "rejected_commands": int(self._held.rejected), "accepted_commands": int(self._held.accepted),
                **self._counts, "last_error": self._last_error}

    def scene(self) -> dict[str, Any]:
        """What the page draws, fixed per rig: plate, holes, peg, workspace, start, cameras
        (coordinates in :attr:`names` order, model units)."""
        from teleprim.sim.mujoco.slave import BOTTOM_THICKNESS, PLATE_MARGIN

        rig, names = self.rig, self.names
        ia, ib, iy = (names.index(rig.plane_axes[0]), names.index(rig.plane_axes[1]), names.index(rig.insert_axis))
        half = 1.5 * rig.hole_radius + PLATE_MARGIN
        lo_plane, hi_plane = rig.holes.min(axis=0) - half, rig.holes.max(axis=0) + half
        thickness = rig.hole_depth + BOTTOM_THICKNESS

        def vec(a: float, b: float, y: float) -> list[float]:
            v = [0.0] * 3
            v[ia], v[ib], v[iy] = float(a), float(b), float(y)
            return v

        centre = (lo_plane + hi_plane) / 2
        size = hi_plane - lo_plane
        lo = vec(lo_plane[0], lo_plane[1], rig.plate_height - rig.hole_depth)
        hi = vec(hi_plane[0], hi_plane[1], rig.plate_height + WORKSPACE_HEIGHT)
        extent = float(max(size))
        target = vec(centre[0], centre[1], rig.plate_height)
        model = self.model
        return {
            "names": list(names), "units": rig.units,
            "plate": {"size": vec(size[0], size[1], thickness),
                      "centre": vec(centre[0], centre[1], rig.plate_height - thickness / 2)},
            "holes": [{"centre": vec(a, b, rig.plate_height), "radius": rig.hole_radius, "depth": rig.hole_depth}
                      for a, b in rig.holes],
            "peg": {"radius": rig.peg_radius, "length": 40.0},
            "workspace": {"lo": lo, "hi": hi},
            "start": self.start_position.tolist(), "velocity_limit": self.velocity_limit,
            "model": ({"kind": model.kind, "learned_period": float(model.phase.duration)}
                      if model is not None else None),
            "camera_default": {"position": vec(centre[0], centre[1] + 1.2 * extent, rig.plate_height + 0.9 * extent),
                               "target": target, "up": vec(0, 0, 1), "fov": 45.0},
            # Sec. 4.3: the operator looked at the plate obliquely, with perspective
            # distortion: a low camera close to the plate, off to one side, wide angle.
            "oblique_camera": {"position": vec(centre[0] - 0.6 * extent, centre[1] + 0.9 * extent,
                                               rig.plate_height + 0.35 * extent),
                               "target": target, "up": vec(0, 0, 1), "fov": 70.0},
        }


class SteppedSession(ConsoleSession):
    """A :class:`ConsoleSession` without a thread, run in the caller's thread faster than
    real time on simulated time (the command timeout too): for tests and scripts, never
    built by the server.

    :meth:`run` advances it; commands given between two runs are stamped with the
    simulated time they arrive at.
    """

    def _now(self) -> float:
        return self._cycle * self.dt

    def start(self) -> None:
        raise TeleprimError("console: a SteppedSession has no loop thread; call run(seconds)")

    def run(self, seconds: float, until: Callable[[ConsoleSession], bool] | None = None) -> int:
        """Run ``seconds`` of control cycles (or until ``until(self)`` is true, checked every
        cycle); returns the cycles run."""
        if self._closed:
            raise TeleprimError("console: the session is closed")
        n = int(round(seconds / self.dt))
        for k in range(n):
            self._one_cycle()
            if until is not None and until(self):
                return k + 1
        return n


__all__ = ["FORCE_THRESHOLD", "MAX_TRIAL_SECONDS", "SWITCH_INTERVAL", "ConsoleSession", "SteppedSession",
           "default_start"]
