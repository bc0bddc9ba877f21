"""The bilateral haptic loop across hosts: the real haptic bridge over real DDS, its machine
end behind ``test/net/wire.py``'s delay, jitter and loss.

Hosts (``test/net/netlab.py``): ``station`` runs the haptic bridge (forcedimension device
loop at 1 kHz, bilateral position teleop at 500 Hz, 10 m/m, 3 N) and the virtual operator
of ``test/haptic_loop.py`` (its driver topics stay on the station); ``machine`` runs the
virtual stiff soil contact, which integrates ``teleop/bucket_twist`` and answers with
``bucket_wrench_estimate``.  The machine's link is a `netlab.WireLink`: every frame, both
ways, is held RTT/2 plus a uniform jitter of up to 10 % of that, and dropped with
probability ``loss`` (discovery included: the wire is set before anything starts).  The
contact adds no delay of its own (``--delay-ms 0``).  Environment as ``bench_net.py``
(``test.net.NetGraph``): Fast DDS over UDPv4 only, SUBNET discovery, the link profile
``config/fastdds_across_hosts.xml``.  A watcher on the station (this file, ``--watch``)
prints the bridge's ``diagnostics`` (once a second).

Order: bridge, watcher and contact; once the bridge takes the contact's wrenches ("link
up": discovery across the link, sometimes ~3 s, a newcomer then waiting for the peer's
periodic announcement) and, with loss, ``SETTLE_S`` more (the twist path's discovery can
be repaired later than the wrench path's: a lost discovery datagram waits for the next
1 s heartbeat), the operator for ``--seconds``; then the contact is stopped and both
series are judged by ``haptic_loop.figures`` with ``bench/bench_passivity.py``'s
definitions: least exact energy of the held force [mJ] (passive: >= 0), largest distance
of the device from where the operator aims it [mm], settling time after first contact
('sustained': still oscillating in the last 0.5 s), the device's peak-to-peak over the
last second [mm] (``haptic_loop.tail_swing``: a bounce, or a controller's ripple), transparency (RMS rendered - remote
reaction after contact, % of the peak remote force) and its delay floor (the same for a
rendering that only delays the remote reaction by RTT/2 and clips it to 3 N).

Columns on the loop itself: the bucket's first motion after the operator's start [ms]
(the twist path: RTT/2 and a few ms), the bridge's timer ticks per second of the run (of
500) and its bilateral engagements (1; each more is a gap of over
``haptic.bilateral_timeout`` in the device's state: the bridge restarts from the device's
pose there and the bucket keeps the offset, in position mode, for the rest of the run),
wrenches it took per second (of the contact's 500, best effort and newest only: a busy
bridge, loss, and frames the jitter reorders take fewer), its device loop's periods met
[%], the operator's and the contact's 99th-percentile tick [ms] (1 kHz), the wire's
frames and drops.  A row is flagged ``starved`` (more than one engagement: the CPU, not
the link, decided the run), ``busy`` (one engagement but under 450 ticks/s: the loop ran
short of CPU) or ``twist late`` (the bucket moved more than 50 ms after RTT/2: the twist
path was not up when the operator started, or the CPU held it); with ``--tries N`` a
starved or twist-late row runs again, up to N times, and the table says which try it shows.
With ``--one-host`` (and RTT 0 among ``--rtt``) the same processes also run all in the
station, without a wire, loss 0: the rows to read the split ones against.

Priorities: bridge (``realtime_priority``), operator and contact SCHED_FIFO 40; the wire 50
and the watcher 45 (once it is up), above the loop, since neither stands for something
that competes with it: a network takes no CPU from the hosts, and without RT throttling a
SCHED_OTHER wire is starved by the loop and holds frames hundreds of ms longer than set.

Needs root (network namespaces).  Usage (from the repository root)::

    PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv .venv/bin/python bench/bench_teleop_net.py \\
        [--rtt 0 20 100 200] [--loss 0 0.05] [--modes off sample device] [--seconds 6] \\
        [--one-host] [--tries 1] [--domain 178] [--json FILE] [--logs DIR]
"""
from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parents[1]
for p in (REPO_ROOT, REPO_ROOT / 'test', REPO_ROOT / 'bench'):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import numpy as np  # noqa: E402

