"""Device-loop benchmark: the haptic bridge's 1 kHz device loop (``haptic.device``) with the
four loop nodes running, the fraction of periods met and the lateness percentiles.

One row: ``plant_node``, ``trajectory_node``, ``controller_node`` and ``observer_node`` in
``mode: realtime`` at 1 kHz (dt 1 ms), at ``realtime_priority: P``, and ``haptic_bridge_node``
with ``haptic.device: forcedimension`` at the same priority (its device thread asks for
P + 1), fed by the observer's ``bucket_wrench_estimate`` at 1 kHz.  This process plays the
forcedimension_ros2 driver: a thread publishes ``/fd/joint_states`` and ``/fd/ee_pose`` at
1 kHz (as its broadcasters do) and a reader takes ``/fd/fd_controller/commands`` with the
driver's QoS, keeping every receipt time.  ``--hogs N`` adds N busy processes.

Reported, over the ``--seconds`` after a 2 s warm-up:

- the bridge's own count (``diagnostics``: ``device_periods``, ``device_missed``, the
  difference between the first and last report of the window): a period is met when its
  command was published before the next deadline; and the percentiles of the lateness of
  the command after its deadline (``device_late_p50/p99/p999/max_us``, over the whole run);
- the driver's side: gaps between consecutive commands received here (p50, p99, p99.9, max)
  and the fraction of 1 ms periods in which no command arrived (gaps over 2 ms count the
  periods they span); this includes DDS delivery and this process's own scheduling.

Usage (from the repository root)::

    PYTHONPATH=. .venv/bin/python bench/bench_device_loop.py --seconds 30 --priority 50
    PYTHONPATH=. .venv/bin/python bench/bench_device_loop.py --seconds 30 --priority 50 --hogs 2
    PYTHONPATH=. .venv/bin/python bench/bench_device_loop.py --seconds 30 --priority 0
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import signal
import sys
import tempfile
import threading
import time

REPO_ROOT = Path(__file__).resolve().parents[1]
for p in (REPO_ROOT, REPO_ROOT / 'bench', REPO_ROOT / 'test'):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import numpy as np  # noqa: E402

from bench_graph import NODES, Graph, Hogs, Probe  # noqa: E402

WARM = 2.0


class FakeDriver:
    """forcedimension_ros2 seen from the bridge: its state at 1 kHz, its command read."""

    def __init__(self, probe: Probe, reliable: bool = True) -> None:
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        node = probe.node
        self.pub_js = node.create_publisher(JointState, '/fd/joint_states', qos)
        self.pub_pose = node.create_publisher(PoseStamped, '/fd/ee_pose', qos)
        self.received: list[int] = []
        self.recording = False
        now, append = time.monotonic_ns, self.received.append

        def on_cmd(_data: bytes) -> None:
            if self.recording:
                append(now())
        node.create_subscription(Float64MultiArray, '/fd/fd_controller/commands', on_cmd,
                                 qos if reliable else QoSProfile(
                                     depth=10, reliability=ReliabilityPolicy.BEST_EFFORT),
                                 raw=True)
        self.js = JointState()
        self.js.name = ['fd_x', 'fd_y', 'fd_z']
        self.pose = PoseStamped()
        self.pose.header.frame_id = 'fd_base'
        self.pose.pose.orientation.w = 1.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t0 = time.monotonic()
        deadline = time.monotonic_ns()
        while not self._stop.is_set():
            t = time.monotonic() - t0
            x = 0.02 * np.sin(2 * np.pi * 0.5 * t)  # the hand moving slowly along x
            v = 0.02 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t)
            self.js.position = [float(x), 0.0, 0.0]
            self.js.velocity = [float(v), 0.0, 0.0]
            self.js.effort = [0.0, 0.0, 0.0]
            self.pub_js.publish(self.js)
            self.pose.pose.position.x = float(x)
            self.pub_pose.publish(self.pose)
            deadline += 1_000_000
            time.sleep(max(0.0, (deadline - time.monotonic_ns()) * 1e-9))

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def _num(values: dict, key: str) -> float:
    try:
        return float(values.get(key, 'nan'))
    except ValueError:
        return float('nan')


def row(domain: int, seconds: float, priority: int, hogs: int, log_dir: Path,
        bridge_priority: int | None = None, loop_nodes: bool = True,
        reliable_driver: bool = True) -> dict:
    bridge_priority = priority if bridge_priority is None else bridge_priority
    params = {'mode': 'realtime', 'dt': 0.001, 'duration': seconds + WARM + 2.0,
              'exit_when_done': 'true'}
    if priority:
        params['realtime_priority'] = priority
    bridge_params = {'haptic.device': 'forcedimension', 'haptic.device_rate': 1000.0,
                     'haptic.passivity': 'guard+tdpa'}
    if bridge_priority:
        bridge_params['realtime_priority'] = bridge_priority
    graph = Graph(domain, 'lean', params, log_dir)
    hog = Hogs(hogs) if hogs else None  # before this process goes FIFO: they inherit it
    probe = Probe(domain, states=False)
    driver = FakeDriver(probe, reliable_driver)
    load0 = os.getloadavg()
    first = last = None
    try:
        graph.start('haptic_bridge_node', bridge_params)
        loop = NODES[:-1] if loop_nodes else ()
        for name in loop:
            graph.start(name)
        if not probe.spin_until(lambda: all(
                n in probe.nodes() for n in (*loop, 'haptic_bridge_node')), 60):
            raise RuntimeError(f'nodes did not appear (logs in {log_dir})')
        if priority:  # the driver, below the loop; the plant started next sets its own
            from backhoe_dob.nodes.realtime import RealtimeSettings, apply_realtime
            apply_realtime(RealtimeSettings(max(1, priority - 1)))
        driver.start()
        probe.spin_for(1.0)
        plant = graph.start('plant_node') if loop_nodes else graph.procs['haptic_bridge_node']
        probe.spin_for(WARM)
        probe.spin_until(lambda: 'device_periods' in probe.diag.get(
            'haptic_bridge_node', (0, 0, {}))[2], 10)
        first = probe.diag.get('haptic_bridge_node')
        driver.recording = True
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end and plant.poll() is None:
            probe.spin_for(0.2)
        driver.recording = False
        t_last = time.monotonic()
        probe.spin_until(lambda: probe.diag['haptic_bridge_node'][0] > t_last, 3)
        last = probe.diag.get('haptic_bridge_node')
        plant_diag = probe.diag.get('plant_node')
    finally:
        driver.stop()
        if hog is not None:
            hog.stop()
        graph.stop()
        probe.close()
    if first is None or last is None:
        raise RuntimeError(f'no bridge diagnostics (logs in {log_dir})')
    v0, v1 = first[2], last[2]
    periods = _num(v1, 'device_periods') - _num(v0, 'device_periods')
    missed = _num(v1, 'device_missed') - _num(v0, 'device_missed')
    gaps = np.diff(np.asarray(driver.received, dtype=np.int64)) * 1e-3  # us
    lost = float(np.sum(np.maximum(0, np.floor(gaps / 1000.0 - 1.0)))) if gaps.size else 0.0
    span_periods = gaps.sum() / 1000.0 if gaps.size else float('nan')
    out = {'seconds': seconds, 'priority': priority, 'bridge_priority': bridge_priority,
           'hogs': hogs, 'loop_nodes': loop_nodes, 'reliable_driver': reliable_driver,
           'load_avg_before': [round(x, 2) for x in load0],
           'load_avg_after': [round(x, 2) for x in os.getloadavg()],
           'bridge_periods': int(periods), 'bridge_missed': int(missed),
           'bridge_met_fraction': 1.0 - missed / periods if periods else float('nan'),
           'bridge_late_us': {q: _num(v1, f'device_late_{q}_us')
                              for q in ('p50', 'p99', 'p999', 'max')},
           'bridge_scheduling': v1.get('device_scheduling'),
           'bridge_stalls': int(_num(v1, 'device_stalls') - _num(v0, 'device_stalls')),
           'bridge_longest_stall_periods': _num(v1, 'device_longest_stall_periods'),
           'driver_commands': len(driver.received),
           'driver_gap_us': ({'p50': float(np.percentile(gaps, 50)),
                              'p99': float(np.percentile(gaps, 99)),
                              'p999': float(np.percentile(gaps, 99.9)),
                              'max': float(gaps.max())} if gaps.size else {}),
           'driver_periods_without_command_fraction': lost / span_periods if gaps.size
           else float('nan'),
           'tdpa_energy_mj': v1.get('tdpa_energy_mj'),
           'tdpa_dissipated_mj': v1.get('tdpa_dissipated_mj')}
    if plant_diag is not None:
        pv = plant_diag[2]
        out['plant_cycles_late_command'] = pv.get('cycles_late_command')
        out['plant_cycles_held'] = pv.get('cycles_held')
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--seconds', type=float, default=30.0)
    p.add_argument('--priority', type=int, default=50,
                   help='realtime_priority of the four loop nodes and the bridge')
    p.add_argument('--bridge-priority', type=int, default=None,
                   help='realtime_priority of the bridge (default: --priority)')
    p.add_argument('--without-loop-nodes', action='store_true',
                   help='the bridge and the fake driver only (no estimates): the baseline')
    p.add_argument('--best-effort-driver', action='store_true',
                   help='the fake driver reads the commands best effort (the real one: '
                        'reliable): tells a writer blocked on a slow reader from the rest')
    p.add_argument('--hogs', type=int, default=0, help='busy processes during the run')
    p.add_argument('--domain', type=int, default=None)
    p.add_argument('--json', action='store_true')
    args = p.parse_args(argv)
    # a SIGTERM (timeout) unwinds, so every process started is stopped by pid
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    if args.domain is None:
        from rosproc import allocate_domain_id
        args.domain = allocate_domain_id()
    log_dir = Path(tempfile.mkdtemp(prefix='bench_device_loop_'))
    r = row(args.domain, args.seconds, args.priority, args.hogs, log_dir, args.bridge_priority,
            loop_nodes=not args.without_loop_nodes,
            reliable_driver=not args.best_effort_driver)
    if args.json:
        print(json.dumps(r, indent=1))
    else:
        print(f'priority {r["priority"]} (bridge {r["bridge_priority"]}), loop nodes '
              f'{"on" if r["loop_nodes"] else "off"}, driver reads '
              f'{"reliable" if r["reliable_driver"] else "best effort"}, hogs {r["hogs"]}, {r["seconds"]:g} s, load '
              f'{r["load_avg_before"]} -> {r["load_avg_after"]}')
        print(f'bridge: {r["bridge_periods"]} periods, {r["bridge_missed"]} missed, met '
              f'{100 * r["bridge_met_fraction"]:.3f} %, lateness us {r["bridge_late_us"]}, '
              f'{r["bridge_scheduling"]}; {r["bridge_stalls"]} stalls past a whole period, the '
              f'longest {r["bridge_longest_stall_periods"]:g} periods')
        print(f'driver: {r["driver_commands"]} commands, gaps us {r["driver_gap_us"]}, '
              f'periods without a command {100 * r["driver_periods_without_command_fraction"]:.3f} %')
        print(f'tdpa: energy {r["tdpa_energy_mj"]} mJ, dissipated {r["tdpa_dissipated_mj"]} mJ;'
              f' plant late {r.get("plant_cycles_late_command")}, held {r.get("plant_cycles_held")}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
