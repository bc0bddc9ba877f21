"""Recorder throughput over real DDS, and its CPU share at the suite's load.

A publisher process sends JointState messages (3 joints, as the suite's) at a set rate on
N topics; raw subscriptions feed a BagWriter in this process, with the timestamps of the
message info as ``recorder_node``'s ``Recorder`` takes them.  For each rate: messages
sent, recorded, dropped, the recorder's CPU share, and how far the Python callback runs
behind the receive stamp (what log time was off by when it was the callback's clock).
The sustained rate is the highest one with no drop.

    PYTHONPATH=. AMENT_PREFIX_PATH=.venv .venv/bin/python bench/bench_recorder.py \
        [--rates 8000 20000 50000] [--seconds 5]
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import textwrap
import time
from array import array
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

PUBLISHER = textwrap.dedent('''
    import sys, time
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from backhoe_dob.nodes.ros_util import STATE_QOS
    rate, seconds, topics = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
    rclpy.init()
    node = Node('bench_publisher')
    pubs = [node.create_publisher(JointState, f'joint_states_{i}', STATE_QOS)
            for i in range(topics)]
    end = time.monotonic() + 20
    while any(p.get_subscription_count() == 0 for p in pubs) and time.monotonic() < end:
        time.sleep(0.01)
    time.sleep(0.5)
    msg = JointState(name=['boom', 'stick', 'bucket'])
    msg.position = [0.1, 0.2, 0.3]; msg.velocity = [0.0] * 3; msg.effort = [1.0] * 3
    period = topics / rate
    sent = 0
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        k += 1
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k, 1000)
        for p in pubs:
            p.publish(msg)
            sent += 1
        delay = t0 + k * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    print(sent, time.monotonic() - t0, flush=True)
    time.sleep(1.0)
''')


def run_rate(rate: float, seconds: float, topics: int, domain: int) -> dict:
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from backhoe_dob.bag.writer import BagWriter
    from backhoe_dob.nodes.lean_executor import LeanExecutor

    os.environ['ROS_DOMAIN_ID'] = str(domain)
    rclpy.init()
    node = Node('bench_recorder')
    work = Path(tempfile.mkdtemp(prefix='bench_rec_'))
    bag = BagWriter(work / 'bag')
    counts = [0] * topics
    lag, transit = array('q'), array('q')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    for i in range(topics):
        name = f'/joint_states_{i}'
        bag.add_topic(name, 'sensor_msgs/msg/JointState')

        def cb(data, info, name=name, i=i):
            # as recorder_node: log time = the middleware's receive stamp, publish time =
            # the source stamp; ``lag`` is how far behind the callback runs (what the old
            # log time, time.time_ns() here, was off by), ``transit`` source -> receive
            now = time.time_ns()
            log = info['received_timestamp'] or now
            bag.write(name, data, log, info['source_timestamp'] or log)
            counts[i] += 1
            lag.append(now - log)
            transit.append(log - (info['source_timestamp'] or log))
        node.create_subscription(JointState, name, cb, qos, raw=True)
    node.create_timer(0.1, bag.flush)
    env = dict(os.environ, PYTHONPATH=str(REPO), ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    pub = subprocess.Popen([sys.executable, '-c', PUBLISHER, str(rate), str(seconds),
                            str(topics)], env=env, stdout=subprocess.PIPE, text=True)
    exe = LeanExecutor(node)
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    wall0 = time.monotonic()
    started = None
    try:
        while pub.poll() is None:
            exe.spin_once(0.05)
            if started is None and sum(counts):
                started = (time.monotonic(), resource.getrusage(resource.RUSAGE_SELF))
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            exe.spin_once(0.02)
        wall1 = time.monotonic()
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    finally:
        pub.wait(10)
        bag.close()
        exe.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    sent = int(pub.stdout.read().split()[0])
    got = sum(counts)
    t_s, c_s = started if started else (wall0, cpu0)
    cpu = (cpu1.ru_utime + cpu1.ru_stime) - (c_s.ru_utime + c_s.ru_stime)
    pct = {}
    for key, values in (('lag', lag), ('transit', transit)):
        v = np.frombuffer(values, np.int64) * 1e-6 if len(values) else np.zeros(1)
        pct[key] = [float(np.percentile(v, 50)), float(np.percentile(v, 99)), float(v.max())]
    return {'rate': rate, 'sent': sent, 'recorded': got, 'dropped': sent - got,
            'cpu_share': cpu / max(1e-9, wall1 - t_s), 'cpu_us_per_msg': 1e6 * cpu / max(1, got),
            **pct}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rates', type=float, nargs='+', default=[8000, 20000, 50000])
    ap.add_argument('--seconds', type=float, default=5.0)
    ap.add_argument('--topics', type=int, default=8)
    ap.add_argument('--domain', type=int,
                    default=int(os.environ.get('ROS_DOMAIN_ID', '57')))
    args = ap.parse_args()
    rows = []
    for rate in args.rates:
        r = subprocess.run([sys.executable, __file__, '--one', str(rate), str(args.seconds),
                            str(args.topics), str(args.domain)], capture_output=True,
                           text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
        if r.returncode != 0:
            print(r.stderr[-2000:])
            raise SystemExit(1)
        rows.append(eval(r.stdout.strip().splitlines()[-1]))  # noqa: S307 - our own output
    print(f'recorder over DDS, {args.topics} topics of JointState, {args.seconds:g} s each')
    print(f'{"offered msg/s":>14} {"sent":>9} {"recorded":>9} {"dropped":>8} {"CPU":>6} '
          f'{"CPU us/msg":>11}')
    for r in rows:
        print(f'{r["rate"]:>14.0f} {r["sent"]:>9d} {r["recorded"]:>9d} {r["dropped"]:>8d} '
              f'{100 * r["cpu_share"]:>5.0f}% {r["cpu_us_per_msg"]:>11.1f}')
    print('log time (receive stamp) vs the callback, and vs the source stamp, ms p50/p99/max:')
    for r in rows:
        lag, tr = r['lag'], r['transit']
        print(f'{r["rate"]:>14.0f}  callback - receive {lag[0]:.3g}/{lag[1]:.3g}/{lag[2]:.3g}  '
              f'receive - source {tr[0]:.3g}/{tr[1]:.3g}/{tr[2]:.3g}')
    print(f'load after: {open("/proc/loadavg").read().split()[:3]}')
    best = min(r['cpu_us_per_msg'] for r in rows)
    print(f'one core at that cost records at most ~{1e6 / best:,.0f} msg/s')
    ok = [r['rate'] for r in rows if r['dropped'] == 0]
    print(f'sustained without drops: {max(ok) if ok else 0:.0f} msg/s offered (the Python '
          'publisher, not the recorder, sets the highest rate reached)')
    print('rerun: PYTHONPATH=. AMENT_PREFIX_PATH=.venv .venv/bin/python bench/bench_recorder.py')


if __name__ == '__main__':
    if len(sys.argv) > 1 and sys.argv[1] == '--one':
        print(run_rate(float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]),
                       int(sys.argv[5])))
    else:
        main()
