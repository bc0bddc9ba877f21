"""A cycle started on request over real Fast DDS, on a test robot with wall-clock stamps.

The plant (``stamp_clock: wall``: its states carry the epoch, as a machine's do;
``initial_pose`` away from the cycle's start) never sees t = 0 of the reference; the
trajectory node (``cycle_start: on_request``) plans from the measured state when
``~/start_cycle`` is called.  In lockstep (deterministic steps, so the tracking compares
with today's cycle and not with the shared machine's load) cycles from three start poses
track as today's cycle does; in realtime the plant runs on after its duration (a
machine does not stop), a stop mid-dig brings the arm to rest, it starts again from there,
and refusals come back with their reason.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros

NODES = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')
DT = 0.002  # 500 Hz: less CPU on a shared machine than 1 kHz
#: start poses, bucket tip x, z [m] and bucket angle [rad]: not the cycle's start
#: (1.90, 0.45, -1.5708)
POSES = [(1.5, 0.6, -2.0), (2.1, 0.2, -1.2), (1.2, 0.9, -3.0)]
POSE = POSES[0]


def robot_args(pose) -> tuple[str, ...]:
    return ('--ros-args', '-p', f'dt:={DT}', '-p', 'cycle_start:=on_request',
            '-p', 'stamp_clock:=wall', '-p', f'initial_pose:={list(pose)}')


def lockstep_args(pose) -> tuple[str, ...]:
    return (*robot_args(pose), '-p', 'duration:=120.0')


# at normal priority: at FIFO 10 the plant held now and then and a hold pauses the plan, so
# the state read 'holding' at mid-dig in 4 of 4 runs on this machine on 2026-12-25 (and in
# a fresh clone's CI), against 0 of 5 at priority 0. This kernel runs with RT throttling
# off (sched_rt_runtime_us = its period, and 950000 is refused), so FIFO threads can starve
# the kernel's own loopback work at normal priority (the suspect, not proven); FIFO is
# covered by test_run and the hydraulic hold test (docs/realtime.md)
REALTIME = (*robot_args(POSE), '-p', 'mode:=realtime', '-p', 'duration:=1.0',
            '-p', 'realtime_priority:=0')
NAMES = ['boom', 'stick', 'bucket']
EPOCH_2020 = 1_577_836_800 * 10 ** 9
REST = 0.02  # rad/s: the arm is at rest below this (start.max_speed's default)


def _status(msgs):
    for m in reversed(msgs):
        for st in m.status:
            return {kv.key: kv.value for kv in st.values}
    return {}


def _tracking_rms(states, reference, start_ns, end_ns):
    """RMS of q - q_d [rad] over the states stamped in [start_ns, end_ns)."""
    from backhoe_dob.nodes.conversions import msg_to_reference
    table = msg_to_reference(reference, NAMES)
    sampler = table.sampler(kernels='pinocchio')
    ref0 = reference.header.stamp.sec * 10 ** 9 + reference.header.stamp.nanosec
    err = []
    for m in states:
        t = m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
        if start_ns <= t < end_ns:
            err.append(np.array(m.position) - sampler.evaluate((t - ref0) * 1e-9)[0])
    return float(np.sqrt(np.mean(np.square(err)))), len(err)


def stamp(m) -> int:
    return m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec


class Robot:
    """The four nodes on `args` and what the test reads of them."""

    def __init__(self, ros_procs, ros_client, args) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        from backhoe_dob.nodes.ros_util import TRAJECTORY_QOS, topic_qos

        self.client = ros_client
        self.procs = {n: ros_procs.start_module(f'backhoe_dob.nodes.{n}', *args, name=n)
                      for n in NODES}
        self.states, self.refs, self.status = [], [], []
        self.received = []  # steady-clock time of each state's arrival [s]
        node = ros_client.node
        # a deep history: the test's Python executor falls behind a lockstep plant on a
        # loaded machine, and a depth of 10 dropped states (3008 of the 3200 the RMS needs)
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        deep = QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(JointState, 'joint_states', self.on_state, deep)
        node.create_subscription(JointTrajectory, 'reference_trajectory', self.refs.append,
                                 TRAJECTORY_QOS)
        node.create_subscription(DiagnosticArray, 'cycle_status', self.status.append,
                                 topic_qos('cycle_status'))

    def on_state(self, msg) -> None:
        self.states.append(msg)
        self.received.append(time.monotonic())

    def call(self, service: str):
        from std_srvs.srv import Trigger
        return self.client.call(Trigger, f'/trajectory_node/{service}', Trigger.Request())

    def state(self) -> dict:
        return _status(self.status)

    def wait(self, condition, timeout: float = 120.0) -> None:
        assert self.client.spin_until(condition, timeout)

    def wait_ready(self) -> None:
        """Idle, with a state of its own: the status is stamped by the newest state the
        node has (0 before one), and a start before that is refused as 'no joint_states
        received yet' (our subscription can match the plant before the node's does)."""
        self.wait(lambda: self.states and self.status and stamp(self.status[-1]) > 0
                  and self.state().get('state') == 'idle')

    def wait_for_state(self, name: str) -> dict:
        self.wait(lambda: self.state().get('state') == name)
        return self.state()

    def wait_for_stamp(self, t_ns: int) -> None:
        self.wait(lambda: self.states and stamp(self.states[-1]) >= t_ns)

    def start(self) -> tuple[object, dict]:
        """Start a cycle; its reference and the status once it runs."""
        n = len(self.refs)
        got = self.call('start_cycle')
        assert got.success, got.message
        assert 'transit' in got.message
        self.wait(lambda: len(self.refs) == n + 1)
        self.wait(lambda: self.state().get('plan_start_ns') == str(stamp(self.refs[-1])))
        return self.refs[-1], self.state()

    def stop(self) -> tuple[object, dict]:
        n = len(self.refs)
        got = self.call('stop')
        assert got.success and 'stopping' in got.message, got.message
        self.wait(lambda: len(self.refs) == n + 1)
        return self.refs[-1], self.wait_for_state('holding')

    def pose_now(self) -> np.ndarray:
        return np.array(self.states[-1].position)


@pytest.fixture(scope='module')
def rms_today():
    """RMS of q - q_d [rad] of today's cycle (offline, from its first waypoint at t = 0)."""
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.sim.simulator import simulate

    off = simulate(load_config(overrides={'dt': DT}))
    k = off.t < load_config().cycle_duration
    return float(np.sqrt(np.mean(np.square(off.q[k] - off.q_d[k]))))


