"""Recorder and replay over real DDS: what is published is what the bag holds, and back.

Also what a hard kill leaves: ``run`` or ``recorder_node`` SIGKILLed mid-run, then
``backhoe-dob reindex``, then every recovered message read by rosbags and mcap.
"""
from __future__ import annotations

import os
import signal
from collections import Counter
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bag.independent import check_whole, ours, to_db3, to_split, with_mcap  # noqa: E402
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
                           'rate:=0.25', '-p', 'start_delay:=60.0', '-p',
                           'realtime_priority:=10', name='replay')
    assert ros_client.spin_until(lambda: len(got) >= 2000, 120), len(got)
    stamps = np.round(series.t * 1e9).astype(np.int64)
    replayed = np.array([got[int(s)] for s in stamps])
    np.testing.assert_allclose(replayed, series.tau_dis_hat, rtol=1e-12, atol=1e-9)


SLOW_READER = r"""
import os
import sys
import time
import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
rclpy.init()
node = Node('slow_reader')
got = [0]
gate = sys.argv[1]
def slow(msg):
    # busy until the test opens the gate, which it does once the replay is done: this
    # reader falls behind however fast or slow the replay runs, and its middleware keeps
    # receiving and acknowledging into a history of DEPTH, dropping the oldest
    got[0] += 1
    while not os.path.exists(gate):
        time.sleep(0.01)
node.create_subscription(JointState, 'joint_states', slow, QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=DEPTH, reliability=ReliabilityPolicy.RELIABLE))
node.create_timer(0.1, lambda: print(f'received {got[0]}', flush=True))
print('ready', flush=True)
rclpy.spin(node)
"""
#: The slow reader's history depth.
SLOW_DEPTH = 10


def test_replay_says_what_it_published_and_a_reader_that_keeps_up_receives_it_all(
        recorded, ros_procs, ros_client, tmp_path):
    # The issue saw a Python subscriber get 6,441 of 8,591 joint_states at rate 1. Replay
    # publishes everything (its summary counts it, and every reliable reader acknowledges);
    # a reader whose history is shallower than its callback's backlog drops the rest.
    import re

    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from backhoe_dob.bag.reader import open_bag

    with open_bag(recorded) as bag:
        planned = bag.topics()['/joint_states'].message_count
    deep = []
    # a history that holds the whole replay: the reader never refuses a sample, so the
    # replay's writer never has to drop one it has not delivered
    deep_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10 * planned,
                          reliability=ReliabilityPolicy.RELIABLE)
    sub = ros_client.node.create_subscription(JointState, 'joint_states',
                                              lambda m: deep.append(m), deep_qos)
    gate = tmp_path / 'replay_done'
    slow = ros_procs.start([sys.executable, '-c',
                            SLOW_READER.replace('DEPTH', str(SLOW_DEPTH)), str(gate)],
                           name='slow_reader')
    slow.wait_for_line('ready', timeout=60)
    replay = ros_procs.start_module('backhoe_dob.nodes.replay_node', '--ros-args', '-p',
                                    f'bag:={recorded}', '-p', 'replay_topics:=["joint_states"]',
                                    '-p', 'start_delay:=60.0', '-p', 'wait_for_readers:=2',
                                    '-p', 'exit_when_done:=true', name='replay')
    # replay starts once both readers are matched (start_delay bounds only a hang)
    assert ros_client.spin_until(lambda: sub.get_publisher_count() > 0, 60)
    assert ros_client.spin_until(lambda: replay.returncode is not None, 120), replay.output()
    assert replay.returncode == 0, replay.output()
    line = replay.wait_for_line(r'replay done: published (\d+) of (\d+) planned', stream='any')
    published, planned_said = int(line.group(1)), int(line.group(2))
    assert published == planned_said == planned
    # the stalled reader acknowledged all too: its middleware took every state into its
    # history (replacing the oldest), so replay had nothing left to deliver
    assert 'every reliable reader acknowledged all' in replay.output()
    assert ros_client.spin_until(lambda: len(deep) >= planned, 60), (len(deep), planned)
    ros_client.spin_for(0.5)
    assert len(deep) == planned  # delivery is complete to a reader that keeps it all
    gate.touch()
    # what the slow reader took, once its queued states are through (it prints its count
    # every 0.1 s: the same five times in a row)
    counts = []
    deadline = time.monotonic() + 60  # bounds a hang only
    while len(counts) < 5 or len(set(counts[-5:])) != 1:
        assert time.monotonic() < deadline, counts[-10:]
        time.sleep(0.2)
        lines = re.findall(r'received (\d+)', slow.stdout())
        counts.append(int(lines[-1]) if lines else -1)
    # the receiver, not replay, dropped the rest: the one state it was busy with, and at
    # most what its history holds (the newest ones)
    assert 1 < counts[-1] <= 1 + SLOW_DEPTH < planned, (counts[-1], planned)
    assert re.search(r'late p50 [0-9.e+-]+ ms, p99 [0-9.e+-]+ ms', replay.output())


