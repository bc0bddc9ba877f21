"""Adversarial input never reaches the actuator as a non-finite or out-of-limit torque.

Property-based (hypothesis): at the conversion layer with many examples, and against a live
controller_node over real DDS with fewer, each followed by good input to show recovery.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

NAMES = ['boom', 'stick', 'bucket']
LIMIT = np.array([3000.0, 1500.0, 800.0])

floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, 1e308, -1e308, 1e-320, float('nan'), float('inf')]))
names = st.one_of(
    st.just(NAMES), st.permutations(NAMES),
    st.lists(st.sampled_from(NAMES + ['swing', 'arm', '']), min_size=0, max_size=5))


@st.composite
def joint_states(draw):
    from sensor_msgs.msg import JointState
    m = JointState()
    m.name = draw(names)
    n = len(m.name)
    for field in ('position', 'velocity', 'effort'):
        size = draw(st.one_of(st.just(n), st.integers(0, 6)))
        setattr(m, field, [draw(floats) for _ in range(size)])
    m.header.stamp.sec = draw(st.sampled_from([0, 1, 2**31 - 1]))
    m.header.stamp.nanosec = draw(st.integers(0, 999_999_999))
    return m


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(joint_states())
def test_conversion_either_rejects_or_returns_finite_arrays_by_name(msg):
    from backhoe_dob.nodes.ros_util import JointStateRejected, joint_state_to_arrays

    try:
        q, v = joint_state_to_arrays(msg, NAMES, ('position', 'velocity'))
    except JointStateRejected as exc:
        assert exc.reason and '\n' not in exc.reason
        return
    assert sorted(msg.name) == sorted(NAMES)
    for arr, field in ((q, 'position'), (v, 'velocity')):
        assert np.all(np.isfinite(arr))
        src = dict(zip(msg.name, getattr(msg, field)))
        np.testing.assert_array_equal(arr, [src[j] for j in NAMES])


@settings(max_examples=300, deadline=None)
@given(st.lists(floats, min_size=3, max_size=3), st.lists(floats, min_size=3, max_size=3),
       st.lists(floats, min_size=3, max_size=3))
def test_core_controller_never_returns_a_non_finite_or_out_of_limit_torque(q, v, hat):
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.errors import InputError
    from backhoe_dob.core.build import make_controller

    ctl = _controller_cache.get('c') or _controller_cache.setdefault(
        'c', make_controller(load_config()))
    try:
        tau = ctl.update(np.array(q), np.array(v), np.zeros(3), np.zeros(3), np.zeros(3),
                         np.array(hat))
    except InputError:
        return
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= ctl.torque_limit)


_controller_cache: dict = {}


@pytest.mark.ros
@pytest.mark.filterwarnings('ignore::hypothesis.errors.NonInteractiveExampleWarning')
def test_live_controller_rejects_bad_states_counts_them_and_recovers(ros_procs, ros_client):
    """Random bad joint_states and disturbance_estimate messages against a realtime
    controller: every effort_command stays finite and within limits, rejections show on
    diagnostics, and good states are answered again afterwards."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from backhoe_dob.nodes.ros_util import COMMAND_QOS, STATE_QOS

    args = ('--ros-args', '-p', 'mode:=realtime')
    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', *args, name='trajectory')
    ros_procs.start_module('backhoe_dob.nodes.controller_node', *args, name='controller')
    cmds, diags = [], []
    ros_client.node.create_subscription(JointState, 'effort_command', cmds.append, COMMAND_QOS)
    ros_client.node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 50)
    pub = ros_client.node.create_publisher(JointState, 'joint_states', STATE_QOS)
    est = ros_client.node.create_publisher(JointState, 'disturbance_estimate', STATE_QOS)
    assert ros_client.spin_until(lambda: pub.get_subscription_count() > 0
                                 and est.get_subscription_count() > 0, 60)
    stamp = [0]

    def good(q=(0.5, -1.25, -0.8)):
        m = JointState()
        stamp[0] += 1_000_000
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp[0], 1_000_000_000)
        m.name = list(NAMES)
        m.position, m.velocity, m.effort = list(q), [0.0] * 3, [0.0] * 3
        return m

    # the controller has its reference once good states are answered
    assert ros_client.spin_until(lambda: (pub.publish(good()), len(cmds) > 5)[1], 60)
    rng = np.random.default_rng(7)
    strategy = joint_states()
    bad_sent = 0
    for i in range(150):
        msg = strategy.example() if i % 3 else good()
        if i % 3:
            bad_sent += 1
        (pub if i % 2 else est).publish(msg)
        if rng.random() < 0.3:
            pub.publish(good())
        ros_client.spin_for(0.005)
    n_before = len(cmds)
    for _ in range(50):
        pub.publish(good())
        ros_client.spin_for(0.004)

    def counts():
        out = {}
        for m in diags:
            for s in m.status:
                if s.name.endswith('controller_node'):
                    out = {kv.key: int(kv.value) for kv in s.values if kv.value.isdigit()}
        return out

    def rejected():
        c = counts()
        return c.get('states_rejected', 0) + c.get('estimates_rejected', 0)
    # good states are answered again, and the rejections show on diagnostics (1 Hz)
    assert ros_client.spin_until(lambda: len(cmds) > n_before + 20, 60), \
        'good states are answered again'
    assert ros_client.spin_until(lambda: rejected() > 0, 60), counts()
    efforts = np.array([list(m.effort) for m in cmds])
    assert efforts.shape[1] == 3
    assert np.all(np.isfinite(efforts)) and np.all(np.abs(efforts) <= LIMIT)
    assert math.isfinite(rejected())
    assert bad_sent > 0
