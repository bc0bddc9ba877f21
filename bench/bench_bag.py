"""Benchmark of the bag layer: writer throughput, encode paths, bulk decode, kill loss.

Writes one bag of ``--hours`` of 1 kHz ``sensor_msgs/msg/JointState`` (``--joints`` joints)
through the raw-bytes path (:meth:`BagWriter.write`, as the recorder node uses it), times
the encode paths on a shorter run (:meth:`BagWriter.write_message` from dicts, which is
mcap_ros2's encoder, against the hand-written :func:`encode_joint_state` and
:func:`encode_wrench_stamped` + :meth:`BagWriter.write`), times :func:`open_bag` +
:meth:`Bag.joint_states` on the big bag and checks every value, then SIGKILLs a writer
``--kills`` times at about real time and reports how much log time each kill lost.

Run from the repository root::

    PYTHONPATH=. AMENT_PREFIX_PATH=.venv .venv/bin/python bench/bench_bag.py
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from backhoe_dob.bag import BagWriter, encode_joint_state, open_bag

COMMAND = 'PYTHONPATH=. AMENT_PREFIX_PATH=.venv .venv/bin/python bench/bench_bag.py'
RATE_HZ = 1000
TOPIC = '/joint_states'


def joint_rows(n: int, names: list[str], t0_ns: int) -> tuple[np.ndarray, np.ndarray,
                                                              np.ndarray]:
    """CDR bytes of ``n`` JointState messages as rows of one array, patched from one template
    (so building them does not dominate the write timing), with their stamps and positions.
    """
    joints = len(names)
    marker = np.full(joints, 1.2345e300)
    template = np.frombuffer(encode_joint_state(0, names, marker, np.zeros(joints),
                                                np.zeros(joints)), np.uint8)
    start = template.tobytes().index(marker.tobytes())  # where the position data sit
    rows = np.tile(template, (n, 1))
    stamps = t0_ns + np.arange(n, dtype=np.int64) * (1_000_000_000 // RATE_HZ)
    rows[:, 4:8] = (stamps // 1_000_000_000).astype('<i4').view(np.uint8).reshape(n, 4)
    rows[:, 8:12] = (stamps % 1_000_000_000).astype('<u4').view(np.uint8).reshape(n, 4)
    position = np.sin(np.arange(n)[:, None] * 1e-3 + np.arange(joints)[None, :])
    rows[:, start:start + 8 * joints] = position.astype('<f8').view(np.uint8).reshape(n, -1)
    return rows, stamps, position


def bench_raw(path: Path, hours: float, names: list[str]) -> dict[str, float]:
    n = int(hours * 3600 * RATE_HZ)
    t0 = 1_700_000_000_000_000_000
    rows, stamps, position = joint_rows(n, names, t0)
    payloads = [r.tobytes() for r in rows]  # the recorder receives bytes objects
    del rows
    times = stamps.tolist()
    start = time.perf_counter()
    with BagWriter(path) as bag:
        bag.add_topic(TOPIC, 'sensor_msgs/msg/JointState')
        write = bag.write
        for data, t in zip(payloads, times, strict=True):
            write(TOPIC, data, t)
    elapsed = time.perf_counter() - start
    del payloads
    size = sum(p.stat().st_size for p in path.iterdir())
    return {'n': n, 'write_s': elapsed, 'rate': n / elapsed, 'bytes': size,
            'stamps': stamps, 'position': position}


def bench_encode(root: Path, n: int, names: list[str]) -> dict[str, float]:
    from backhoe_dob.bag.cdr import encode_wrench_stamped

    joints = len(names)
    q = np.linspace(0.0, 1.0, joints)
    result = {}

    def timed(key: str, body) -> None:
        start = time.perf_counter()
        with BagWriter(root / key) as bag:
            body(bag)
        result[key] = n / (time.perf_counter() - start)

    def dict_js(bag: BagWriter) -> None:
        bag.add_topic(TOPIC, 'sensor_msgs/msg/JointState')
        for i in range(n):
            t = i * 1_000_000
            bag.write_message(TOPIC, {'header': {'stamp': {'sec': t // 10**9,
                                                           'nanosec': t % 10**9}},
                                      'name': names, 'position': q, 'velocity': q,
                                      'effort': q}, t)

    def fast_js(bag: BagWriter) -> None:
        bag.add_topic(TOPIC, 'sensor_msgs/msg/JointState')
        for i in range(n):
            t = i * 1_000_000
            bag.write(TOPIC, encode_joint_state(t, names, q, q, q), t)

    def dict_wrench(bag: BagWriter) -> None:
        bag.add_topic('/wrench', 'geometry_msgs/msg/WrenchStamped')
        for i in range(n):
            bag.write_message('/wrench', {'header': {'stamp': {'sec': 0, 'nanosec': i}},
                                          'wrench': {'force': {'x': 1.0, 'y': 2.0, 'z': 3.0},
                                                     'torque': {'x': 0.0, 'y': 0.0,
                                                                'z': 0.5}}}, i * 1_000_000)

    def fast_wrench(bag: BagWriter) -> None:
        bag.add_topic('/wrench', 'geometry_msgs/msg/WrenchStamped')
        for i in range(n):
            bag.write('/wrench', encode_wrench_stamped(i, (1.0, 2.0, 3.0), (0.0, 0.0, 0.5)),
                      i * 1_000_000)

    for key, body in (('dict_js', dict_js), ('fast_js', fast_js),
                      ('dict_wrench', dict_wrench), ('fast_wrench', fast_wrench)):
        timed(key, body)
    return result


KILL_CHILD = r"""
import mmap, struct, sys, time
import numpy as np
from backhoe_dob.bag import BagWriter, encode_joint_state
bag_path, counter_path = sys.argv[1], sys.argv[2]
with open(counter_path, 'r+b') as f:
    shared = mmap.mmap(f.fileno(), 8)