import haptic_loop  # noqa: E402
from rosproc import ProcessSet  # noqa: E402
from test.net import NetGraph, netlab  # noqa: E402

MAX_FORCE = 3.0        # haptic.max_force of haptic_loop.BRIDGE_PARAMS
PRIORITY = 40          # SCHED_FIFO of the bridge, the operator and the contact
WIRE_PRIORITY = 50     # of wire.py
WATCH_PRIORITY = 45    # of the diagnostics watcher, once it is up
SETTLE_S = 2.5         # after link up, with loss: two discovery heartbeats and an RTT
BRIDGE = (*haptic_loop.BRIDGE_PARAMS, f'realtime_priority:={PRIORITY}')
#: mode -> its label and the bridge's parameters
MODES = {'off': ('off', ('haptic.passivity:=off',)),
         'sample': ('tdpa sample', ('haptic.passivity:=tdpa', 'haptic.tdpa_observer:=sample')),
         'device': ('tdpa device', ('haptic.passivity:=tdpa', 'haptic.tdpa_observer:=device'))}
MIN_TICKS_PER_S = 450.0   # of the bridge's 500: fewer, the row is 'busy'
LATE_TWIST_MS = 50.0      # bucket lag beyond RTT/2 that marks 'twist late'
RETRY = {'starved', 'twist late'}  # the flags --tries runs a row again for


