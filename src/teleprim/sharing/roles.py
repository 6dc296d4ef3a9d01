"""The roles of the shared-control loop: operator, slave, agent and the agent's clock.

The loop (:func:`teleprim.sharing.loop.run_loop`) talks to each role only through these
small protocols, so a new operator (a person at a browser, commands over a websocket) or a
new slave (a robot over ROS 2: position from a topic, a twist published per step) is one
class that implements its protocol, plus one line in a registry
(:data:`teleprim.sim.registry.OPERATORS`, :data:`teleprim.sim.registry.SLAVES`). The loop
never asks which implementation it runs.

Optional extras the loop uses when an implementation offers them (each with a default) are
listed on :class:`OperatorHints` and :class:`FastSlave`; they are never type checks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class SessionContext:
    """What the loop tells every operator at reset, alike for all of them.

    Attributes
    ----------
    dt : float
        Control period (s).
    rng : numpy.random.Generator
        The session's random stream (seeded by ``run_session``'s ``seed``).
    names : tuple of str
        The model's DOF names, the order of every position and velocity.
    operator_axes : tuple of str
        The axes whose command the loop takes from the operator.
    operator_only : bool
        True when no agent shares the control (the operator drives every axis).
    """

    dt: float
    rng: np.random.Generator
    names: tuple[str, ...]
    operator_axes: tuple[str, ...]
    operator_only: bool


@runtime_checkable
class Operator(Protocol):
    """The human side of the loop: a velocity command per cycle.

    Subclasses must implement :meth:`reset`, :meth:`command` and :meth:`done`.
    """

    def reset(self, position: np.ndarray, context: SessionContext | None = None) -> None:
        """Start a run with the slave at ``position``, array shape (n_dofs,)."""
        ...

    def command(self, t: float, position: np.ndarray, force: float = 0.0) -> np.ndarray:
        """Velocity command at session time ``t`` (s), array shape (n_dofs,).

        ``position`` is the slave's, array shape (n_dofs,); ``force`` the contact force (N)
        the operator feels.
        """
        ...

    def done(self, t: float) -> bool:
        """True once the operator has finished (the run ends)."""
        ...


class OperatorHints(Protocol):
    """Optional attributes of an operator that the loop reads with a default.

    ``duration`` (float or None, s)
        How long the operator's run lasts; sets ``max_time`` and when ``autonomous_after``
        switches. Default: None, the learned cycle.
    ``start`` (array, shape (n_dofs,), or None)
        Where the slave starts. Default: None, the model's start.
    ``settings()`` (dict)
        What the run's settings record of the operator (``operator``, ``speed``).
    ``plan(dt)``
        An object whose ``command(i, position)`` (position a list of float) returns, as a
        list of float, what ``command(i * dt, position)`` would: a fast path for operators
        that are a function of time (:class:`~teleprim.sim.operators.ReplayPlan`).
    ``compiled_block(i)``, ``end_block()``
        The operator's cycle for a compiled loop, its state handed over and taken back
        (:class:`CompiledSlave`; :class:`~teleprim.sim.operators.ReactiveOperator`).
    ``describe_duration()`` (str)
        Words for the error message of a run too long to start.
    """

    duration: float | None
    start: np.ndarray | None

    def settings(self) -> dict[str, Any]:
        ...


@runtime_checkable
class Slave(Protocol):
    """The robot the loop commands: a velocity-servoed position.

    Subclasses must implement :attr:`position`, :attr:`contact_force`, :meth:`step` and
    :attr:`events`.
    """

    @property
    def position(self) -> np.ndarray:
        """Current position, array shape (n_dofs,), the model's units and DOF order."""
        ...

    @property
    def contact_force(self) -> float:
        """Magnitude of the contact force (N) during the last step."""
        ...

    def step(self, velocity: Sequence[float], dt: float | None = None) -> None:
        """Command ``velocity`` (n_dofs values, units/s) for one control period ``dt``."""
        ...

    @property
    def events(self) -> SlaveEvents:
        """What happened since the start: insertions, collisions, forces."""
        ...


class FastSlave(Protocol):
    """Optional fast interface of a slave, for a loop that runs at 1 kHz in Python.

    Subclasses must implement :meth:`read_position` and :meth:`advance`; a slave without
    them runs through :class:`Slave`'s ``position`` and ``step``, with the same results.
    """

    def read_position(self, out: np.ndarray) -> np.ndarray:
        """Write :attr:`Slave.position` into ``out`` (array shape (n_dofs,)) and return it."""
        ...

    def advance(self, velocity: Sequence[float]) -> None:
        """:meth:`Slave.step` at the slave's own period, ``velocity`` checked by the caller
        (n_dofs floats)."""
        ...


