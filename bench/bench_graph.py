"""Graph benchmark: the four suite nodes as processes over Fast DDS (issue 3's speed figures).

Realtime rows: ``plant_node``, ``trajectory_node``, ``controller_node`` and ``observer_node``
in ``mode: realtime`` at 500 Hz and 1 kHz (dt 2 ms / 1 ms) for ``--seconds`` each (20 s by
default, after 1 s of warm-up).  Latency is from a state's publication to the arrival of the
command that answers it (paired by stamp), measured by a probe in this process that
subscribes to both ``joint_states`` and ``effort_command`` (raw, LeanExecutor) and keeps the
receive time of every message: median, p99 and max over every cycle.  The plant measures the
same thing on its side (publish to receive) for its last 5000 cycles and reports p50/p99 on
``diagnostics`` at the end: both are shown.  An overrun is a plant cycle that starts without
the command for the previous state (the plant counts ``cycles_late_command``; a cycle with no
fresh command at all is a hold, ``cycles_held``): overrun fraction = (late + held) / cycles.

Lockstep rows: the same four processes in ``mode: lockstep`` (every step waits for the
command, which waits for the estimate): steps per second of wall time and the real-time
factor, from the plant's diagnostics over ``--lockstep-seconds``.

Executors: each row runs once per ``--executors`` kind (``lean``, ``single``, ``events``:
`LeanExecutor`, rclpy's ``SingleThreadedExecutor`` and ``rclpy.experimental.EventsExecutor``),
selected in every node by the environment variable ``BACKHOE_EXECUTOR`` (read in
``backhoe_dob.nodes.ros_util.run_node``); the probe always uses the lean one, the composed
process too.  ``--rounds N`` runs the whole set N times, the executors alternating, and
``--priority P [P ...]`` gives one realtime row per priority, so a comparison on a shared
machine sees the same load on every kind; the summary gives the medians over the rounds.
A row that fails (a graph that hangs) is listed as failed and the run goes on.

Deployments (issue 11): ``--composed`` runs the four suite nodes as one process
(``composed_node``, one lean executor) instead of four; ``--recorder`` adds
``recorder_node`` (every suite topic into a bag) and ``--gateway`` the Foxglove
``frontend_node``, both at normal priority; ``--priority P`` gives the suite nodes
``realtime_priority: P`` (SCHED_FIFO); ``--hogs N`` starts N busy processes (one a core
loads the machine fully) for the whole run.  Each realtime row also reports sim time over
wall time (the plant's stamps against the probe's receive times, after warm-up) and the CPU
time of every process per plant cycle (user + system, from ``/proc/<pid>/stat``), and the
plant's catch-up steps (``steps_caught_up``).

Usage (from the repository root)::

    PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \\
        .venv/bin/python bench/bench_graph.py                  # 500 Hz + 1 kHz, lean + single
    ... bench/bench_graph.py --rates 1000 --executors lean --seconds 10 --domain 212 --json
    ... bench/bench_graph.py --rates 1000 --executors lean events single --priority 0 50 \
            --rounds 3                                   # issue 21's comparison
    ... bench/bench_graph.py --rates 1000 --executors lean --composed --recorder --gateway \
            --priority 50 --hogs 2 --seconds 60 --lockstep-seconds 0
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import signal
import struct
import subprocess
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

import numpy as np  # noqa: E402

NODES = ('trajectory_node', 'controller_node', 'observer_node', 'plant_node')
COMPOSED = 'composed_node'
MODULE = {COMPOSED: 'composed'}
_STAMP = struct.Struct('<iI')  # header.stamp right after the 4-byte CDR encapsulation
_TICK = os.sysconf('SC_CLK_TCK')


def _stamp_of(data: bytes) -> int:
    sec, nsec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a process so far [s] (None once it is gone)."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / _TICK


class Graph:
    """The node processes of one row; `stop` ends each by pid (SIGINT, then SIGKILL)."""

    def __init__(self, domain: int, executor: str, params: dict, log_dir: Path) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain), BACKHOE_EXECUTOR=executor,
                        ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1',
                        PYTHONPATH=os.pathsep.join(
                            [str(REPO_ROOT), os.environ.get('PYTHONPATH', '')]))
        self.env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
        self.params = params
        self.log_dir = log_dir
        self.cpu: dict[str, float] = {}  # last CPU time read of each process

    def start(self, name: str, params: dict | None = None) -> subprocess.Popen:
        args = ['--ros-args']
        for k, v in (self.params if params is None else params).items():
            args += ['-p', f'{k}:={v}']
        log = open(self.log_dir / f'{name}.log', 'wb')
        self.procs[name] = subprocess.Popen(
            [sys.executable, '-m', f'backhoe_dob.nodes.{MODULE.get(name, name)}', *args],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=self.env,
            cwd=REPO_ROOT, start_new_session=True)
        log.close()
        return self.procs[name]

    def pids(self) -> dict[str, int]:
        return {n: p.pid for n, p in self.procs.items() if p.poll() is None}

    def sample_cpu(self) -> dict[str, float]:
        """CPU time of every process now (a process that ended keeps its last reading)."""
        for name, p in self.procs.items():
            got = cpu_seconds(p.pid)
            if got is not None:
                self.cpu[name] = got
        return dict(self.cpu)

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        end = time.monotonic() + 5.0
        for p in self.procs.values():
            try:
                p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


class Hogs:
    """``n`` busy processes (a Python spin loop each), ended by pid."""

    def __init__(self, n: int) -> None:
        self.procs = [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                                       stdin=subprocess.DEVNULL, start_new_session=True)
                      for _ in range(n)]

    def stop(self) -> None:
        for p in self.procs:
            p.kill()
            p.wait()


class Probe:
    """In-process node: raw receive times of joint_states / effort_command, diagnostics."""

    def __init__(self, domain: int, *, states: bool = True) -> None:
        import rclpy
        from rclpy.context import Context
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState

        from backhoe_dob.nodes.ros_util import COMMAND_QOS, STATE_QOS
        from backhoe_dob.nodes.lean_executor import LeanExecutor

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('bench_graph_probe', context=self.context,
                                      start_parameter_services=False)
        self.exe = LeanExecutor(self.node)
        self.state_rows: list[tuple[int, int]] = []
        self.cmd_rows: list[tuple[int, int]] = []
        self.diag: dict[str, tuple[float, int, dict]] = {}
        self.recording = False
        if states:
            self.node.create_subscription(JointState, 'joint_states', self._keep(
                self.state_rows), STATE_QOS, raw=True)
            self.node.create_subscription(JointState, 'effort_command', self._keep(
                self.cmd_rows), COMMAND_QOS, raw=True)
        self.node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diag, 50)

    def _keep(self, rows):
        now, append = time.monotonic_ns, rows.append

        def on_msg(data: bytes) -> None:
            if self.recording:
                append((now(), _stamp_of(data)))
        return on_msg

    def _on_diag(self, msg) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        for st in msg.status:
            self.diag[st.name.rsplit('/', 1)[-1]] = (
                time.monotonic(), stamp, {kv.key: kv.value for kv in st.values}, st.message)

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

    def nodes(self) -> list[str]:
        return self.node.get_node_names()

    def close(self) -> None:
        import rclpy
        self.exe.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _count(diag: dict, key: str) -> int:
    try:
        return int(diag.get(key, 0))
    except ValueError:
        return 0


def extras_params(args) -> dict[str, dict]:
    """The optional processes of a row: recorder and gateway, at normal priority."""
    out = {}
    if args.recorder:
        out['recorder_node'] = {'bag_path': str(Path(tempfile.mkdtemp(prefix='bench_bag_'))
                                                / 'bag')}
    if args.gateway:
        out['frontend_node'] = {'frontend.port': 0, 'frontend.http_port': -1}
    if args.extras_priority:
        for params in out.values():
            params['realtime_priority'] = args.extras_priority
    return out


def realtime_row(domain: int, executor: str, rate: int, seconds: float, log_dir: Path,
                 probe_states: bool = True, *, composed: bool = False, priority: int = 0,
                 extras: dict | None = None, hogs: int = 0) -> dict:
    dt = 1.0 / rate
    warm = 1.0
    params = {'mode': 'realtime', 'dt': dt, 'duration': seconds + warm,
              'exit_when_done': 'true'}
    if priority:
        params['realtime_priority'] = priority
    graph = Graph(domain, executor, params, log_dir)
    probe = Probe(domain, states=probe_states)
    load0 = os.getloadavg()
    hog = Hogs(hogs) if hogs else None
    plant_name = COMPOSED if composed else 'plant_node'
    cpu0 = cpu1 = None
    try:
        for name, extra in (extras or {}).items():
            graph.start(name, extra)
        if composed:
            # one process: the plant in it waits at t = 0 for the first command
            probe.recording = True
            plant = graph.start(COMPOSED)
        else:
            for name in NODES[:-1]:
                graph.start(name)
            if not probe.spin_until(lambda: all(n in probe.nodes() for n in NODES[:-1]), 60):
                raise RuntimeError(f'nodes did not appear (logs in {log_dir})')
            probe.spin_for(1.0)  # for every reader to match every writer
            probe.recording = True
            plant = graph.start('plant_node')

        def warm_done() -> bool:
            return bool(probe.state_rows) and probe.state_rows[-1][1] >= warm * 1e9
        if not probe_states:
            probe.spin_until(lambda: plant.poll() is not None or probe.diag.get(
                'plant_node', (0, 0))[1] >= warm * 1e9, 120)
        elif not probe.spin_until(lambda: warm_done() or plant.poll() is not None, 120):
            raise RuntimeError(f'the plant did not start (logs in {log_dir})')
        cpu0, t_cpu0 = graph.sample_cpu(), time.monotonic()
        while plant.poll() is None:
            probe.spin_for(0.2)
            cpu1 = graph.sample_cpu()
            if time.monotonic() - t_cpu0 > seconds + 60:
                raise RuntimeError(f'plant did not finish (logs in {log_dir})')
        probe.spin_for(0.3)
        final = probe.diag.get('plant_node')
    finally:
        if hog is not None:
            hog.stop()
        graph.stop()
        probe.close()
    if final is None:
        raise RuntimeError('no plant diagnostics received')
    _, stamp, values, message = final
    cycles = round(stamp * 1e-9 / dt)
    late, held = _count(values, 'cycles_late_command'), _count(values, 'cycles_held')
    row = {'mode': 'realtime', 'executor': executor, 'rate_hz': rate, 'seconds': seconds,
           'composed': composed, 'priority': priority, 'hogs': hogs,
           'extras': sorted(extras or {}),
           'cycles': cycles, 'late': late, 'held': held,
           'caught_up': _count(values, 'steps_caught_up'),
           'overrun_fraction': (late + held) / max(1, cycles),
           'plant_p50_ms': float(values.get('latency_ms_p50', 'nan')),
           'plant_p99_ms': float(values.get('latency_ms_p99', 'nan')),
           'plant_message': message, 'load_avg': [round(x, 2) for x in load0]}
    measured = round((stamp * 1e-9 - warm) / dt)  # plant cycles after warm-up
    if cpu0 and cpu1 and measured > 0:
        row['cpu_us_per_cycle'] = {n: round((cpu1[n] - cpu0[n]) / measured * 1e6, 1)
                                   for n in cpu1 if n in cpu0}
    if probe_states:
        row.update(_latency(probe.state_rows, probe.cmd_rows, warm, dt))
        row.update(_sim_wall(probe.state_rows, warm))
    return row


def _sim_wall(state_rows, warm: float) -> dict:
    """Sim time over wall time after warm-up: the plant's stamps against receive times."""
    s = np.array(state_rows, dtype=np.int64)
    s = s[s[:, 1] >= warm * 1e9]
    if len(s) < 2:
        return {}
    wall = (s[-1, 0] - s[0, 0]) * 1e-9
    sim = (s[-1, 1] - s[0, 1]) * 1e-9
    return {'sim_over_wall': sim / wall if wall > 0 else float('nan'), 'sim_seconds': sim}