@pytest.mark.parametrize('kind', ['db3', 'split'])
def test_db3_and_split_bags_replay_every_message(recorded, ros_procs, ros_client, tmp_path,
                                                 kind):
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from backhoe_dob.bag.reader import open_bag

    bag = (to_db3(recorded, tmp_path / 'db3') if kind == 'db3'
           else to_split(recorded, tmp_path / 'split', 0.5))
    with open_bag(bag) as b:
        planned = b.topics()['/joint_states'].message_count
        stamps = sorted(s for s in b.joint_states('joint_states').stamp_ns.tolist())
    got = []
    keep_all = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                          reliability=ReliabilityPolicy.RELIABLE)
    sub = ros_client.node.create_subscription(
        JointState, 'joint_states',
        lambda m: got.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), keep_all)
    replay = ros_procs.start_module('backhoe_dob.nodes.replay_node', '--ros-args', '-p',
                                    f'bag:={bag}', '-p', 'replay_topics:=["joint_states"]',
                                    '-p', 'rate:=2.0', '-p', 'start_delay:=60.0', '-p',
                                    'exit_when_done:=true', name='replay')
    assert ros_client.spin_until(lambda: sub.get_publisher_count() > 0, 60)
    assert ros_client.spin_until(lambda: replay.returncode is not None, 120), replay.output()
    assert replay.returncode == 0, replay.output()
    line = replay.wait_for_line(r'replay done: published (\d+) of (\d+) planned', stream='any')
    assert int(line.group(1)) == int(line.group(2)) == planned
    assert ros_client.spin_until(lambda: len(got) >= planned, 60), (len(got), planned)
    assert sorted(got) == stamps


def children(pid: int) -> list[int]:
    """Pids of the direct children of ``pid`` (from /proc)."""
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
        except OSError:
            continue
        if int(stat.rsplit(')', 1)[1].split()[1]) == pid:
            found.append(int(entry.name))
    return found


def recorded_states(bag: Path, topic: str = 'joint_states') -> int:
    """Distinct stamps of ``topic`` readable so far in a bag that is being written (the
    lockstep plant re-sends a state it waits on: messages overcount the states)."""
    from backhoe_dob.bag.reader import open_bag
    from backhoe_dob.bag.schemas import BagError

    try:
        with open_bag(bag) as b:
            if not b.topics().get('/' + topic):
                return 0
            return len(np.unique(b.joint_states(topic).stamp_ns))
    except BagError:
        return 0  # nothing written yet


def decode_stamps(rows) -> list[int]:
    from backhoe_dob.bag.cdr import decode_joint_state
    return [decode_joint_state(data).stamp_ns for data in rows]


