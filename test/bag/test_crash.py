"""A writer killed with SIGKILL loses at most the last 0.25 s of messages."""
from __future__ import annotations

import mmap
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from backhoe_dob.bag.reader import open_bag

PERIOD_NS = 1_000_000  # 1 kHz
T0 = 1_700_000_000_000_000_000
MAX_LOSS_S = 0.25

# The child writes message i with log time T0 + i ms and, once write() has returned, stores i
# in a shared page: after the kill that page holds the last message the writer accepted.
CHILD = r"""
import mmap, struct, sys, time
import numpy as np
from backhoe_dob.bag import BagWriter, encode_joint_state
bag_path, counter_path, paced = sys.argv[1], sys.argv[2], sys.argv[3] == 'paced'
with open(counter_path, 'r+b') as f:
    shared = mmap.mmap(f.fileno(), 8)
names = ['swing', 'boom', 'arm', 'bucket']
bag = BagWriter(bag_path)
bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
bag.add_topic('/chatter', 'std_msgs/msg/String')
start = time.monotonic()
i = 0
while True:
    t = T0 + i * PERIOD_NS
    bag.write('/joint_states', encode_joint_state(t, names, np.full(4, float(i))), t)
    if i % 100 == 0:
        bag.write_message('/chatter', {'data': str(i)}, t)
    shared[:8] = struct.pack('<q', i)
    i += 1
    if paced and i % 10 == 0:  # about real time: 10 messages per 10 ms
        time.sleep(max(0.0, start + i * 1e-3 - time.monotonic()))
""".replace('T0', str(T0)).replace('PERIOD_NS', str(PERIOD_NS))


def run_and_kill(tmp_path: Path, paced: bool, at_least: int) -> tuple[Path, int]:
    """Start the writer, SIGKILL it once it has written ``at_least`` messages."""
    bag = tmp_path / 'killed'
    counter = tmp_path / 'counter'
    counter.write_bytes(struct.pack('<q', -1))
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, 'PYTHONPATH': str(root)}
    child = subprocess.Popen([sys.executable, '-c', CHILD, str(bag), str(counter),
                              'paced' if paced else 'free'], env=env,
                             stderr=subprocess.PIPE)
    try:
        with open(counter, 'rb') as f:
            shared = mmap.mmap(f.fileno(), 8, access=mmap.ACCESS_READ)
            deadline = time.monotonic() + 120  # a guard against a stuck child, not a check
            while struct.unpack('<q', shared[:8])[0] < at_least:
                assert child.poll() is None, child.stderr.read().decode()
                assert time.monotonic() < deadline, 'the writer made no progress'
                time.sleep(0.01)
            child.send_signal(signal.SIGKILL)
            child.wait(30)
            last = struct.unpack('<q', shared[:8])[0]
            shared.close()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(30)
        child.stderr.close()
    assert child.returncode == -signal.SIGKILL
    return bag, last


@pytest.mark.parametrize('paced', [True, False], ids=['real-time', 'free-running'])
def test_sigkilled_writer_loses_at_most_a_quarter_second_of_messages(tmp_path, paced):
    bag_path, last = run_and_kill(tmp_path, paced, at_least=1500 if paced else 20000)
    # as with rosbag2, metadata.yaml is written at close: none that would contradict the file
    assert not (bag_path / 'metadata.yaml').exists()
    with open_bag(bag_path) as bag:
        report = bag.report
        arrays = bag.joint_states('joint_states')
        chatter = [bag.decode(ty, d).data for _, ty, _, d in bag.messages('/chatter')]
    assert report.truncated and 'truncated' in report.message
    n = len(arrays)
    # what was recovered is exactly the first n messages, intact
    np.testing.assert_array_equal(arrays.log_time_ns, T0 + np.arange(n) * PERIOD_NS)
    np.testing.assert_array_equal(arrays.position[:, 0], np.arange(n, dtype=float))
    assert chatter == [str(i) for i in range(0, 100 * len(chatter), 100)]
    # and it ends at most 0.25 s (of log time) before the last message the writer accepted
    lost_s = (last - (n - 1)) * PERIOD_NS * 1e-9
    assert n - 1 <= last + 1
    assert lost_s <= MAX_LOSS_S, f'lost {lost_s:.3f} s of messages'