def _latency(state_rows, cmd_rows, warm: float, dt: float) -> dict:
    """Probe latency per stamp: first command receive minus last state receive."""
    if not state_rows or not cmd_rows:
        return {'probe_cycles': 0}
    s = np.array(state_rows, dtype=np.int64)
    c = np.array(cmd_rows, dtype=np.int64)
    # the state sent for each stamp (the t = 0 state is re-sent while waiting: take its last)
    order = np.lexsort((s[:, 0], s[:, 1]))
    s = s[order]
    last = np.r_[s[1:, 1] != s[:-1, 1], True]
    s_stamp, s_recv = s[last, 1], s[last, 0]
    order = np.lexsort((c[:, 0], c[:, 1]))
    c = c[order]
    first = np.r_[True, c[1:, 1] != c[:-1, 1]]
    c_stamp, c_recv = c[first, 1], c[first, 0]
    keep = s_stamp >= warm * 1e9
    s_stamp, s_recv = s_stamp[keep], s_recv[keep]
    idx = np.searchsorted(c_stamp, s_stamp)
    idx = np.minimum(idx, len(c_stamp) - 1)
    answered = c_stamp[idx] == s_stamp
    lat = (c_recv[idx[answered]] - s_recv[answered]) * 1e-6
    lat = lat[lat >= 0]
    if not len(lat):  # not one state answered (single-threaded at FIFO 50, load 25)
        lat = np.array([np.nan])
    return {'probe_cycles': int(len(s_stamp)), 'unanswered': int((~answered).sum()),
            'lat_median_ms': float(np.median(lat)), 'lat_p99_ms': float(np.percentile(lat, 99)),
            'lat_max_ms': float(lat.max()),
            'probe_over_period': float(((lat > dt * 1e3).sum() + (~answered).sum())
                                       / max(1, len(s_stamp)))}


