"""Operators and slaves by name: what ``run_session``, the CLI, the study and the sweep build.

A new slave (a robot over ROS 2) or operator (a person at a browser) is a class in its own
file that implements :class:`~teleprim.sharing.roles.Slave` or
:class:`~teleprim.sharing.roles.Operator`, plus one line here (or, from outside the
package, ``SLAVES["ros2"] = make_ros2_slave``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from teleprim.errors import TeleprimError
from teleprim.sharing.roles import Operator, Slave
from teleprim.task.rig import Rig

#: A slave factory: ``(rig, names, start, dt, velocity_limit) -> Slave``, the slave at
#: ``start`` (array, shape (n_dofs,)), stepped every ``dt`` s, commands bounded by
#: ``velocity_limit`` (units/s).
SlaveFactory = Callable[[Rig, Sequence[str], np.ndarray, float, float], Slave]
#: An operator factory, called with keyword arguments ``model``, ``rig``, ``seed``,
#: ``recording`` (a Demo or None) and ``speed``; it takes those it needs.
OperatorFactory = Callable[..., Operator]


def _mujoco_slave(rig: Rig, names: Sequence[str], start: np.ndarray, dt: float, velocity_limit: float) -> Slave:
    from teleprim.sim.mujoco.slave import MujocoSlave

    return MujocoSlave(rig, names, start, dt=dt, velocity_limit=velocity_limit)


def _replay_operator(*, recording=None, speed: float = 1.0, **_: Any) -> Operator:
    from teleprim.sim.operators import ReplayOperator

    if recording is None:
        raise TeleprimError("the replay operator needs a recording")
    return ReplayOperator(recording, speed)


def _reactive_operator(*, model, rig: Rig, seed: int = 0, **_: Any) -> Operator:
    from teleprim.sim.operators import ReactiveOperator, Subject

    return ReactiveOperator(rig, model.names, Subject.draw(np.random.default_rng(seed)))


#: Slaves by name; ``run_session(..., slave="mujoco")`` is the default.
SLAVES: dict[str, SlaveFactory] = {"mujoco": _mujoco_slave}
#: Operators by name: ``replay`` (a recording at a speed), ``reactive`` (a simulated subject
#: drawn from the seed).
OPERATORS: dict[str, OperatorFactory] = {"replay": _replay_operator, "reactive": _reactive_operator}


def slave_factory(slave: str | SlaveFactory) -> SlaveFactory:
    """The factory of a name in :data:`SLAVES`, or ``slave`` itself if it is one."""
    if isinstance(slave, str):
        if slave not in SLAVES:
            raise TeleprimError(f"slave must be one of {', '.join(SLAVES)}, got {slave!r}")
        return SLAVES[slave]
    if not callable(slave):
        raise TeleprimError(f"slave must be a name ({', '.join(SLAVES)}) or a factory, got {type(slave).__name__}")
    return slave


def make_operator(name: str, **kwargs: Any) -> Operator:
    """The operator ``name`` of :data:`OPERATORS`, built from ``kwargs`` (``model``, ``rig``,
    ``seed``, ``recording``, ``speed``)."""
    if name not in OPERATORS:
        raise TeleprimError(f"operator must be one of {', '.join(OPERATORS)}, got {name!r}")
    return OPERATORS[name](**kwargs)


__all__ = ["OPERATORS", "SLAVES", "OperatorFactory", "SlaveFactory", "make_operator", "slave_factory"]
