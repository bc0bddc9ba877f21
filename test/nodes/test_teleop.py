"""Teleop over real DDS: a twist moves the bucket tip in the commanded direction, the deadman
stops it; the gateway republishes client commands clamped and survives malformed ones."""
from __future__ import annotations

import json
import math
import time
import urllib.request

import numpy as np
import pytest
from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import JointState

from backhoe_dob.commands.frontend import FoxgloveClient
from backhoe_dob.core.config import load_config
from backhoe_dob.core.build import make_nominal_model
from backhoe_dob.nodes.ros_util import ESTIMATE_QOS, joint_state_to_arrays, stamp_to_ns

pytestmark = pytest.mark.ros

JOINTS = ['boom', 'stick', 'bucket']
# Lockstep: sim time runs at the loop's pace (about 0.7 x wall time here), so the test does
# not depend on the machine keeping a 1 kHz wall-clock loop; teleop integrates in sim time,
# its deadman counts wall time either way.
MODE = ('-p', 'mode:=lockstep')


def start_teleop_graph(ros_procs, mode=MODE, deadman=0.3):
    """trajectory (teleop), controller, observer, then the plant.  The deadman counts wall
    time; 0.3 s (not 0.15) so a scheduling stall of this test's own loop on a loaded machine
    does not stop the bucket between two commands."""
    traj = ros_procs.start_module('backhoe_dob.nodes.trajectory_node', '--ros-args', *mode,
                                  '-p', 'trajectory_mode:=teleop',
                                  '-p', f'teleop.deadman_timeout:={deadman}', name='trajectory')
    ctrl = ros_procs.start_module('backhoe_dob.nodes.controller_node', '--ros-args', *mode,
                                  name='controller')
    ros_procs.start_module('backhoe_dob.nodes.observer_node', '--ros-args', *mode,
                           name='observer')
    ctrl.wait_for_line('reference received', stream='any', timeout=30)
    ros_procs.start_module('backhoe_dob.nodes.plant_node', '--ros-args', *mode,
                           '-p', 'duration:=120.0', name='plant')
    return traj


class TipWatch:
    """Latest bucket-tip pose (x, z, phi) and sim time from joint_states."""

    def __init__(self, client) -> None:
        self.model = make_nominal_model(load_config())
        self.s = None
        self.t_ns = 0
        client.node.create_subscription(JointState, 'joint_states', self._on, ESTIMATE_QOS)

    def _on(self, msg) -> None:
        (q,) = joint_state_to_arrays(msg, JOINTS, ('position',))
        self.s = self.model.planar_forward(q)
        self.t_ns = stamp_to_ns(msg.header.stamp)


def drive(client, pub, tip, twist, sim_seconds=None, *, until=None, wall_seconds=None,
          period=0.03, timeout=60.0):
    """Send `twist` (None: nothing) every `period` wall seconds for `sim_seconds` of sim time
    (lockstep runs at the loop's pace, not the wall clock's), or until ``until()`` holds, or
    for `wall_seconds` of wall time; `timeout` (wall) bounds a stalled graph only."""
    t_end = None if sim_seconds is None else tip.t_ns + int(sim_seconds * 1e9)
    w_end = None if wall_seconds is None else time.monotonic() + wall_seconds
    end = time.monotonic() + timeout

    def done():
        return ((t_end is not None and tip.t_ns >= t_end)
                or (until is not None and until())
                or (w_end is not None and time.monotonic() >= w_end))
    while not done():
        assert time.monotonic() < end, 'sim time stalled' if until is None else 'no motion'
        if twist is not None:
            msg = TwistStamped()
            msg.twist.linear.x, msg.twist.linear.z, msg.twist.angular.y = twist[:3]
            msg.twist.angular.z = twist[3] if len(twist) > 3 else 0.0
            pub.publish(msg)
        client.spin_for(period)


#: The deadman in this test [s of wall time]: its loop stands in for the operator, and a
#: stall of this loaded machine between two of its twists must not read as a released key
#: (stalls of 0.3-0.85 s were seen at load 28; the 0.15 s default is tested below).
DEADMAN_S = 0.5
SPEED = 0.2  # m/s commanded
BRAKE_ACCEL = 1.5  # m/s², teleop.max_tip_accel


