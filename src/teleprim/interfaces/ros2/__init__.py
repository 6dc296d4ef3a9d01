"""ROS 2 without a ROS installation: teleprim's topics over Eclipse Cyclone DDS.

``messages`` (ROS 2's message types as DDS structs), ``qos`` (the topics' QoS), ``dds`` (the
DDS configuration), ``node`` (a participant, the loop's slave and operator roles over it),
``serve`` (``teleprim serve --ros2``: the live shared-control loop), ``kinematic_robot`` and
``replay_master`` (a robot and a master for tests and for users without either).
"""
