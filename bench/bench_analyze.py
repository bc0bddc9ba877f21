"""Seconds for ``backhoe-dob analyze`` on a long 1 kHz bag (the issue's aim: one hour <= 30 s).

Writes a synthetic bag with the analysis topics at 1 kHz (joint_states, disturbance_estimate,
disturbance_true; the reference_trajectory of the dig cycle, repeated by time), then times
``backhoe-dob analyze BAG --json`` end to end in a fresh process (file in the page cache).

    PYTHONPATH=. AMENT_PREFIX_PATH=.venv .venv/bin/python bench/bench_analyze.py [--minutes 60]
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def write_bag(path: Path, minutes: float) -> int:
    from backhoe_dob.bag.cdr import encode_joint_state
    from backhoe_dob.bag.sim_recorder import reference_message
    from backhoe_dob.bag.writer import BagWriter
    from backhoe_dob.core.config import load_config

    cfg = load_config()
    names = list(cfg.joint_names)
    n = int(minutes * 60_000)
    rng = np.random.default_rng(0)
    block = rng.normal(size=(1000, 3))
    with BagWriter(path) as bag:
        for t in ('joint_states', 'disturbance_estimate', 'disturbance_true'):
            bag.add_topic('/' + t, 'sensor_msgs/msg/JointState')
        bag.add_topic('/reference_trajectory', 'trajectory_msgs/msg/JointTrajectory')
        bag.write_message('/reference_trajectory', reference_message(cfg), 0)
        w = bag.write
        for k in range(n):
            t = k * 1_000_000
            row = block[k % 1000]
            w('/joint_states', encode_joint_state(t, names, row, row, row), t)
            w('/disturbance_estimate', encode_joint_state(t, names, effort=row), t)
            w('/disturbance_true', encode_joint_state(t, names, effort=row), t)
    return 3 * n + 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--minutes', type=float, default=60.0)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix='bench_analyze_'))
    try:
        t0 = time.perf_counter()
        count = write_bag(work / 'bag', args.minutes)
        t_write = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in (work / 'bag').iterdir())
        env = dict(os.environ, PYTHONPATH=str(REPO))
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'analyze',
                            str(work / 'bag'), '--json'], env=env, capture_output=True,
                           text=True)
        t_analyze = time.perf_counter() - t0
        if r.returncode != 0:
            print(r.stderr)
            raise SystemExit(1)
        print(f'bag: {args.minutes:g} min of 1 kHz, {count:,} messages, {size / 1e6:,.0f} MB '
              f'(written in {t_write:.0f} s)')
        print(f'backhoe-dob analyze --json: {t_analyze:.1f} s wall '
              f'({t_analyze * 60 / args.minutes:.1f} s per hour of bag)')
        print('rerun: PYTHONPATH=. AMENT_PREFIX_PATH=.venv .venv/bin/python '
              'bench/bench_analyze.py')
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == '__main__':
    main()
