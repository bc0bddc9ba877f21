"""Shared node helpers: stamps, QoS, JointState by name, throttled logging, run_node."""
from __future__ import annotations

import copy
import signal
import sys
import textwrap

from builtin_interfaces.msg import Time
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from sensor_msgs.msg import JointState

from backhoe_dob.nodes.ros_util import (
    arrays_to_joint_state, CLOCK_QOS, COMMAND_QOS, ESTIMATE_QOS, joint_state_to_arrays,
    JointStateRejected, ns_to_stamp, STATE_QOS, stamp_to_ns, ThrottledLogger, TRAJECTORY_QOS)

JOINTS = ['swing', 'boom', 'arm']


def _state(names=JOINTS, position=(0.1, 0.2, 0.3), velocity=(1.0, 2.0, 3.0), stamp_ns=5_000):
    msg = JointState()
    msg.name = list(names)
    msg.position = [float(x) for x in position]
    msg.velocity = [float(x) for x in velocity]
    msg.header.stamp = ns_to_stamp(stamp_ns)
    return msg


# -- stamps and QoS ------------------------------------------------------------------------

@pytest.mark.parametrize('ns', [0, 1, 999_999_999, 1_000_000_000, 1_712_345_678_123_456_789,
                                -1, -1_500_000_000])
def test_stamp_round_trips_through_nanoseconds(ns):
    stamp = ns_to_stamp(ns)
    assert 0 <= stamp.nanosec < 1_000_000_000
    assert stamp_to_ns(stamp) == ns


def test_ns_to_stamp_fills_a_given_stamp_in_place():
    stamp = Time()
    assert ns_to_stamp(2_500_000_000, stamp) is stamp
    assert (stamp.sec, stamp.nanosec) == (2, 500_000_000)


def test_qos_profiles_match_the_suite_contract():
    for qos in (STATE_QOS, COMMAND_QOS):
        assert qos.reliability == ReliabilityPolicy.RELIABLE
        assert qos.durability == DurabilityPolicy.VOLATILE
    assert STATE_QOS.depth == 10
    assert TRAJECTORY_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert TRAJECTORY_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert TRAJECTORY_QOS.depth == 1
    assert ESTIMATE_QOS.reliability == ReliabilityPolicy.BEST_EFFORT
    assert CLOCK_QOS.reliability == ReliabilityPolicy.BEST_EFFORT and CLOCK_QOS.depth == 1


# -- JointState by name ------------------------------------------------------------------