def test_a_sigkilled_run_leaves_a_bag_that_reindex_makes_whole(ros_procs, tmp_path):
    from backhoe_dob.analysis import load_run
    from backhoe_dob.bag.reindex import reindex

    bag = tmp_path / 'killed_run'
    run = ros_procs.start_module('backhoe_dob.cli', 'run', '--duration', '60', '--bag',
                                 str(bag), name='run')
    # bounds a hang only (run itself gives up after 60 s without a new state)
    deadline = time.monotonic() + 240
    # 2000 states on disk (not messages: under load the plant re-sends many a state while
    # it waits, and 2000 messages were once 1897 states, less than the 1900 asserted below)
    while recorded_states(bag) < 2000:
        assert run.returncode is None, run.output()
        assert time.monotonic() < deadline, run.output()
        time.sleep(0.2)
    nodes = children(run.pid)
    assert len(nodes) == 4, nodes  # plant, trajectory, controller, observer
    run.send_signal(signal.SIGKILL)
    run.wait(10)
    for pid in nodes:  # run could not end them: they are ours to end
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert not (bag / 'metadata.yaml').exists()
    recovered = ours(bag)
    result = reindex(bag)
    assert result.files[0].action == 'repaired'
    check_whole(bag, recovered)
    series = load_run(bag)  # the analysis reads the repaired run
    assert len(series.t) >= 1900 and not series.meta['truncated']


def test_sigkilled_recorder_keeps_all_but_the_last_quarter_second(ros_procs, ros_client,
                                                                  tmp_path):
    from backhoe_dob.bag.reindex import reindex

    # at SCHED_FIFO priority where permitted: the bound is the recorder's flush period plus
    # its scheduling delay, which other work on a shared machine must not stretch
    args = ('--ros-args', '-p', 'mode:=realtime', '-p', 'duration:=60.0', '-p',
            'realtime_priority:=10')
    for node in GRAPH:
        ros_procs.start_module(f'backhoe_dob.nodes.{node}', *args, name=node)
    bag = tmp_path / 'killed'
    # split every 0.5 s of log time, as ros2 bag record --max-bag-duration: the kill leaves
    # closed files and a cut last one
    rec = ros_procs.start_module('backhoe_dob.nodes.recorder_node', *args[:1], '-p',
                                 f'bag_path:={bag}', '-p', 'record_topics:=["joint_states"]',
                                 '-p', 'max_bag_duration:=0.5', *args[-2:], name='recorder')
    from sensor_msgs.msg import JointState
    last = []
    sent = {}  # header stamp -> the source timestamps the middleware gave this reader

    def on_state(msg, info):
        last.append(time.time_ns())
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        sent.setdefault(stamp, set()).add(info['source_timestamp'])  # (a held state repeats)
    ros_client.node.create_subscription(JointState, 'joint_states', on_state, 100)
    assert ros_client.spin_until(lambda: len(last) > 2000, 60)
    rec.send_signal(signal.SIGKILL)
    kill_ns = time.time_ns()
    rec.wait(10)
    recovered = ours(bag)
    times = [log for _t, log, _d in recovered]
    assert len(times) > 1000
    assert (kill_ns - max(times)) * 1e-9 <= 0.25, (kill_ns - max(times)) * 1e-9
    result = reindex(bag)
    assert len(result.files) >= 3 and result.files[-1].action == 'repaired'
    assert {f.action for f in result.files[:-1]} == {'intact'}
    check_whole(bag, recovered)
    # both times come from the message info, as rosbag2 records them: the publish time is
    # the source timestamp the writer put on the sample (what our own reader was given for
    # the same stamp), the log time the receive timestamp, never earlier
    rows = with_mcap(sorted(bag.glob('*.mcap')))
    stamps = decode_stamps([d for _t, _l, _p, _s, d in rows])
    # a held state repeats its stamp, and either reader may miss a repeat: compare the
    # stamps both readers got exactly once
    seen = Counter(stamps)
    common = [(s, p) for s, (_t, _l, p, _s, _d) in zip(stamps, rows, strict=True)
              if seen[s] == 1 and len(sent.get(s, ())) == 1]
    assert len(common) > 1000
    assert all(sent[s] == {p} for s, p in common)
    assert all(log >= publish for _t, log, publish, _s, _d in rows)


