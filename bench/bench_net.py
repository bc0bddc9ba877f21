"""Across hosts (issue 16): the suite split over network namespaces joined by veth links.

Hosts (``test/net/netlab.py``): ``machine`` (192.0.2.1) runs the plant and a recorder,
``station`` (.2) trajectory, controller and observer; each its own network namespace with
one veth link to a bridge, Fast DDS over UDP only (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``:
namespaces would otherwise share memory, which two machines cannot), SUBNET discovery, and
the link profile ``config/fastdds_across_hosts.xml`` (20 ms heartbeats) unless a row says
``stock``.  The ``one host`` rows run the same processes all in ``machine`` (loopback), in
the same invocation, for ratios.

Rows:

- ``realtime``: 500 Hz and 1 kHz for ``--seconds`` (after 1 s of warm-up).  Latency =
  a state's log time to the log time of the first command with its stamp, both in the
  machine's recorder (so: out over the link, through observer and controller, back):
  median, p99, max, as ``bench/bench_graph.py`` (whose probe is a subscriber in its own
  process, as the recorder here).  Overruns = (late + held cycles) / cycles from the plant's
  final diagnostics.
- ``cut``: a 0.5 s cut of the machine's link in the soil (``blackout``: every frame dropped,
  link up; ``carrier``: its switch port down), ``--repeat`` times per rate: how long after
  the link is back the plant gets commands again (loop back), when the tracking error is
  back within twice its pre-cut peak (error back), longest command gap, held states,
  non-finite commands (goal: back to normal within 1 s, never a non-finite command).
  ``stock`` rows: the same without the profile (Fast DDS's 3 s heartbeat).
- ``wire``: the machine's link through ``test/net/wire.py`` (user-space, the kernel has no
  netem) with delay, loss or reordering at 500 Hz: tracking-error RMS, late cycles, holds.
- ``skew``: 500 Hz with the station's wall clock an hour ahead (libfaketime).
- ``lockstep``: steps per second, split and one host.

Needs root (network namespaces).  Usage (from the repository root)::

    PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv .venv/bin/python bench/bench_net.py \\
        [--rates 500 1000] [--seconds 10] [--repeat 3] [--domain 177] [--json FILE]
        [--only realtime cut wire skew lockstep]
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parents[1]
for p in (REPO_ROOT, REPO_ROOT / 'test', REPO_ROOT / 'bench'):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import numpy as np  # noqa: E402

from bench_graph import _latency  # noqa: E402
from rosproc import ProcessSet  # noqa: E402
from test.net import STATION, NetGraph, netlab, params_file  # noqa: E402
from test.net.measure import bag_rows, fault_metrics  # noqa: E402

TOPICS = ('joint_states', 'effort_command', 'disturbance_estimate', 'disturbance_true',
          'reference_trajectory', 'diagnostics')
WARM = 1.0
CUT_AT = 1.6
CUT_S = 0.5


def _stamp_rows(bag: Path, topic: str) -> list[tuple[int, int]]:
    from bench_graph import _stamp_of
    return [(log, _stamp_of(data)) for log, data in bag_rows(bag, topic)]


def _plant_diag(bag: Path) -> dict:
    """The plant's last diagnostics values in the bag."""
    from backhoe_dob.bag.reader import open_bag

    last = {}
    with open_bag(bag) as b:
        for _, msgtype, _, data in b.messages('diagnostics'):
            for st in b.decode(msgtype, data).status:
                if st.name.rsplit('/', 1)[-1] == 'plant_node':
                    last = {kv.key: kv.value for kv in st.values}
    return last


def _count(values: dict, key: str) -> int:
    try:
        return int(values.get(key, 0))
    except ValueError:
        return 0