def test_joint_state_to_arrays_maps_by_name_not_by_order():
    msg = _state(names=['arm', 'swing', 'boom'], position=(3.0, 1.0, 2.0),
                 velocity=(30.0, 10.0, 20.0))
    q, v = joint_state_to_arrays(msg, JOINTS)
    np.testing.assert_array_equal(q, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(v, [10.0, 20.0, 30.0])
    assert q.dtype == np.float64


def test_joint_state_to_arrays_returns_copies():
    msg = _state()
    (q,) = joint_state_to_arrays(msg, JOINTS, ('position',))
    q[0] = 99.0
    assert msg.position[0] == pytest.approx(0.1)


def test_joint_state_to_arrays_reads_only_requested_fields():
    msg = _state()
    msg.effort = [4.0, 5.0, 6.0]
    msg.velocity = []  # not asked for, so its length does not matter
    (tau,) = joint_state_to_arrays(msg, tuple(JOINTS), fields=('effort',))
    np.testing.assert_array_equal(tau, [4.0, 5.0, 6.0])


@pytest.mark.parametrize('edit, reason', [
    (lambda m: m.position.__setitem__(1, float('nan')),
     "non-finite position nan for joint 'boom'"),
    (lambda m: m.velocity.__setitem__(2, float('inf')), "non-finite velocity inf for joint 'arm'"),
    (lambda m: setattr(m, 'velocity', [1.0, 2.0]), 'velocity has 2 values for 3 names'),
    (lambda m: setattr(m, 'name', ['swing', 'boom', 'bucket']), "missing joint 'arm'"),
    (lambda m: setattr(m, 'name', ['swing', 'boom', 'boom']), "duplicated joint name 'boom'"),
], ids=['nan', 'inf', 'wrong_length', 'missing', 'duplicated'])
def test_joint_state_to_arrays_rejects_bad_states_with_a_reason(edit, reason):
    msg = _state()
    edit(msg)
    with pytest.raises(JointStateRejected) as info:
        joint_state_to_arrays(msg, JOINTS)
    assert info.value.reason == reason
    assert isinstance(info.value, ValueError)


def test_joint_state_to_arrays_rejects_unknown_joint():
    msg = _state(names=JOINTS + ['bucket'], position=(1, 2, 3, 4), velocity=(1, 2, 3, 4))
    with pytest.raises(JointStateRejected, match="unknown joint 'bucket'"):
        joint_state_to_arrays(msg, JOINTS)


def test_joint_state_to_arrays_rejects_stamp_older_than_last():
    msg = _state(stamp_ns=1_000)
    with pytest.raises(JointStateRejected, match='older than the last'):
        joint_state_to_arrays(msg, JOINTS, last_stamp_ns=1_001)
    joint_state_to_arrays(msg, JOINTS, last_stamp_ns=1_000)  # same stamp is accepted


def test_joint_state_to_arrays_rejects_with_reordered_names_too():
    msg = _state(names=['arm', 'swing', 'boom'])
    msg.position[0] = float('nan')
    with pytest.raises(JointStateRejected, match="joint 'arm'"):
        joint_state_to_arrays(msg, JOINTS)
    bad = copy.deepcopy(msg)
    bad.name = ['arm', 'arm', 'boom']
    with pytest.raises(JointStateRejected, match='duplicated'):
        joint_state_to_arrays(bad, JOINTS, ('velocity',))


def test_joint_state_to_arrays_refuses_an_unknown_field():
    with pytest.raises(ValueError, match='unknown JointState field'):
        joint_state_to_arrays(_state(), JOINTS, ('acceleration',))


def test_arrays_to_joint_state_round_trips_by_name():
    rng = np.random.default_rng(7)
    q, v, tau = rng.normal(size=(3, 3))
    msg = arrays_to_joint_state(JOINTS, 1_234_567_890_123, position=q, velocity=v, effort=tau,
                                frame_id='base')
    assert msg.name == JOINTS and msg.header.frame_id == 'base'
    assert stamp_to_ns(msg.header.stamp) == 1_234_567_890_123
    back = joint_state_to_arrays(msg, JOINTS, ('position', 'velocity', 'effort'))
    for a, b in zip(back, (q, v, tau)):
        np.testing.assert_array_equal(a, b)


def test_arrays_to_joint_state_reuses_the_message_in_place():
    msg = arrays_to_joint_state(JOINTS, 1, position=[1.0, 2.0, 3.0], velocity=[0.0] * 3)
    position = msg.position
    again = arrays_to_joint_state(JOINTS, 2, position=np.array([4.0, 5.0, 6.0]), msg=msg)
    assert again is msg and msg.position is position
    assert list(msg.position) == [4.0, 5.0, 6.0]
    assert len(msg.velocity) == 0  # omitted fields go out empty
    assert stamp_to_ns(msg.header.stamp) == 2


def test_arrays_to_joint_state_rejects_wrong_length():
    with pytest.raises(ValueError, match='shape'):
        arrays_to_joint_state(JOINTS, 0, position=[1.0, 2.0])


# -- throttled logger ----------------------------------------------------------------------

class _FakeLogger:
    def __init__(self):
        self.lines = []

    def __getattr__(self, level):
        return lambda text: self.lines.append((level, text))


def test_throttled_logger_emits_once_per_period_and_counts_the_rest():
    now = [0.0]
    logger = _FakeLogger()
    throttled = ThrottledLogger(logger, 1.0, clock=lambda: now[0])
    assert throttled.warning('bad', 'rejected: %s', 'nan')
    for _ in range(5):
        now[0] += 0.1
        assert not throttled.warning('bad', 'rejected: %s', 'nan')
    assert throttled.suppressed('bad') == 5
    assert throttled.error('other', 'different key')  # keys throttle independently
    now[0] = 1.05
    assert throttled.warning('bad', 'rejected: %s', 'inf')
    assert logger.lines == [
        ('warning', 'rejected: nan'),
        ('error', 'different key'),
        ('warning', 'rejected: inf (5 more like this in the last 1.1 s)'),
    ]


def test_throttled_logger_does_not_format_suppressed_messages():
    class Loud:
        def __str__(self):
            raise AssertionError('formatted a suppressed message')

    throttled = ThrottledLogger(_FakeLogger(), 10.0, clock=lambda: 0.0)
    throttled.info('k', 'plain')
    throttled.info('k', '%s', Loud())


# -- run_node ------------------------------------------------------------------------------

_BAD_CONFIG = textwrap.dedent('''
    from rclpy.node import Node
    from backhoe_dob.nodes.ros_util import run_node

    class ConfigError(ValueError):
        pass

    class BadNode(Node):
        def __init__(self):
            super().__init__('bad')
            raise ConfigError('K0 must be positive,\\n  got -1.0')

    run_node(BadNode, config_errors=(ConfigError,))
''')

_OTHER_ERROR = _BAD_CONFIG.replace('config_errors=(ConfigError,)', 'config_errors=(KeyError,)')


@pytest.mark.ros
def test_run_node_turns_config_error_into_one_line_and_exit_2(ros_procs):
    proc = ros_procs.start([sys.executable, '-c', _BAD_CONFIG], name='bad_config')
    assert proc.wait(timeout=60.0) == 2, proc.output()
    assert proc.stderr().splitlines() == [
        'BadNode: configuration error: K0 must be positive, got -1.0'], proc.output()


@pytest.mark.ros
def test_run_node_lets_other_constructor_errors_through(ros_procs):
    proc = ros_procs.start([sys.executable, '-c', _OTHER_ERROR], name='other_error')
    assert proc.wait(timeout=60.0) == 1, proc.output()
    assert 'Traceback' in proc.stderr()


_SPINNER = textwrap.dedent('''
    from rclpy.node import Node
    from backhoe_dob.nodes.ros_util import run_node

    class Spinner(Node):
        def __init__(self):
            super().__init__('spinner')
            self.declare_parameter('answer', 0)
            print('answer', self.get_parameter('answer').value, flush=True)

    run_node(Spinner)
''')


@pytest.mark.ros
def test_run_node_passes_ros_args_and_exits_0_on_sigterm(ros_procs):
    proc = ros_procs.start(
        [sys.executable, '-c', _SPINNER, '--ros-args', '-p', 'answer:=42'], name='spinner')
    proc.wait_for_line('^answer 42$', timeout=60.0)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60.0) == 0, proc.output()