def test_recorder_takes_both_times_from_the_message_info_and_qos_from_the_publishers(
        tmp_path):
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from backhoe_dob.bag.cdr import encode_joint_state
    from backhoe_dob.bag.reader import open_bag
    from backhoe_dob.nodes.recorder_node import Recorder

    context = Context()
    rclpy.init(context=context, domain_id=allocate_domain_id())
    try:
        node = rclpy.create_node('recorder_unit', context=context)
        offered = QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
        node.create_publisher(JointState, 'joint_states', offered)
        recorder = Recorder(node, tmp_path / 'unit', ['joint_states', 'effort_command'])
        on_state = recorder._subs[0].callback
        data = encode_joint_state(0, ['boom'])
        on_state(data, {'received_timestamp': 2_000, 'source_timestamp': 1_500})
        before = time.time_ns()
        on_state(data, {'received_timestamp': 0, 'source_timestamp': 0})  # rmw gave none
        recorder.close()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    from mcap.reader import make_reader
    with open(tmp_path / 'unit' / 'unit_0.mcap', 'rb') as f:
        msgs = [m for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert (msgs[0].log_time, msgs[0].publish_time) == (2_000, 1_500)
    assert msgs[1].log_time >= before and msgs[1].publish_time == msgs[1].log_time
    with open_bag(tmp_path / 'unit') as bag:
        topics = bag.topics()
    (profile,) = topics['/joint_states'].offered_qos_profiles  # the one publisher's offer
    assert profile['reliability'] == 'best_effort' and profile['durability'] == 'volatile'
    # never received: declared at close with the publishers known then (none)
    assert topics['/effort_command'].offered_qos_profiles == []
    assert topics['/effort_command'].message_count == 0


def test_with_use_sim_time_the_recorder_logs_each_message_at_the_clock_topics_time(
        ros_procs, ros_client, tmp_path):
    """As ``ros2 bag record --use-sim-time``: the log time is the node's ROS time when a
    message is taken (the latest ``/clock``), so a simulation's bag plays back on its own
    time line.  A lockstep graph's sim time starts at 0: the log times follow its stamps,
    never go back, and are nowhere near the wall clock's epoch."""
    from faults import start_graph
    from mcap.reader import make_reader
    from sensor_msgs.msg import JointState

    from backhoe_dob.bag.cdr import decode_joint_state
    from backhoe_dob.nodes.ros_util import STATE_QOS

    bag = tmp_path / 'simbag'
    rec = ros_procs.start_module('backhoe_dob.nodes.recorder_node', '--ros-args', '-p',
                                 'use_sim_time:=true', '-p', f'bag_path:={bag}', '-p',
                                 'record_topics:=["joint_states", "clock"]', name='recorder')
    rec.wait_for_line(r'log times: /clock, use_sim_time', stream='any', timeout=60)
    last = [0]
    ros_client.node.create_subscription(
        JointState, 'joint_states',
        lambda m: last.__setitem__(0, m.header.stamp.sec * 10**9 + m.header.stamp.nanosec),
        STATE_QOS)
    # the plant starts once the controller, the observer and the recorder read its states
    start_graph(ros_procs, '-p', 'duration:=1.5', '-p', 'wait_for_subscribers:=3')
    assert ros_client.spin_until(lambda: last[0] >= 1_499_000_000, 120), ros_procs.output()
    ros_client.spin_for(0.5)  # the last states reach the recorder too
    rec.send_signal(signal.SIGINT)
    assert rec.wait(60) == 0, rec.output()
    logs, stamps = [], []
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            assert message.publish_time == message.log_time
            if channel.topic == '/joint_states':
                logs.append(message.log_time)
                stamps.append(decode_joint_state(message.data).stamp_ns)
    logs, stamps = np.array(logs), np.array(stamps)
    assert len(logs) >= 1000
    order = np.argsort(logs, kind='stable')  # the file's order is by chunk, then log time
    assert np.all(np.diff(logs[order]) >= 0)
    assert 0 <= logs.min() and logs.max() < stamps.max() + 500_000_000  # sim time, not 1.7e18
    lag = np.abs(logs - stamps) * 1e-9
    print(f'|log time - stamp| median {np.median(lag) * 1e3:.2f} ms, max {lag.max() * 1e3:.1f} '
          f'ms over {len(lag)} states')
    assert np.median(lag) < 0.05