class CompiledSlave(Protocol):
    """Optional: a slave that runs whole control cycles compiled, with the operator's plan
    and the agent (the simulated session's fast path, :func:`teleprim.sharing.loop.run_loop`).

    The loop uses it only when the operator's plan, or the operator itself, has
    ``compiled_block(i) -> (hi, op)`` (:meth:`teleprim.sim.operators.ReplayPlan.compiled_block`;
    :meth:`teleprim.sim.operators.ReactiveOperator.compiled_block`, whose ``end_block()`` the
    loop calls after the compiled cycles to take its state back; ``op`` is the pair ``(replay,
    reactive)``, one of them None) and the agent, if any, has ``compiled_cycles(dt) -> (ag,
    ck) or None`` and ``end_compiled(ck, position)``
    (:meth:`teleprim.sharing.agents.AgentSynchronized.compiled_cycles`,
    :meth:`teleprim.sharing.agents.HumanSynchronized.compiled_cycles`; ``ck`` is the clock's
    triple ``(estimated, own, update)``, one of the first two None, the third the estimated
    clock's filter updates or None; no agent: ``ag`` None and all of ``ck``);
    every other case is the Python loop. An optional ``ready_for_cycles(dt) -> bool`` tells the
    loop beforehand whether :meth:`run_cycles` would run any cycle now. The compiled cycles
    must be the Python loop's to the bit; they stop at whatever they do not handle, which the
    Python loop then runs.
    """

    def run_cycles(self, i0: int, i1: int, dt: float, op: tuple, ag: tuple, ck: tuple, merge: tuple,
                   log: tuple) -> tuple[int, int]:
        """Cycles from ``i0`` (at most to ``i1``); returns the next cycle and why it stopped
        (1: the range's end, so the loop may call again at once; anything else: the next
        cycle is the Python loop's). See :func:`teleprim.sim.mujoco.cycles.run_cycles`."""
        ...


@runtime_checkable
class Clock(Protocol):
    """What an agent uses of its clock estimator (Table 1's, or a filter's).

    Subclasses must implement :meth:`start`, :meth:`update`, :meth:`advance_learned`,
    :meth:`observe`, :meth:`autonomous_start`, :meth:`settings` and the settable clock
    :attr:`s`.
    """

    s: float

    def start(self, position: np.ndarray) -> float:
        """Initial clock from the slave's ``position``, array shape (n_dofs,)."""
        ...

    def update(self, position: np.ndarray, dt: float | None = None) -> float:
        """The clock after one control cycle of ``dt`` s that follows the operator."""
        ...

    def advance_learned(self, dt: float, tau: float = 1.0) -> float:
        """The clock after ``dt`` s at the learned pace (full autonomy)."""
        ...

    def observe(self, position: np.ndarray, dt: float) -> float:
        """The agent's clock is halted: follow the operator without moving it."""
        ...

    def autonomous_start(self, s: float) -> float:
        """The clock an agent that switches to full autonomy at its clock ``s`` goes on from
        (``s``, unless the clock ran ahead of where the operator's axes are)."""
        ...

    def settings(self) -> dict[str, Any]:
        """The estimator's parameters, as a run's settings record them."""
        ...


@runtime_checkable
class Agent(Protocol):
    """The learned side of the loop (:mod:`teleprim.sharing.agents`).

    Subclasses must implement :meth:`reset`, :meth:`prepare`, :meth:`step`,
    :meth:`set_autonomous`, :meth:`resume`, :meth:`settings` and the attributes ``s`` (the
    clock) and ``autonomous``.
    """

    s: float
    autonomous: bool

    def reset(self, position: np.ndarray) -> float:
        """Start at the slave's ``position``, array shape (n_dofs,); returns the clock."""
        ...

    def prepare(self, dt: float) -> None:
        """Precompute what the cycles of period ``dt`` need, so that the first step costs what
        the next do (a real-time loop calls it before its first paced cycle)."""
        ...

    def step(self, position: np.ndarray, dt: float) -> np.ndarray:
        """Velocity command of one cycle, array shape (n_dofs,), zero on operator axes."""
        ...

    def set_autonomous(self, autonomous: bool) -> None:
        """Full autonomy on or off, from the next step."""
        ...

    def resume(self, position: np.ndarray) -> None:
        """Go on after a pause in which the slave stopped at ``position``: the DMP state at
        rest there, the clock kept."""
        ...

    def settings(self) -> dict[str, Any]:
        """The agent's (and its clock's) settings as a run records them."""
        ...


@dataclass(frozen=True)
class SlaveEvents:
    """What happened between the slave's tool (the peg) and the task (the plate) since the
    start: what a run's metrics report, whatever the slave.

    Attributes
    ----------
    holes_inserted : tuple of int
        Indices of the holes inserted, in the order they were first inserted. A hole is
        inserted when the tip is at least ``insert_depth`` below the surface while within
        ``hole_radius`` (planar distance) of its centre.
    missed_holes : tuple of int
        Indices of the rig's holes never inserted, ascending.
    collisions : int
        Contact episodes: rising edges of "any MuJoCo contact between the peg and the
        plate" over the steps (touching a hole wall or bottom counts, as in the paper), where
        contact lost for at most ``episode_gap`` continues the same episode (a peg scraping
        a hole's edge chatters in and out of contact every few ms).
    contact_steps : int
        Steps with peg-plate contact.
    max_contact_force : float
        Largest total peg-plate contact force seen (N); 0 if never in contact.
    insert_times : tuple of float
        Simulated time (s since the reset) of the first insertion of each hole in
        ``holes_inserted``.
    """

    holes_inserted: tuple[int, ...]
    missed_holes: tuple[int, ...]
    collisions: int
    contact_steps: int
    max_contact_force: float
    insert_times: tuple[float, ...]

    @property
    def n_inserted(self) -> int:
        return len(self.holes_inserted)

    @property
    def success(self) -> bool:
        """All holes inserted and no contact."""
        return not self.missed_holes and self.collisions == 0


__all__ = ["Agent", "Clock", "FastSlave", "Operator", "OperatorHints", "SessionContext", "Slave", "SlaveEvents"]
