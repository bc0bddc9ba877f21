"""``command_interface: topic_based`` over real Fast DDS, against a robot that talks to the
controller as one talks to ``topic_based_ros2_control`` (PickNikRobotics, 0.3.0).

That plugin, in ``src/topic_based_system.cpp``, publishes its commands as
``sensor_msgs/JointState`` on ``joint_commands_topic`` with ``rclcpp::QoS(1)`` (reliable,
volatile, depth 1): ``name`` = every joint of its URDF in order, and per joint only the
fields of its command interfaces (an effort-only joint: ``effort``; ``position`` and
``velocity`` empty); it reads its robot's ``joint_states_topic`` with
``rclcpp::SensorDataQoS()`` (best effort) by name, any order, other joints ignored.  Its test
robot (``test/topic_based_robot.py``) publishes states best effort and reads the commands
with ``QoSProfile(depth=1)``, each joint by ``msg.name.index(joint)``.  The client here does
the same, and every command is checked against the core controller on the same state.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

pytestmark = pytest.mark.ros

HANG = 60.0
TOPIC = '/robot_joint_commands'  # the plugin's default joint_commands_topic
OVERRIDES = {'mode': 'realtime', 'use_dob': False, 'command_interface': 'topic_based',
             'joint_commands_topic': TOPIC, 'command_joints': ['bucket', 'boom', 'stick']}


def test_topic_based_commands_are_what_the_plugin_sends_and_equal_the_core_controller(
        ros_procs, ros_client):
    from rclpy.qos import QoSProfile, qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from backhoe_dob.core.build import make_controller, make_nominal_model, make_reference
    from backhoe_dob.core.config import load_config

    cfg = load_config(overrides=OVERRIDES)
    model = make_nominal_model(cfg)
    core = make_controller(cfg, model)
    sampler = make_reference(cfg, model).sampler(kernels=cfg.kernels)
    names = list(cfg.joint_names)
    params = [a for k, v in OVERRIDES.items()
              for a in ('-p', f'{k}:={v}' if not isinstance(v, list) else
                        f'{k}:=[{",".join(repr(x) for x in v)}]')]
    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', '--ros-args', *params,
                           name='trajectory')
    ctl = ros_procs.start_module('backhoe_dob.nodes.controller_node', '--ros-args', *params,
                                 name='controller')
    got: list = []

    def on_command(msg):  # as TopicBasedRobot.command_callback / filter_joint_state_msg
        got.append(msg)

    node = ros_client.node
    node.create_subscription(JointState, TOPIC, on_command, QoSProfile(depth=1))
    states = node.create_publisher(JointState, 'joint_states', qos_profile_sensor_data)
    assert ros_client.spin_until(lambda: states.get_subscription_count() > 0, HANG)
    # the robot's joints in its own order, one more than the controller's (not commanded)
    robot = ['stick', 'gripper', 'bucket', 'boom']
    rng = np.random.default_rng(3)
    sent: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    k = 0

    def publish():
        nonlocal k
        k += 1
        stamp = k * 5_000_000
        q_d = sampler.evaluate(stamp * 1e-9)[0]
        q = q_d + rng.normal(0.0, 0.01, 3)
        v = rng.normal(0.0, 0.05, 3)
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        m.name = robot
        by = dict(zip(names, zip(q, v)))
        m.position = [float(by[j][0]) if j in by else 0.3 for j in robot]
        m.velocity = [float(by[j][1]) if j in by else 0.0 for j in robot]
        m.effort = [0.0] * len(robot)
        states.publish(m)
        sent[stamp] = (q, v)

    checked = 0
    while checked < 50:
        publish()
        ros_client.spin_for(0.005)
        assert k < 4000, ctl.output()[-2000:]
        while got:
            msg = got.pop(0)
            # the shape the plugin sends: every commanded joint named, efforts only
            assert list(msg.name) == OVERRIDES['command_joints']
            assert len(msg.position) == 0 and len(msg.velocity) == 0
            assert len(msg.effort) == len(msg.name)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            assert stamp in sent, stamp  # it answers a state: stamped as that state
            q, v = sent[stamp]
            ref = sampler.evaluate(stamp * 1e-9)
            want = core.update(q, v, ref[0], ref[1], ref[2], None)
            effort = np.array([msg.effort[msg.name.index(j)] for j in names])  # by name
            np.testing.assert_allclose(effort, want, rtol=1e-12, atol=1e-9)
            checked += 1
    assert 'commands on /robot_joint_commands' in ctl.output()