def watch() -> int:
    """``--watch``, run in the station: print the haptic bridge's diagnostics values as they
    come, one ``diag {json}`` line each, with the receive time ``t`` (CLOCK_MONOTONIC,
    which every namespace shares)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import ExternalShutdownException

    from backhoe_dob.nodes.ros_util import topic_qos

    rclpy.init()
    node = rclpy.create_node('bench_teleop_watch')

    def on_diag(msg) -> None:
        for st in msg.status:
            if st.name.rsplit('/', 1)[-1] == 'haptic_bridge_node':
                values = {kv.key: kv.value for kv in st.values}
                values['t'] = time.monotonic()
                print('diag ' + json.dumps(values, sort_keys=True), flush=True)
    node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, topic_qos('diagnostics'))
    # every thread (Fast DDS's receive threads too) above the loop, but only now: starting
    # up (imports, discovery) at this priority took the bridge's device loop off its periods
    for tid in os.listdir('/proc/self/task'):
        os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(WATCH_PRIORITY))
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return 0


def run_row(domain: int, tmp: Path, rtt_ms: float, loss: float, mode: str, seconds: float,
            *, split: bool = True) -> dict:
    """One run (module docstring, "Order"); its row."""
    station, machine = ('station', 'machine') if split else ('station', 'station')
    row = {'hosts': 'split' if split else 'one host', 'rtt_ms': rtt_ms, 'loss': loss,
           'mode': MODES[mode][0], 'load_avg': [round(x, 2) for x in os.getloadavg()]}
    lab = netlab.Lab(['machine', 'station'] if split else ['station'],
                     wired=['machine'] if split else [])
    procs = ProcessSet(tmp / 'logs', domain_id=domain)
    net = NetGraph(lab, procs, 'subnet')
    op_npz, ct_npz = tmp / 'op.npz', tmp / 'ct.npz'
    try:
        if split:
            wire = lab.wires['machine']
            os.sched_setscheduler(wire.proc.pid, os.SCHED_FIFO, os.sched_param(WIRE_PRIORITY))
            wire.set(delay_ms=rtt_ms / 2, jitter_ms=0.1 * rtt_ms / 2, loss=loss)
        args = [a for p in (*BRIDGE, *MODES[mode][1]) for a in ('-p', p)]
        bridge = net.start_node(station, 'haptic_bridge_node', *args)
        bridge.wait_for_line('haptic bridge ready', stream='any', timeout=30)
        watcher = net.start(station, [sys.executable, __file__, '--watch'],
                            name=f'watch@{station}')
        script = [sys.executable, haptic_loop.__file__]
        # the contact runs until told to stop: long enough for any wait before the run
        contact = net.start(machine, [*script, 'contact', '--seconds', str(seconds + 120),
                                      '--out', str(ct_npz), '--delay-ms', '0',
                                      '--priority', str(PRIORITY)], name=f'contact@{machine}')
        contact.wait_for_line('virtual contact running', timeout=30)
        up = time.monotonic()
        watcher.wait_for_line(r'"wrenches_accepted": "[1-9]', timeout=60)
        row['link_up_s'] = time.monotonic() - up
        if loss > 0:
            time.sleep(SETTLE_S)
        operator = net.start(station, [*script, 'operator', '--seconds', str(seconds),
                                       '--out', str(op_npz), '--priority', str(PRIORITY)],
                             name=f'operator@{station}')
        rc = operator.wait(timeout=seconds + 60)
        if rc != 0:
            raise RuntimeError(f'operator exited {rc}\n{operator.output()}')
        time.sleep(1.2)  # the bridge's diagnostics after the run
        contact.send_signal(signal.SIGINT)
        contact.wait(timeout=20)
        diags = [json.loads(line[5:]) for line in watcher.stdout().splitlines()
                 if line.startswith('diag ')]
        if split:
            row['wire'] = wire.counts()
    except Exception:
        print(procs.output()[-6000:], file=sys.stderr)
        raise
    finally:
        procs.close()
        lab.close()
    run = haptic_loop.figures(op_npz, ct_npz)
    op, ct = np.load(op_npz), np.load(ct_npz)
    moved = ct['t'][ct['x_b'] != 0.0]
    last = diags[-1]
    during = [d for d in diags if op['t'][0] <= d['t'] <= op['t'][-1]]
    row.update(min_observed_mj=run.min_observed * 1e3, min_exact_mj=run.min_energy * 1e3,
               max_excursion_mm=run.max_excursion * 1e3, decay_s=run.decay_time(),
               swing_mm=haptic_loop.tail_swing(run) * 1e3,
               transparency_pct=run.transparency * 100,
               delay_floor_pct=run.delay_floor(rtt_ms / 2e3, MAX_FORCE) * 100,
               contact_at_s=run.contact_at, commands=int(op['commands']),
               bucket_lag_ms=(moved[0] - op['t'][0]) * 1e3 if moved.size else math.nan,
               ticks_per_s=_rate(during, 'ticks'),
               engagements=int(last.get('bilateral_engagements', 0)),
               wrenches_per_s=_rate(during, 'wrenches_accepted'),
               twists_per_s=_rate(during, 'bilateral_twists'),
               device_met_pct=float(last.get('device_met_pct', 'nan')),
               operator_tick_p99_ms=float(np.percentile(np.diff(op['t']), 99) * 1e3),
               contact_tick_p99_ms=float(np.percentile(np.diff(ct['t']), 99) * 1e3),
               bridge_diag={k: v for k, v in last.items()
                            if k.startswith(('device_', 'tdpa_', 'wrenches_', 'bilateral_'))})
    row['flags'] = []
    if row['engagements'] > 1:
        row['flags'].append('starved')
    elif not row['ticks_per_s'] >= MIN_TICKS_PER_S:
        row['flags'].append('busy')
    if not row['bucket_lag_ms'] <= rtt_ms / 2 + LATE_TWIST_MS:
        row['flags'].append('twist late')
    return row


def _rate(diags: list[dict], key: str) -> float:
    """Increase of counter `key` per second between the first and the last of `diags`."""
    if len(diags) < 2:
        return math.nan
    return ((int(diags[-1].get(key, 0)) - int(diags[0].get(key, 0)))
            / (diags[-1]['t'] - diags[0]['t']))


def _uptime() -> str:
    return subprocess.run(['uptime'], capture_output=True, text=True).stdout.strip()


COLUMNS = ('hosts', 'RTT ms', 'loss', 'mode', 'min exact mJ', 'max excursion mm',
           'settles after s', 'last 1 s swing mm', 'transparency %', 'delay floor %', 'link up s', 'bucket lag ms',
           'bridge ticks/s', 'engaged', 'wrenches/s', 'device met %',
           'tick p99 ms op/contact', 'wire frames / dropped', 'flags', 'try', 'load')


def print_table(rows: list[dict]) -> None:
    print('| ' + ' | '.join(COLUMNS) + ' |')
    print('|' + '---|' * len(COLUMNS))
    for r in rows:
        head = f'| {r["hosts"]} | {r["rtt_ms"]:g} | {r["loss"]:.0%} | {r["mode"]} |'
        tail = f' {r["try"]} | {r["load_avg"][0]:.2f} |'
        if 'error' in r:
            print(f'{head} failed: {r["error"]} |' + ' |' * (len(COLUMNS) - 7) + tail)
            continue
        decay = 'sustained' if math.isinf(r['decay_s']) else f'{r["decay_s"]:.2f}'
        w = r.get('wire')
        wire = f'{w["frames"]} / {w["lost"]}' if w else '-'
        print(f'{head} {r["min_exact_mj"]:.4g} | {r["max_excursion_mm"]:.2f} | {decay} | '
              f'{r["swing_mm"]:.2f} | {r["transparency_pct"]:.1f} | {r["delay_floor_pct"]:.1f} | '
              f'{r["link_up_s"]:.1f} | {r["bucket_lag_ms"]:.0f} | {r["ticks_per_s"]:.0f} | '
              f'{r["engagements"]} | {r["wrenches_per_s"]:.0f} | {r["device_met_pct"]:.2f} | '
              f'{r["operator_tick_p99_ms"]:.1f}/{r["contact_tick_p99_ms"]:.1f} | {wire} | '
              f'{", ".join(r["flags"]) or "ok"} |' + tail)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--rtt', type=float, nargs='+', default=[0, 20, 100, 200], metavar='MS')
    p.add_argument('--loss', type=float, nargs='+', default=[0.0, 0.05])
    p.add_argument('--modes', nargs='+', choices=list(MODES), default=list(MODES))
    p.add_argument('--seconds', type=float, default=6.0, help="the operator's run [s]")
    p.add_argument('--one-host', action='store_true',
                   help='also the rows of RTT 0, loss 0 all in one host (no wire)')
    p.add_argument('--tries', type=int, default=1,
                   help='runs of a row at most while it is flagged starved or twist late')
    p.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID') or 178))
    p.add_argument('--json', metavar='FILE', help='also write the rows as JSON')
    p.add_argument('--logs', metavar='DIR', help="keep every run's output and series here")
    p.add_argument('--watch', action='store_true', help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.watch:
        return watch()
    reason = netlab.unavailable()
    if reason:
        print(f'bench_teleop_net: {reason}', file=sys.stderr)
        return 2
    netlab.sweep_leftovers()
    uptime0, t0 = _uptime(), time.monotonic()
    plan = [(True, rtt, loss, mode) for rtt in args.rtt for loss in args.loss
            for mode in args.modes]
    if args.one_host and 0 in args.rtt:
        plan = [(False, 0.0, 0.0, mode) for mode in args.modes] + plan
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix='bench_teleop_net_') as tmp:
        base = Path(args.logs or tmp)
        for i, (split, rtt, loss, mode) in enumerate(plan):
            for n in range(1, args.tries + 1):
                d = base / f'run{i}-{"split" if split else "one"}-{rtt:g}ms-{loss:g}-{mode}-{n}'
                d.mkdir(parents=True, exist_ok=True)
                try:
                    row = run_row(args.domain, d, rtt, loss, mode, args.seconds, split=split)
                except Exception as exc:  # its output is on stderr; the table says which row
                    first = (str(exc).splitlines() or [''])[0][:80]
                    row = {'hosts': 'split' if split else 'one host', 'rtt_ms': rtt,
                           'loss': loss, 'mode': MODES[mode][0],
                           'load_avg': list(os.getloadavg()),
                           'error': f'{type(exc).__name__}: {first}'}
                row['try'] = n
                print(json.dumps(row, default=float), file=sys.stderr, flush=True)
                if 'error' in row or not set(row['flags']) & RETRY:
                    break
            rows.append(row)
    wall = time.monotonic() - t0
    print(f'\nbilateral position teleop across hosts: operator {args.seconds:g} s per run, '
          f'wire delay RTT/2 + up to 10 % jitter each way; {os.cpu_count()} CPUs')
    print_table(rows)
    print(f'\nbefore: {uptime0}\nafter:  {_uptime()}\nwall {wall:.0f} s')
    print('rerun: PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv .venv/bin/python '
          'bench/bench_teleop_net.py ' + ' '.join(sys.argv[1:] if argv is None else argv))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float))
    return 0 if all('error' not in r for r in rows) else 1


if __name__ == '__main__':
    sys.exit(main())
