"""haptic.device presets over real DDS: this process is a fake driver (forcedimension_ros2,
geomagic_touch) that publishes the driver's state messages and reads its force command with
the driver's own message type and QoS (rclcpp's default: reliable, depth 10), and checks
each message against what the driver's source documents: type, array order, frame, sign.

The expected forces are worked out by hand from each driver's frame (the operator faces the
bucket; the device renders the soil's reaction, -scale x the bucket's force), not by the
bridge's own axis map: 60 N of bucket force render 0.02 x (60 - 5) = 1.1 N (scale 0.02,
deadband 5 N).
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray

from backhoe_dob.nodes.ros_util import ESTIMATE_QOS, ns_to_stamp

pytestmark = pytest.mark.ros

NODE = 'backhoe_dob.nodes.haptic_bridge_node'
#: rclcpp::SystemDefaultsQoS, with which both drivers subscribe and publish
DRIVER_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

#: bucket force (base frame: x forward, y left, z up) -> the force the device must render,
#: in the driver's frame, worked out by hand
CASES = {
    # Force Dimension frame: x towards the operator, y to the operator's right, z up
    'forcedimension': [((60.0, 0.0, 0.0), (1.1, 0.0, 0.0)),     # pushed back to the operator
                       ((0.0, 60.0, 0.0), (0.0, 1.1, 0.0)),     # bucket pushes left: right
                       ((0.0, 0.0, -60.0), (0.0, 0.0, 1.1))],   # bucket pushes down: up
    # geomagic_touch (its ROS 2 port): x forward, away from the operator, y left, z up
    'geomagic_touch': [((60.0, 0.0, 0.0), (-1.1, 0.0, 0.0)),
                       ((0.0, 60.0, 0.0), (0.0, -1.1, 0.0)),
                       ((0.0, 0.0, -60.0), (0.0, 0.0, 1.1))],
}
COMMAND = {'forcedimension': ('/fd/fd_controller/commands', Float64MultiArray,
                              'std_msgs/msg/Float64MultiArray'),
           'geomagic_touch': ('/omni1/force_command', WrenchStamped,
                              'geometry_msgs/msg/WrenchStamped')}


def _wrench(force, stamp_ns=0):
    msg = WrenchStamped()
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = 'base_link'
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = force
    return msg


class FakeDriver:
    """The driver's side of the topics, in the driver's types, frames and QoS."""

    def __init__(self, node, device: str) -> None:
        self.device = device
        topic, msgtype, _ = COMMAND[device]
        self.commands: list = []   # (force 3-vector, frame_id or None, extra) per command
        node.create_subscription(msgtype, topic, self.on_command, DRIVER_QOS)
        if device == 'forcedimension':
            self.pub_pose = node.create_publisher(PoseStamped, '/fd/ee_pose', DRIVER_QOS)
            self.pub_joints = node.create_publisher(JointState, '/fd/joint_states', DRIVER_QOS)
            self.frame = 'fd_base'
        else:
            self.pub_pose = node.create_publisher(PoseStamped, '/omni1/pose', 1)
            self.pub_twist = node.create_publisher(TwistStamped, '/omni1/twist', 1)
            self.pub_joints = node.create_publisher(JointState, '/omni1/joint_states', 1)
            self.frame = 'base'
        # the clutch: fd_clutch_broadcaster's; for the Touch, the suite's haptic/clutch
        self.pub_clutch = node.create_publisher(
            Bool, '/fd/fd_clutch' if device == 'forcedimension' else 'haptic/clutch', DRIVER_QOS)

    def on_command(self, msg) -> None:
        if self.device == 'forcedimension':
            self.commands.append((tuple(msg.data), None, len(msg.data)))
        else:
            f, t = msg.wrench.force, msg.wrench.torque
            self.commands.append(((f.x, f.y, f.z), msg.header.frame_id, (t.x, t.y, t.z)))

    def publish_clutch(self, engaged: bool) -> None:
        self.pub_clutch.publish(Bool(data=engaged))

    def publish_state(self, position, velocity, frame=None, effort=(0.0, 0.0, 0.0)) -> None:
        frame = self.frame if frame is None else frame
        pose = PoseStamped()
        pose.header.frame_id = frame
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = position
        pose.pose.orientation.w = 1.0
        self.pub_pose.publish(pose)
        js = JointState()
        if self.device == 'forcedimension':
            # joint_state_broadcaster: the ros2_control joints fd_x, fd_y, fd_z (m, m/s, N)
            js.name = ['fd_x', 'fd_y', 'fd_z']
            js.position = list(position)
            js.velocity = list(velocity)
            js.effort = list(effort)  # the force the device applies, as the hardware reads it
        else:
            js.name = ['waist', 'shoulder', 'elbow', 'yaw', 'pitch', 'roll']
            js.position = [0.0] * 6
            tw = TwistStamped()
            tw.header.frame_id = frame
            tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = velocity
            self.pub_twist.publish(tw)
        self.pub_joints.publish(js)


def _start(ros_procs, client, device: str, *params: str):
    """The bridge with `device` (and `params`, ``name:=value``) in its own process, the
    fake driver here, the bridge's diagnostics kept (the newest) and an estimate publisher
    it reads."""
    args = ['--ros-args', '-p', f'haptic.device:={device}']
    for p in params:
        args += ['-p', p]
    proc = ros_procs.start_module(NODE, *args)
    proc.wait_for_line('haptic bridge ready', stream='any', timeout=20)
    node = client.node
    driver = FakeDriver(node, device)
    diag: dict = {}

    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith('haptic_bridge_node'):
                diag.clear()
                diag.update({kv.key: kv.value for kv in st.values})
    node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 10)
    pub_w = node.create_publisher(WrenchStamped, 'bucket_wrench_estimate', ESTIMATE_QOS)
    assert client.spin_until(lambda: pub_w.get_subscription_count() > 0, timeout=15), \
        ros_procs.output()
    return driver, pub_w, diag


@pytest.fixture(params=sorted(CASES))
def device(request, ros_procs, ros_client):
    name = request.param
    driver, pub_w, diag = _start(ros_procs, ros_client, name, 'haptic.stale_timeout:=0.1',
                                 'haptic.stale_ramp_time:=0.2')
    assert ros_client.spin_until(lambda: len(driver.commands) > 0, timeout=15), \
        ros_procs.output()
    return name, ros_client, pub_w, driver, diag


def _hold(client, pub, force, seconds=0.6, period=0.004, until=None):
    """Publish `force` as the estimate every `period` for `seconds`, or until ``until()``."""
    end = time.monotonic() + seconds
    k = 0
    while time.monotonic() < end and not (until is not None and until()):
        pub.publish(_wrench(force, k * int(period * 1e9)))
        k += 1
        client.spin_for(period)


def test_each_preset_writes_the_drivers_message_in_its_frame(device):
    name, client, pub_w, driver, _ = device
    topic, _, typename = COMMAND[name]
    types = dict(client.node.get_topic_names_and_types())
    assert types[topic] == [typename]
    for bucket, expected in CASES[name]:
        # held until the force has come round to the new direction (the shaping's low-pass
        # and rate limit), not for a fixed 0.6 s: a stall of this process longer than the
        # stale timeout (0.1 s) ramps the force down, and a read at the end of a fixed hold
        # then saw 0.87 N of 1.1 once in a fresh-clone CI
        driver.commands.clear()
        _hold(client, pub_w, bucket, seconds=10.0, until=lambda: driver.commands and np.allclose(
            driver.commands[-1][0][:3], expected, atol=0.03))
        assert driver.commands
        force, frame, extra = driver.commands[-1]
        if name == 'forcedimension':
            assert extra == 3  # data: the controller's joints fd_x, fd_y, fd_z, in order
        else:
            assert frame == 'base' and extra == (0.0, 0.0, 0.0)  # force only
        np.testing.assert_allclose(force[:3], expected, atol=0.03, err_msg=str(bucket))


def test_the_loop_runs_on_without_estimates_and_ramps_to_zero(device):
    name, client, pub_w, driver, _ = device
    _hold(client, pub_w, CASES[name][0][0])
    assert np.linalg.norm(driver.commands[-1][0][:3]) > 1.0
    driver.commands.clear()
    # no estimate any more: the device is still written, the force ramps down to zero
    assert client.spin_until(lambda: len(driver.commands) > 50
                             and np.linalg.norm(driver.commands[-1][0][:3]) == 0.0,
                             timeout=10), driver.commands[-3:]
    mags = [np.linalg.norm(c[0][:3]) for c in driver.commands]
    assert all(np.isfinite(mags))
    assert max(np.abs(np.diff(mags))) < 0.2  # a ramp, not a drop


def test_the_drivers_state_is_read_in_its_frame_and_a_wrong_frame_rejected(device):
    name, client, _, driver, diag = device
    v = (0.01, -0.02, 0.03)

    def seen():
        driver.publish_state((0.001, 0.002, 0.003), v)
        return diag.get('device_velocity') == '0.0100, -0.0200, 0.0300' and \
            diag.get('device_position') == '0.0010, 0.0020, 0.0030'
    assert client.spin_until(seen, timeout=10), diag
    assert diag['device'] == name and int(diag['device_periods']) > 0

    def rejected():
        driver.publish_state((0.0, 0.0, 0.0), v, frame='world')
        return int(diag.get('device_states_rejected', 0)) > 0
    assert client.spin_until(rejected, timeout=10), diag
    assert 'world' in diag['device_last_rejection']
    n = int(diag['device_states_rejected'])

    def nan_rejected():  # a non-finite velocity is refused and the force stays finite
        driver.publish_state((0.0, 0.0, 0.0), (float('nan'), 0.0, 0.0))
        return int(diag.get('device_states_rejected', 0)) > n + 1 and \
            'non-finite' in diag.get('device_last_rejection', '')
    assert client.spin_until(nan_rejected, timeout=10), diag
    assert diag['device_velocity'] == '0.0100, -0.0200, 0.0300'
    assert all(np.all(np.isfinite(c[0])) for c in driver.commands)


def test_period_stats_count_a_stall_as_the_periods_it_skipped():
    from backhoe_dob.nodes.haptic_device import PeriodStats
    stats = PeriodStats(1_000_000)
    for late_us in range(100):                       # 100 periods, 0-99 us late: all met
        stats.add(late_us * 1000)
    stats.add(1_500_000)                             # ended after the next deadline
    stats.add(200_000, skipped=50)                   # woke 50 periods late (a 50 ms stall)
    assert stats.periods == 152 and stats.missed == 51
    assert stats.stalls == 1 and stats.longest_stall == 50
    assert stats.met == pytest.approx(1 - 51 / 152)
    assert stats.percentile_us(50) == 50.0 and stats.percentile_us(100) == 1500.0
    assert stats.summary()['device_late_max_us'] == '1500'


def test_the_device_loops_passivity_port_takes_the_velocity_the_device_measured(
        ros_procs, ros_client):
    """forcedimension, ``haptic.passivity: tdpa``: the driver reports the hand moving along
    the force the device renders (+x, the reaction pushing it back to the operator while
    the hand goes that way: the port gives energy out).  With the controller the observed
    energy stays at zero and the damping is paid; set to ``off`` at run time the same
    exchange gives the hand energy, so the test fails if the loop's port does not see the
    measured velocity.  (The sampled observer: the driver's reports below would show no
    motion, which the device observer would believe.)"""
    client = ros_client
    driver, pub_w, diag = _start(ros_procs, client, 'forcedimension', 'haptic.passivity:=tdpa',
                                 'haptic.tdpa_observer:=sample')

    def num(key):
        return float(diag.get(key, 'nan'))

    def exchange(done, timeout=30.0):
        end, k = time.monotonic() + timeout, 0
        while time.monotonic() < end:
            pub_w.publish(_wrench((60.0, 0.0, 0.0), k * 4_000_000))
            driver.publish_state((0.0, 0.0, 0.0), (0.05, 0.0, 0.0))
            k += 1
            client.spin_for(0.004)
            if done():
                return True
        return False

    assert exchange(lambda: num('tdpa_active_samples') > 200), diag
    assert diag['passivity'] == 'tdpa' and diag['device_velocity'] == '0.0500, 0.0000, 0.0000'
    assert num('tdpa_energy_mj') >= -1e-3 and num('tdpa_dissipated_mj') > 0, diag
    assert all(r.successful for r in client.set_parameters(
        'haptic_bridge_node', {'haptic.passivity': 'off'}))
    # 1.1 N x 0.05 m/s = 55 mW into the hand: -5 mJ within a tenth of a second of loop time
    assert exchange(lambda: diag.get('passivity') == 'off' and num('tdpa_energy_mj') < -5.0), \
        diag
    assert np.linalg.norm(driver.commands[-1][0]) > 1.0  # the force itself, undamped


def test_the_device_observer_believes_what_the_driver_reports(ros_procs, ros_client):
    """forcedimension with ``haptic.tdpa_observer`` left at auto: the port is credited with
    the driver's reports, its position and the force it applies (the last command, read
    back).  The driver reports being pushed along +x by the 1.1 N it renders while its
    velocity says it stands still: the sampled exchange shows nothing, the energy on
    diagnostics falls below -5 mJ (``haptic.passivity: off``).  Set to ``tdpa`` with the
    velocity reported too, the controller pays that debt: the force no longer pushes along
    the motion."""
    client = ros_client
    driver, pub_w, diag = _start(ros_procs, client, 'forcedimension', 'haptic.passivity:=off')

    def num(key):
        return float(diag.get(key, 'nan'))

    x = [0.0]

    def exchange(done, v=0.0, timeout=30.0):
        end, k = time.monotonic() + timeout, 0
        while time.monotonic() < end:
            pub_w.publish(_wrench((60.0, 0.0, 0.0), k * 4_000_000))
            f = driver.commands[-1][0] if driver.commands else (0.0, 0.0, 0.0)
            x[0] += 0.05 * 0.004 * (f[0] > 0.2)  # pushed along +x while the force pushes
            driver.publish_state((x[0], 0.0, 0.0), (v, 0.0, 0.0), effort=f)
            k += 1
            client.spin_for(0.004)
            if done():
                return True
        return False

    # 1.1 N along 0.05 m/s = 55 mW out of the network: -5 mJ within 0.1 s of pushing
    assert exchange(lambda: num('tdpa_energy_mj') < -5.0), diag
    assert diag['tdpa_observer'] == 'device' and num('tdpa_sampled_mj') == 0.0, diag
    assert num('tdpa_device_reports') > 20, diag
    assert all(r.successful for r in client.set_parameters(
        'haptic_bridge_node', {'haptic.passivity': 'tdpa'}))
    assert exchange(lambda: diag.get('passivity') == 'tdpa' and num('tdpa_active_samples') > 50
                    and driver.commands[-1][0][0] < 0.2, v=0.05), diag


# -- bilateral teleop: the device's pose commands teleop/bucket_twist ------------------------
#: device x per base x: the Force Dimension's x points to the operator, the Touch's away
AWAY = {'forcedimension': -1.0, 'geomagic_touch': 1.0}
#: the sign of the device's y for the hand to the operator's left (base +y)
LEFT = {'forcedimension': -1.0, 'geomagic_touch': 1.0}
P0 = (0.01, 0.02, 0.03)


def _bilateral(ros_procs, client, name, *params):
    """The bridge in position-rate with the fake driver.  The clutch and pose count as
    released after 0.5 s of silence (not 0.1 s): this test's loop stands in for a 1 kHz
    driver and may stall for longer on a loaded machine (seen: a 0.1 s timeout released the
    clutch mid-test while the core tests ran beside it)."""
    driver, _, diag = _start(ros_procs, client, name, 'haptic.bilateral:=rate',
                             'haptic.bilateral_timeout:=0.5', *params)
    twists = []
    client.node.create_subscription(TwistStamped, 'teleop/bucket_twist', twists.append,
                                    QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    assert client.spin_until(lambda: driver.pub_clutch.get_subscription_count() > 0,
                             timeout=15), ros_procs.output()

    def hold(position, clutch, done, timeout=10.0):
        """Publish the pose (and the clutch, unless None) every 5 ms until ``done()``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            driver.publish_state(position, (0.0, 0.0, 0.0))
            if clutch is not None:
                driver.publish_clutch(clutch)
            client.spin_for(0.005)
            if done():
                return True
        return False
    return driver, diag, twists, hold


