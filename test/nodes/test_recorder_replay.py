"""Recorder and replay over real DDS: what is published is what the bag holds, and back."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rosproc import REPO_ROOT, allocate_domain_id, ros_env  # noqa: E402

pytestmark = pytest.mark.ros

GRAPH = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """A 2 s lockstep run recorded by backhoe-dob run."""
    bag = tmp_path_factory.mktemp('rec') / 'bag'
    r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'run', '--duration', '2.0',
                        '--bag', str(bag), '--json'], env=ros_env(allocate_domain_id()),
                       cwd=REPO_ROOT, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    return bag


def test_bag_reads_back_with_rosbags_and_mcap_as_published(recorded):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from backhoe_dob.analysis import load_run

    series = load_run(recorded)
    assert len(series.t) == 2000
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([Path(recorded)], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.topic == '/joint_states']
        rows = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)]
    seen = {}
    for m in rows:
        seen.setdefault(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m)
    assert len(seen) == 2000
    for i in (0, 999, 1999):
        m = seen[int(round(series.t[i] * 1e9))]
        assert list(m.name) == ['boom', 'stick', 'bucket']
        np.testing.assert_array_equal(m.position, series.q[i])
        np.testing.assert_array_equal(m.velocity, series.v[i])
    mcap_file = next(Path(recorded).glob('*.mcap'))
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        count = sum(1 for _s, ch, _m, _d in reader.iter_decoded_messages(
            topics=['/disturbance_estimate']) if ch.topic == '/disturbance_estimate')
    assert count >= 2000


def test_replaying_joint_states_into_a_live_observer_reproduces_its_estimate(recorded,
                                                                              ros_procs,
                                                                              ros_client):
    from sensor_msgs.msg import JointState

    from backhoe_dob.analysis import load_run

    series = load_run(recorded)
    got = {}

    def keep(m):
        got.setdefault(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, np.array(m.effort))
    from backhoe_dob.nodes.ros_util import STATE_QOS, publisher_qos
    # a deep reader history: the test's Python executor must not drop estimates under load
    sub = ros_client.node.create_subscription(JointState, 'disturbance_estimate', keep,
                                              publisher_qos(STATE_QOS))
    # observer and replay at SCHED_FIFO priority where permitted: starved by other work, the
    # replay would catch up in bursts beyond the observer's reader history (100), and a
    # lost state changes every estimate after it
    ros_procs.start_module('backhoe_dob.nodes.observer_node', '--ros-args', '-p',
                           'realtime_priority:=10', name='observer')
    # the first estimates must reach us: wait until we are matched with the observer
    assert ros_client.spin_until(lambda: sub.get_publisher_count() > 0, 60)
    # the replay node itself, told to wait for its reader however long discovery takes
    # (the CLI's default start_delay, 2 s, starts without one on a loaded machine and the
    # first states go nowhere), and to stay up until we have everything
    ros_procs.start_module('backhoe_dob.nodes.replay_node', '--ros-args', '-p',
                           f'bag:={recorded}', '-p', 'replay_topics:=["joint_states"]', '-p',
                           'rate:=0.5', '-p', 'start_delay:=60.0', '-p',
                           'realtime_priority:=10', name='replay')
    assert ros_client.spin_until(lambda: len(got) >= 2000, 120), len(got)
    stamps = np.round(series.t * 1e9).astype(np.int64)
    replayed = np.array([got[int(s)] for s in stamps])
    np.testing.assert_allclose(replayed, series.tau_dis_hat, rtol=1e-12, atol=1e-9)


def test_sigkilled_recorder_keeps_all_but_the_last_quarter_second(ros_procs, ros_client,
                                                                  tmp_path):
    from backhoe_dob.bag.reader import open_bag

    # at SCHED_FIFO priority where permitted: the bound is the recorder's flush period plus
    # its scheduling delay, which other work on a shared machine must not stretch
    args = ('--ros-args', '-p', 'mode:=realtime', '-p', 'duration:=60.0', '-p',
            'realtime_priority:=10')
    for node in GRAPH:
        ros_procs.start_module(f'backhoe_dob.nodes.{node}', *args, name=node)
    bag = tmp_path / 'killed'
    rec = ros_procs.start_module('backhoe_dob.nodes.recorder_node', *args[:1], '-p',
                                 f'bag_path:={bag}', '-p', 'record_topics:=["joint_states"]',
                                 *args[-2:], name='recorder')
    from sensor_msgs.msg import JointState
    last = []
    ros_client.node.create_subscription(JointState, 'joint_states',
                                        lambda m: last.append(time.time_ns()), 100)
    assert ros_client.spin_until(lambda: len(last) > 2000, 60)
    rec.send_signal(signal.SIGKILL)
    kill_ns = time.time_ns()
    rec.wait(10)
    b = open_bag(bag)
    assert b.report.truncated
    times = [log for _t, _ty, log, _d in b.messages()]
    b.close()
    assert len(times) > 1000
    assert (kill_ns - max(times)) * 1e-9 <= 0.25, (kill_ns - max(times)) * 1e-9
