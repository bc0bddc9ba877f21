"""Realtime against lockstep through ``backhoe-dob run`` (issue 11): does the estimate stay
true when cycles are late, held or lost?

Rows, each one ``backhoe-dob run --preset tuned --json --bag`` of the whole dig cycle:

- ``lockstep``: the reference (equal to the offline simulation);
- ``realtime``: four processes at 1 kHz (``--set realtime_priority=P`` with ``--priority``;
  ``--dt 0.002``: every row at 500 Hz);
- ``realtime+stall``: the same with the controller stopped for 0.3 s (SIGSTOP/SIGCONT) at
  3 s of sim time, in the soil: the plant holds;
- ``realtime+kill``: the observer SIGKILLed at 3 s of sim time; ``run`` starts it again;
- ``--composed`` adds the same realtime rows with the four nodes in one process.

Reported per row: disturbance RMS per joint and its ratio to lockstep's (goal <= 2 on
every joint), sim time over the recorder's receive times of the first and last moving
state (the recorder's own lag on a loaded machine shows in it: the plant's steps follow its
clock, every stamp is on the dt grid), the longest stretch of sim time
without an ``effort_command`` (from the bag's stamps; goal: no more than 2 periods beyond
the fault itself), where it began, and in a fault row the longest outside the fault's
window (``FAULT_AT`` - 0.1 s to ``FAULT_AT`` + ``FAULT_WINDOW``: the run's ordinary
lateness, against which the fault's share shows), what ``run`` reported as degraded, and the load average at the start.

Usage (from the repository root)::

    PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \\
        .venv/bin/python bench/bench_run.py --priority 50 --composed --domain 117
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import threading
import time

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))
sys.path.insert(0, str(REPO_ROOT / 'test'))

import numpy as np  # noqa: E402

from rosproc import node_pids  # noqa: E402

FAULT_AT = 3.0  # s of sim time: the bucket is in the soil
#: Sim time after FAULT_AT [s] counted as the fault's (a killed observer's restart takes
#: about 2 s; the injector's clock reader may lag by a few tenths)
FAULT_WINDOW = 3.0


def sim_now(domain: int, stop: threading.Event, seen: dict) -> None:
    """Follow the sim time on ``clock`` (in a thread, own context)."""
    import rclpy
    from rclpy.context import Context
    from rosgraph_msgs.msg import Clock

    from backhoe_dob.nodes.ros_util import CLOCK_QOS
    from backhoe_dob.nodes.lean_executor import LeanExecutor

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('bench_run_clock', context=ctx, start_parameter_services=False)
    node.create_subscription(Clock, 'clock', lambda m: seen.__setitem__(
        't', m.clock.sec + m.clock.nanosec * 1e-9), CLOCK_QOS)
    exe = LeanExecutor(node)
    try:
        while not stop.is_set():
            exe.spin_once(0.05)
    finally:
        exe.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def inject(fault: str, domain: int, composed: bool, seen: dict, done: threading.Event,
           log: list) -> None:
    while not done.is_set() and seen.get('t', 0.0) < FAULT_AT:
        time.sleep(0.01)
    if done.is_set():
        return
    if fault == 'stall':
        pids = node_pids('composed' if composed else 'controller_node', domain)
        for p in pids:
            os.kill(p, signal.SIGSTOP)
        time.sleep(0.3)
        for p in pids:
            os.kill(p, signal.SIGCONT)
        log.append(f'stopped {pids} for 0.3 s at sim {seen["t"]:.3f} s')
    elif fault == 'kill':
        pids = node_pids('observer_node', domain)
        for p in pids:
            os.kill(p, signal.SIGKILL)
        log.append(f'killed {pids} at sim {seen["t"]:.3f} s')


def bag_figures(bag: Path, dt: float) -> dict:
    from backhoe_dob.bag.reader import open_bag

    b = open_bag(bag)
    try:
        states, cmds = b.joint_states('joint_states'), b.joint_states('effort_command')
    finally:
        b.close()
    s_stamp = np.unique(states.stamp_ns)
    c_stamp = np.unique(cmds.stamp_ns[cmds.stamp_ns > 0])
    moving = states.stamp_ns > 0
    wall = (states.log_time_ns[moving].max() - states.log_time_ns[moving].min()) * 1e-9
    sim = (states.stamp_ns.max() - states.stamp_ns[moving].min()) * 1e-9
    gaps = np.diff(c_stamp) * 1e-9
    out = {'states': int(len(s_stamp)), 'sim_over_wall': sim / wall if wall > 0 else None,
           'longest_without_command_s': float(gaps.max()) if len(gaps) else None,
           'periods_without_command': int(round(gaps.max() / dt)) if len(gaps) else None}
    if len(gaps):
        # where the longest stretch began (sim time from the first moving state), and the
        # longest one away from FAULT_WINDOW around the fault: the fault's own share
        # against the run's ordinary lateness
        t0 = states.stamp_ns[moving].min()
        at = (c_stamp[:-1] - t0) * 1e-9
        away = (at < FAULT_AT - 0.1) | (at > FAULT_AT + FAULT_WINDOW)
        out['longest_without_command_at_s'] = round(float(at[np.argmax(gaps)]), 3)
        out['periods_without_command_away'] = (int(round(gaps[away].max() / dt))
                                               if away.any() else None)
    return out


def one_run(label: str, args: list[str], domain: int, fault: str | None, composed: bool,
            dt: float) -> dict:
    bag = Path(tempfile.mkdtemp(prefix='bench_run_')) / 'bag'
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get('PYTHONPATH', '')]))
    load = os.getloadavg()[0]
    seen: dict = {}
    stop, done = threading.Event(), threading.Event()
    log: list = []
    threads = []
    if fault:
        threads = [threading.Thread(target=sim_now, args=(domain, stop, seen), daemon=True),
                   threading.Thread(target=inject, args=(fault, domain, composed, seen, done,
                                                         log), daemon=True)]
        for t in threads:
            t.start()
    print(f'{label} ...', file=sys.stderr, flush=True)
    r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'run', '--preset', 'tuned',
                        *args, '--json', '--bag', str(bag)], env=env, cwd=REPO_ROOT,
                       capture_output=True, text=True, timeout=900)
    done.set()
    stop.set()
    for t in threads:
        t.join(5)
    if r.returncode != 0:
        return {'label': label, 'error': r.stderr.strip().splitlines()[-1:], 'load': load}
    out = json.loads(r.stdout)
    out.update(bag_figures(bag, dt))
    out.update(label=label, load=round(load, 2), fault=log)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--priority', type=int, default=0, help='realtime_priority of the nodes')
    p.add_argument('--composed', action='store_true', help='also the composed realtime rows')
    p.add_argument('--rows', nargs='+', default=['realtime', 'stall', 'kill'],
                   choices=['realtime', 'stall', 'kill'])
    p.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID') or 117))
    p.add_argument('--dt', type=float, default=0.001,
                   help='step of every row [s] (0.002: 500 Hz, where a machine does not '
                        'hold 1 kHz)')
    p.add_argument('--json', metavar='FILE')
    args = p.parse_args(argv)
    dt = args.dt
    step = [] if dt == 0.001 else ['--set', f'dt={dt}']
    rt = step + ['--mode', 'realtime'] + (['--set', f'realtime_priority={args.priority}']
                                          if args.priority else [])
    rows = [one_run('lockstep', step, args.domain, None, False, dt)]
    for composed in ([False, True] if args.composed else [False]):
        extra = rt + (['--composed'] if composed else [])
        name = 'composed' if composed else 'realtime'
        for row in args.rows:
            fault = None if row == 'realtime' else row
            rows.append(one_run(name + ('' if fault is None else f'+{fault}'), extra,
                                args.domain, fault, composed, dt))
    base = np.array(rows[0].get('disturbance_rms_nm', [np.nan] * 3))
    print(f'\n{"run":18} {"disturbance RMS [N m]":>26} {"x lockstep":>18} {"rec s/w":>9} '
          f'{"states":>6} {"no cmd":>20} {"load":>5}  degraded')
    for r in rows:
        if 'error' in r:
            print(f'{r["label"]:18} error: {r["error"]}')
            continue
        rms = np.array(r['disturbance_rms_nm'])
        gap = r.get('periods_without_command')
        if gap is not None:
            gap = f'{gap}@{r["longest_without_command_at_s"]:.2f}'
            if r.get('fault'):
                gap += f' ({r["periods_without_command_away"]} away)'
        print(f'{r["label"]:18} {np.array2string(rms, precision=3):>26} '
              f'{np.array2string(rms / base, precision=2):>18} '
              f'{(r["sim_over_wall"] or float("nan")):>9.4f} {r["states"]:>6} '
              f'{gap if gap is not None else "-":>20} {r["load"]:>5.2f}  '
              f'{"; ".join(e["what"] + " @" + str(e["sim_time"]) for e in r["degraded"])}'
              f'{"  [" + "; ".join(r["fault"]) + "]" if r.get("fault") else ""}')
    print('\n(rec s/w: the plant\'s stamps over the recorder\'s receive times; "no cmd": the '
          'longest stretch of sim time without an effort_command, in periods, @ where it began '
          '[sim s], and the longest away from the fault\'s window)')
    print('rerun: PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv ROS_AUTOMATIC_DISCOVERY_RANGE='
          'LOCALHOST .venv/bin/python bench/bench_run.py ' + ' '.join(
              sys.argv[1:] if argv is None else argv))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == '__main__':
    sys.exit(main())