def test_throttled_logger_drives_a_real_rclpy_logger_at_every_level():
    # rclpy refuses a second severity from one call site; each level needs its own line
    import rclpy.logging

    throttled = ThrottledLogger(rclpy.logging.get_logger('throttle_test'), 0.0)
    for emit in (throttled.debug, throttled.info, throttled.warning, throttled.error,
                 throttled.info):
        assert emit('k', 'level check %d', 1)


def test_the_suite_dds_profile_is_used_unless_the_user_chose_one(tmp_path):
    """Every process of the suite points Fast DDS at config/fastdds_local.xml, a valid
    profile file, but never over a profile the user set or for another RMW."""
    import xml.etree.ElementTree as ET

    from backhoe_dob.nodes.ros_util import use_suite_dds_profile

    env = {}
    profile = use_suite_dds_profile(env)
    assert profile and env == {'FASTRTPS_DEFAULT_PROFILES_FILE': profile}
    assert profile.endswith('fastdds_local.xml')
    root = ET.parse(profile).getroot()
    ns = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    lease = root.find('.//f:participant//f:leaseAnnouncement/f:nanosec', ns)
    beat = root.find('.//f:data_writer//f:heartbeatPeriod/f:nanosec', ns)
    assert int(lease.text) == 250_000_000 and int(beat.text) == 100_000_000
    for var in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
        mine = {var: str(tmp_path / 'mine.xml'), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
        assert use_suite_dds_profile(mine) == str(tmp_path / 'mine.xml')
        assert mine == {var: str(tmp_path / 'mine.xml'),
                        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    other = {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}
    assert use_suite_dds_profile(other) is None and 'FASTRTPS_DEFAULT_PROFILES_FILE' not in other
    fast = {'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}
    assert use_suite_dds_profile(fast) == profile


def _profile_tree(path):
    import xml.etree.ElementTree as ET
    return ET.parse(path).getroot()


def test_localhost_discovery_gets_the_loopback_profile_on_udp_alone():
    """rmw_fastrtps adds its shared-memory transport to any profile's in the LOCALHOST
    range, so the suite asks for SYSTEM_DEFAULT and a profile that is LOCALHOST on UDP
    alone; not where that profile cannot say what the user asked (static peers, the old
    ROS_LOCALHOST_ONLY)."""
    from backhoe_dob.nodes.ros_util import use_suite_dds_profile

    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    profile = use_suite_dds_profile(env)
    assert profile.endswith('fastdds_loopback.xml')
    assert env == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
                   'FASTRTPS_DEFAULT_PROFILES_FILE': profile}
    # a child started with that environment keeps it
    child = dict(env)
    assert use_suite_dds_profile(child) == profile and child == env
    for extra in ({'ROS_STATIC_PEERS': '127.0.0.1'}, {'ROS_LOCALHOST_ONLY': '1'}):
        env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', **extra}
        assert use_suite_dds_profile(env).endswith('fastdds_local.xml')
        assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    for rng in ('SUBNET', 'SYSTEM_DEFAULT', 'OFF'):
        env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': rng}
        assert use_suite_dds_profile(env).endswith('fastdds_local.xml')
        assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == rng


def test_the_suite_profiles_use_udp_alone_and_the_loopback_one_differs_only_by_loopback():
    """Both profiles replace Fast DDS's built-in transports (shared memory and UDP) by one
    UDPv4 transport; the loopback one is the local one plus rmw's LOCALHOST settings."""
    from backhoe_dob.core.config import config_dir

    ns = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'
    local, lo = (_profile_tree(config_dir() / f) for f in ('fastdds_local.xml',
                                                            'fastdds_loopback.xml'))
    for root in (local, lo):
        kinds = [t.text for t in root.iter(f'{ns}type')]
        assert kinds == ['UDPv4']
        assert root.find(f'.//{ns}useBuiltinTransports').text == 'false'
        used = [t.text for t in root.find(f'.//{ns}userTransports')]
        assert used == [root.find(f'.//{ns}transport_descriptor/{ns}transport_id').text]
    white = lo.find(f'.//{ns}interfaceWhiteList')
    assert [a.text for a in white] == ['127.0.0.1']
    peers = lo.find(f'.//{ns}initialPeersList')
    assert [a.text for a in peers.iter(f'{ns}address')] == ['127.0.0.1']
    assert lo.find(f'.//{ns}metatrafficUnicastLocatorList/{ns}locator') is not None
    # take the loopback settings out: the rest is the local profile, element for element
    for parent in lo.iter():
        for child in list(parent):
            if child.tag in (f'{ns}interfaceWhiteList', f'{ns}maxInitialPeersRange',
                             f'{ns}metatrafficUnicastLocatorList', f'{ns}initialPeersList'):
                parent.remove(child)

    def flat(root):
        return [(e.tag, (e.text or '').strip()) for e in root.iter()]
    assert flat(lo) == flat(local)

def _shm_ports(pid: int) -> set[str]:
    """The Fast DDS shared-memory ports a process has mapped."""
    with open(f'/proc/{pid}/maps') as f:
        return {line.split()[-1] for line in f if '/dev/shm/fastrtps_port' in line}


def test_a_node_talks_to_a_localhost_client_over_udp_without_shared_memory(ros_procs,
                                                                            ros_client):
    """A plant node started as the tests start every node (LOCALHOST) maps no Fast DDS
    shared-memory port, and a client in the LOCALHOST range (rmw's shared memory and UDP)
    still gets its states, over UDP.  The client's own ports show the check can see them."""
    import os

    got = []
    ros_client.node.create_subscription(JointState, 'joint_states', got.append, STATE_QOS)
    plant = ros_procs.start_module('backhoe_dob.nodes.plant_node', '--ros-args', '-p',
                                   'mode:=realtime', '-p', 'duration:=30.0', name='plant')
    assert ros_client.spin_until(lambda: len(got) >= 50, timeout=60), ros_procs.output()
    assert _shm_ports(plant.pid) == set(), ros_procs.output()
    assert _shm_ports(os.getpid()), 'the LOCALHOST client maps rmw\'s shared-memory ports'