def lockstep_row(domain: int, executor: str, rate: int, seconds: float, log_dir: Path,
                 *, composed: bool = False) -> dict:
    dt = 1.0 / rate
    params = {'mode': 'lockstep', 'dt': dt, 'duration': 600.0, 'wait_for_subscribers': 2}
    graph = Graph(domain, executor, params, log_dir)
    probe = Probe(domain, states=False)
    load0 = os.getloadavg()
    try:
        for name in ((COMPOSED,) if composed else NODES):
            graph.start(name)

        def plant_stamp():
            d = probe.diag.get('plant_node')
            return d[1] if d else 0
        if not probe.spin_until(lambda: plant_stamp() > 1e9, 90):
            raise RuntimeError(f'lockstep did not run (logs in {log_dir})')
        w0, s0 = probe.diag['plant_node'][0], plant_stamp()
        cpu0 = graph.sample_cpu()
        probe.spin_until(lambda: probe.diag['plant_node'][0] - w0 >= seconds, seconds + 10)
        w1, s1 = probe.diag['plant_node'][0], plant_stamp()
        cpu1 = graph.sample_cpu()
    finally:
        graph.stop()
        probe.close()
    steps = (s1 - s0) * 1e-9 / dt
    return {'mode': 'lockstep', 'executor': executor, 'rate_hz': rate, 'seconds': w1 - w0,
            'composed': composed, 'steps_per_s': steps / (w1 - w0),
            'realtime_factor': steps * dt / (w1 - w0),
            'cpu_us_per_cycle': {n: round((cpu1[n] - cpu0[n]) / max(1.0, steps) * 1e6, 1)
                                 for n in cpu1 if n in cpu0},
            'load_avg': [round(x, 2) for x in load0]}