bag = BagWriter(bag_path)
bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
start = time.monotonic()
i = 0
while True:
    t = i * 1_000_000
    bag.write('/joint_states', encode_joint_state(t, ['a', 'b', 'c'], np.zeros(3)), t)
    shared[:8] = struct.pack('<q', i)
    i += 1
    if i % 10 == 0:
        time.sleep(max(0.0, start + i * 1e-3 - time.monotonic()))
"""


def bench_kills(root: Path, kills: int) -> list[float]:
    """Log time [s] between the last message a killed writer accepted and the last one its
    file holds, for ``kills`` SIGKILLs at random moments of about real-time writing."""
    import mmap
    import os
    import signal
    import struct
    import subprocess

    rng = np.random.default_rng(0)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    losses = []
    for k in range(kills):
        counter = root / f'counter{k}'
        counter.write_bytes(struct.pack('<q', -1))
        path = root / f'kill{k}'
        child = subprocess.Popen([sys.executable, '-c', KILL_CHILD, str(path), str(counter)],
                                 env=env)
        try:
            with open(counter, 'rb') as f:
                shared = mmap.mmap(f.fileno(), 8, access=mmap.ACCESS_READ)
                target = int(rng.integers(1000, 3000))
                while struct.unpack('<q', shared[:8])[0] < target:
                    if child.poll() is not None:
                        raise SystemExit('the writer died on its own')
                    time.sleep(0.005)
                child.send_signal(signal.SIGKILL)
                child.wait(30)
                last = struct.unpack('<q', shared[:8])[0]
                shared.close()
        finally:
            if child.poll() is None:
                child.kill()
                child.wait(30)
        with open_bag(path) as bag:
            n = len(bag.joint_states('/joint_states'))
        losses.append((last - (n - 1)) * 1e-3)
        shutil.rmtree(path)
    return losses


def bench_decode(path: Path, raw: dict[str, float], names: list[str]) -> dict[str, float]:
    start = time.perf_counter()
    with open_bag(path) as bag:
        opened = time.perf_counter() - start
        js = bag.joint_states(TOPIC)
    elapsed = time.perf_counter() - start
    ok = (js.names == tuple(names) and np.array_equal(js.stamp_ns, raw['stamps'])
          and np.array_equal(js.position, raw['position'])
          and np.array_equal(js.log_time_ns, raw['stamps']))
    return {'decode_s': elapsed, 'open_s': opened, 'ok': ok, 'n': len(js)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--hours', type=float, default=1.0, help='length of the big bag')
    parser.add_argument('--joints', type=int, default=6, help='joints per JointState')
    parser.add_argument('--encode-n', type=int, default=100_000,
                        help='messages per encode-path run')
    parser.add_argument('--kills', type=int, default=20, help='SIGKILLed writers')
    parser.add_argument('--dir', type=Path, default=None, help='scratch directory')
    args = parser.parse_args(argv)
    names = [f'joint_{i}' for i in range(args.joints)]
    root = Path(tempfile.mkdtemp(prefix='bench_bag_', dir=args.dir))
    try:
        raw = bench_raw(root / 'raw', args.hours, names)
        print(f'raw write   : {raw["n"]:,} JointState ({args.joints} joints) in '
              f'{raw["write_s"]:.1f} s = {raw["rate"]:,.0f} msg/s, '
              f'{raw["bytes"] / 1e6:,.0f} MB on disk')
        enc = bench_encode(root, args.encode_n, names)
        print(f'encode write: JointState: write_message(dict, mcap_ros2) '
              f'{enc["dict_js"]:,.0f} msg/s, encode_joint_state+write {enc["fast_js"]:,.0f} '
              f'msg/s; WrenchStamped: write_message(dict) {enc["dict_wrench"]:,.0f} msg/s, '
              f'encode_wrench_stamped+write {enc["fast_wrench"]:,.0f} msg/s')
        dec = bench_decode(root / 'raw', raw, names)
        per_hour = dec['decode_s'] / (raw['n'] / (3600 * RATE_HZ))
        print(f'bulk decode : open_bag + joint_states of {dec["n"]:,} messages in '
              f'{dec["decode_s"]:.1f} s (open {dec["open_s"]:.2f} s) = {per_hour:.1f} s per '
              f'hour of 1 kHz; values {"identical" if dec["ok"] else "WRONG"}')
        if args.kills:
            losses = bench_kills(root, args.kills)
            print(f'SIGKILL     : {len(losses)} kills of a writer at ~1 kHz: lost '
                  f'{np.median(losses):.3f} s median, {max(losses):.3f} s at most of log time '
                  '(flush period 0.1 s)')
        print(f'load        : {open("/proc/loadavg").read().split()[:3]}')
        print(f'rerun with  : {COMMAND}')
        return 0 if dec['ok'] else 1
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == '__main__':
    sys.exit(main())