# This test's tip moved at 1.39x the commanded speed in about 1 full-suite run in 2 (XFAIL
# from 2026-12-24 until the cause was found): the trajectory node took every twist's renewed
# deadline into its integrator but published the renewal only every half deadman of wall
# time, so when the lockstep pace rose (a loaded machine catching up) the published segment
# braked at its older deadline while the integrator ran on, and the next segment's
# reference raced to the integrator.  Now the integrator only runs with a published
# deadline, and a hold half used up in sim time is renewed: test/core/test_teleop_stream.py
# reproduces the race offline (0.44 m/s for 0.2 at a pace rising from 0.2 to 1.0, and
# 0.92 m/s at any deadman stop) and shows it gone.
def test_twist_moves_the_bucket_tip_and_the_deadman_stops_it(ros_procs, ros_client):
    start_teleop_graph(ros_procs, deadman=DEADMAN_S)
    tip = TipWatch(ros_client)
    pub = ros_client.node.create_publisher(TwistStamped, 'teleop/bucket_twist', 10)
    assert ros_client.spin_until(lambda: tip.t_ns > 300_000_000, timeout=30), \
        ros_procs.output()
    s0 = tip.s.copy()
    np.testing.assert_allclose(s0, [1.9, 0.45, -1.5708], atol=0.01)
    # the bucket starts to move: how soon, in sim time, is the twist-to-plan latency (wall
    # time) times the lockstep pace, which is anything on a shared machine: not asserted
    forward = (SPEED, 0.0, 0.0)
    drive(ros_client, pub, tip, forward, until=lambda: tip.s[0] > s0[0] + 0.03)
    sa, ta = tip.s.copy(), tip.t_ns
    drive(ros_client, pub, tip, forward, 0.5)
    s1, t1 = tip.s.copy(), tip.t_ns
    # then at the commanded speed (no faster), straight: no lift, no curl
    speed = (s1[0] - sa[0]) / ((t1 - ta) * 1e-9)
    assert 0.5 * SPEED < speed < 1.1 * SPEED, (s0, sa, ta, s1, t1)
    assert abs(s1[1] - s0[1]) < 0.02 and abs(s1[2] - s0[2]) < 0.03, (s0, s1)
    # no more commands: the deadman (wall time) drops the command, then it brakes (sim)
    drive(ros_client, pub, tip, None, wall_seconds=DEADMAN_S + 0.2)
    t_dead = tip.t_ns
    drive(ros_client, pub, tip, None, 0.6)  # braking from 0.2 m/s takes 0.13 s
    s2 = tip.s.copy()
    drive(ros_client, pub, tip, None, 0.3)
    s3 = tip.s.copy()
    assert np.all(np.abs(s3 - s2) < 0.005), (s2, s3)  # at rest, and it stays
    # it coasted no further than the deadman's wall time allows (in sim time at this run's
    # pace, twice over for a pace that changed meanwhile), plus the braking distance
    coast = SPEED * 2 * (t_dead - t1) * 1e-9 + SPEED ** 2 / (2 * BRAKE_ACCEL) + 0.01
    assert s2[0] - s1[0] < coast, ('the tip coasted too far after the last command', s1, s2,
                                   (t_dead - t1) * 1e-9)
    down = (0.0, -SPEED, 0.0)
    drive(ros_client, pub, tip, down, until=lambda: tip.s[1] < s3[1] - 0.02)
    sb, tb = tip.s.copy(), tip.t_ns
    drive(ros_client, pub, tip, down, 0.4)
    s4, t4 = tip.s.copy(), tip.t_ns
    assert 0.5 * SPEED < (sb[1] - s4[1]) / ((t4 - tb) * 1e-9) < 1.1 * SPEED, (sb, tb, s4, t4)
    assert abs(s4[0] - s3[0]) < 0.02, (s3, s4)


class SwingWatch(TipWatch):
    """Latest swing angle, bucket-tip pose and sim time of the 4-DOF chain's joint_states."""

    JOINTS = ['swing', 'boom', 'stick', 'bucket']

    def __init__(self, client) -> None:
        self.psi = None
        super().__init__(client)
        self.model = make_nominal_model(load_config(preset='dig-swing-dump'))

    def _on(self, msg) -> None:
        (q,) = joint_state_to_arrays(msg, self.JOINTS, ('position',))
        self.psi, self.s = q[0], self.model.planar_forward(q)
        self.t_ns = stamp_to_ns(msg.header.stamp)