class Run:
    """One lab with the split (or one-host) graph on a fresh ROS domain."""

    def __init__(self, domain: int, log_dir: Path, *, split: bool = True,
                 profile: bool = True, wired: bool = False, env=None) -> None:
        self.lab = netlab.Lab(['machine', 'station'], wired=['machine'] if wired else [])
        self.procs = ProcessSet(log_dir / 'logs', domain_id=domain)
        self.net = NetGraph(self.lab, self.procs, 'subnet', profile=profile, env=env)
        self.split, self.log_dir = split, log_dir

    def start(self, duration: float, **params) -> object:
        """Nodes up, recorder matched, gate open; returns the recording."""
        path = params_file(self.log_dir, duration, **params)
        for node in STATION:
            self.net.start_node('station' if self.split else 'machine', node,
                                params_file=path)
        self.net.start_node('machine', 'plant_node', params_file=path)
        return self.net.start_recorder('machine', self.log_dir / 'bag', TOPICS,
                                       need=[t for t in TOPICS if t != 'diagnostics'],
                                       gate=True, timeout=90)

    def close(self) -> None:
        self.procs.close()
        self.lab.close()


def realtime_row(domain: int, tmp: Path, rate: int, seconds: float, *, split: bool = True,
                 env=None, label: str = '') -> dict:
    dt = 1.0 / rate
    load = os.getloadavg()
    run = Run(domain, tmp, split=split, env=env)
    try:
        rec = run.start(WARM + seconds, mode='realtime', dt=dt)
        c0, w0 = run.lab['machine'].counters(), time.monotonic()
        # the last step's stamp, less a margin: a late tick catches up several steps and
        # publishes only the last state, so not every stamp is sent
        last = round((WARM + seconds - 0.1) / dt) * round(dt * 1e9)
        rec.wait_stamps(['joint_states'], last, timeout=60 + 3 * seconds)
        c1, w1 = run.lab['machine'].counters(), time.monotonic()
        time.sleep(0.5)  # the plant's final diagnostics
        rec.close()
    finally:
        run.close()
    bag = tmp / 'bag'
    diag = _plant_diag(bag)
    cycles = round((WARM + seconds) / dt)
    late, held = _count(diag, 'cycles_late_command'), _count(diag, 'cycles_held')
    row = {'row': 'realtime', 'hosts': 'split' if split else 'one host', 'label': label,
           'rate_hz': rate, 'cycles': cycles, 'late': late, 'held': held,
           'overrun_fraction': (late + held) / cycles,
           'plant_p50_ms': float(diag.get('latency_ms_p50', 'nan')),
           'plant_p99_ms': float(diag.get('latency_ms_p99', 'nan')),
           'link_kB_s_out': round((c1['tx_bytes'] - c0['tx_bytes']) / (w1 - w0) / 1e3, 1),
           'link_kB_s_in': round((c1['rx_bytes'] - c0['rx_bytes']) / (w1 - w0) / 1e3, 1),
           'link_pkt_s_out': round((c1['tx_packets'] - c0['tx_packets']) / (w1 - w0)),
           'link_pkt_s_in': round((c1['rx_packets'] - c0['rx_packets']) / (w1 - w0)),
           'load_avg': [round(x, 2) for x in load]}
    row.update(_latency(_stamp_rows(bag, 'joint_states'), _stamp_rows(bag, 'effort_command'),
                        WARM, dt))
    return row


def cut_row(domain: int, tmp: Path, rate: int, kind: str, *, profile: bool = True) -> dict:
    dt = 1.0 / rate
    load = os.getloadavg()
    run = Run(domain, tmp, profile=profile)
    try:
        rec = run.start(60.0, mode='realtime', dt=dt)
        rec.wait_stamps(['joint_states', 'effort_command'], int(CUT_AT * 1e9), timeout=120)
        run.lab.cut('machine', kind)
        cut_ns = time.time_ns()
        time.sleep(CUT_S)
        restore_ns = time.time_ns()
        run.lab.restore('machine')
        restored_ns = time.time_ns()
        stamp = rec.stamps()['joint_states']
        rec.wait_stamps(['joint_states', 'effort_command'], stamp + int(4e9), timeout=120)
        rec.close()
    finally:
        run.close()
    m = fault_metrics(tmp / 'bag', cut_ns, restore_ns, restored_ns)
    return {'row': 'cut', 'kind': kind, 'profile': 'link' if profile else 'stock',
            'rate_hz': rate, **m, 'load_avg': [round(x, 2) for x in load]}


