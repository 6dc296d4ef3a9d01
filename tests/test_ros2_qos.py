"""The QoS of teleprim's ROS 2 topics, checked by DDS itself: readers and writers on two
participants of one domain (over 127.0.0.1) that must match, and ones that must not."""

from __future__ import annotations

import time

import pytest
from cyclonedds.core import Policy, Qos
from ros2_procs import new_domain, use_loopback_here

from teleprim.interfaces.ros2 import messages as m
from teleprim.interfaces.ros2 import qos

#: MoveIt Servo's twist subscription on rmw_cyclonedds: SystemDefaultsQoS, reliable, volatile.
SERVO_SUBSCRIPTION = Qos(Policy.Reliability.Reliable(qos.MAX_BLOCKING), Policy.Durability.Volatile,
                         Policy.History.KeepLast(1))
#: A publisher with rclcpp::SensorDataQoS().
SENSOR_PUBLISHER = qos.SENSOR_DATA
#: A best-effort twist publisher (a joystick driver).
BEST_EFFORT_PUBLISHER = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(1))
#: A late-joiner subscription (transient local): a volatile writer cannot serve it.
TRANSIENT_SUBSCRIPTION = Qos(Policy.Reliability.Reliable(qos.MAX_BLOCKING), Policy.Durability.TransientLocal,
                             Policy.History.KeepLast(1))


@pytest.fixture
def nodes():
    use_loopback_here()
    from teleprim.interfaces.ros2.node import Ros2Node

    domain = new_domain()
    return Ros2Node(domain), Ros2Node(domain)


def _pair(nodes, topic, message, writer_qos, reader_qos):
    a, b = nodes
    writer = a.writer(topic, message, writer_qos)
    got: list = []
    sub = b.subscribe(topic, message, reader_qos, lambda msg, received: got.append(msg))
    return writer, sub, got


def _matched(writer, reader, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if writer.get_matched_subscriptions() and reader.reader.get_matched_publications():
            return True
        time.sleep(0.02)
    return False


def _incompatible(writer, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if writer.get_offered_incompatible_qos_status().total_count > 0:
            return True
        time.sleep(0.02)
    return False


def test_the_command_reaches_moveit_servos_subscription(nodes):
    writer, sub, got = _pair(nodes, "/servo_node/delta_twist_cmds", m.TwistStamped_,
                             qos.SERVE_QOS["command"], SERVO_SUBSCRIPTION)
    assert _matched(writer, sub)
    msg = m.twist_stamped([0.01, 0.0, -0.02], m.stamp(1.5), "base_link")
    end = time.monotonic() + 5
    while not got and time.monotonic() < end:
        writer.write(msg)
        sub.wait(0.05)
        sub.poll()
    assert got and got[0] == msg


def test_poses_are_heard_from_reliable_and_best_effort_publishers(nodes):
    for name, offered in (("reliable", qos.SERVO), ("sensor", SENSOR_PUBLISHER)):
        writer, reader, _ = _pair(nodes, f"/pose_{name}", m.PoseStamped_, offered, qos.SERVE_QOS["pose"])
        assert _matched(writer, reader), name


def test_a_best_effort_writer_does_not_match_a_reliable_reader(nodes):
    # What would happen to MoveIt Servo if teleprim published best-effort: no match, and DDS
    # says why (an incompatible-QoS status on the writer).
    writer, reader, _ = _pair(nodes, "/servo_node/delta_twist_cmds", m.TwistStamped_, BEST_EFFORT_PUBLISHER,
                              SERVO_SUBSCRIPTION)
    assert _incompatible(writer)
    assert not writer.get_matched_subscriptions() and not reader.reader.get_matched_publications()


def test_the_status_does_not_serve_a_transient_local_subscription(nodes):
    writer, reader, _ = _pair(nodes, "/teleprim/status", m.String_, qos.SERVE_QOS["status"], TRANSIENT_SUBSCRIPTION)
    assert _incompatible(writer)
    assert not writer.get_matched_subscriptions()
