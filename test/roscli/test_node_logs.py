"""What the nodes say in their logs: one line when ready, and a line when an input stream
the controller needs stops or returns (diagnostics says it continuously; a user watching
``ros2 launch`` output should not have to subscribe to it)."""
from __future__ import annotations

import re
import time

import pytest

pytestmark = pytest.mark.ros

NAMES = ['boom', 'stick', 'bucket']


def _state(t_ns: int, effort=(0.0, 0.0, 0.0)):
    from sensor_msgs.msg import JointState

    msg = JointState(name=NAMES, position=[0.3, -1.2, -1.0], velocity=[0.0] * 3,
                     effort=list(effort))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    return msg


def test_nodes_say_once_that_they_are_ready_and_with_what(ros_procs):
    procs = {n: ros_procs.start_module(f'backhoe_dob.nodes.{n}', name=n)
             for n in ('controller_node', 'observer_node')}
    procs['controller_node'].wait_for_line(
        r'controller ready: lockstep, kp \[900.0, 900.0, 900.0\], kd \[60.0, 60.0, 60.0\], '
        r'use_dob True, ideal actuation, commands on /effort_command', timeout=60,
        stream='any')
    procs['observer_node'].wait_for_line(
        r'observer ready: momentum form, k0 \[150.0, 150.0, 150.0\], estimates on '
        r'/disturbance_estimate', timeout=60, stream='any')


def test_controller_says_when_the_estimates_stop_and_return(ros_procs, ros_client):
    from sensor_msgs.msg import JointState

    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', name='trajectory')
    ctl = ros_procs.start_module(
        'backhoe_dob.nodes.controller_node', '--ros-args', '-p', 'mode:=realtime',
        '-p', 'estimate_timeout:=0.3', '-p', 'state_timeout:=2.0', name='controller')
    ctl.wait_for_line('controller ready', timeout=60, stream='any')
    states = ros_client.node.create_publisher(JointState, 'joint_states', 10)
    estimates = ros_client.node.create_publisher(JointState, 'disturbance_estimate', 10)
    commands = []
    ros_client.node.create_subscription(JointState, 'effort_command', commands.append, 100)
    t = [0]

    def tick(with_estimate: bool):
        t[0] += 10_000_000
        if with_estimate:
            estimates.publish(_state(t[0], (1.0, 1.0, 1.0)))
        states.publish(_state(t[0]))
        ros_client.spin_for(0.01)

    def feed_until(with_estimate: bool, pattern: str, timeout: float = 30.0):
        end = time.monotonic() + timeout
        while not re.search(pattern, ctl.stderr() + ctl.stdout()):
            assert time.monotonic() < end, ctl.output()
            tick(with_estimate)

    feed_until(True, 'reference received')
    assert ros_client.spin_until(lambda: (tick(True), len(commands) > 20)[1], 30)
    feed_until(False, r'disturbance_estimate stopped \d+\.\d+ s ago: fading the '
                      r'compensation out over 0\.2 s')
    feed_until(True, 'disturbance_estimate back: compensating again')
    text = ctl.stderr() + ctl.stdout()
    assert text.count('disturbance_estimate stopped') == 1, text  # said once, not per state


def test_controller_says_the_first_reference_at_info_and_the_next_at_debug(ros_procs,
                                                                           ros_client):
    # in teleop a segment arrives every 20 ms: an INFO line each flooded the terminal
    from backhoe_dob.core.build import make_reference
    from backhoe_dob.core.config import load_config
    from backhoe_dob.nodes.conversions import reference_to_msg
    from backhoe_dob.nodes.ros_util import topic_qos
    from trajectory_msgs.msg import JointTrajectory

    ctl = ros_procs.start_module('backhoe_dob.nodes.controller_node', '--ros-args',
                                 '--log-level', 'controller_node:=debug', name='controller')
    ctl.wait_for_line('controller ready', timeout=60, stream='any')
    from sensor_msgs.msg import JointState

    pub = ros_client.node.create_publisher(JointTrajectory, 'reference_trajectory',
                                           topic_qos('reference_trajectory', writer=True))
    # a state first: a trajectory is taken at the stamp of the newest state ("now")
    states = ros_client.node.create_publisher(JointState, 'joint_states', 10)
    msg = reference_to_msg(make_reference(load_config()))

    def debug_lines() -> int:
        return len(re.findall(r'\[DEBUG\].*reference received', ctl.stderr() + ctl.stdout()))
    end = time.monotonic() + 60
    t = 0
    while debug_lines() < 3:
        assert time.monotonic() < end, ctl.output()
        t += 1_000_000
        states.publish(_state(t))
        pub.publish(msg)
        ros_client.spin_for(0.2)
    text = ctl.stderr() + ctl.stdout()
    assert len(re.findall(r'\[INFO\].*reference received: 801 points \(quintic\), 8.00 s',
                          text)) == 1, text