def wire_row(domain: int, tmp: Path, rate: int, settings: dict, seconds: float) -> dict:
    from test.faults import decode_states, held_states, reference_sampler, tracking_error

    dt = 1.0 / rate
    load = os.getloadavg()
    run = Run(domain, tmp, wired=True)
    try:
        if settings:
            run.lab.wires['machine'].set(**settings)
        rec = run.start(WARM + seconds, mode='realtime', dt=dt)
        last = round((WARM + seconds - 0.1) / dt) * round(dt * 1e9)
        rec.wait_stamps(['joint_states'], last, timeout=60 + 3 * seconds)
        time.sleep(0.5)
        rec.close()
        counts = run.lab.wires['machine'].counts()
    finally:
        run.close()
    bag = tmp / 'bag'
    diag = _plant_diag(bag)
    _, states = decode_states(bag_rows(bag, 'joint_states'))
    sampler, start = reference_sampler(bag_rows(bag, 'reference_trajectory'))
    err = tracking_error(states, sampler, start, WARM, WARM + seconds, skip_holds=0.35)
    cycles = round((WARM + seconds) / dt)
    row = {'row': 'wire', 'settings': settings, 'rate_hz': rate, 'cycles': cycles,
           'late': _count(diag, 'cycles_late_command'), 'held': _count(diag, 'cycles_held'),
           'held_states': int(held_states(states).sum()),
           'err_rms_mrad': (np.sqrt(np.mean(err ** 2, axis=0)) * 1e3).round(4).tolist(),
           'err_max_mrad': (np.abs(err).max(axis=0) * 1e3).round(3).tolist(),
           'wire': counts, 'load_avg': [round(x, 2) for x in load]}
    row.update(_latency(_stamp_rows(bag, 'joint_states'), _stamp_rows(bag, 'effort_command'),
                        WARM, dt))
    return row


def lockstep_row(domain: int, tmp: Path, seconds: float, *, split: bool) -> dict:
    load = os.getloadavg()
    run = Run(domain, tmp, split=split)
    try:
        rec = run.start(600.0)
        rec.wait_stamps(['joint_states'], int(0.2e9), timeout=90)
        w0, s0 = time.monotonic(), rec.stamps()['joint_states']
        time.sleep(seconds)
        w1, s1 = time.monotonic(), rec.stamps()['joint_states']
        rec.close()
    finally:
        run.close()
    steps = (s1 - s0) * 1e-6  # dt = 1 ms
    return {'row': 'lockstep', 'hosts': 'split' if split else 'one host',
            'steps_per_s': steps / (w1 - w0), 'load_avg': [round(x, 2) for x in load]}


def _f(x, spec='.3f'):
    return format(x, spec) if isinstance(x, (int, float)) and np.isfinite(x) else '-'


