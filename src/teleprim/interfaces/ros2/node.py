"""A DDS participant speaking ROS 2 topics, and the loop's two roles over it.

:class:`Ros2Node` owns one Cyclone DDS participant on a ROS 2 domain and creates readers and
writers of ROS 2 topics (``rt/<name>``, the types of :mod:`.messages`). Each reader is a
:class:`Subscription` that the process's loop polls: it hands every valid sample to its
handler with the time it was taken; the handlers put values into
:class:`~teleprim.interfaces.live.HeldCommand`s, which the control law reads.
:class:`Ros2Slave` and :class:`Ros2Operator` are the robot and the master as the loop's roles
(:class:`~teleprim.sharing.roles.Slave`, :class:`~teleprim.sharing.roles.Operator`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from cyclonedds.core import InstanceState, Qos, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from teleprim.errors import TeleprimError
from teleprim.interfaces.live import HeldCommand
from teleprim.interfaces.ros2 import messages as msgs
from teleprim.interfaces.ros2.dds import check_domain_id
from teleprim.sharing.roles import SessionContext, SlaveEvents

#: A reader's handler: ``handler(sample, received)``, ``received`` on the node's clock (s).
Handler = Callable[[Any, float], None]
#: Samples taken per listener call (more wait for the next call).
TAKE_BATCH = 64


class Ros2Node:
    """One DDS participant on ROS 2 domain ``domain_id``, with its topics, readers and writers.

    Parameters
    ----------
    domain_id : int
        ROS_DOMAIN_ID, 0 to 232.
    clock : callable() -> float
        The time base of the ``received`` times handed to handlers (default
        :func:`time.monotonic`, the :class:`HeldCommand`'s).
    """

    def __init__(self, domain_id: int = 0, clock: Callable[[], float] = time.monotonic) -> None:
        self.domain_id = check_domain_id(domain_id)
        self.clock = clock
        self.participant = DomainParticipant(self.domain_id)
        self._topics: dict[str, Topic] = {}
        #: Samples whose handler raised (counted, dropped: a bad message must not stop the link).
        self.handler_errors = 0

    def topic(self, name: str, message: type) -> Topic:
        """The DDS topic of ROS 2 topic ``name`` carrying ``message`` (one per name)."""
        dds_name = msgs.dds_topic(name)
        topic = self._topics.get(dds_name)
        if topic is None:
            topic = self._topics[dds_name] = Topic(self.participant, dds_name, message)
        return topic

    def writer(self, name: str, message: type, qos: Qos) -> DataWriter:
        """A writer of ``message`` on ROS 2 topic ``name`` offering ``qos``."""
        return DataWriter(self.participant, self.topic(name, message), qos=qos)

    def subscribe(self, name: str, message: type, qos: Qos, handler: Handler) -> Subscription:
        """A reader of ``message`` on ROS 2 topic ``name`` asking ``qos``, whose samples go to
        ``handler`` when the caller polls (:meth:`Subscription.poll`)."""
        reader = DataReader(self.participant, self.topic(name, message), qos=qos)
        return Subscription(self, reader, message, handler)


class Subscription:
    """A topic's reader whose samples the owning loop takes, in its own thread.

    teleprim's processes read DDS from one thread: no Cyclone listener thread calls into
    Python, so no lock of Cyclone's is ever held while waiting for the interpreter.

    Parameters
    ----------
    node : Ros2Node
    reader : DataReader
    message : type
        The topic's struct; other samples (instance-state notifications) are skipped.
    handler : callable(sample, received)
    """

    def __init__(self, node: Ros2Node, reader: DataReader, message: type, handler: Handler) -> None:
        self.node = node
        self.reader = reader
        self.message = message
        self.handler = handler
        self._waitset: WaitSet | None = None

    def poll(self) -> int:
        """Hand every sample that arrived since the last call to the handler, stamped with
        the time of this call; returns how many. A handler's exception drops that sample
        only (counted in ``node.handler_errors``)."""
        samples = self.reader.take(N=TAKE_BATCH)
        received = self.node.clock()
        n = 0
        for sample in samples:
            if type(sample) is not self.message:
                continue
            try:
                self.handler(sample, received)
                n += 1
            except Exception:  # noqa: BLE001 - a bad sample must not stop the loop
                self.node.handler_errors += 1
        return n

    def wait(self, timeout: float) -> bool:
        """Block (the interpreter released) until a sample is waiting or ``timeout`` seconds
        have passed; True if one is."""
        if self._waitset is None:
            self._waitset = WaitSet(self.node.participant)
            self._waitset.attach(ReadCondition(self.reader, SampleState.NotRead | ViewState.Any | InstanceState.Any))
        return self._waitset.wait(max(0, int(timeout * 1e9))) > 0


class PoseInput:
    """The slave's pose from a ``PoseStamped`` topic, held for ``timeout`` seconds.

    Parameters
    ----------
    scale : float
        Model units per metre (1000 for a model in mm).
    timeout : float
        Seconds after which the pose is stale.
    clock : callable
        The receiving node's clock.
    """

    def __init__(self, scale: float, timeout: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.scale = float(scale)
        self.held = HeldCommand(3, timeout, clock)
        #: The stamp of the latest accepted pose (None before the first).
        self.stamp: msgs.Time_ | None = None

    def on_message(self, msg: msgs.PoseStamped_, received: float) -> None:
        """Hold a pose (converted to model units); a non-finite one is refused (counted)."""
        x, y, z = msgs.position(msg)
        if self.held.put((x * self.scale, y * self.scale, z * self.scale), received):
            self.stamp = msg.header.stamp


class TwistInput:
    """A ``TwistStamped`` topic's linear velocity, held for ``timeout`` seconds, in model units/s."""

    def __init__(self, scale: float, timeout: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.scale = float(scale)
        self.held = HeldCommand(3, timeout, clock)

    def on_message(self, msg: msgs.TwistStamped_, received: float) -> None:
        """Hold a twist's linear part (converted to model units/s); a non-finite one is refused."""
        vx, vy, vz = msgs.linear(msg)
        self.held.put((vx * self.scale, vy * self.scale, vz * self.scale), received)


class StalePose(TeleprimError):
    """The robot's pose is stale or has not arrived."""


class Ros2Slave:
    """The robot as the loop's :class:`~teleprim.sharing.roles.Slave`: its pose from a topic,
    each velocity command published as a ``TwistStamped`` in metres per second.

    Parameters
    ----------
    pose : PoseInput
        Where the pose arrives.
    writer : DataWriter
        The command topic's writer.
    scale : float
        Model units per metre.
    frame : str
        The commands' ``frame_id``.
    velocity_limit : float
        Bound on every axis of a command (model units/s), applied before it is sent.
    """

    def __init__(self, pose: PoseInput, writer: DataWriter, scale: float, frame: str,
                 velocity_limit: float) -> None:
        self.pose = pose
        self.writer = writer
        self.scale = float(scale)
        self.frame = frame
        self.velocity_limit = float(velocity_limit)
        self.published = 0
        self._events = SlaveEvents((), (), 0, 0, 0.0, ())

    @property
    def position(self) -> np.ndarray:
        """The latest fresh pose, array shape (3,), model units.

        Raises
        ------
        StalePose
            If no pose has arrived within the timeout (check :meth:`fresh` first).
        """
        if not self.pose.held.fresh():
            raise StalePose("the robot's pose is stale")
        return self.pose.held.get()

    def fresh(self, now: float | None = None) -> bool:
        """A pose arrived within the timeout."""
        return self.pose.held.fresh(now)

    @property
    def contact_force(self) -> float:
        """A pose topic carries no force: 0."""
        return 0.0

    @property
    def events(self) -> SlaveEvents:
        """A robot reports no insertions or contacts over these topics: none."""
        return self._events

    def step(self, velocity: Sequence[float] | np.ndarray, dt: float | None = None) -> None:
        """Publish ``velocity`` (3 values, model units/s; non-finite values send zero, each
        axis clipped to the velocity limit) stamped with the pose it was computed from."""
        v = np.asarray(velocity, dtype=float)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            v = np.zeros(3)
        v = np.clip(v, -self.velocity_limit, self.velocity_limit) / self.scale
        at = self.pose.stamp if self.pose.stamp is not None else msgs.stamp(time.time())
        self.writer.write(msgs.twist_stamped(v, at, self.frame))
        self.published += 1


class Ros2Operator:
    """The master as the loop's :class:`~teleprim.sharing.roles.Operator`: its command is the
    latest twist from the operator's topic, zero once it is older than the timeout."""

    def __init__(self, twist: TwistInput) -> None:
        self.twist = twist

    def reset(self, position: np.ndarray, context: SessionContext | None = None) -> None:
        """Nothing to reset: the master is a person."""

    def command(self, t: float, position: np.ndarray, force: float = 0.0) -> np.ndarray:
        """The held twist, array shape (3,), model units/s (zeros when stale)."""
        return self.twist.held.get()

    def fresh(self, now: float | None = None) -> bool:
        """A twist arrived within the timeout."""
        return self.twist.held.fresh(now)

    def done(self, t: float) -> bool:
        """A person at a master is never done by the clock."""
        return False


__all__ = ["Handler", "PoseInput", "Ros2Node", "Ros2Operator", "Ros2Slave", "StalePose", "Subscription",
           "TwistInput"]
