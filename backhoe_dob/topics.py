"""The suite's topics: names (relative), message types and the QoS they are offered with.

ROS-free, so the offline simulator, the recorder and the analysis agree on one table.
``qos`` is ``(reliability, durability, depth)``; see README "Topics and QoS" for why.
"""
from __future__ import annotations

from typing import NamedTuple


class Topic(NamedTuple):
    name: str
    msgtype: str
    qos: tuple[str, str, int]


RELIABLE, BEST_EFFORT = 'reliable', 'best_effort'
VOLATILE, TRANSIENT_LOCAL = 'volatile', 'transient_local'

TOPICS: tuple[Topic, ...] = (
    Topic('joint_states', 'sensor_msgs/msg/JointState', (RELIABLE, VOLATILE, 100)),
    Topic('effort_command', 'sensor_msgs/msg/JointState', (RELIABLE, VOLATILE, 100)),
    Topic('reference_trajectory', 'trajectory_msgs/msg/JointTrajectory',
          (RELIABLE, TRANSIENT_LOCAL, 1)),
    Topic('disturbance_estimate', 'sensor_msgs/msg/JointState', (RELIABLE, VOLATILE, 100)),
    Topic('disturbance_true', 'sensor_msgs/msg/JointState', (RELIABLE, VOLATILE, 100)),
    Topic('bucket_wrench_estimate', 'geometry_msgs/msg/WrenchStamped',
          (BEST_EFFORT, VOLATILE, 1)),
    Topic('bucket_wrench_true', 'geometry_msgs/msg/WrenchStamped', (RELIABLE, VOLATILE, 100)),
    Topic('clock', 'rosgraph_msgs/msg/Clock', (BEST_EFFORT, VOLATILE, 1)),
    Topic('diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', (RELIABLE, VOLATILE, 10)),
    # haptic and teleop frontends (issue 5)
    Topic('haptic/force_feedback', 'geometry_msgs/msg/WrenchStamped',
          (BEST_EFFORT, VOLATILE, 1)),
    Topic('haptic/joint_feedback', 'sensor_msgs/msg/JointState', (BEST_EFFORT, VOLATILE, 1)),
    Topic('teleop/bucket_twist', 'geometry_msgs/msg/TwistStamped', (RELIABLE, VOLATILE, 10)),
    # the dig-swing-dump cycle's payload (docs/payload.md)
    Topic('payload_estimate', 'geometry_msgs/msg/InertiaStamped', (RELIABLE, VOLATILE, 10)),
    Topic('payload_estimate_std', 'geometry_msgs/msg/InertiaStamped',
          (RELIABLE, VOLATILE, 10)),
    Topic('payload_true', 'geometry_msgs/msg/InertiaStamped', (RELIABLE, VOLATILE, 10)),
)

#: The payload topics (recorded on the dig-swing-dump cycle).
PAYLOAD_TOPICS = ('payload_estimate', 'payload_estimate_std', 'payload_true')

TOPIC_BY_NAME = {t.name: t for t in TOPICS}

#: Topics the analysis needs in a bag.
ANALYSIS_TOPICS = ('joint_states', 'reference_trajectory', 'disturbance_estimate',
                   'disturbance_true')


def bare(name: str) -> str:
    """Topic name without namespace or leading slash: ``/ns/joint_states`` -> ``joint_states``."""
    return name.rstrip('/').rsplit('/', 1)[-1]
