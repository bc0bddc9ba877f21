"""``backhoe-dob analyze`` on a one-hour 1 kHz bag: seconds and memory (the aim: <= 30 s).

Writes a bag with the analysis topics at 1 kHz (joint_states, disturbance_estimate,
disturbance_true: 3.6 M messages each per hour) and the dig cycle's reference_trajectory, once
uncompressed and once with zstd chunks (as ``--compression zstd`` and the sample bag), then
runs ``backhoe-dob analyze BAG --json`` on each in a fresh process (file in the page cache)
and reports its wall time, CPU time, peak resident set and peak anonymous (private) memory,
sampled every 20 ms from /proc.  The file-backed part of the resident set is the page cache
of the mapped bag, which the reader releases chunk group by chunk group; the anonymous part
is what the analysis itself holds.  ``--plans-every S`` adds a plan every S seconds (a teleop
recording publishes one every 0.02 s at most; each is then a 16-knot segment).

    PYTHONPATH=. AMENT_PREFIX_PATH=.venv .venv/bin/python bench/bench_analyze.py \
        [--minutes 60] [--compression none zstd] [--plans-every 0]
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
COMMAND = ('PYTHONPATH=. AMENT_PREFIX_PATH=.venv .venv/bin/python bench/bench_analyze.py')


def template_rows(n: int, names: list[str], t0_ns: int, seed: int) -> list[bytes]:
    """CDR bytes of ``n`` JointStates (stamps t0 + k ms, random values), patched from one
    template so building them does not dominate the bench."""
    from backhoe_dob.bag.cdr import encode_joint_state

    joints = len(names)
    marker = np.full(joints, 1.2345e300)
    template = np.frombuffer(encode_joint_state(0, names, marker, marker, marker), np.uint8)
    raw, key = template.tobytes(), marker.tobytes()
    starts = [i for i in range(len(raw)) if raw[i:i + len(key)] == key]
    rows = np.tile(template, (n, 1))
    stamps = t0_ns + np.arange(n, dtype=np.int64) * 1_000_000
    rows[:, 4:8] = (stamps // 10**9).astype('<i4').view(np.uint8).reshape(n, 4)
    rows[:, 8:12] = (stamps % 10**9).astype('<u4').view(np.uint8).reshape(n, 4)
    values = np.random.default_rng(seed).normal(size=(n, joints))
    for s in starts:
        rows[:, s:s + 8 * joints] = values.astype('<f8').view(np.uint8).reshape(n, -1)
    return [r.tobytes() for r in rows]


def write_bag(path: Path, minutes: float, compression: str, plans_every: float) -> int:
    from backhoe_dob.sim_bag import reference_message
    from backhoe_dob.bag.writer import BagWriter
    from backhoe_dob.core.config import load_config

    cfg = load_config()
    names = list(cfg.joint_names)
    n = int(minutes * 60_000)
    plan = reference_message(cfg)
    segment = dict(plan, points=plan['points'][:16])  # a teleop segment: 16 knots, 0.15 s
    count = 0
    every = int(plans_every * 1000) if plans_every > 0 else 0
    with BagWriter(path, compression=compression) as bag:
        for topic in ('joint_states', 'disturbance_estimate', 'disturbance_true'):
            bag.add_topic('/' + topic, 'sensor_msgs/msg/JointState')
        bag.add_topic('/reference_trajectory', 'trajectory_msgs/msg/JointTrajectory')
        bag.write_message('/reference_trajectory', plan, 0)
        count += 1
        step = 600_000
        for lo in range(0, n, step):
            m = min(step, n - lo)
            data = [template_rows(m, names, lo * 1_000_000, seed) for seed in range(3)]
            write = bag.write
            for i in range(m):
                t = (lo + i) * 1_000_000
                if every and (lo + i) % every == 0 and lo + i:
                    segment['header'] = {'stamp': {'sec': t // 10**9, 'nanosec': t % 10**9}}
                    bag.write_message('/reference_trajectory', segment, t)
                    count += 1
                write('/joint_states', data[0][i], t)
                write('/disturbance_estimate', data[1][i], t)
                write('/disturbance_true', data[2][i], t)
            count += 3 * m
    return count


def _status(pid: int) -> dict[str, int]:
    out = {}
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                key, _, value = line.partition(':')
                if key in ('VmRSS', 'RssAnon', 'RssFile'):
                    out[key] = int(value.split()[0]) * 1024
    except OSError:
        pass
    return out


def run_analyze(bag: Path) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    before = os.times()
    start = time.perf_counter()
    proc = subprocess.Popen([sys.executable, '-m', 'backhoe_dob.cli', 'analyze', str(bag),
                             '--json'], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    peak = {'VmRSS': 0, 'RssAnon': 0, 'RssFile': 0}

    def sample() -> None:
        while proc.poll() is None:
            for key, value in _status(proc.pid).items():
                peak[key] = max(peak[key], value)
            time.sleep(0.02)
    watcher = threading.Thread(target=sample, daemon=True)
    watcher.start()
    out, err = proc.communicate()
    wall = time.perf_counter() - start
    watcher.join()
    after = os.times()
    if proc.returncode != 0:
        raise SystemExit(f'analyze failed: {err.strip()}')
    return {'wall': wall, 'cpu': (after.children_user - before.children_user)
            + (after.children_system - before.children_system), 'rss': peak['VmRSS'],
            'anon': peak['RssAnon'], 'file': peak['RssFile'], 'stdout': out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--minutes', type=float, default=60.0)
    ap.add_argument('--compression', nargs='+', default=['none', 'zstd'],
                    choices=('none', 'lz4', 'zstd'))
    ap.add_argument('--plans-every', type=float, default=0.0, metavar='S',
                    help='a reference_trajectory every S seconds (0: one)')
    ap.add_argument('--dir', type=Path, default=None, help='scratch directory')
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix='bench_analyze_', dir=args.dir))
    try:
        print(f'analyze of {args.minutes:g} min at 1 kHz; load before: '
              f'{open("/proc/loadavg").read().split()[:3]}')
        for compression in args.compression:
            bag = work / f'bag_{compression}'
            t0 = time.perf_counter()
            count = write_bag(bag, args.minutes, compression, args.plans_every)
            t_write = time.perf_counter() - t0
            size = sum(f.stat().st_size for f in bag.iterdir())
            r = run_analyze(bag)
            per_hour = 60.0 / args.minutes
            print(f'{compression:>5}: {count:,} messages, {size / 1e6:,.0f} MB (written in '
                  f'{t_write:.0f} s); analyze --json {r["wall"]:.1f} s wall, {r["cpu"]:.1f} s '
                  f'CPU ({r["wall"] * per_hour:.1f} s wall per hour); peak RSS '
                  f'{r["rss"] / 2**20:,.0f} MiB of which anonymous {r["anon"] / 2**20:,.0f} MiB'
                  f', mapped file {r["file"] / 2**20:,.0f} MiB; load '
                  f'{open("/proc/loadavg").read().split()[:3]}')
            shutil.rmtree(bag)
        print(f'rerun: {COMMAND}')
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == '__main__':
    main()