def _fmt(x, spec='.3f'):
    return format(x, spec) if isinstance(x, (int, float)) and np.isfinite(x) else '-'


def _deployment(r: dict) -> str:
    parts = ['composed' if r.get('composed') else '4 procs']
    parts += [{'recorder_node': '+rec', 'frontend_node': '+gw'}[e] for e in r.get('extras', ())]
    if r.get('priority'):
        parts.append(f'fifo{r["priority"]}')
    if r.get('hogs'):
        parts.append(f'{r["hogs"]}hogs')
    return ' '.join(parts)


def _cpu(r: dict) -> str:
    short = {'plant_node': 'plant', 'controller_node': 'ctl', 'observer_node': 'obs',
             'trajectory_node': 'traj', 'recorder_node': 'rec', 'frontend_node': 'gw',
             COMPOSED: 'composed'}
    return ' '.join(f'{short.get(n, n)} {v:.0f}' for n, v in
                    sorted((r.get('cpu_us_per_cycle') or {}).items()))


def _row_or_failure(row_fn, *args, failed: dict, **kwargs) -> dict:
    """One row; a row that fails (a hung graph) is kept as a failure, the run goes on."""
    try:
        return row_fn(*args, **kwargs)
    except RuntimeError as exc:
        print(f'  failed: {exc}', file=sys.stderr, flush=True)
        return dict(failed, failed=str(exc), load_avg=[round(x, 2) for x in os.getloadavg()])


