"""SIGINT and SIGTERM end a node cleanly, however many arrive and whenever they arrive.

Under ``ros2 launch`` a terminal's Ctrl-C reaches every node twice (the terminal signals
the whole group, launch forwards it); before, the second one raised KeyboardInterrupt in
``destroy_node`` or in the recorder's summary: tracebacks, exit -2, a bag without index.
Here every node of a running graph gets a burst of SIGINTs; ``test_ros2_cli.py`` does the
same through the real ``ros2 launch``.
"""
from __future__ import annotations

import signal
import textwrap
import time
import sys

import pytest

pytestmark = pytest.mark.ros

GRAPH = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')
BAD = ('Traceback', 'KeyboardInterrupt', 'Failed to publish log message', 'RuntimeError')


def _burst(procs, count: int = 5, gap: float = 0.03) -> None:
    for _ in range(count):
        for p in procs:
            p.send_signal(signal.SIGINT)
        time.sleep(gap)


def test_a_burst_of_sigints_ends_every_node_cleanly_and_keeps_the_bag(ros_procs, ros_client,
                                                                       tmp_path):
    from sensor_msgs.msg import JointState

    bag = tmp_path / 'bag'
    # as the executables start (backhoe_dob.nodes.entry, setup.py)
    nodes = {n: ros_procs.start_module('backhoe_dob.nodes.entry', n, name=n) for n in GRAPH}
    nodes['recorder_node'] = ros_procs.start_module(
        'backhoe_dob.nodes.entry', 'recorder_node', '--ros-args', '-p', f'bag_path:={bag}',
        name='recorder_node')
    nodes['recorder_node'].wait_for_line('recording', timeout=90, stream='any')
    # the lockstep loop has run half a second of sim time, and is being recorded
    sim = {'t': 0}
    ros_client.node.create_subscription(
        JointState, 'joint_states',
        lambda m: sim.update(t=max(sim['t'], m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)),
        10)
    assert ros_client.spin_until(lambda: sim['t'] > 500_000_000, 90), ros_procs.output()
    _burst(nodes.values())
    for name, p in nodes.items():
        assert p.wait(30) == 0, p.output()
        text = p.stdout() + p.stderr()
        assert not [b for b in BAD if b in text], p.output()
    assert 'bag closed' in nodes['recorder_node'].stderr()

    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        counted = {c.topic: c.msgcount for c in reader.connections}  # from the summary
        assert counted['/joint_states'] > 100
        assert sum(1 for _ in reader.messages()) == sum(counted.values())


_SLOW_STOP = textwrap.dedent('''
    import time
    from rclpy.node import Node
    from backhoe_dob.nodes.ros_util import run_node

    class SlowStop(Node):
        def __init__(self):
            super().__init__('slow_stop')
            print('up', flush=True)

        def destroy_node(self):
            print('stopping', flush=True)
            time.sleep(60.0)

    run_node(SlowStop, shutdown_timeout=1.0)
''')


def test_a_shutdown_that_hangs_ends_after_the_hard_limit_with_one_line(ros_procs):
    p = ros_procs.start([sys.executable, '-c', _SLOW_STOP], name='slow_stop')
    p.wait_for_line('^up$', timeout=30)
    p.send_signal(signal.SIGINT)
    p.wait_for_line('^stopping$', timeout=10)
    p.send_signal(signal.SIGINT)  # ignored: the first one's shutdown is under way
    assert p.wait(30) == 1, p.output()
    assert p.stderr().strip().splitlines() == [
        'SlowStop: clean shutdown took longer than 1 s; exiting'], p.output()


_SLOW_START = textwrap.dedent('''
    import time
    from rclpy.node import Node
    from backhoe_dob.nodes.ros_util import run_node

    class SlowStart(Node):
        def __init__(self):
            super().__init__('slow_start')
            print('starting', flush=True)
            time.sleep(3.0)
            self.create_publisher(type(self).msg_type(), 'x', 1)

        @staticmethod
        def msg_type():
            from std_msgs.msg import Empty
            return Empty

    run_node(SlowStart)
''')


def test_a_signal_while_the_node_starts_ends_it_quietly(ros_procs):
    p = ros_procs.start([sys.executable, '-c', _SLOW_START], name='slow_start')
    p.wait_for_line('^starting$', timeout=30)
    p.send_signal(signal.SIGINT)
    assert p.wait(30) == 0, p.output()
    assert not [b for b in BAD if b in p.stderr()], p.output()


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_the_executable_imports_ends_it_quietly(ros_procs, sig):
    # the executables start in backhoe_dob.nodes.entry (setup.py), which takes the signals
    # before the node's module imports rclpy, numpy and Pinocchio (seconds on a busy machine)
    p = ros_procs.start([sys.executable, '-X', 'importtime', '-m', 'backhoe_dob.nodes.entry',
                         'controller_node'], name='importing')
    end = time.monotonic() + 60
    while 'numpy' not in p.stderr():  # -X importtime: one line per module imported
        assert time.monotonic() < end and p.returncode is None, p.output()
        time.sleep(0.005)
    p.send_signal(sig)
    assert p.wait(60) == 0, p.output()
    tail = [ln for ln in p.stderr().splitlines() if not ln.startswith('import time:')]
    assert not [b for b in BAD if b in '\n'.join(tail)], p.output()
    assert 'controller ready' not in p.stderr()  # it ended instead of starting