def test_a_swing_twist_turns_the_arm_at_its_rate_and_the_deadman_stops_it(ros_procs,
                                                                          ros_client):
    """angular.z swings the 4-DOF chain (dig-swing-dump's) about the base, at the commanded
    rate, with the bucket's pose in the arm's plane held; the deadman brakes it to rest."""
    start_teleop_graph(ros_procs, mode=(*MODE, '-p', 'preset:=dig-swing-dump'),
                       deadman=DEADMAN_S)
    arm = SwingWatch(ros_client)
    pub = ros_client.node.create_publisher(TwistStamped, 'teleop/bucket_twist', 10)
    assert ros_client.spin_until(lambda: arm.t_ns > 300_000_000, timeout=30), \
        ros_procs.output()
    psi0, s0 = arm.psi, arm.s.copy()
    assert abs(psi0) < 0.01, psi0
    rate = 0.4  # rad/s commanded (teleop.max_swing_rate 0.6)
    swing = (0.0, 0.0, 0.0, rate)
    drive(ros_client, pub, arm, swing, until=lambda: arm.psi > psi0 + 0.05)
    pa, ta = arm.psi, arm.t_ns
    drive(ros_client, pub, arm, swing, 0.5)
    pb, tb = arm.psi, arm.t_ns
    assert 0.5 * rate < (pb - pa) / ((tb - ta) * 1e-9) < 1.1 * rate, (pa, ta, pb, tb)
    np.testing.assert_allclose(arm.s, s0, atol=0.02)  # the arm's own pose held
    drive(ros_client, pub, arm, None, wall_seconds=DEADMAN_S + 0.2)
    drive(ros_client, pub, arm, None, 0.8)  # braking from 0.4 rad/s takes 0.4 s
    p2 = arm.psi
    drive(ros_client, pub, arm, None, 0.3)
    assert abs(arm.psi - p2) < 0.005, (p2, arm.psi)  # at rest, and it stays
    # and back the other way: the swing reverses on command
    drive(ros_client, pub, arm, (0.0, 0.0, 0.0, -rate), until=lambda: arm.psi < p2 - 0.05)


def test_gateway_republishes_valid_commands_clamped_and_rejects_the_rest(ros_procs,
                                                                         ros_client):
    gw = ros_procs.start_module('backhoe_dob.nodes.frontend_node', '--ros-args',
                                '-p', 'frontend.port:=0', '-p', 'frontend.http_port:=0',
                                '-p', 'frontend.max_message_bytes:=512', name='frontend')
    m = gw.wait_for_line(r'frontend ready: ws://127\.0\.0\.1:(\d+), page '
                         r'http://127\.0\.0\.1:(\d+)/', stream='any', timeout=30)
    ws_port, http_port = int(m.group(1)), int(m.group(2))
    page_cfg = json.loads(urllib.request.urlopen(
        f'http://127.0.0.1:{http_port}/config.json', timeout=5).read())
    assert page_cfg['ws_port'] == ws_port and page_cfg['lengths'][0] == pytest.approx(1.42)
    got = []
    sub = ros_client.node.create_subscription(TwistStamped, 'teleop/bucket_twist', got.append,
                                              10)
    assert ros_client.spin_until(lambda: sub.get_publisher_count() > 0, timeout=15)
    with FoxgloveClient(f'ws://127.0.0.1:{ws_port}') as fc:
        fc.advertise('teleop/bucket_twist')
        fc.advertise('effort_command', 'sensor_msgs/msg/JointState')  # refused
        ros_client.spin_for(0.3)
        bad = [b'{"twist": {"linear": {"x": NaN}}}', b'{"linear": {"x": 1e999}}', b'nope',
               b'{"linear": {"x": "fast"}}', b'[]', b'{"linear": {"x": 0.1}}' + b' ' * 600,
               '\u00ff'.encode('latin-1'),
               b'{"header": {"frame_id": "map"}, "twist": {"linear": {"x": 0.1}}}',
               b'{"twist": {"linear": {"x": 0.1}}, "turbo": true}']
        for payload in bad:
            fc.publish('teleop/bucket_twist', payload)
            time.sleep(0.01)
        fc.publish('effort_command', {'effort': [1e9, 0, 0]})
        fc.send_raw(b'\x01\x63\x00\x00\x00{}')  # unknown channel
        fc.send_raw(b'\xff\x00')                # unknown opcode
        fc.send_raw('{"op": "advertise", "channels": 5}')
        time.sleep(0.05)
        fc.publish('teleop/bucket_twist', {'twist': {'linear': {'x': 3.0, 'z': 4.0},
                                                     'angular': {'y': -9.0}}})
        assert ros_client.spin_until(lambda: len(got) >= 1, timeout=5)
        status = None
        fc.subscribe('frontend/status')
        end = time.monotonic() + 3
        while time.monotonic() < end:
            r = fc.receive(1.0)
            if r and r[2]['commands_rejected'] >= len(bad) + 2:
                status = r[2]
                break
    assert status is not None, fc.status
    assert len(got) == 1, [g.twist for g in got]
    t = got[0].twist
    assert (t.linear.x, t.linear.z, t.angular.y) == pytest.approx((0.18, 0.24, -0.8))
    assert all(math.isfinite(v) for v in (t.linear.x, t.linear.z, t.angular.y))
    # the client went away after commanding: the gateway stops the bucket at once
    assert ros_client.spin_until(lambda: len(got) >= 2, timeout=5)
    assert (got[-1].twist.linear.x, got[-1].twist.linear.z) == (0.0, 0.0)
    assert gw.returncode is None, gw.output()


