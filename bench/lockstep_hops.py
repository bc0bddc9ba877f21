"""Where a lockstep step's wall time goes: per-hop timestamps of the four node processes.

Starts ``trajectory_node``, ``controller_node``, ``observer_node`` and ``plant_node`` in
``mode: lockstep`` (or ``composed_node`` with ``--composed``), each through this file as a
wrapper that records ``CLOCK_MONOTONIC`` (one clock for every process on the host) around the
loop's callbacks and publishes: the plant's ``effort_command`` callback and its ``joint_states``
publish, the observer's ``joint_states`` callback and its ``disturbance_estimate`` publish, the
controller's two callbacks and its ``effort_command`` publish.  After ``--seconds`` it stops
the graph (SIGINT, by pid) and prints, per step after the first 2 s of sim time, the median,
p10 and p90 of each hop (publish -> the reader's callback: DDS delivery and the reader's
wake-up) and of each node's work, and the step itself.  The wrapper costs ~2 us per event.

Usage (from the repository root)::

    PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \\
        .venv/bin/python bench/lockstep_hops.py --seconds 25 --domain 193
"""
from __future__ import annotations

import argparse
import atexit
import importlib
import os
from pathlib import Path
import signal
import struct
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
NODES = ('trajectory_node', 'controller_node', 'observer_node', 'plant_node')
# event codes: a publish (start, end) by topic, a callback (entry, exit) by node
PUBLISH = {'joint_states': 10, 'disturbance_estimate': 20, 'effort_command': 30}
CALLBACKS = (('plant_node', 'PlantNode', 'on_command', 100),
             ('observer_node', 'ObserverNode', 'on_state', 200),
             ('controller_node', 'ControllerNode', 'on_state', 300),
             ('controller_node', 'ControllerNode', 'on_estimate', 310))
_STAMP = struct.Struct('<iI')


def _stamp_of(data: bytes) -> int:
    sec, nanosec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def run_wrapped(module: str, out: str) -> None:
    """In a node process: record the events, run the node's main(), save them at exit."""
    rows = np.zeros((2_000_000, 3), dtype=np.int64)
    n = [0]
    now = time.monotonic_ns

    def rec(event: int, stamp: int) -> None:
        i = n[0]
        if i < len(rows):
            rows[i] = event, stamp, now()
            n[0] = i + 1
    atexit.register(lambda: np.save(out, rows[:n[0]]))
    import rclpy.publisher

    publish = rclpy.publisher.Publisher.publish

    def traced_publish(self, msg):
        event = PUBLISH.get(self.topic_name.rsplit('/', 1)[-1])
        if event is None or not isinstance(msg, bytes):
            return publish(self, msg)
        stamp = _stamp_of(msg)
        rec(event, stamp)
        publish(self, msg)
        rec(event + 1, stamp)
    rclpy.publisher.Publisher.publish = traced_publish
    for mod, cls, name, event in CALLBACKS:
        owner = getattr(importlib.import_module(f'backhoe_dob.nodes.{mod}'), cls)
        original = getattr(owner, name)

        def traced(self, data, _f=original, _e=event):
            stamp = _stamp_of(data)
            rec(_e, stamp)
            _f(self, data)
            rec(_e + 1, stamp)
        setattr(owner, name, traced)
    importlib.import_module(f'backhoe_dob.nodes.{module}').main()


def analyze(files: list[Path]) -> list[tuple[str, np.ndarray]]:
    """(what, microseconds per step) of every hop and every node's share."""
    first: dict[int, dict[int, int]] = {}
    for f in files:
        r = np.load(f)
        for code in np.unique(r[:, 0]):
            s = r[r[:, 0] == code]
            stamps, i = np.unique(s[:, 1], return_index=True)
            first[int(code)] = dict(zip(stamps.tolist(), s[i, 2].tolist()))
    stamps = [s for s in sorted(first.get(10, {})) if s >= 2_000_000_000][:-3]
    dt = stamps[1] - stamps[0] if len(stamps) > 1 else 1_000_000

    def at(code, shift=0):
        e = first.get(code, {})
        return np.array([e.get(s + shift, np.nan) for s in stamps], dtype=float)
    out = [
        ('step: state published -> next state published', at(10, dt) - at(10)),
        ('plant: publish joint_states (the call)', at(11) - at(10)),
        ('hop: state published -> observer callback', at(200) - at(10)),
        ('hop: state published -> controller state callback', at(300) - at(10)),
        ('observer: callback entry -> estimate publish', at(20) - at(200)),
        ('observer: publish the estimate (the call)', at(21) - at(20)),
        ('observer: whole callback', at(201) - at(200)),
        ('controller: state callback', at(301) - at(300)),
        ('hop: estimate published -> controller estimate callback', at(310) - at(20)),
        ('controller: estimate callback entry -> command publish', at(30) - at(310)),
        ('controller: publish the command (the call)', at(31) - at(30)),
        ('hop: command published -> plant callback', at(100) - at(30)),
        ('plant: callback entry -> next state publish', at(10, dt) - at(100)),
        ('plant: whole callback', at(101) - at(100)),
    ]
    return [(what, x[np.isfinite(x)] * 1e-3) for what, x in out]


def main(argv: list[str] | None = None) -> int:
    if argv is None and len(sys.argv) > 2 and sys.argv[1] == '--wrap':
        module, out = sys.argv[2], sys.argv[3]
        del sys.argv[1:4]
        run_wrapped(module, out)
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--seconds', type=float, default=25.0, help='wall time of the run [s]')
    p.add_argument('--composed', action='store_true', help='one composed_node process')
    p.add_argument('--rate', type=int, default=1000, metavar='HZ')
    p.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID') or 213))
    args = p.parse_args(argv)
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain), PYTHONUNBUFFERED='1',
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get('PYTHONPATH', '')]))
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    params = ['--ros-args', '-p', 'mode:=lockstep', '-p', f'dt:={1.0 / args.rate}',
              '-p', 'duration:=600.0', '-p', 'wait_for_subscribers:=2']
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix='lockstep_hops_') as tmp:
        procs = []
        for module in (('composed',) if args.composed else NODES):
            log = open(Path(tmp) / f'{module}.log', 'wb')
            procs.append(subprocess.Popen(
                [sys.executable, str(Path(__file__).resolve()), '--wrap', module,
                 str(Path(tmp) / f'{module}.npy'), *params], env=env, cwd=REPO_ROOT,
                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True))
            log.close()
        try:
            time.sleep(args.seconds)
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)
            for proc in procs:
                try:
                    proc.wait(10.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        files = sorted(Path(tmp).glob('*.npy'))
        rows = analyze(files) if files else []
    steps = len(rows[0][1]) if rows else 0
    print(f'{steps} lockstep steps after 2 s of sim time ({"composed" if args.composed else "4 processes"}, '
          f'load {load0:.1f} -> {os.getloadavg()[0]:.1f}); microseconds')
    print(f'{"":58s} {"median":>8s} {"p10":>8s} {"p90":>8s}')
    for what, x in rows:
        if len(x):
            print(f'{what:58s} {np.median(x):8.1f} {np.percentile(x, 10):8.1f} '
                  f'{np.percentile(x, 90):8.1f}')
    return 0 if steps else 1


if __name__ == '__main__':
    sys.exit(main())
