"""The ROS 2 messages teleprim speaks, as DDS types with ROS 2's own names and layouts.

A ROS 2 node (Humble, Jazzy) on Cyclone DDS or Fast DDS finds a topic by its DDS name and
type name: the topic ``/teleprim/slave_twist`` is the DDS topic ``rt/teleprim/slave_twist``
and ``geometry_msgs/msg/TwistStamped`` is the DDS type
``geometry_msgs::msg::dds_::TwistStamped_``, serialised as plain (XCDR1) CDR. These
structs declare exactly that, field for field in the order of ROS 2's ``.msg`` files, with
Cyclone DDS's :class:`~cyclonedds.idl.IdlStruct`; ``tests/test_ros2_messages.py`` checks
their bytes against ``rosbags``' CDR serialiser, which is generated from ROS 2's own
message definitions.

The status is a ``std_msgs/msg/String`` carrying JSON, which ``ros2 topic echo`` prints as
it is; the e-stop a ``std_msgs/msg/Bool`` (``true`` halts) and the reset a
``std_msgs/msg/Empty``.
"""

# No "from __future__ import annotations": cyclonedds reads these fields' annotations as
# objects (a string "str" would be looked up as a name of this module).
import math
import re
from dataclasses import dataclass

import cyclonedds.idl.types as types
import numpy as np
from cyclonedds.idl import IdlStruct

from teleprim.errors import ArgumentError

#: Model units per metre, by the model's unit: ROS 2 messages are in metres (REP 103).
UNITS: dict[str, float] = {"m": 1.0, "mm": 1000.0}
#: The DDS topic prefix of ROS 2 topics (rmw's "rt/": ROS topic).
TOPIC_PREFIX = "rt"
# ROS 2 topic names (design article "Topic and Service name mapping to DDS"), absolute.
_TOPIC = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)+")


@dataclass
class Time_(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    """``builtin_interfaces/msg/Time``: seconds and nanoseconds since the epoch."""

    sec: types.int32
    nanosec: types.uint32


@dataclass
class Header_(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    """``std_msgs/msg/Header``."""

    stamp: Time_
    frame_id: str


@dataclass
class Point_(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    """``geometry_msgs/msg/Point``."""

    x: types.float64
    y: types.float64
    z: types.float64


@dataclass
class Quaternion_(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    """``geometry_msgs/msg/Quaternion``."""

    x: types.float64
    y: types.float64
    z: types.float64
    w: types.float64


@dataclass
class Pose_(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    """``geometry_msgs/msg/Pose``."""

    position: Point_
    orientation: Quaternion_


@dataclass
class PoseStamped_(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    """``geometry_msgs/msg/PoseStamped``: the slave's end-effector pose."""

    header: Header_
    pose: Pose_


@dataclass
class Vector3_(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    """``geometry_msgs/msg/Vector3``."""

    x: types.float64
    y: types.float64
    z: types.float64


@dataclass
class Twist_(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    """``geometry_msgs/msg/Twist``."""

    linear: Vector3_
    angular: Vector3_


@dataclass
class TwistStamped_(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    """``geometry_msgs/msg/TwistStamped``: a velocity command (the operator's, the merged one)."""

    header: Header_
    twist: Twist_


@dataclass
class String_(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    """``std_msgs/msg/String``: the status, as JSON."""

    data: str


@dataclass
class Bool_(IdlStruct, typename="std_msgs::msg::dds_::Bool_"):
    """``std_msgs/msg/Bool``: the e-stop (``true`` halts)."""

    data: bool


@dataclass
class Empty_(IdlStruct, typename="std_msgs::msg::dds_::Empty_"):
    """``std_msgs/msg/Empty``: the reset. IDL forbids an empty struct, so rosidl's DDS IDL
    gives it this one byte (its name is rosidl's)."""

    structure_needs_at_least_one_member: types.uint8 = 0


#: Each struct's ROS 2 message name (what ``ros2 topic info`` shows, rosbags' key).
ROS_NAMES: dict[type, str] = {
    Time_: "builtin_interfaces/msg/Time",
    Header_: "std_msgs/msg/Header",
    Point_: "geometry_msgs/msg/Point",
    Quaternion_: "geometry_msgs/msg/Quaternion",
    Pose_: "geometry_msgs/msg/Pose",
    PoseStamped_: "geometry_msgs/msg/PoseStamped",
    Vector3_: "geometry_msgs/msg/Vector3",
    Twist_: "geometry_msgs/msg/Twist",
    TwistStamped_: "geometry_msgs/msg/TwistStamped",
    String_: "std_msgs/msg/String",
    Bool_: "std_msgs/msg/Bool",
    Empty_: "std_msgs/msg/Empty",
}


def dds_topic(name: str) -> str:
    """The DDS topic of the ROS 2 topic ``name`` (``/teleprim/status`` -> ``rt/teleprim/status``).

    Raises
    ------
    ArgumentError
        If ``name`` is not an absolute ROS 2 topic name (``/`` then names of letters, digits
        and ``_``, separated by ``/``).
    """
    if not isinstance(name, str) or not _TOPIC.fullmatch(name):
        raise ArgumentError(f"a topic must be an absolute ROS 2 name like /teleprim/status, got {name!r}",
                            parameter="topic")
    return TOPIC_PREFIX + name


def stamp(seconds: float) -> Time_:
    """``seconds`` since the epoch as a ROS 2 time."""
    sec = math.floor(seconds)
    nanosec = min(int(round((seconds - sec) * 1e9)), 999_999_999)
    return Time_(int(sec), nanosec)


def seconds(t: Time_) -> float:
    """A ROS 2 time in seconds since the epoch."""
    return t.sec + t.nanosec * 1e-9


def twist_stamped(velocity: np.ndarray, at: Time_, frame: str) -> TwistStamped_:
    """A linear velocity, array shape (3,) in m/s, as a stamped twist (no rotation)."""
    vx, vy, vz = (float(v) for v in velocity)
    return TwistStamped_(Header_(at, frame), Twist_(Vector3_(vx, vy, vz), Vector3_(0.0, 0.0, 0.0)))


def pose_stamped(position: np.ndarray, at: Time_, frame: str) -> PoseStamped_:
    """A position, array shape (3,) in m, as a stamped pose (identity orientation)."""
    x, y, z = (float(p) for p in position)
    return PoseStamped_(Header_(at, frame), Pose_(Point_(x, y, z), Quaternion_(0.0, 0.0, 0.0, 1.0)))


def linear(msg: TwistStamped_) -> tuple[float, float, float]:
    """The linear part of a stamped twist (m/s)."""
    v = msg.twist.linear
    return (v.x, v.y, v.z)


def position(msg: PoseStamped_) -> tuple[float, float, float]:
    """The position of a stamped pose (m)."""
    p = msg.pose.position
    return (p.x, p.y, p.z)


__all__ = ["ROS_NAMES", "TOPIC_PREFIX", "UNITS", "Bool_", "Empty_", "Header_", "Point_", "Pose_", "PoseStamped_",
           "Quaternion_", "String_", "Time_", "Twist_", "TwistStamped_", "Vector3_", "dds_topic", "linear",
           "pose_stamped", "position", "seconds", "stamp", "twist_stamped"]