def test_trajectory_mode_switches_at_run_time_between_cycle_and_teleop(ros_procs, ros_client):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    from backhoe_dob.core.operator.teleop import task_state_of
    from backhoe_dob.nodes.conversions import msg_to_reference
    from backhoe_dob.nodes.ros_util import (CLOCK_QOS, TRAJECTORY_QOS, ns_to_stamp,
                                            stamp_to_ns, topic_qos)
    # deadman 0.5 s of wall time: this test's loop stands in for the operator and may stall
    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', '--ros-args',
                           '-p', 'teleop.deadman_timeout:=0.5', name='trajectory')
    node = ros_client.node
    refs = []
    node.create_subscription(JointTrajectory, 'reference_trajectory', refs.append,
                             TRAJECTORY_QOS)
    assert ros_client.spin_until(lambda: len(refs) >= 1, timeout=20), ros_procs.output()
    # in cycle mode the diagnostics carry the plant's sim time, taken from the plant's own
    # diagnostics (the gateway's /teleop/status is stamped with it; issue 24 saw 0 here)
    diags = []
    node.create_subscription(DiagnosticArray, 'diagnostics', diags.append,
                             topic_qos('diagnostics'))
    plant_diag = node.create_publisher(DiagnosticArray, 'diagnostics',
                                       topic_qos('diagnostics', writer=True))
    plant = DiagnosticArray(status=[DiagnosticStatus(name='backhoe_dob/plant_node')])
    ns_to_stamp(7_250_000_000, plant.header.stamp)

    def stamped():
        plant_diag.publish(plant)
        return any(s.name.endswith('/trajectory_node') and
                   stamp_to_ns(d.header.stamp) == 7_250_000_000
                   for d in diags for s in d.status)
    assert ros_client.spin_until(stamped, timeout=20), [d.header.stamp for d in diags]
    assert len(refs[0].points) > 100  # the dig cycle, from t = 0
    clock = node.create_publisher(Clock, 'clock', CLOCK_QOS)
    pub = node.create_publisher(TwistStamped, 'teleop/bucket_twist', 10)
    sim = {'t': 5_000_000_000}

    def advance(seconds, twist=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            sim['t'] += 5_000_000
            clock.publish(Clock(clock=ns_to_stamp(sim['t'])))
            if twist is not None:
                msg = TwistStamped()
                msg.twist.linear.x, msg.twist.linear.z, msg.twist.angular.y = twist
                pub.publish(msg)
            ros_client.spin_for(0.005)

    advance(0.3)
    refs.clear()
    res = ros_client.set_parameters('/trajectory_node', {'trajectory_mode': 'teleop'})
    assert res[0].successful, res[0].reason
    def span():
        return (stamp_to_ns(refs[-1].header.stamp) - stamp_to_ns(refs[0].header.stamp)) * 1e-9

    end = time.monotonic() + 15
    while (len(refs) < 4 or span() < 0.5) and time.monotonic() < end:
        advance(0.1, (0.0, 0.2, 0.0))  # a loaded machine ticks less often
    assert len(refs) >= 4 and span() >= 0.5
    model = make_nominal_model(load_config())
    first, last = (msg_to_reference(r, JOINTS) for r in (refs[0], refs[-1]))
    z_first = task_state_of(model, first.q[0], first.v[0])[0][1]
    s_last, sd_last = task_state_of(model, last.q[0], last.v[0])
    # up at 0.2 m/s once the ramp (from the cycle's rate, at most 0.4 m/s away) is done
    assert s_last[1] - z_first > 0.2 * (span() - 0.3), (z_first, s_last, span())
    assert sd_last[1] == pytest.approx(0.2, abs=1e-6)
    assert stamp_to_ns(refs[-1].header.stamp) > 5_000_000_000  # stamped in sim time
    np.testing.assert_allclose(last.v[-1], 0.0, atol=1e-12)     # every segment ends at rest
    refs.clear()
    res = ros_client.set_parameters('/trajectory_node', {'trajectory_mode': 'cycle'})
    assert res[0].successful
    advance(0.2)
    assert ros_client.spin_until(lambda: len(refs) >= 1, timeout=5)
    ros_client.spin_for(0.1)
    assert len(refs) == 1
    back = msg_to_reference(refs[0], JOINTS)
    s0 = task_state_of(model, back.q[0], back.v[0])[0]
    assert s0[1] == pytest.approx(s_last[1], abs=0.05)  # the lead-in starts where teleop was
    assert back.duration > 8.0                           # lead-in, then the whole cycle
    res = ros_client.set_parameters('/trajectory_node', {'trajectory_mode': 'joystick'})
    assert not res[0].successful and 'trajectory_mode' in res[0].reason


def _tip_speed(model, segments, t_ns):
    """Reference tip speed at sim time ``t_ns``: the newest segment that has started."""
    from backhoe_dob.core.operator.teleop import task_state_of
    from backhoe_dob.nodes.conversions import msg_to_reference
    seg = [m for m in segments if stamp_to_ns(m.header.stamp) <= t_ns][-1]
    ref = msg_to_reference(seg, JOINTS)
    q, v, _ = ref.sampler().evaluate((t_ns - stamp_to_ns(seg.header.stamp)) * 1e-9)
    _, sd = task_state_of(model, q, v)
    return math.hypot(sd[0], sd[1])


def test_the_deadman_counts_wall_time_under_a_slowed_plant(ros_procs, ros_client):
    """A plant at 5 % of real time (this test drives ``clock``): after the last twist the
    reference brakes within a fraction of the deadman's 0.15 s of *wall* time.  Counting sim
    time, it would hold the command for 0.15 s of sim time = 3 s of wall time."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    from backhoe_dob.nodes.ros_util import CLOCK_QOS, TRAJECTORY_QOS, ns_to_stamp
    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', '--ros-args',
                           '-p', 'trajectory_mode:=teleop', name='trajectory')
    node = ros_client.node
    segments, diag = [], {}
    node.create_subscription(JointTrajectory, 'reference_trajectory', segments.append,
                             TRAJECTORY_QOS)

    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith('trajectory_node'):
                diag.update({kv.key: kv.value for kv in st.values})

    node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 10)
    clock = node.create_publisher(Clock, 'clock', CLOCK_QOS)
    pub = node.create_publisher(TwistStamped, 'teleop/bucket_twist', 10)
    assert ros_client.spin_until(lambda: pub.get_subscription_count() > 0
                                 and clock.get_subscription_count() > 0, timeout=20)
    sim = {'t': 1_000_000_000}
    pace, tick = 0.05, 0.01  # sim advances 0.5 ms per 10 ms of wall time
    model = make_nominal_model(load_config())

    def advance_until(done, twist=None):
        end = time.monotonic() + 60
        while not done():
            assert time.monotonic() < end, 'stalled'
            sim['t'] += int(pace * tick * 1e9)
            clock.publish(Clock(clock=ns_to_stamp(sim['t'])))
            if twist is not None:
                msg = TwistStamped()
                msg.header.frame_id = 'base_link'
                msg.twist.linear.x = twist
                pub.publish(msg)
            ros_client.spin_for(tick)

    # teleop starts at the reference pose, then the twist is held until the tip moves
    advance_until(lambda: any(stamp_to_ns(m.header.stamp) > 1_000_000_000 for m in segments))
    advance_until(lambda: _tip_speed(model, segments, sim['t']) > 0.12, twist=0.3)
    t_release = sim['t']
    held = _tip_speed(model, segments, t_release)
    t_later = t_release + 100_000_000
    advance_until(lambda: sim['t'] >= t_later)  # released: 2 s of wall time
    ros_client.spin_for(0.2)
    later = _tip_speed(model, segments, t_later)
    # braking started within the first ~10 ms of sim time (0.2 s of wall time); on sim time
    # the command would be held, the tip speeding up to 0.27 m/s by now
    assert later < 0.5 * held, (held, later)
    assert ros_client.spin_until(lambda: int(diag.get('deadman_stops', 0)) >= 1, timeout=5), \
        diag


def test_twists_in_other_frames_are_refused_and_counted(ros_procs, ros_client):
    """A TwistStamped in ``map`` or ``bucket_tip`` must not move the arm as if it were in
    ``base_link``: refused and counted; the same twist in ``base_link`` moves it."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    from backhoe_dob.nodes.ros_util import CLOCK_QOS, TRAJECTORY_QOS, ns_to_stamp
    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', '--ros-args',
                           '-p', 'trajectory_mode:=teleop', name='trajectory')
    node = ros_client.node
    segments, diag = [], {}
    node.create_subscription(JointTrajectory, 'reference_trajectory', segments.append,
                             TRAJECTORY_QOS)

    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith('trajectory_node'):
                diag.update({kv.key: kv.value for kv in st.values})

    node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 10)
    clock = node.create_publisher(Clock, 'clock', CLOCK_QOS)
    pub = node.create_publisher(TwistStamped, 'teleop/bucket_twist', 10)
    assert ros_client.spin_until(lambda: pub.get_subscription_count() > 0
                                 and clock.get_subscription_count() > 0, timeout=20)
    model = make_nominal_model(load_config())
    sim = {'t': 1_000_000_000}

    def drive(frame, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            sim['t'] += 5_000_000
            clock.publish(Clock(clock=ns_to_stamp(sim['t'])))
            if frame is not None:
                msg = TwistStamped()
                msg.header.frame_id = frame
                msg.twist.linear.z = 0.2
                pub.publish(msg)
            ros_client.spin_for(0.005)

    end = time.monotonic() + 20
    while not any(stamp_to_ns(m.header.stamp) > 1_000_000_000 for m in segments):
        assert time.monotonic() < end, ros_procs.output()
        drive(None, 0.1)  # teleop starts at the reference pose
    drive('map', 0.4)
    drive('bucket_tip', 0.4)
    assert ros_client.spin_until(lambda: int(diag.get('twists_rejected', 0)) >= 20, timeout=5)
    assert _tip_speed(model, segments, sim['t']) == 0.0 and 'twists_accepted' not in diag
    drive('base_link', 0.6)
    assert _tip_speed(model, segments, sim['t']) > 0.1


def test_gateway_negotiates_every_foxglove_subprotocol_and_closes_cleanly(ros_procs):
    """What docs/frontends.md says about Foxglove clients: the newest subprotocol offered is
    chosen (``foxglove.sdk.v1`` over ``foxglove.websocket.v1``, as foxglove_bridge does); a
    client offering only ``foxglove.websocket.v1`` (Lichtblick up to 1.21, @foxglove/ws-protocol)
    or none at all connects; one offering only foreign subprotocols gets HTTP 400 with the
    reason; a close frame is answered (1000, not 1006)."""
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect
    gw = ros_procs.start_module('backhoe_dob.nodes.frontend_node', '--ros-args',
                                '-p', 'frontend.port:=0', '-p', 'frontend.http_port:=-1',
                                name='frontend')
    m = gw.wait_for_line(r'frontend ready: ws://127\.0\.0\.1:(\d+)', stream='any', timeout=30)
    url = f'ws://127.0.0.1:{m.group(1)}'
    for offered, chosen in ((['foxglove.websocket.v1', 'foxglove.sdk.v1'], 'foxglove.sdk.v1'),
                            (['foxglove.websocket.v1'], 'foxglove.websocket.v1'),
                            (None, None)):
        ws = connect(url, subprotocols=offered, open_timeout=10)
        try:
            assert ws.subprotocol == chosen
            info = json.loads(ws.recv(timeout=10))
            assert info['op'] == 'serverInfo'
            assert {'clientPublish', 'parameters', 'parametersSubscribe', 'services', 'time',
                    'connectionGraph', 'assets'} <= set(info['capabilities'])
        finally:
            ws.close()
        assert ws.close_code == 1000, (offered, ws.close_code)
        assert ws.protocol.close_rcvd is not None
    with pytest.raises(InvalidStatus) as exc:
        connect(url, subprotocols=['mqtt'], open_timeout=10)
    assert exc.value.response.status_code == 400
    assert b'foxglove.sdk.v1' in exc.value.response.body
    assert gw.returncode is None
