"""teleprim's ROS 2 messages against an independent definition of their layout.

Each DDS struct of :mod:`teleprim.interfaces.ros2.messages` is serialised by Cyclone DDS and
the same message by ``rosbags``' CDR serialiser, whose types are generated from ROS 2's own
``.msg`` definitions (Humble and Jazzy typestores); the bytes must be equal, for any field
values (hypothesis), and each side must read the other's bytes back.
"""


import math
from dataclasses import dataclass

import pytest
from cyclonedds.idl import IdlStruct, types
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from teleprim.errors import ArgumentError
from teleprim.interfaces.ros2 import messages as m

STORES = {"humble": get_typestore(Stores.ROS2_HUMBLE), "jazzy": get_typestore(Stores.ROS2_JAZZY)}

doubles = st.floats(allow_nan=False, allow_infinity=False, width=64)
int32 = st.integers(-(2**31), 2**31 - 1)
uint32 = st.integers(0, 2**32 - 1)
frames = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",), exclude_characters="\x00"), max_size=40)


def _rosbags(store, ros_name: str, fields: dict):
    return store.types[ros_name](**fields)


def _time(store, sec, nanosec):
    return _rosbags(store, "builtin_interfaces/msg/Time", {"sec": sec, "nanosec": nanosec})


def _header(store, sec, nanosec, frame):
    return _rosbags(store, "std_msgs/msg/Header", {"stamp": _time(store, sec, nanosec), "frame_id": frame})


def _vector(store, name, x, y, z):
    return _rosbags(store, name, {"x": x, "y": y, "z": z})


def _both_ways(dds_msg, store, ros_msg, ros_name):
    """The two serialisations, and each side's reading of the other's bytes:
    ``(ours, theirs, ours_read_by_rosbags, theirs_read_by_dds)``."""
    ours = bytes(dds_msg.serialize())
    theirs = bytes(store.serialize_cdr(ros_msg, ros_name))
    return ours, theirs, store.deserialize_cdr(ours, ros_name), type(dds_msg).deserialize(theirs)


def test_every_struct_has_its_ros_name_and_dds_type_name():
    for struct, ros_name in m.ROS_NAMES.items():
        package, _, name = ros_name.split("/")
        assert struct.__name__ == name + "_"
        assert struct.__idl_typename__ == f"{package}::msg::dds_::{name}_"
        for store in STORES.values():
            assert ros_name in store.types


@pytest.mark.parametrize("distro", sorted(STORES))
@settings(max_examples=25, deadline=None)
@given(sec=int32, nanosec=uint32, frame=frames, v=st.lists(doubles, min_size=6, max_size=6))
def test_twist_stamped_bytes(distro, sec, nanosec, frame, v):
    store = STORES[distro]
    ours = m.TwistStamped_(m.Header_(m.Time_(sec, nanosec), frame),
                           m.Twist_(m.Vector3_(*v[:3]), m.Vector3_(*v[3:])))
    theirs = _rosbags(store, "geometry_msgs/msg/TwistStamped", {
        "header": _header(store, sec, nanosec, frame),
        "twist": _rosbags(store, "geometry_msgs/msg/Twist", {
            "linear": _vector(store, "geometry_msgs/msg/Vector3", *v[:3]),
            "angular": _vector(store, "geometry_msgs/msg/Vector3", *v[3:])})})
    mine, rosbags_bytes, read_by_rosbags, read_by_dds = _both_ways(ours, store, theirs,
                                                                   "geometry_msgs/msg/TwistStamped")
    assert mine == rosbags_bytes
    assert read_by_rosbags == theirs and read_by_dds == ours