@pytest.mark.parametrize('pose', POSES, ids=lambda p: 'x{}-z{}-phi{}'.format(*p))
def test_lockstep_cycle_from_a_start_pose_tracks_as_todays_cycle(ros_procs, ros_client,
                                                                 rms_today, pose):
    """A fresh robot per pose, so each digs with an empty bucket as today's cycle does (the
    `dig` cycle never dumps: a second dig of one plant meets more filling resistance)."""
    from backhoe_dob.core.config import load_config

    robot = Robot(ros_procs, ros_client, lockstep_args(pose))
    robot.wait_ready()
    assert stamp(robot.states[-1]) > EPOCH_2020  # the robot's clock, not sim time from 0
    assert robot.refs == []  # on request: no reference before a start
    cycle_ns = int(round(load_config().cycle_duration * 1e9))
    ref, st = robot.start()
    assert int(st['plan_end_ns']) - int(st['plan_start_ns']) > cycle_ns + 200_000_000
    end = int(st['plan_end_ns'])
    robot.wait_for_state('holding')
    robot.wait_for_stamp(end)
    rms, n = _tracking_rms(robot.states, ref, end - cycle_ns, end)
    assert n > 0.8 * cycle_ns * 1e-9 / DT
    print(f'tracking RMS on request from {pose}: {rms * 1e3:.4f} mrad, today '
          f'{rms_today * 1e3:.4f} mrad')
    assert 0.8 * rms_today <= rms <= 1.2 * rms_today


def test_realtime_robot_runs_on_stops_mid_dig_to_rest_and_refuses_with_reasons(
        ros_procs, ros_client):
    from backhoe_dob.core.config import load_config
    from backhoe_dob.nodes.conversions import msg_to_reference

    robot = Robot(ros_procs, ros_client, REALTIME)
    robot.wait_ready()
    assert stamp(robot.states[-1]) > EPOCH_2020
    running, st = robot.start()
    got = robot.call('start_cycle')
    assert not got.success and 'a plan is running' in got.message, got.message
    robot.wait(lambda: robot.state().get('refused') == got.message)
    # stop mid-dig: 3 s into the dig, between the penetration and the drag
    cycle_ns = int(round(load_config().cycle_duration * 1e9))
    mid_dig = int(st['plan_end_ns']) - cycle_ns + 3_000_000_000
    # on the node's status, stamped by the newest state the node has: this test's copy of
    # the states (deep, 1 kHz) lagged behind the present on a loaded machine, and the cycle
    # had ended ('holding') when they reached mid-dig (two workers, load 7)
    robot.wait(lambda: stamp(robot.status[-1]) >= mid_dig)
    assert robot.state()['state'] == 'cycle'
    stop, st = robot.stop()
    end = int(st['plan_end_ns'])
    # the plant runs on after its duration (1 s) and after the stop: a machine does not stop
    robot.wait_for_stamp(end + 1_000_000_000)
    # the stop's reference is the running one up to its deceleration
    old = msg_to_reference(running, NAMES).sampler(kernels='pinocchio')
    new = msg_to_reference(stop, NAMES).sampler(kernels='pinocchio')
    # (it keeps two samples before the request and STOP_LEAD after it: 70 ms here)
    for t in np.linspace(stamp(stop) + 1_000_000, stamp(stop) + 60_000_000, 20):
        np.testing.assert_allclose(new.evaluate((int(t) - stamp(stop)) * 1e-9)[0],
                                   old.evaluate((int(t) - stamp(running)) * 1e-9)[0],
                                   atol=1e-9)
    # its deceleration within the cycle's own accelerations, as the controller samples it
    from backhoe_dob.core.build import make_reference
    a_max = np.abs(make_reference(load_config()).a).max(axis=0)
    t = np.arange(1e-3, msg_to_reference(stop, NAMES).duration, 1e-3)
    assert np.all(np.abs(new.evaluate_many(t)[2]) <= a_max * (1 + 1e-3))
    # at rest and held
    tail = [m for m in robot.states if stamp(m) > end + 200_000_000]
    assert len(tail) > 100
    v = np.array([m.velocity for m in tail])
    assert np.abs(v).max() < REST, np.abs(v).max()
    got = robot.call('stop')
    assert got.success and 'nothing to stop' in got.message, got.message
    # more cycles can be started: from where the stop left the arm
    robot.start()
    robot.stop()
    # a stale state is refused with its reason
    robot.procs['plant_node'].stop()
    robot.wait(lambda: time.monotonic() - robot.received[-1] > 0.6)
    got = robot.call('start_cycle')
    assert not got.success and 'stale' in got.message, got.message


