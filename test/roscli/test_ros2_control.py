"""controller_node against a ros2_control robot, at the message level.

The test client plays both ros2_control controllers: it publishes ``joint_states`` the way
``joint_state_broadcaster`` does (every joint of the robot, here an extra ``swing``, in its
own order, with position, velocity and effort) and listens on
``effort_controller/commands`` (``std_msgs/Float64MultiArray``) as an effort
``forward_command_controller`` with ``joints: [bucket, stick, boom]`` does. Every command
must be the core controller's torque for that state and the published reference, in that
joint order.
"""
from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.ros

ORDER = ['bucket', 'stick', 'boom']          # the forward_command_controller's joints
ROBOT = ['swing', 'stick', 'boom', 'bucket']  # what joint_state_broadcaster publishes


def _expected():
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.build import make_controller, make_nominal_model, make_reference

    cfg = load_config(overrides={'mode': 'realtime', 'use_dob': False})
    model = make_nominal_model(cfg)
    return cfg, make_controller(cfg, model), make_reference(cfg, model).sampler()


def test_forward_command_interface_drives_a_ros2_control_robot(ros_procs, ros_client):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', name='trajectory')
    ctl = ros_procs.start_module(
        'backhoe_dob.nodes.controller_node', '--ros-args', '-p', 'mode:=realtime',
        '-p', 'use_dob:=false', '-p', 'command_interface:=forward_command',
        '-p', 'command_controller:=effort_controller',
        '-p', f'command_joints:=[{", ".join(ORDER)}]', name='controller')
    ctl.wait_for_line('controller ready', timeout=60, stream='any')
    assert 'commands on /effort_controller/commands' in ctl.stderr() + ctl.stdout()

    commands: list[list[float]] = []
    ros_client.node.create_subscription(Float64MultiArray, 'effort_controller/commands',
                                        lambda m: commands.append(list(m.data)),
                                        QoSProfile(depth=100,
                                                   reliability=ReliabilityPolicy.RELIABLE))
    pub = ros_client.node.create_publisher(JointState, 'joint_states', 10)
    assert ros_client.spin_until(lambda: pub.get_subscription_count() > 0
                                 and 'effort_controller/commands' in str(
                                     ros_client.node.get_topic_names_and_types()), 30)
    cfg, controller, sampler = _expected()
    rng = np.random.default_rng(3)

    def state(t: float):
        q_d, v_d, _ = sampler.evaluate(t)
        q = q_d + rng.normal(0.0, 0.01, 3)
        v = v_d + rng.normal(0.0, 0.05, 3)
        by_name = dict(zip(cfg.joint_names, zip(q, v)))
        by_name['swing'] = (0.3, -0.1)  # a joint our model locks: must be ignored
        msg = JointState(name=ROBOT)
        msg.header.stamp.sec, ns = divmod(int(round(t * 1e9)), 1_000_000_000)
        msg.header.stamp.nanosec = ns
        msg.position = [float(by_name[n][0]) for n in ROBOT]
        msg.velocity = [float(by_name[n][1]) for n in ROBOT]
        msg.effort = [0.0] * len(ROBOT)
        return msg, q, v

    # the controller commands once it has the reference (transient local): wait for that
    t = 0.5
    assert ros_client.spin_until(lambda: (pub.publish(state(t)[0]), bool(commands))[1], 30), \
        ctl.output()
    settled = []  # every warm-up state has been answered once the count stops growing
    assert ros_client.spin_until(
        lambda: (settled.append(len(commands)), len(settled) > 10
                 and settled[-1] == settled[-11])[1], 30)
    for k in range(25):
        t = 1.0 + 0.137 * k  # through the approach and into the soil
        msg, q, v = state(t)
        before = len(commands)
        pub.publish(msg)
        assert ros_client.spin_until(lambda: len(commands) > before, 10), ctl.output()
        ros_client.spin_for(0.05)
        assert len(commands) == before + 1  # one command per state
        q_d, v_d, a_d = sampler.evaluate(t)
        tau = controller.update(q, v, q_d, v_d, a_d, None)
        want = [tau[list(cfg.joint_names).index(n)] for n in ORDER]
        np.testing.assert_allclose(commands[-1], want, rtol=1e-9, atol=1e-9,
                                   err_msg=f't = {t}')
    # a state that lacks one of our joints is refused, not commanded from
    before = len(commands)
    bad, _, _ = state(t + 0.01)
    bad.name, bad.position = ROBOT[:3], list(bad.position[:3])
    bad.velocity, bad.effort = list(bad.velocity[:3]), [0.0] * 3
    pub.publish(bad)
    ros_client.spin_for(0.5)
    assert len(commands) == before
    assert ctl.returncode is None


def test_forward_command_interface_needs_realtime_and_the_joint_names(ros_procs):
    for args, words in ((['-p', 'command_interface:=forward_command'], 'needs mode realtime'),
                        (['-p', 'mode:=realtime', '-p', 'command_interface:=forward_command',
                          '-p', 'command_joints:=[boom, stick]'], 'command_joints must be')):
        p = ros_procs.start_module('backhoe_dob.nodes.controller_node', '--ros-args', *args)
        assert p.wait(60) == 2, p.output()
        lines = [ln for ln in p.stderr().splitlines() if ln.strip()]
        assert len(lines) == 1 and words in lines[0], p.output()
