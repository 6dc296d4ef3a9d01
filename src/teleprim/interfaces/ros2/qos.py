"""Quality of service of teleprim's ROS 2 topics, chosen to match what ROS 2 nodes offer and ask.

DDS matches a reader and a writer only if the writer offers at least what the reader asks: a
reliable reader never hears a best-effort writer, a best-effort reader hears both.

MoveIt Servo subscribes to its twist commands and publishes its status with
``rclcpp::SystemDefaultsQoS()`` (moveit2, ``moveit_ros/moveit_servo/src/servo_node.cpp``,
Jazzy; Humble's ``servo_calcs.cpp`` uses a depth of ``ROS_QUEUE_SIZE`` = 2 with the same
policies), which rmw_cyclonedds turns into reliable, volatile, keep-last (depth 1 when the
depth is the system default; ``rmw_cyclonedds_cpp/src/rmw_node.cpp``,
``create_readwrite_qos``). teleprim's merged command is therefore published reliable and
volatile: Servo's reliable subscription matches it, as does any best-effort one.

Poses are sensor data: ``rclcpp::SensorDataQoS()`` (``rmw_qos_profile_sensor_data``: best
effort, volatile, keep last 5). teleprim reads them best-effort, so any pose publisher,
reliable or not, matches; a late pose is worth nothing, a retransmitted one less.

The operator's twist is read best-effort for the same reason (a joystick or haptic master
may publish either way); the e-stop and reset are reliable both ways: they must not be lost.
"""

from __future__ import annotations

from cyclonedds.core import Policy, Qos
from cyclonedds.util import duration

#: How long a reliable writer may block on a full history (it never should: keep-last).
MAX_BLOCKING = duration(milliseconds=100)

#: MoveIt Servo's twist subscription and status publisher (SystemDefaultsQoS on Cyclone DDS).
SERVO = Qos(Policy.Reliability.Reliable(MAX_BLOCKING), Policy.Durability.Volatile, Policy.History.KeepLast(1))
#: rclcpp::SensorDataQoS(): best effort, volatile, keep last 5.
SENSOR_DATA = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(5))
#: A reader that hears any writer: best effort, the latest sample only.
ANY_WRITER = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(1))
#: Events that must arrive (e-stop, reset): reliable, a few queued.
EVENTS = Qos(Policy.Reliability.Reliable(MAX_BLOCKING), Policy.Durability.Volatile, Policy.History.KeepLast(10))

#: teleprim serve's QoS per topic role: (what it asks as a reader, or offers as a writer).
SERVE_QOS: dict[str, Qos] = {
    "pose": SENSOR_DATA,       # reader: any pose publisher
    "operator": ANY_WRITER,    # reader: any master
    "command": SERVO,          # writer: MoveIt Servo's subscription matches
    "status": SERVO,           # writer: as Servo publishes its own status
    "estop": EVENTS,           # reader
    "reset": EVENTS,           # reader
}

__all__ = ["ANY_WRITER", "EVENTS", "MAX_BLOCKING", "SENSOR_DATA", "SERVE_QOS", "SERVO"]
