"""Soak: the realtime graph at 1 kHz with the recorder (and the frontend gateway) for minutes.

Runs ``plant_node`` (realtime, dt 1 ms), ``trajectory_node``, ``controller_node``,
``observer_node``, ``recorder_node`` (every suite topic) and, if the module exists,
``frontend_node`` (any free WebSocket port, no web page) as processes for ``--minutes``
(10 by default), and reports:

- memory: the resident set (VmRSS) of every process, sampled every ``--sample`` seconds:
  after warm-up, at the end, the largest, and the growth rate from a least-squares fit;
- latency over time: per minute, the median / p99 / max from a state's publication to its
  command's arrival (a probe in this process pairs ``joint_states`` and ``effort_command`` by
  stamp, as ``bench_graph.py`` does), and the plant's late and held cycles in that minute;
- what the recorder lost: messages in the bag against what the nodes say they published
  (``states_published`` of the plant, ``commands_published`` of the controller,
  ``estimates_published`` of the observer, from their last ``diagnostics``).

Not part of the test suite.  Usage (from the repository root)::

    PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \\
        .venv/bin/python bench/soak.py                 # 10 min
    ... bench/soak.py --minutes 2 --domain 216 --bag /tmp/soak_bag --json soak.json
"""
from __future__ import annotations

import argparse
from array import array
import importlib.util
import json
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

import numpy as np  # noqa: E402

from bench_graph import _stamp_of  # noqa: E402

LOOP = ('trajectory_node', 'controller_node', 'observer_node')


def rss_mb(pid: int) -> float | None:
    """Resident set size of a process [MB], None once it is gone."""
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class Procs:
    """Node processes, each ended by its pid."""

    def __init__(self, env: dict, log_dir: Path) -> None:
        self.env, self.log_dir = env, log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, params: dict) -> subprocess.Popen:
        args = ['--ros-args']
        for k, v in params.items():
            args += ['-p', f'{k}:={v}']
        with open(self.log_dir / f'{name}.log', 'wb') as log:
            self.procs[name] = subprocess.Popen(
                [sys.executable, '-m', f'backhoe_dob.nodes.{name}', *args], stdout=log,
                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=self.env,
                cwd=REPO_ROOT, start_new_session=True)
        return self.procs[name]

    def stop(self, name: str, grace: float = 10.0) -> int | None:
        p = self.procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(grace)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return p.returncode

    def stop_all(self) -> None:
        for name in self.procs:
            self.stop(name)