def print_table(rows: list[dict]) -> None:
    rt = [r for r in rows if r['row'] == 'realtime']
    if rt:
        print('\nrealtime: latency = state logged at the machine -> its command logged there')
        print(f'{"hosts":9} {"":10} {"rate":>6} {"median ms":>10} {"p99 ms":>8} {"max ms":>8} '
              f'{"plant p50/p99":>14} {"late":>6} {"held":>5} {"overrun":>8} {"load":>5}')
        for r in rt:
            print(f'{r["hosts"]:9} {r["label"]:10} {r["rate_hz"]:>4}Hz '
                  f'{_f(r.get("lat_median_ms")):>10} {_f(r.get("lat_p99_ms")):>8} '
                  f'{_f(r.get("lat_max_ms"), ".2f"):>8} '
                  f'{_f(r["plant_p50_ms"]) + "/" + _f(r["plant_p99_ms"]):>14} {r["late"]:>6} '
                  f'{r["held"]:>5} {r["overrun_fraction"]:>8.2%} {r["load_avg"][0]:>5.2f}')
        print('machine link (split rows): kB/s and packets/s out / in')
        for r in rt:
            if r['hosts'] == 'split':
                print(f'  {r["rate_hz"]:>4} Hz {r["label"]:10} {r["link_kB_s_out"]:>7} / '
                      f'{r["link_kB_s_in"]:<7} kB/s  {r["link_pkt_s_out"]:>6} / '
                      f'{r["link_pkt_s_in"]:<6} packets/s')
    cuts = [r for r in rows if r['row'] == 'cut']
    if cuts:
        print(f'\n{CUT_S} s link cut in the soil (times after the link is back)')
        print(f'{"kind":9} {"profile":7} {"rate":>6} {"loop back s":>11} {"error back s":>12} '
              f'{"cmd gap s":>9} {"held":>5} {"later":>5} {"non-finite":>10} '
              f'{"err peak mrad":>22} {"load":>5}')
        for r in cuts:
            held = round(r['cut_s'] * r['rate_hz'] * r['held_during_cut'])
            print(f'{r["kind"]:9} {r["profile"]:7} {r["rate_hz"]:>4}Hz '
                  f'{_f(r["loop_back_s"]):>11} {_f(r["error_back_s"]):>12} '
                  f'{_f(r["command_gap_s"]):>9} {held:>5} {r["held_states_later"]:>5} '
                  f'{r["nonfinite_commands"]:>10} {str(r["err_peak_mrad"]):>22} '
                  f'{r["load_avg"][0]:>5.2f}')
    wires = [r for r in rows if r['row'] == 'wire']
    if wires:
        print('\nfaults on the machine link (wire.py), realtime')
        print(f'{"settings":45} {"rate":>6} {"p99 ms":>7} {"late":>6} {"held":>5} '
              f'{"err rms mrad":>24} {"load":>5}')
        for r in wires:
            s = ' '.join(f'{k}={v}' for k, v in r['settings'].items()) or 'none'
            print(f'{s:45} {r["rate_hz"]:>4}Hz {_f(r.get("lat_p99_ms")):>7} {r["late"]:>6} '
                  f'{r["held"]:>5} {str(r["err_rms_mrad"]):>24} {r["load_avg"][0]:>5.2f}')
    lock = [r for r in rows if r['row'] == 'lockstep']
    if lock:
        print('\nlockstep, 1 kHz')
        for r in lock:
            print(f'{r["hosts"]:9} {r["steps_per_s"]:>8.0f} steps/s   load '
                  f'{r["load_avg"][0]:.2f}')


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--rates', type=int, nargs='+', default=[500, 1000], metavar='HZ')
    p.add_argument('--seconds', type=float, default=10.0, help='realtime run per row [s]')
    p.add_argument('--repeat', type=int, default=2, help='cuts per rate and kind')
    p.add_argument('--only', nargs='+', default=['realtime', 'cut', 'wire', 'skew',
                                                 'lockstep'])
    p.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID') or 177))
    p.add_argument('--json', metavar='FILE', help='also write the rows as JSON')
    args = p.parse_args(argv)
    reason = netlab.unavailable()
    if reason:
        print(f'bench_net: {reason}', file=sys.stderr)
        return 2
    netlab.sweep_leftovers()
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix='bench_net_') as tmp:
        n = iter(range(10_000))

        def d() -> Path:
            path = Path(tmp) / f'run{next(n)}'
            path.mkdir()
            return path

        def add(row: dict) -> None:
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)

        if 'realtime' in args.only:
            for rate in args.rates:
                add(realtime_row(args.domain, d(), rate, args.seconds, split=False))
                add(realtime_row(args.domain, d(), rate, args.seconds))
        if 'skew' in args.only:
            from test.net.test_clock_skew import faketime_env
            add(realtime_row(args.domain, d(), 500, args.seconds, label='station+1h',
                             env={'station': faketime_env(3600.0)}))
        if 'cut' in args.only:
            for rate in args.rates:
                for kind in ('blackout', 'carrier'):
                    for _ in range(args.repeat):
                        add(cut_row(args.domain, d(), rate, kind))
            add(cut_row(args.domain, d(), 500, 'blackout', profile=False))
        if 'wire' in args.only:
            for settings in ({}, {'delay_ms': 1.0}, {'delay_ms': 2.0, 'jitter_ms': 1.0},
                             {'loss': 0.05}, {'reorder': 0.1, 'reorder_ms': 2.0}):
                add(wire_row(args.domain, d(), 500, settings, args.seconds))
        if 'lockstep' in args.only:
            add(lockstep_row(args.domain, d(), 10.0, split=False))
            add(lockstep_row(args.domain, d(), 10.0, split=True))
    print_table(rows)
    print(f'\n{os.cpu_count()} CPUs; load average at the start of each row in the last column.'
          '\nrerun: PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv .venv/bin/python '
          'bench/bench_net.py ' + ' '.join(sys.argv[1:] if argv is None else argv))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == '__main__':
    sys.exit(main())