def _save(path: str | None, rows: list[dict]) -> None:
    """Write the rows so far (a long comparison keeps what it measured if it is cut short)."""
    if path:
        Path(path).write_text(json.dumps(rows, indent=1))


def print_summary(rows: list[dict]) -> None:
    """Medians over the rounds of each executor (and priority): the comparison in one line
    each, with the range of the load over those rows."""
    def med(values):
        values = [v for v in values if isinstance(v, (int, float)) and np.isfinite(v)]
        return float(np.median(values)) if values else float('nan')

    def load(group):
        loads = [r['load_avg'][0] for r in group]
        return f'{min(loads):.1f}-{max(loads):.1f}'

    print('\nsummary (median over rounds; failed rows counted apart)')
    keys = sorted({(r['mode'], r['rate_hz'], r.get('priority', 0), r['executor'])
                   for r in rows}, key=lambda k: (k[0] != 'realtime', k[1], k[2]))
    for mode, rate, priority, executor in keys:
        group = [r for r in rows if (r['mode'], r['rate_hz'], r.get('priority', 0),
                                     r['executor']) == (mode, rate, priority, executor)]
        ok = [r for r in group if 'failed' not in r]
        failed = len(group) - len(ok)
        head = (f'{mode:8} {rate:>4}Hz {"fifo" + str(priority) if priority else "normal":7} '
                f'{executor:6} rows {len(ok)}' + (f' (+{failed} failed)' if failed else ''))
        if mode == 'realtime':
            print(f'{head}  overrun {med([r["overrun_fraction"] for r in ok]):.2%}  '
                  f'p99 {_fmt(med([r.get("lat_p99_ms") for r in ok]))} ms  '
                  f'median {_fmt(med([r.get("lat_median_ms") for r in ok]))} ms  '
                  f'load {load(group)}')
        else:
            print(f'{head}  {med([r["realtime_factor"] for r in ok]):.2f}x real time  '
                  f'{med([r["steps_per_s"] for r in ok]):.0f} steps/s  load {load(group)}')