class Probe:
    """Latency per minute from joint_states / effort_command, plus the latest diagnostics."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.context import Context
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState

        from backhoe_dob.nodes.ros_util import COMMAND_QOS, STATE_QOS
        from backhoe_dob.nodes.lean_executor import LeanExecutor

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('soak_probe', context=self.context,
                                      start_parameter_services=False)
        self.exe = LeanExecutor(self.node)
        self.sent: dict[int, int] = {}
        self.lat_ms = array('d')     # latency of each answered state
        self.lat_wall = array('d')   # monotonic time it was measured
        self.states = 0
        self.diag: dict[str, tuple[float, int, dict, str]] = {}
        self.node.create_subscription(JointState, 'joint_states', self._on_state, STATE_QOS,
                                      raw=True)
        self.node.create_subscription(JointState, 'effort_command', self._on_cmd, COMMAND_QOS,
                                      raw=True)
        self.node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diag, 50)

    def _on_state(self, data: bytes) -> None:
        self.states += 1
        self.sent[_stamp_of(data)] = time.monotonic_ns()
        if len(self.sent) > 4096:
            for k in list(self.sent)[:2048]:
                del self.sent[k]

    def _on_cmd(self, data: bytes) -> None:
        now = time.monotonic_ns()
        t = self.sent.pop(_stamp_of(data), None)
        if t is not None:
            self.lat_ms.append((now - t) * 1e-6)
            self.lat_wall.append(now * 1e-9)

    def _on_diag(self, msg) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        for st in msg.status:
            self.diag[st.name.rsplit('/', 1)[-1]] = (
                time.monotonic(), stamp, {kv.key: kv.value for kv in st.values}, st.message)

    def count(self, node: str, key: str) -> int:
        d = self.diag.get(node)
        try:
            return int(d[2].get(key, 0)) if d else 0
        except ValueError:
            return 0

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.exe.spin_once(min(0.05, left))

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                return False
            self.exe.spin_once(0.02)
        return True

    def close(self) -> None:
        import rclpy
        self.exe.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _fit_mb_per_min(t: np.ndarray, mb: np.ndarray) -> float:
    if len(t) < 3:
        return float('nan')
    return float(np.polyfit(t / 60.0, mb, 1)[0])


def soak(minutes: float, domain: int, sample: float, bag: Path, log_dir: Path,
         frontend: bool, priority: int = 0) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1',
               PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get('PYTHONPATH', '')]))
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    seconds = minutes * 60.0
    common = {'mode': 'realtime', 'dt': 0.001}
    if priority:  # the loop's nodes only; recorder and gateway stay at normal priority
        common['realtime_priority'] = priority
    procs = Procs(env, log_dir)
    probe = Probe(domain)
    rss: dict[str, list[tuple[float, float]]] = {}
    minutes_rows = []
    result: dict = {'minutes': minutes, 'cpus': os.cpu_count(), 'load_avg_start':
                    os.getloadavg()}
    try:
        for name in LOOP:
            procs.start(name, common)
        procs.start('recorder_node', {'bag_path': str(bag), 'flush_period': 0.1})
        if frontend:
            procs.start('frontend_node', {'frontend.port': 0, 'frontend.http_port': -1})
        wanted = list(procs.procs)
        if not probe.spin_until(lambda: all(n in probe.node.get_node_names() for n in wanted),
                                90):
            raise RuntimeError(f'nodes did not appear (logs in {log_dir})')
        probe.spin_for(2.0)  # every reader matched (the recorder must see the first state)
        plant = procs.start('plant_node', {**common, 'duration': seconds,
                                           'exit_when_done': 'true'})
        t0 = time.monotonic()
        next_sample, next_minute = t0, t0 + 60.0
        minute_start = (t0, 0, 0, 0)
        while plant.poll() is None:
            probe.spin_for(0.2)
            now = time.monotonic()
            if now >= next_sample:
                next_sample += sample
                pids = {n: p.pid for n, p in procs.procs.items() if p.poll() is None}
                pids['soak_probe'] = os.getpid()
                for n, pid in pids.items():
                    mb = rss_mb(pid)
                    if mb is not None:
                        rss.setdefault(n, []).append((now - t0, mb))
            if now >= next_minute or plant.poll() is not None:
                next_minute += 60.0
                w0 = minute_start[0]
                lat_w = np.array(probe.lat_wall, dtype=np.float64)
                lat = np.array(probe.lat_ms, dtype=np.float64)
                sel = lat[(lat_w >= w0) & (lat_w < now)]
                late = probe.count('plant_node', 'cycles_late_command')
                held = probe.count('plant_node', 'cycles_held')
                stamp = probe.diag.get('plant_node', (0, 0))[1]
                cycles = round((stamp - minute_start[3]) * 1e-6)
                row = {'minute': len(minutes_rows) + 1, 'answered': int(len(sel)),
                       'cycles': cycles, 'late': late - minute_start[1],
                       'held': held - minute_start[2]}
                if len(sel):
                    row.update(median_ms=float(np.median(sel)),
                               p99_ms=float(np.percentile(sel, 99)), max_ms=float(sel.max()))
                minutes_rows.append(row)
                minute_start = (now, late, held, stamp)
                print(f'minute {row["minute"]}: ' + ', '.join(
                    f'{k} {v:.3f}' if isinstance(v, float) else f'{k} {v}'
                    for k, v in row.items() if k != 'minute'), file=sys.stderr, flush=True)
            if now - t0 > 3 * seconds + 120:  # slower than real time on a loaded machine
                raise RuntimeError('the plant did not finish')
        probe.spin_for(1.5)  # the final diagnostics of every node
        counts = {'states_published': probe.count('plant_node', 'states_published'),
                  'commands_published': probe.count('controller_node', 'commands_published'),
                  'estimates_published': probe.count('observer_node', 'estimates_published'),
                  'plant_message': probe.diag.get('plant_node', (0, 0, {}, ''))[3],
                  'plant_latency_ms_p50': probe.diag.get('plant_node', (0, 0, {}, ''))[2].get(
                      'latency_ms_p50'),
                  'plant_latency_ms_p99': probe.diag.get('plant_node', (0, 0, {}, ''))[2].get(
                      'latency_ms_p99'),
                  'late': probe.count('plant_node', 'cycles_late_command'),
                  'held': probe.count('plant_node', 'cycles_held')}
        alive = {n: p.poll() is None for n, p in procs.procs.items() if n != 'plant_node'}
        rc = {n: procs.stop(n) for n in list(procs.procs) if n != 'recorder_node'}
        rc['recorder_node'] = procs.stop('recorder_node', grace=30.0)  # closes the bag
    finally:
        procs.stop_all()
        probe.close()
    from backhoe_dob.bag.reader import open_bag
    with open_bag(bag) as b:
        topics = {name.rsplit('/', 1)[-1]: info.message_count
                  for name, info in b.topics().items()}
        report = b.report.message
        js = b.joint_states('joint_states')
        distinct = int(len(np.unique(js.stamp_ns)))
    lat = np.array(probe.lat_ms, dtype=np.float64)
    # one state per step (t = 0 .. (steps - 1) dt); the t = 0 one is re-sent while the plant
    # waits for its first command, so the totals differ by those copies
    m = re.search(r'done: (\d+) steps', counts['plant_message'])
    steps = int(m.group(1)) if m else None
    mem = {}
    for n, rows in rss.items():
        arr = np.array(rows)
        warm = arr[arr[:, 0] >= min(60.0, seconds / 4)]
        if len(warm) < 2:
            warm = arr
        mem[n] = {'after_warmup_mb': float(warm[0, 1]), 'end_mb': float(arr[-1, 1]),
                  'max_mb': float(arr[:, 1].max()),
                  'growth_mb': float(arr[-1, 1] - warm[0, 1]),
                  'mb_per_min': _fit_mb_per_min(warm[:, 0], warm[:, 1])}
    result.update(
        load_avg_end=os.getloadavg(), nodes_alive_at_end=alive, exit_codes=rc,
        memory=mem, per_minute=minutes_rows, counts=counts, bag_topics=topics,
        bag_report=report, bag_joint_states_distinct=distinct,
        latency_ms={'answered': int(len(lat)), 'probe_states': probe.states,
                    'median': float(np.median(lat)) if len(lat) else None,
                    'p99': float(np.percentile(lat, 99)) if len(lat) else None,
                    'max': float(lat.max()) if len(lat) else None},
        plant_steps=steps, lost_distinct_states=None if steps is None else steps - distinct,
        lost={'joint_states': counts['states_published'] - topics.get('joint_states', 0),
              'effort_command': counts['commands_published'] - topics.get('effort_command', 0),
              'disturbance_estimate': counts['estimates_published']
              - topics.get('disturbance_estimate', 0)})
    return result


def print_report(r: dict) -> None:
    print(f'\nsoak: {r["minutes"]:g} min realtime 1 kHz, {r["cpus"]} CPUs, load average '
          f'{r["load_avg_start"][0]:.2f} -> {r["load_avg_end"][0]:.2f}')
    print('\nmemory (VmRSS)')
    print(f'{"process":16} {"after warm-up":>14} {"end":>8} {"max":>8} {"growth":>8} '
          f'{"MB/min":>8}')
    for n, m in r['memory'].items():
        print(f'{n:16} {m["after_warmup_mb"]:>11.1f} MB {m["end_mb"]:>8.1f} '
              f'{m["max_mb"]:>8.1f} {m["growth_mb"]:>+8.1f} {m["mb_per_min"]:>+8.3f}')
    print('\nlatency per minute (state published -> its command received, probe) and plant '
          'overruns')
    print(f'{"min":>4} {"median ms":>10} {"p99 ms":>8} {"max ms":>8} {"late":>7} {"held":>6} '
          f'{"cycles":>7}')
    for row in r['per_minute']:
        print(f'{row["minute"]:>4} {row.get("median_ms", float("nan")):>10.3f} '
              f'{row.get("p99_ms", float("nan")):>8.3f} {row.get("max_ms", float("nan")):>8.2f}'
              f' {row["late"]:>7} {row["held"]:>6} {row["cycles"]:>7}')
    lat = r['latency_ms']
    print(f'all: median {lat["median"]:.3f} ms, p99 {lat["p99"]:.3f} ms, max '
          f'{lat["max"]:.2f} ms over {lat["answered"]} commands; plant (last 5000 cycles) '
          f'p50 {r["counts"]["plant_latency_ms_p50"]} ms, p99 '
          f'{r["counts"]["plant_latency_ms_p99"]} ms')
    c = r['counts']
    print(f'\nrecorded vs published: joint_states {r["bag_topics"].get("joint_states")} / '
          f'{c["states_published"]} (lost {r["lost"]["joint_states"]}), effort_command '
          f'{r["bag_topics"].get("effort_command")} / {c["commands_published"]} (lost '
          f'{r["lost"]["effort_command"]}), disturbance_estimate '
          f'{r["bag_topics"].get("disturbance_estimate")} / {c["estimates_published"]} (lost '
          f'{r["lost"]["disturbance_estimate"]}); {r["bag_joint_states_distinct"]} distinct '
          f'state stamps of {r["plant_steps"]} steps (states lost: '
          f'{r["lost_distinct_states"]}; the rest of the difference are copies of the t = 0 '
          'state re-sent while the plant waited for its first command)')
    print(f'bag: {r["bag_report"]}')
    print(f'plant: {c["plant_message"]}; late {c["late"]}, held {c["held"]}; nodes alive at '
          f'the end: {r["nodes_alive_at_end"]}; exit codes {r["exit_codes"]}')


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--minutes', type=float, default=10.0)
    p.add_argument('--sample', type=float, default=10.0, help='RSS sampling period [s]')
    p.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID') or 215))
    p.add_argument('--bag', metavar='DIR', help='keep the recorded bag here (a new directory)')
    p.add_argument('--no-frontend', action='store_true')
    p.add_argument('--priority', type=int, default=0,
                   help='realtime_priority (SCHED_FIFO) of the four loop nodes')
    p.add_argument('--json', metavar='FILE', help='also write the figures as JSON')
    args = p.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    frontend = not args.no_frontend and importlib.util.find_spec(
        'backhoe_dob.nodes.frontend_node') is not None
    tmp = Path(tempfile.mkdtemp(prefix='soak_'))
    bag = Path(args.bag) if args.bag else tmp / 'bag'
    try:
        result = soak(args.minutes, args.domain, args.sample, bag, tmp, frontend,
                      args.priority)
        result['priority'] = args.priority
        result['frontend'] = frontend
    finally:
        if not args.bag:
            shutil.rmtree(tmp / 'bag', ignore_errors=True)
    print_report(result)
    print(f'\nlogs: {tmp}\nrerun: PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv '
          'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST .venv/bin/python bench/soak.py '
          + ' '.join(sys.argv[1:] if argv is None else argv))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1, default=str))
    return 0


if __name__ == '__main__':
    sys.exit(main())