@pytest.mark.parametrize("distro", sorted(STORES))
@settings(max_examples=25, deadline=None)
@given(sec=int32, nanosec=uint32, frame=frames, p=st.lists(doubles, min_size=7, max_size=7))
def test_pose_stamped_bytes(distro, sec, nanosec, frame, p):
    store = STORES[distro]
    ours = m.PoseStamped_(m.Header_(m.Time_(sec, nanosec), frame),
                          m.Pose_(m.Point_(*p[:3]), m.Quaternion_(*p[3:])))
    theirs = _rosbags(store, "geometry_msgs/msg/PoseStamped", {
        "header": _header(store, sec, nanosec, frame),
        "pose": _rosbags(store, "geometry_msgs/msg/Pose", {
            "position": _vector(store, "geometry_msgs/msg/Point", *p[:3]),
            "orientation": _rosbags(store, "geometry_msgs/msg/Quaternion",
                                    dict(zip("xyzw", p[3:])))})})
    mine, rosbags_bytes, read_by_rosbags, read_by_dds = _both_ways(ours, store, theirs,
                                                                   "geometry_msgs/msg/PoseStamped")
    assert mine == rosbags_bytes
    assert read_by_rosbags == theirs and read_by_dds == ours


@pytest.mark.parametrize("distro", sorted(STORES))
@settings(max_examples=20, deadline=None)
@given(text=frames, flag=st.booleans())
def test_string_bool_empty_bytes(distro, text, flag):
    store = STORES[distro]
    for ours, name, fields in ((m.String_(text), "std_msgs/msg/String", {"data": text}),
                               (m.Bool_(flag), "std_msgs/msg/Bool", {"data": flag}),
                               (m.Empty_(), "std_msgs/msg/Empty", {})):
        theirs = _rosbags(store, name, fields)
        mine, rosbags_bytes, read_by_rosbags, read_by_dds = _both_ways(ours, store, theirs, name)
        assert mine == rosbags_bytes, name
        assert read_by_rosbags == theirs and read_by_dds == ours, name


@dataclass
class _SwappedVector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    """A wrong layout (z before x), to show the byte check can tell."""

    z: types.float64
    y: types.float64
    x: types.float64


@dataclass
class _SingleVector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    """A wrong layout (float32 fields)."""

    x: types.float32
    y: types.float32
    z: types.float32


@pytest.mark.parametrize("wrong", [_SwappedVector3(3.0, 2.0, 1.0), _SingleVector3(1.0, 2.0, 3.0)])
def test_the_byte_check_tells_a_wrong_layout(wrong):
    store = STORES["jazzy"]
    right = m.Vector3_(1.0, 2.0, 3.0)
    theirs = _vector(store, "geometry_msgs/msg/Vector3", 1.0, 2.0, 3.0)
    assert _both_ways(right, store, theirs, "geometry_msgs/msg/Vector3")[0] == bytes(
        store.serialize_cdr(theirs, "geometry_msgs/msg/Vector3"))
    assert bytes(wrong.serialize()) != bytes(store.serialize_cdr(theirs, "geometry_msgs/msg/Vector3"))


def test_helpers_build_the_messages_teleprim_sends():
    at = m.stamp(1700000000.25)
    assert (at.sec, at.nanosec) == (1700000000, 250000000)
    assert math.isclose(m.seconds(at), 1700000000.25)
    twist = m.twist_stamped([0.1, -0.2, 0.3], at, "base_link")
    assert m.linear(twist) == (0.1, -0.2, 0.3) and twist.header.frame_id == "base_link"
    assert (twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z) == (0.0, 0.0, 0.0)
    pose = m.pose_stamped([1.0, 2.0, 3.0], at, "world")
    assert m.position(pose) == (1.0, 2.0, 3.0) and pose.pose.orientation.w == 1.0


@pytest.mark.parametrize("name,dds", [("/teleprim/status", "rt/teleprim/status"), ("/a", "rt/a"),
                                      ("/servo_node/delta_twist_cmds", "rt/servo_node/delta_twist_cmds")])
def test_topic_names_map_as_ros2_does(name, dds):
    assert m.dds_topic(name) == dds


@pytest.mark.parametrize("bad", ["teleprim/status", "/", "/a/", "//a", "/a b", "/1a", "", "/a//b"])
def test_invalid_topic_names_are_refused(bad):
    with pytest.raises(ArgumentError, match="absolute ROS 2 name"):
        m.dds_topic(bad)