def _v(msg):
    return (msg.twist.linear.x, msg.twist.linear.z, msg.twist.angular.y, msg.twist.angular.z)


def _zero(msg):
    return _v(msg) == (0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize('name', sorted(CASES))
def test_bilateral_the_displaced_device_commands_the_twist_and_the_clutch_stops_it(
        name, ros_procs, ros_client):
    """Engaged at P0, the hand 20 mm away from the operator, 10 mm up and 15 mm to the left:
    e = (20, 10) mm, |e| = 22.36 mm, v = 10 x (22.36 - 5) mm along e = (0.15528, 0.07764)
    m/s, and the swing left at 12 x (15 - 5) mm = 0.12 rad/s, in each driver's own frame.
    The clutch opened: one zero twist, then nothing."""
    client = ros_client
    driver, diag, twists, hold = _bilateral(ros_procs, client, name)
    assert not twists  # nothing while not engaged
    assert hold(P0, True, lambda: len(twists) >= 5), (diag, ros_procs.output())
    assert all(_zero(m) and m.header.frame_id == 'base_link' for m in twists)
    p = (P0[0] + AWAY[name] * 0.02, P0[1] + LEFT[name] * 0.015, P0[2] + 0.01)
    assert hold(p, True, lambda: not _zero(twists[-1]))
    assert hold(p, True, lambda: _v(twists[-1]) == _v(twists[-2]) == _v(twists[-3]))
    np.testing.assert_allclose(_v(twists[-1]), (0.155279, 0.0776393, 0.0, 0.12), atol=1e-6)
    assert hold(p, False, lambda: _zero(twists[-1])), _v(twists[-1])   # released
    n = len(twists)
    hold(p, False, lambda: False, timeout=0.5)
    assert len(twists) == n  # one zero twist, then nothing
    # the diagnostics after the release: a report from before the engagement also says
    # engaged False (with no engagement), and the newest one may still be that
    assert client.spin_until(lambda: diag.get('bilateral_engaged') == 'False'
                             and diag.get('bilateral_engagements') == '1', timeout=5), diag
    assert diag['bilateral'] == 'rate'


def test_bilateral_a_silent_clutch_or_a_non_finite_pose_stops_the_bucket(ros_procs, ros_client):
    """The clutch is a deadman: engaged only while it is republished (within
    haptic.bilateral_timeout, 0.5 s here); a non-finite pose is refused, so the pose goes stale
    and the bucket is stopped the same way.  Each re-engagement takes a new zero."""
    client = ros_client
    driver, diag, twists, hold = _bilateral(ros_procs, client, 'forcedimension')
    forward = (P0[0] - 0.02, P0[1], P0[2])
    assert hold(P0, True, lambda: len(twists) >= 3)
    assert hold(forward, True, lambda: twists[-1].twist.linear.x == pytest.approx(0.15))
    assert hold(forward, None, lambda: _zero(twists[-1]))   # the clutch fell silent
    n = len(twists)
    hold(forward, None, lambda: False, timeout=0.5)
    assert len(twists) == n
    # engaged again where the hand is: no motion there, 20 mm further on 0.15 m/s again
    further = (forward[0] - 0.02, P0[1], P0[2])
    assert hold(forward, True, lambda: len(twists) > n + 3)
    assert all(_zero(m) for m in twists[n:])
    assert hold(further, True, lambda: twists[-1].twist.linear.x == pytest.approx(0.15))
    # non-finite positions, the clutch still held: refused, and the bucket stops
    bad = (float('nan'), P0[1], P0[2])
    assert hold(bad, True, lambda: _zero(twists[-1]))
    n = len(twists)
    hold(bad, True, lambda: False, timeout=0.5)
    assert len(twists) == n
    assert all(np.all(np.isfinite(_v(m))) for m in twists)
    assert client.spin_until(lambda: diag.get('bilateral_engagements') == '2'
                             and int(diag.get('device_states_rejected', 0)) > 0, timeout=5), diag
    assert 'non-finite' in diag['device_last_rejection']


def test_bilateral_chain_device_to_bridge_to_trajectory_moves_the_reference(ros_procs,
                                                                           ros_client):
    """Fake forcedimension driver -> bridge (position-rate) -> trajectory_node (teleop mode,
    sim time from this test's ``clock``): the hand 20 mm away from the operator and 10 mm
    down moves the reference's tip forward and down along (0.894, -0.447), at the 0.1724 m/s
    the mapping commands; the clutch opened, the reference brakes to rest."""
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    from backhoe_dob.core.build import make_nominal_model
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.operator.teleop import task_state_of
    from backhoe_dob.nodes.conversions import msg_to_reference
    from backhoe_dob.nodes.ros_util import CLOCK_QOS, TRAJECTORY_QOS, stamp_to_ns

    client = ros_client
    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', '--ros-args',
                           '-p', 'trajectory_mode:=teleop', '-p', 'teleop.deadman_timeout:=0.5',
                           name='trajectory')
    driver, diag, twists, _ = _bilateral(ros_procs, client, 'forcedimension')
    node = client.node
    segments = []
    node.create_subscription(JointTrajectory, 'reference_trajectory', segments.append,
                             TRAJECTORY_QOS)
    clock = node.create_publisher(Clock, 'clock', CLOCK_QOS)
    sim = {'t': 1_000_000_000}
    model = make_nominal_model(load_config())
    joints = ['boom', 'stick', 'bucket']

    def tip(msg):  # the first sample of a segment: where the reference is, and its rate
        ref = msg_to_reference(msg, joints)
        return task_state_of(model, ref.q[0], ref.v[0])

    def drive(position, clutch, done, timeout=60.0):
        end = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < end, (diag, [_v(m) for m in twists[-3:]])
            sim['t'] += 5_000_000  # sim time at about real time
            clock.publish(Clock(clock=ns_to_stamp(sim['t'])))
            driver.publish_state(position, (0.0, 0.0, 0.0))
            driver.publish_clutch(clutch)
            client.spin_for(0.005)

    # teleop starts at the reference pose; engaged at P0, nothing moves
    drive(P0, True, lambda: any(stamp_to_ns(m.header.stamp) > 1_000_000_000 for m in segments)
          and len(twists) > 3)
    s0, _ = tip(segments[-1])
    p = (P0[0] - 0.02, P0[1], P0[2] - 0.01)
    drive(p, True, lambda: np.hypot(*(tip(segments[-1])[0][:2] - s0[:2])) > 0.1)
    s1, sd1 = tip(segments[-1])
    move = s1[:2] - s0[:2]
    np.testing.assert_allclose(move / np.linalg.norm(move), (0.894427, -0.447214), atol=0.02)
    np.testing.assert_allclose(sd1[:2], (0.155279, -0.0776393), atol=1e-6)  # the ramp done
    assert abs(s1[2] - s0[2]) < 1e-6  # no curl commanded
    # released: one zero twist, and the reference brakes to rest where it is
    drive(p, False, lambda: np.all(np.abs(tip(segments[-1])[1]) < 1e-9))
    assert _zero(twists[-1])
    s2, _ = tip(segments[-1])
    assert np.linalg.norm(s2[:2] - s1[:2]) < 0.1  # braked, not run on