def test_start_refusals_on_a_scripted_robot_name_the_reason(ros_procs, ros_client):
    """The trajectory node alone, the test publishing the robot's joint_states: a moving arm,
    a joint outside its limits and a silent robot are refused, each with its reason; a
    state at rest is accepted and a start in teleop mode refused."""
    from rclpy.duration import Duration
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from backhoe_dob.nodes.ros_util import ns_to_stamp, topic_qos

    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', '--ros-args', '-p',
                           'cycle_start:=on_request', name='trajectory_node')
    pub = ros_client.node.create_publisher(JointState, 'joint_states',
                                           topic_qos('joint_states', writer=True))
    robot_clock = time.time_ns()  # a machine's stamps

    def publish(position, velocity):
        msg = JointState(name=['bucket', 'stick', 'boom', 'swing'],  # any order, extra joint
                         position=[*position[::-1], 0.0], velocity=[*velocity[::-1], 0.0])
        ns_to_stamp(robot_clock + time.monotonic_ns(), msg.header.stamp)
        pub.publish(msg)

    def start(position, velocity):
        # states at 100 Hz while the request waits: the node always has a fresh one
        timer = ros_client.node.create_timer(0.01, lambda: publish(position, velocity))
        try:
            assert ros_client.spin_until(lambda: pub.get_subscription_count() > 0)
            publish(position, velocity)
            assert pub.wait_for_all_acked(Duration(seconds=60))  # the node has it
            return ros_client.call(Trigger, '/trajectory_node/start_cycle', Trigger.Request())
        finally:
            ros_client.node.destroy_timer(timer)

    rest = [0.60, -1.50, -1.10]
    got = start(rest, [0.0, 0.05, 0.0])
    assert not got.success and got.message.startswith('the arm is moving: stick at 0.050'), \
        got.message
    got = start([0.60, -1.50, 0.9], [0.0, 0.0, 0.0])
    assert not got.success and 'bucket at 0.900 rad is outside its limits' in got.message, \
        got.message
    ros_client.spin_for(0.7)  # the robot silent for longer than start.state_timeout
    got = ros_client.call(Trigger, '/trajectory_node/start_cycle', Trigger.Request())
    assert not got.success and 'stale' in got.message, got.message
    got = start(rest, [0.0, 0.01, 0.0])  # below start.max_speed: at rest
    assert got.success, got.message
    ros_client.set_parameters('/trajectory_node', {'trajectory_mode': 'teleop'})
    got = start(rest, [0.0, 0.0, 0.0])
    assert not got.success and got.message == 'trajectory_mode is teleop', got.message


def test_run_starts_the_cycle_on_request_and_analyses_its_bag(tmp_path):
    """``backhoe-dob run`` with ``cycle_start: on_request`` asks for the cycle itself once
    the plant is up (else its lockstep plant would wait for a command forever), also on
    epoch stamps from another start pose."""
    import json
    import subprocess
    import sys

    from rosproc import REPO_ROOT, allocate_domain_id, ros_env

    r = subprocess.run(
        [sys.executable, '-m', 'backhoe_dob.cli', 'run', '--duration', '3', '--json', '--set',
         'cycle_start=on_request', '--set', 'stamp_clock=wall', '--set',
         f'initial_pose={list(POSE)}'], env=ros_env(allocate_domain_id()), cwd=REPO_ROOT,
        capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert got['samples'] > 0.95 * 3.0 / 0.001
    assert max(got['position_rms_rad']) < 1e-4  # it tracked a reference from POSE
