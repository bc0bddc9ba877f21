"""Frontend benchmark: latency to the haptic bridge and to a WebSocket client, and whether the
gateway slows the control loop.

(a) haptic: this process publishes ``bucket_wrench_estimate`` at 1 kHz (best effort, as the
    observer does), stamped with ``CLOCK_MONOTONIC``; ``haptic_bridge_node`` shapes each one
    and publishes ``haptic/force_feedback`` with the same stamp; latency = receipt here minus
    stamp.
(b) WebSocket: this process publishes ``disturbance_estimate`` (reliable, as the observer)
    and ``bucket_wrench_estimate`` at 1 kHz, stamped the same way; ``frontend_node`` streams
    them at its rate (100 Hz: every 10th message, sent on arrival); a Foxglove WebSocket
    client in another process on loopback reads them; latency = receipt minus stamp (one
    clock: CLOCK_MONOTONIC is system-wide).
(d) rate: the haptic bridge's output rate (``haptic.output_rate``, at least 500/s), idle and
    with estimates at 500 Hz and 1 kHz from this process: messages a second on
    ``haptic/force_feedback`` and ``haptic/joint_feedback``, counted by the bridge (its
    ``diagnostics`` counters, over their receipt times) and by a reader here.  ``--fifo``
    runs the bridge under ``chrt -f 10`` (root) to tell the code's rate from the scheduler's.
(e) passivity (offline, no DDS): the closed teleop loop of ``core.sim.teleop_dig`` for a
    few drags, with and without the passivity guard: the largest share of the rendered force
    along the hand's motion (f · v̂_hand / |f|) and the largest power into the hand.
(c) loop: the four nodes run the dig cycle (i) in realtime mode, where the plant measures the
    latency from each state it publishes to the command answering it (p50/p99 on its final
    ``diagnostics``), and (ii) in lockstep, where sim seconds per wall second show the loop's
    pace; each without, then with the gateway, the haptic bridge and a WebSocket client
    subscribed to everything.

Usage::

    .venv/bin/python bench/bench_frontend.py                    # all, 10 s each
    .venv/bin/python bench/bench_frontend.py --part ws --seconds 20 --domain 180
    .venv/bin/python bench/bench_frontend.py --part rate --seconds 10 --domain 75
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import sys
import time

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))
sys.path.insert(0, str(REPO_ROOT / 'test'))

import numpy as np  # noqa: E402

from rosproc import ProcessSet  # noqa: E402

JOINTS = ['boom', 'stick', 'bucket']


def stats(lat_ns) -> dict:
    a = np.asarray(lat_ns, dtype=float) * 1e-6
    if a.size == 0:
        return {'n': 0}
    return {'n': int(a.size), 'median_ms': float(np.median(a)),
            'p99_ms': float(np.percentile(a, 99)), 'max_ms': float(a.max())}


# -- the estimate source (this process) ------------------------------------------------------
class Source:
    """1 kHz publisher of the estimates, stamped with CLOCK_MONOTONIC, on the lean executor."""

    def __init__(self, domain: int, *, reliable_estimate: bool = True) -> None:
        import rclpy
        from geometry_msgs.msg import WrenchStamped
        from rclpy.context import Context
        from sensor_msgs.msg import JointState

        from backhoe_dob.nodes.ros_util import ESTIMATE_QOS, STATE_QOS
        from backhoe_dob.nodes.lean_executor import LeanExecutor
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('bench_source', context=self.context)
        self.pub_w = self.node.create_publisher(WrenchStamped, 'bucket_wrench_estimate',
                                                ESTIMATE_QOS)
        self.pub_e = self.node.create_publisher(JointState, 'disturbance_estimate',
                                                STATE_QOS if reliable_estimate else ESTIMATE_QOS)
        self.msg_w = WrenchStamped()
        self.msg_w.header.frame_id = 'base_link'
        self.msg_e = JointState()
        self.msg_e.name = JOINTS
        self.msg_e.effort = [50.0, -40.0, 10.0]
        self.exe = LeanExecutor(self.node)
        self.k = 0
        self.haptic_lat: list[int] = []
        self.published = 0

    def on_haptic(self, msg) -> None:
        now = time.monotonic_ns()
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if stamp in self._sent:
            self.haptic_lat.append(now - stamp)

    def listen_haptic(self) -> None:
        from geometry_msgs.msg import WrenchStamped

        from backhoe_dob.nodes.ros_util import ESTIMATE_QOS
        self._sent: set[int] = set()
        self.node.create_subscription(WrenchStamped, 'haptic/force_feedback', self.on_haptic,
                                      ESTIMATE_QOS)

    def tick(self) -> None:
        from backhoe_dob.nodes.ros_util import ns_to_stamp
        now = time.monotonic_ns()
        self.k += 1
        f = 60.0 + 20.0 * np.sin(self.k * 1e-3 * 2 * np.pi)
        ns_to_stamp(now, self.msg_w.header.stamp)
        self.msg_w.wrench.force.x, self.msg_w.wrench.force.z = float(f), float(-0.5 * f)
        ns_to_stamp(now, self.msg_e.header.stamp)
        if hasattr(self, '_sent'):
            self._sent.add(now)
            if len(self._sent) > 20000:
                self._sent = set(sorted(self._sent)[-5000:])
        self.pub_w.publish(self.msg_w)
        self.pub_e.publish(self.msg_e)
        self.published += 1

    def wait_matched(self, counts: dict, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while any(p.get_subscription_count() < n for p, n in counts.items()):
            if time.monotonic() > end:
                raise RuntimeError('subscribers not discovered')
            self.exe.spin_once(0.05)

    def run(self, seconds: float, rate: float = 1000.0) -> None:
        """Publish at ``rate`` Hz (0: publish nothing, only spin) for ``seconds``."""
        timer = (self.exe.create_deadline_timer(1.0 / rate, self.tick, busy_wait_sec=100e-6)
                 if rate > 0 else None)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.exe.spin_once(0.05)
        if timer is not None:
            self.exe.destroy_deadline_timer(timer)
        drain = time.monotonic() + 0.2
        while time.monotonic() < drain:
            self.exe.spin_once(0.02)

    def close(self) -> None:
        import rclpy
        self.exe.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


# -- WebSocket client role (own process) -----------------------------------------------------
def ws_client_main(url: str, seconds: float, topics: list[str], warmup: float) -> None:
    from backhoe_dob.commands.frontend import FoxgloveClient
    lat: dict[str, list[int]] = {t: [] for t in topics}
    with FoxgloveClient(url, timeout=20) as c:
        c.subscribe(*[t for t in c.channels if t in topics or topics == ['*']])
        print('subscribed', flush=True)
        first = time.monotonic() + 30
        while c.receive(0.5) is None and time.monotonic() < first:
            pass  # the measurement starts with the first message
        start = time.monotonic()
        end = start + warmup + seconds
        while time.monotonic() < end:
            got = c.receive(0.2, raw=True)
            now = time.monotonic_ns()
            if got is None or time.monotonic() < start + warmup:
                continue
            topic, log_time, _ = got
            if topic in lat:
                lat[topic].append(now - log_time)
    print(json.dumps({t: stats(v) for t, v in lat.items()}), flush=True)


def start_ws_client(procs: ProcessSet, url: str, seconds: float, topics: list[str],
                    warmup: float = 1.0):
    return procs.start_script(__file__, '--ws-client', url, '--seconds', str(seconds),
                              '--topics', ','.join(topics), '--warmup', str(warmup),
                              name='ws_client')


def start_gateway(procs: ProcessSet):
    gw = procs.start_module('backhoe_dob.nodes.frontend_node', '--ros-args',
                            '-p', 'frontend.port:=0', '-p', 'frontend.http_port:=-1',
                            name='frontend')
    m = gw.wait_for_line(r'frontend ready: ws://127\.0\.0\.1:(\d+)', stream='any', timeout=30)
    return gw, f'ws://127.0.0.1:{m.group(1)}'


# -- parts -------------------------------------------------------------------------------------
def part_haptic(domain: int, seconds: float, log_dir: Path) -> dict:
    with ProcessSet(log_dir / 'haptic', domain_id=domain) as procs:
        bridge = procs.start_module('backhoe_dob.nodes.haptic_bridge_node', name='haptic')
        bridge.wait_for_line('haptic bridge ready', stream='any', timeout=30)
        src = Source(domain)
        try:
            src.listen_haptic()  # the bridge reads the estimate only while this listens
            src.wait_matched({src.pub_w: 1})
            src.run(1.0)
            src.haptic_lat.clear()
            src.run(seconds)
        finally:
            src.close()
    return stats(src.haptic_lat)


def part_rate(domain: int, seconds: float, log_dir: Path, fifo: bool = False) -> dict:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    keys = {'force': 'forces_published', 'joints': 'joint_feedback_published'}
    out = {}
    with ProcessSet(log_dir / 'rate', domain_id=domain) as procs:
        cmd = [sys.executable, '-m', 'backhoe_dob.nodes.haptic_bridge_node']
        bridge = procs.start(['chrt', '-f', '10', *cmd] if fifo else cmd, name='haptic')
        bridge.wait_for_line('haptic bridge ready', stream='any', timeout=30)
        src = Source(domain)
        got = {'force': 0, 'joints': 0}
        diag: list[tuple[float, dict]] = []

        def on_diag(msg):
            for st in msg.status:
                if st.name.endswith('haptic_bridge_node'):
                    diag.append((time.monotonic(), {kv.key: kv.value for kv in st.values}))
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
        node = src.node
        node.create_subscription(WrenchStamped, 'haptic/force_feedback',
                                 lambda _m: got.__setitem__('force', got['force'] + 1), deep)
        node.create_subscription(JointState, 'haptic/joint_feedback',
                                 lambda _m: got.__setitem__('joints', got['joints'] + 1), deep)
        node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 10)
        try:
            src.wait_matched({src.pub_w: 1, src.pub_e: 1})
            for rate in (0.0, 500.0, 1000.0):
                src.run(1.0, rate)  # settle
                before, sent = dict(got), src.published
                t0 = time.monotonic()
                src.run(seconds, rate)
                t1 = time.monotonic()
                # the bridge's counters: first and last diagnostics (1 Hz) of the window
                window = [d for d in diag if t0 <= d[0] <= t1]
                (ta, da), (tb, db) = window[0], window[-1]
                row = {}
                for ch, key in keys.items():
                    row[f'{ch}_bridge_per_s'] = (int(db.get(key, 0)) - int(da.get(key, 0))) \
                        / (tb - ta)
                    row[f'{ch}_received_per_s'] = (got[ch] - before[ch]) / (t1 - t0)
                row['source_per_s'] = (src.published - sent) / (t1 - t0)
                row['timer_per_s'] = (int(db.get('ticks', 0)) - int(da.get('ticks', 0))) \
                    / (tb - ta)
                out[f'{rate:g} Hz in'] = row
        finally:
            src.close()
    return out


#: (label, preset, soil overrides, twist): drags from 15 cm deep in the soil.
PASSIVITY_CASES = (
    ('drag towards the machine, default soil', None, {}, (-0.3, -0.05, 0.0)),
    ('hard cut (k_p k_s = 7,600 N/m²), back and down', None,
     {'soil.k_p': 1.96, 'soil.k_s': 3885.0, 'soil.eps': 3966.0, 'soil.mu': 0.38,
      'soil.pressure_force': 29.8, 'soil.beta': 0.42}, (-0.112, -0.112, 0.123)),
    ('downward drag, tuned-mismatch (model 10 % light)', 'tuned-mismatch', {},
     (0.0, -0.2, 0.0)),
    ('upward drag, tuned-mismatch', 'tuned-mismatch', {}, (0.0, 0.25, 0.0)),
)


def part_passivity(seconds: float) -> dict:
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.operator.haptic import TOUCH_AXIS_MAP
    from backhoe_dob.core.sim.teleop_dig import teleop_dig
    A = np.reshape(TOUCH_AXIS_MAP, (3, 3))
    out = {}
    for label, preset, soil, twist in PASSIVITY_CASES:
        cfg = load_config(preset=preset, overrides=soil)
        v_hand = A @ [twist[0], 0.0, twist[1]]
        v_hat = v_hand / np.linalg.norm(v_hand)
        for guard in (False, True):
            share, power = -np.inf, -np.inf
            for step in teleop_dig(cfg, twist, (1.5, -0.15, -2.618), seconds, guard=guard):
                f = np.linalg.norm(step.f)
                power = max(power, float(step.f @ v_hand))
                if f > 0:
                    share = max(share, float(step.f @ v_hat) / f)
            out[f'{label} | {"guarded" if guard else "unguarded"}'] = {
                'max_share': share, 'max_power_w': power}
    return out


def part_ws(domain: int, seconds: float, log_dir: Path) -> dict:
    with ProcessSet(log_dir / 'ws', domain_id=domain) as procs:
        _, url = start_gateway(procs)
        client = start_ws_client(procs, url, seconds,
                                 ['disturbance_estimate', 'bucket_wrench_estimate'])
        client.wait_for_line('subscribed', timeout=30)
        src = Source(domain)
        try:
            # the gateway reads the estimates only while a client listens
            src.wait_matched({src.pub_w: 1, src.pub_e: 1})
            src.run(seconds + 1.5)
        finally:
            src.close()
        client.wait(30)
        return json.loads(client.stdout().strip().splitlines()[-1])


def _run_graph(domain: int, mode: str, seconds: float, with_gateway: bool, log_dir: Path
               ) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rosgraph_msgs.msg import Clock

    from backhoe_dob.nodes.ros_util import CLOCK_QOS
    from backhoe_dob.nodes.lean_executor import LeanExecutor
    tag = f'{mode}_{"gw" if with_gateway else "plain"}'
    with ProcessSet(log_dir / tag, domain_id=domain) as procs:
        args = ('--ros-args', '-p', f'mode:={mode}')
        for name in ('trajectory', 'controller', 'observer'):
            procs.start_module(f'backhoe_dob.nodes.{name}_node', *args, name=name)
        client = None
        if with_gateway:
            procs.start_module('backhoe_dob.nodes.haptic_bridge_node', *args, name='haptic')
            _, url = start_gateway(procs)
            client = start_ws_client(procs, url, seconds + 30, ['*'], warmup=0.0)
            client.wait_for_line('subscribed', timeout=30)
        procs.procs[1].wait_for_line('reference received', stream='any', timeout=30)
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        node = rclpy.create_node('bench_watch', context=context)
        final: dict = {}
        clock = {'first': None, 'last': None}

        def on_diag(msg):
            for st in msg.status:
                if st.name.endswith('plant_node'):
                    final.update({kv.key: kv.value for kv in st.values})
                    final['message'] = st.message

        def on_clock(msg):
            t = msg.clock.sec + msg.clock.nanosec * 1e-9
            now = time.monotonic()
            if clock['first'] is None and t > 0:
                clock['first'] = (now, t)
            clock['last'] = (now, t)

        node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 10)
        node.create_subscription(Clock, 'clock', on_clock, CLOCK_QOS)
        exe = LeanExecutor(node)
        plant = procs.start_module('backhoe_dob.nodes.plant_node', *args,
                                   '-p', f'duration:={seconds}', '-p', 'exit_when_done:=true',
                                   name='plant')
        end = time.monotonic() + 30 + 6 * seconds
        try:
            while plant.returncode is None and time.monotonic() < end:
                exe.spin_once(0.05)
                if (mode == 'realtime' and clock['first'] is None
                        and time.monotonic() > end - 6 * seconds - 20):
                    break  # the realtime plant never started
            drain = time.monotonic() + 1.0
            while time.monotonic() < drain:
                exe.spin_once(0.05)
        finally:
            exe.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=context)
    out = {'done': final.get('message', '').startswith('done')}
    if clock['first'] and clock['last'] and clock['last'][0] > clock['first'][0]:
        out['sim_per_wall'] = ((clock['last'][1] - clock['first'][1])
                               / (clock['last'][0] - clock['first'][0]))
    for key in ('latency_ms_p50', 'latency_ms_p99', 'cycles_late_command', 'cycles_held',
                'states_published'):
        if key in final:
            out[key] = float(final[key])
    return out


def part_loop(domain: int, seconds: float, log_dir: Path) -> dict:
    res = {}
    for mode in ('realtime', 'lockstep'):
        for gw in (False, True):
            res[f'{mode}/{"with" if gw else "without"} gateway'] = _run_graph(
                domain, mode, seconds, gw, log_dir)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--part', choices=('haptic', 'ws', 'rate', 'passivity', 'loop', 'all'),
                    default='all')
    ap.add_argument('--seconds', type=float, default=10.0, help='measuring time per part [s]')
    ap.add_argument('--domain', type=int, default=180, help='ROS_DOMAIN_ID to use')
    ap.add_argument('--json', action='store_true', help='print one JSON object')
    ap.add_argument('--fifo', action='store_true',
                    help='rate: run the haptic bridge under chrt -f 10 (needs root)')
    ap.add_argument('--ws-client', metavar='URL', help=argparse.SUPPRESS)
    ap.add_argument('--topics', default='*', help=argparse.SUPPRESS)
    ap.add_argument('--warmup', type=float, default=1.0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.ws_client:
        ws_client_main(args.ws_client, args.seconds, args.topics.split(','), args.warmup)
        return 0
    log_dir = Path(os.environ.get('TMPDIR', '/tmp')) / f'bench_frontend_{os.getpid()}'
    out: dict = {}
    if args.part in ('haptic', 'all'):
        out['haptic'] = part_haptic(args.domain, args.seconds, log_dir)
    if args.part in ('ws', 'all'):
        out['ws'] = part_ws(args.domain, args.seconds, log_dir)
    if args.part in ('rate', 'all'):
        out['rate'] = part_rate(args.domain, args.seconds, log_dir, args.fifo)
    if args.part in ('passivity', 'all'):
        out['passivity'] = part_passivity(min(args.seconds, 0.5))
    if args.part in ('loop', 'all'):
        out['loop'] = part_loop(args.domain, args.seconds, log_dir)
    if args.json:
        print(json.dumps(out))
        return 0
    print(f'frontend latency, {args.seconds:g} s per part, 1 kHz source (logs in {log_dir})')
    print(f'{"path":58s} {"n":>6s} {"median ms":>10s} {"p99 ms":>8s} {"max ms":>8s}')

    def row(label, s):
        if s.get('n'):
            print(f'{label:58s} {s["n"]:6d} {s["median_ms"]:10.3f} {s["p99_ms"]:8.3f} '
                  f'{s["max_ms"]:8.3f}')
        else:
            print(f'{label:58s} {"-":>6s}')
    if 'haptic' in out:
        row('(a) bucket_wrench_estimate -> haptic/force_feedback', out['haptic'])
    if 'ws' in out:
        row('(b) disturbance_estimate -> WebSocket client (100 Hz)',
            out['ws'].get('disturbance_estimate', {}))
        row('(b) bucket_wrench_estimate -> WebSocket client (100 Hz)',
            out['ws'].get('bucket_wrench_estimate', {}))
    if 'rate' in out:
        print()
        print(f'{"haptic output rate [msg/s] (goal >= 500)":30s} {"sent":>5s} {"timer":>6s} '
              f'{"force (bridge)":>15s} {"force (read)":>13s} {"joints (bridge)":>16s} '
              f'{"joints (read)":>14s}')
        for label, r in out['rate'].items():
            print(f'{"estimates " + label:30s} {r["source_per_s"]:5.0f} {r["timer_per_s"]:6.0f} '
                  f'{r["force_bridge_per_s"]:15.0f} {r["force_received_per_s"]:13.0f} '
                  f'{r["joints_bridge_per_s"]:16.0f} {r["joints_received_per_s"]:14.0f}')
    if 'passivity' in out:
        print()
        print(f'{"closed teleop loop, 0.5 s from rest (Touch map)":62s} '
              f'{"max share along hand":>21s} {"max power W":>12s}')
        for label, r in out['passivity'].items():
            print(f'{label:62s} {100 * r["max_share"]:20.1f}% {r["max_power_w"]:12.2e}')
    if 'loop' in out:
        print()
        print(f'{"control loop":34s} {"state->command p50 ms":>22s} {"p99 ms":>8s} '
              f'{"late":>6s} {"held":>6s} {"sim s / wall s":>15s}')
        for label, r in out['loop'].items():
            p50 = f'{r["latency_ms_p50"]:.3f}' if 'latency_ms_p50' in r else '-'
            p99 = f'{r["latency_ms_p99"]:.3f}' if 'latency_ms_p99' in r else '-'
            late = f'{r.get("cycles_late_command", 0):.0f}' if label.startswith('real') else '-'
            held = f'{r.get("cycles_held", 0):.0f}' if label.startswith('real') else '-'
            pace = f'{r["sim_per_wall"]:.3f}' if 'sim_per_wall' in r else 'did not run'
            print(f'{label:34s} {p50:>22s} {p99:>8s} {late:>6s} {held:>6s} {pace:>15s}')
    print(f'\nrerun: .venv/bin/python bench/bench_frontend.py --part {args.part} '
          f'--seconds {args.seconds:g} --domain {args.domain}{" --fifo" if args.fifo else ""}'
          f'\nload average: {Path("/proc/loadavg").read_text().strip()}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