def print_table(rows: list[dict]) -> None:
    print('\nrealtime (Fast DDS, latency = state published -> its command received; overrun = '
          'plant steps without the command for their state, late or held)')
    print(f'{"exec":6} {"deployment":24} {"rate":>6} {"cycles":>7} {"median ms":>10} '
          f'{"p99 ms":>8} {"max ms":>8} {"late":>6} {"held":>5} {"overrun":>8} '
          f'{"sim/wall":>9} {"load":>5}  CPU us/cycle')
    for r in rows:
        if r['mode'] != 'realtime':
            continue
        if 'failed' in r:
            print(f'{r["executor"]:6} {_deployment(r):24} {r["rate_hz"]:>4}Hz  failed: '
                  f'{r["failed"]}  (load {r["load_avg"][0]:.2f})')
            continue
        print(f'{r["executor"]:6} {_deployment(r):24} {r["rate_hz"]:>4}Hz {r["cycles"]:>7} '
              f'{_fmt(r.get("lat_median_ms")):>10} {_fmt(r.get("lat_p99_ms")):>8} '
              f'{_fmt(r.get("lat_max_ms"), ".2f"):>8} '
              f'{r["late"]:>6} {r["held"]:>5} {r["overrun_fraction"]:>8.2%} '
              f'{_fmt(r.get("sim_over_wall"), ".4f"):>9} {r["load_avg"][0]:>5.2f}  {_cpu(r)}')
    for r in rows:
        if r['mode'] == 'lockstep' and 'failed' in r:
            print(f'lockstep {r["executor"]}: failed: {r["failed"]}  '
                  f'(load {r["load_avg"][0]:.2f})')
    lock = [r for r in rows if r['mode'] == 'lockstep' and 'failed' not in r]
    if lock:
        print('\nlockstep (plant -> observer -> controller -> plant per step)')
        print(f'{"exec":6} {"deployment":10} {"dt":>6} {"steps/s":>9} {"x real time":>12} '
              f'{"load":>5}  CPU us/step')
        for r in lock:
            print(f'{r["executor"]:6} {_deployment(r):10} {1e3 / r["rate_hz"]:>4.0f}ms '
                  f'{r["steps_per_s"]:>9.0f} {r["realtime_factor"]:>12.2f} '
                  f'{r["load_avg"][0]:>5.2f}  {_cpu(r)}')


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--rates', type=int, nargs='+', default=[500, 1000], metavar='HZ')
    p.add_argument('--executors', nargs='+', default=['lean', 'single'],
                   choices=['lean', 'single', 'events'])
    p.add_argument('--rounds', type=int, default=1, metavar='N',
                   help='run every row N times, the executors alternating, so the load of '
                        'other work falls on all of them alike')
    p.add_argument('--seconds', type=float, default=20.0, help='realtime run per row [s]')
    p.add_argument('--lockstep-seconds', type=float, default=10.0,
                   help='lockstep measurement per row [s]; 0 = none')
    p.add_argument('--lockstep-rate', type=int, default=1000, metavar='HZ')
    p.add_argument('--no-probe', action='store_true',
                   help='do not subscribe to the 1 kHz topics (plant-side figures only)')
    p.add_argument('--composed', action='store_true',
                   help='the four suite nodes in one process (composed_node)')
    p.add_argument('--recorder', action='store_true', help='also run recorder_node')
    p.add_argument('--gateway', action='store_true', help='also run frontend_node')
    p.add_argument('--priority', type=int, nargs='+', default=[0], metavar='P',
                   help='realtime_priority of the suite nodes (SCHED_FIFO; 0 = off); several: '
                        'one realtime row each')
    p.add_argument('--extras-priority', type=int, default=0, metavar='P',
                   help='realtime_priority of the recorder and gateway (default 0)')
    p.add_argument('--hogs', type=int, default=0, metavar='N',
                   help='busy processes running during the realtime rows')
    p.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID') or 210))
    p.add_argument('--json', metavar='FILE', help='also write the rows as JSON')
    args = p.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    rows = []
    with tempfile.TemporaryDirectory(prefix='bench_graph_') as tmp:
        for rnd in range(1, args.rounds + 1):
            for executor in args.executors:
                for priority in args.priority:
                    for rate in args.rates:
                        tag = f'{executor}_{rate}_p{priority}_r{rnd}'
                        log_dir = Path(tmp) / f'rt_{tag}'
                        log_dir.mkdir()
                        print(f'round {rnd}: realtime {rate} Hz, {executor}, priority '
                              f'{priority} ...', file=sys.stderr, flush=True)
                        rows.append(_row_or_failure(
                            realtime_row, args.domain, executor, rate, args.seconds, log_dir,
                            probe_states=not args.no_probe, composed=args.composed,
                            priority=priority, extras=extras_params(args), hogs=args.hogs,
                            failed={'mode': 'realtime', 'executor': executor,
                                    'rate_hz': rate, 'priority': priority}))
                _save(args.json, rows)
                if args.lockstep_seconds > 0:
                    log_dir = Path(tmp) / f'ls_{executor}_r{rnd}'
                    log_dir.mkdir()
                    print(f'round {rnd}: lockstep {args.lockstep_rate} Hz, {executor} ...',
                          file=sys.stderr, flush=True)
                    rows.append(_row_or_failure(
                        lockstep_row, args.domain, executor, args.lockstep_rate,
                        args.lockstep_seconds, log_dir, composed=args.composed,
                        failed={'mode': 'lockstep', 'executor': executor,
                                'rate_hz': args.lockstep_rate}))
                    _save(args.json, rows)
    print_table(rows)
    if args.rounds > 1 or len(args.executors) > 1:
        print_summary(rows)
    print(f'\n{os.cpu_count()} CPUs; load average (1 min) at the start of each row.'
          '\nrerun: PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv '
          'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST .venv/bin/python bench/bench_graph.py '
          + ' '.join(sys.argv[1:] if argv is None else argv))
    _save(args.json, rows)
    return 0


if __name__ == '__main__':
    sys.exit(main())
