"""haptic_bridge_node over real DDS: shaped force (the soil's reaction, guarded by the
commanded motion), stale ramp, normalized joint feedback, rejected input counted on
diagnostics."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped, WrenchStamped
from sensor_msgs.msg import JointState

from backhoe_dob.core.config import PARAMS
from backhoe_dob.core.operator.haptic import TOUCH_AXIS_MAP, ForceShaper, HapticConfig
from backhoe_dob.nodes.ros_util import COMMAND_QOS, ESTIMATE_QOS, STATE_QOS, ns_to_stamp

pytestmark = pytest.mark.ros

NODE = 'backhoe_dob.nodes.haptic_bridge_node'
F_BUCKET = (60.0, 0.0, -30.0)


def _wrench(force, stamp_ns=0, frame='base_link'):
    msg = WrenchStamped()
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = frame
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = force
    return msg


def _twist(vx, vz, frame='base_link'):
    msg = TwistStamped()
    msg.header.frame_id = frame
    msg.twist.linear.x, msg.twist.linear.z = vx, vz
    return msg


def _steady_force(force=F_BUCKET, motion=None):
    cfg = HapticConfig.from_values({p.name: p.default for p in PARAMS})
    shaper = ForceShaper(cfg)
    for k in range(2000):
        out = shaper.update(k * 1_000_000, force, motion=motion)
    return out


@pytest.fixture
def bridge(ros_procs, ros_client):
    proc = ros_procs.start_module(NODE, '--ros-args', '-p', 'haptic.stale_timeout:=0.1',
                                  '-p', 'haptic.stale_ramp_time:=0.2')
    proc.wait_for_line('haptic bridge ready', stream='any', timeout=20)
    node = ros_client.node
    got = {'force': [], 'joints': [], 'diag': {}}

    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith('haptic_bridge_node'):
                got['diag'] = {kv.key: kv.value for kv in st.values}

    node.create_subscription(WrenchStamped, 'haptic/force_feedback',
                             lambda m: got['force'].append(
                                 (time.monotonic(), m.wrench.force.x, m.wrench.force.y,
                                  m.wrench.force.z)), ESTIMATE_QOS)
    node.create_subscription(JointState, 'haptic/joint_feedback',
                             lambda m: got['joints'].append(list(m.effort)), ESTIMATE_QOS)
    node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 10)
    pub_w = node.create_publisher(WrenchStamped, 'bucket_wrench_estimate', ESTIMATE_QOS)
    pub_e = node.create_publisher(JointState, 'disturbance_estimate', STATE_QOS)
    assert ros_client.spin_until(lambda: pub_w.get_subscription_count() > 0
                                 and pub_e.get_subscription_count() > 0
                                 and len(got['force']) > 0, timeout=15), ros_procs.output()
    return ros_client, pub_w, pub_e, got, proc


def _stream(client, pub, make, seconds, period=0.002):
    end = time.monotonic() + seconds
    k = 0
    while time.monotonic() < end:
        pub.publish(make(k))
        k += 1
        client.spin_for(period)


def _stream_until(client, pub, make, done, timeout=20.0, period=0.002) -> bool:
    """Publish ``make(k)`` every ``period`` until ``done()`` holds (the deadline only bounds
    a hang: a loaded machine delivers late, and the condition is what matters)."""
    end = time.monotonic() + timeout
    k = 0
    while time.monotonic() < end:
        pub.publish(make(k))
        k += 1
        client.spin_for(period)
        if done():
            return True
    return False


def test_force_feedback_follows_the_estimate_then_ramps_to_zero_when_it_goes_stale(bridge):
    client, pub_w, _, got, proc = bridge
    _stream(client, pub_w, lambda k: _wrench(F_BUCKET, k * 2_000_000), 0.6)
    expected = _steady_force()
    f_on = np.array(got['force'][-1][1:])
    np.testing.assert_allclose(f_on, expected, atol=0.02)
    assert 1.0 < np.linalg.norm(f_on) < 2.0  # not saturated
    t_stop = time.monotonic()
    got['force'].clear()
    client.spin_for(0.6)  # no estimate: stale after 0.1 s, zero 0.2 s later
    trace = np.array(got['force'])
    mags = np.linalg.norm(trace[:, 1:], axis=1)
    assert mags[-1] == 0.0 and np.all(np.isfinite(mags))
    zero_at = trace[int(np.argmax(mags == 0.0)), 0] - t_stop
    assert zero_at < 0.1 + 0.2 + 0.15, f'force reached zero {zero_at:.3f} s after the stop'
    # published at ~500 Hz while ramping: no step larger than a ramp increment plus jitter
    assert np.max(np.abs(np.diff(mags))) < 0.25 * np.linalg.norm(f_on), mags


def test_joint_feedback_is_the_normalized_estimate_and_bad_input_is_counted(bridge):
    client, pub_w, pub_e, got, proc = bridge

    def estimate(k):
        msg = JointState()
        ns_to_stamp(k * 2_000_000, msg.header.stamp)
        msg.name = ['boom', 'stick', 'bucket']
        msg.effort = [75.0, -600.0, 25.0]
        return msg

    _stream(client, pub_e, estimate, 0.5)
    np.testing.assert_allclose(got['joints'][-1], [-0.5, 1.0, -0.5], atol=0.01)  # reaction
    for msg in (_wrench((math.nan, 0.0, 0.0)), _wrench((math.inf, 1.0, 0.0)),
                _wrench((1e9, 0.0, 0.0)), _wrench((10.0, 0.0, 0.0), frame='bucket')):
        pub_w.publish(msg)
        client.spin_for(0.02)  # best effort, keep last 1: one at a time
    bad = estimate(0)
    bad.effort = [math.nan, 0.0, 0.0]
    pub_e.publish(bad)
    assert client.spin_until(lambda: int(got['diag'].get('wrenches_rejected', 0)) >= 4
                             and int(got['diag'].get('estimates_rejected', 0)) >= 1,
                             timeout=5), got['diag']
    assert all(np.all(np.isfinite(f[1:])) for f in got['force'])
    assert all(np.all(np.isfinite(j)) for j in got['joints'])
    assert proc.returncode is None


def test_force_feedback_resists_the_commanded_motion(bridge):
    """The rendered force is the reaction and never points along the commanded motion: a
    forward drag (+x) whose estimate opposes it (model error, a deflected bucket) renders
    only the part that resists."""
    client, pub_w, _, got, proc = bridge
    pub_t = client.node.create_publisher(TwistStamped, 'teleop/bucket_twist', COMMAND_QOS)
    assert client.spin_until(lambda: pub_t.get_subscription_count() > 0, timeout=15)
    v_hand = np.reshape(TOUCH_AXIS_MAP, (3, 3)) @ [0.2, 0.0, 0.0]  # hand away: bucket forward
    pushing = (-60.0, 0.0, -30.0)  # x opposes the command

    def both(k, frame='base_link'):
        pub_t.publish(_twist(0.2, 0.0, frame=frame))  # the operator keeps commanding
        return _wrench(pushing, k * 2_000_000)

    def settled_at(expected, guard=None):
        def check():
            if not got['force']:
                return False
            f = np.array(got['force'][-1][1:])
            return np.allclose(f, expected, atol=0.02) and (guard is None or f @ guard <= 1e-9)
        return check

    guarded = _steady_force(pushing, motion=(0.2, 0.0, 0.0))
    assert np.linalg.norm(guarded) > 0.2 and guarded @ v_hand <= 1e-9
    # the filter starts from whatever came first: on a loaded machine a wrench can arrive
    # before the first twist (or a stalled tick find the twist stale), and that unguarded
    # moment decays; what must hold is that the guarded output converges to exactly no
    # component along the motion (without the guard it converges to unguarded, > 0)
    assert _stream_until(client, pub_w, both, settled_at(guarded, guard=v_hand)), \
        got['force'][-3:]
    f = np.array(got['force'][-1][1:])
    assert np.linalg.norm(f) > 0.2 and f @ v_hand <= 1e-9
    got['force'].clear()
    # a twist in another frame is not taken as the motion: counted, and the guard lapses
    unguarded = _steady_force(pushing)
    assert unguarded @ v_hand > 0  # unguarded, this estimate would push the hand
    assert _stream_until(client, pub_w, lambda k: both(k, frame='map'),
                         settled_at(unguarded)), got['force'][-3:]
    assert client.spin_until(lambda: int(got['diag'].get('twists_rejected', 0)) >= 1,
                             timeout=5), got['diag']
    assert proc.returncode is None


def test_every_timer_tick_publishes_what_no_estimate_published_since_the_last_tick():
    """The cause of the 300-330/s output: a tick published only if the last message was a
    full period old, and on the timer's fixed grid that is false about every other tick.
    In-process, ticks called back to back must each publish; an estimate in between makes
    the next tick skip that channel only."""
    import rclpy

    from backhoe_dob.nodes.haptic_bridge_node import HapticBridgeNode
    from rosproc import allocate_domain_id
    rclpy.init(args=[], domain_id=allocate_domain_id())
    node = None
    try:
        node = HapticBridgeNode()
        node.timer.cancel()
        counts = node.diag.counts
        for _ in range(5):
            node.tick()
        assert counts['forces_published'] == 5 and counts['joint_feedback_published'] == 5
        node.on_wrench(_wrench(F_BUCKET))
        node.tick()
        assert counts['forces_published'] == 6 and counts['joint_feedback_published'] == 6
        node.tick()
        assert counts['forces_published'] == 7 and counts['joint_feedback_published'] == 7
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def test_run_with_haptic_starts_the_bridge_and_records_the_feedback(tmp_path):
    """``backhoe-dob run --haptic``: one command for the operator's whole chain.  The bag,
    read back with the independent rosbags reader, holds the bridge's force feedback: it
    follows the dig (felt during the cut), stays within haptic.max_force, is finite."""
    import json
    import subprocess
    import sys

    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from rosproc import REPO_ROOT, allocate_domain_id, ros_env
    bag = tmp_path / 'bag'
    r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'run', '--haptic',
                        '--duration', '3.0', '--bag', str(bag), '--json'],
                       env=ros_env(allocate_domain_id()), cwd=REPO_ROOT, capture_output=True,
                       text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)['samples'] == 3000
    forces, joints, passivity = [], 0, []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic in (
            '/haptic/force_feedback', '/haptic/joint_feedback', '/diagnostics')]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == '/diagnostics':
                passivity += [{kv.key: kv.value for kv in st.values} for st in msg.status
                              if st.name.endswith('haptic_bridge_node')]
            elif conn.topic == '/haptic/force_feedback':
                assert msg.header.frame_id == 'haptic_device'
                forces.append((msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z))
            else:
                joints += 1
    f = np.linalg.norm(np.array(forces), axis=1)
    assert len(forces) > 1000 and joints > 1000  # an estimate every step, plus keep-alive
    assert np.all(np.isfinite(f)) and f.max() <= 2.0 + 1e-9
    assert f.max() > 0.3  # the cut (from 1.5 s on) is felt
    # the passivity state is in the bag too: the bridge's diagnostics, every second
    assert passivity and passivity[-1]['passivity'] == 'guard'
    for key in ('tdpa_energy_mj', 'tdpa_in_mj', 'tdpa_out_mj', 'tdpa_damping',
                'tdpa_dissipated_mj'):
        assert np.isfinite(float(passivity[-1][key])), (key, passivity[-1])
    # (zero here: without a teleop twist the port sees no hand velocity)


def test_tdpa_damps_what_the_port_gives_out_and_off_lets_it_through(ros_procs, ros_client):
    """``haptic.passivity: tdpa`` over DDS: an estimate whose reaction pushes along the hand
    that commands the bucket (the active case the guard exists for) is damped so that the
    published force does no work on the hand, and the observer's energy on ``diagnostics``
    stays at zero; set to ``off`` at run time, the same exchange pushes the hand and the
    energy goes negative (so the test fails if the controller does nothing)."""
    proc = ros_procs.start_module(NODE, '--ros-args', '-p', 'haptic.passivity:=tdpa')
    proc.wait_for_line('haptic bridge ready', stream='any', timeout=20)
    client, node = ros_client, ros_client.node
    got = {'force': [], 'diag': {}}

    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith('haptic_bridge_node'):
                got['diag'] = {kv.key: kv.value for kv in st.values}

    node.create_subscription(WrenchStamped, 'haptic/force_feedback', lambda m: got['force'].append(
        (m.wrench.force.x, m.wrench.force.y, m.wrench.force.z)), ESTIMATE_QOS)
    node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 10)
    pub_w = node.create_publisher(WrenchStamped, 'bucket_wrench_estimate', ESTIMATE_QOS)
    pub_t = node.create_publisher(TwistStamped, 'teleop/bucket_twist', COMMAND_QOS)
    assert client.spin_until(lambda: pub_w.get_subscription_count() > 0
                             and pub_t.get_subscription_count() > 0, timeout=15)
    v_hand = np.reshape(TOUCH_AXIS_MAP, (3, 3)) @ [0.2, 0.0, 0.0]  # teleop_gain 1
    pushing = (-60.0, 0.0, -30.0)
    assert _steady_force(pushing) @ v_hand > 0.1  # unguarded, it pushes the hand

    def both(k):
        pub_t.publish(_twist(0.2, 0.0))
        return _wrench(pushing, k * 2_000_000)

    def diag(key):
        return float(got['diag'].get(key, 'nan'))

    assert _stream_until(client, pub_w, both,
                         lambda: len(got['force']) > 300 and diag('tdpa_active_samples') > 100)
    f = np.array(got['force'][-50:])
    assert np.all(f @ v_hand <= 1e-6), f @ v_hand      # no work on the hand
    assert np.linalg.norm(f[-1]) > 0.2                  # the perpendicular part is still felt
    assert got['diag']['passivity'] == 'tdpa'
    assert diag('tdpa_energy_mj') >= -1e-3 and diag('tdpa_dissipated_mj') > 0
    assert diag('tdpa_out_mj') <= diag('tdpa_in_mj') + 1e-3
    # as `ros2 param set /haptic_bridge_node haptic.passivity off` sends it: YAML reads the
    # word as a bool, and the bridge takes it as the choice it was written as
    assert all(r.successful for r in client.set_parameters(
        'haptic_bridge_node', {'haptic.passivity': False}))
    got['force'].clear()
    assert _stream_until(client, pub_w, both,
                         lambda: got['diag'].get('passivity') == 'off'
                         and diag('tdpa_energy_mj') < -5.0)  # 0.2 W into the hand: 5 mJ
    f = np.array(got['force'][-50:])
    assert np.all(f @ v_hand > 0.1)
    assert proc.returncode is None
