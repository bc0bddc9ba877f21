"""Executor benchmark: LeanExecutor vs rclpy's SingleThreadedExecutor (and EventsExecutor,
``--executors lean single events``), two processes, Fast DDS.

(a) lockstep: a "plant" process publishes ``state`` k (JointState, 3 joints) and publishes k+1
    only when the ``command`` answering k arrives from a "controller" process; steps/s and
    round-trip time.
(b) realtime: the plant publishes ``state`` from a 1 kHz wall (steady) timer, stamped with the
    wall clock; the controller echoes each one on ``command``; latency from stamp to echo
    received (median, p99, max), timer lateness, and the fraction of late cycles: echo more
    than one period after its stamp, never echoed, or timer slot skipped.

(c) timer precision: one process, LeanExecutor, nothing but a 1 kHz timer: rcl steady timer
    with the kernel's 50 us timer slack and with 1 us, `DeadlineTimer` without and with a
    100 us busy wait; lateness behind the timer's grid.

Both processes use the executor under test; the controller reads the state by name and
writes the command with ``backhoe_dob.nodes.ros_util`` as the real nodes do. A third realtime
row drives the plant from a `DeadlineTimer` with a 100 us busy wait. Each duration is split
into ``--rounds`` runs that alternate the executors, so load from other work on a shared
machine falls on all rows alike; the load average is printed with the table.

Usage (from the repository root, with PYTHONPATH=. AMENT_PREFIX_PATH=.venv
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST)::

    .venv/bin/python bench/bench_executor.py            # (a) 10 s, (b) 20 s, (c) 5 s per row
    .venv/bin/python bench/bench_executor.py --lockstep-sec 5 --realtime-sec 10 --domain 150
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

import numpy as np  # noqa: E402

JOINTS = ['swing', 'boom', 'arm']
PERIOD_NS = 1_000_000


# -- roles (each runs in its own process) --------------------------------------------------

def _node(name: str):
    from rclpy.node import Node
    return Node(name)


class _TimedSpinOnce:
    """An EventsExecutor whose ``spin_once()`` always has a timeout: without one it deadlocks
    on the pinned rclpy (runtime.EVENTS_SPIN_SLICE_S); with one it is a plain deadline, no
    extra entity (unlike rclpy's Python executors, whose rcl timer per call would cost)."""

    def __init__(self, exe) -> None:
        self._exe = exe

    def spin_once(self, timeout_sec: float | None = None) -> None:
        from backhoe_dob.nodes.runtime import EVENTS_SPIN_SLICE_S
        self._exe.spin_once(EVENTS_SPIN_SLICE_S if timeout_sec is None else timeout_sec)

    def __getattr__(self, name: str):
        return getattr(self._exe, name)


def _make_executor(node, kind: str):
    from backhoe_dob.nodes.runtime import make_executor
    exe = make_executor(node, kind)
    return _TimedSpinOnce(exe) if kind == 'events' else exe


def _wait_matched(exe, pub, sub, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    while pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1:
        if time.monotonic() > end:
            raise RuntimeError('peer not discovered')
        exe.spin_once(timeout_sec=0.05)


def _stats_ms(values_ns: np.ndarray) -> dict:
    if len(values_ns) == 0:
        return {'median': float('nan'), 'p99': float('nan'), 'max': float('nan')}
    return {'median': float(np.median(values_ns)) / 1e6,
            'p99': float(np.percentile(values_ns, 99)) / 1e6,
            'max': float(np.max(values_ns)) / 1e6}


def role_controller(kind: str) -> None:
    """Answer each ``state`` with a ``command`` of the same stamp (effort = -K q)."""
    import rclpy
    from sensor_msgs.msg import JointState

    from backhoe_dob.nodes.ros_util import (
        arrays_to_joint_state, COMMAND_QOS, joint_state_to_arrays, STATE_QOS, stamp_to_ns)
    from backhoe_dob.nodes.runtime import spin

    rclpy.init()
    node = _node('bench_controller')
    out = JointState()
    pub = node.create_publisher(JointState, 'command', COMMAND_QOS)

    def on_state(msg):
        q, v = joint_state_to_arrays(msg, JOINTS)
        pub.publish(arrays_to_joint_state(JOINTS, stamp_to_ns(msg.header.stamp),
                                          effort=-10.0 * q - v, msg=out))

    node.create_subscription(JointState, 'state', on_state, STATE_QOS)
    print('ready', flush=True)
    try:
        spin(node, executor=kind)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def role_lockstep(kind: str, seconds: float) -> dict:
    """Plant side of (a): next state only when the command for the current one arrived."""
    import rclpy
    from sensor_msgs.msg import JointState

    from backhoe_dob.nodes.ros_util import (
        arrays_to_joint_state, COMMAND_QOS, STATE_QOS, stamp_to_ns)
    from backhoe_dob.nodes.runtime import create_wall_timer

    rclpy.init()
    node = _node('bench_plant')
    exe = _make_executor(node, kind)
    pub = node.create_publisher(JointState, 'state', STATE_QOS)
    capacity = int(seconds * 20_000) + 1000
    rtt = np.zeros(capacity, np.int64)
    st = {'k': 0, 'sent_ns': 0, 'done': 0, 'measuring': False}
    out = JointState()
    q = np.zeros(3)
    v = np.zeros(3)

    def send():
        st['k'] += 1
        q[:] = (0.001 * st['k'], 0.2, 0.3)
        st['sent_ns'] = time.monotonic_ns()
        pub.publish(arrays_to_joint_state(JOINTS, st['k'], position=q, velocity=v, msg=out))

    def on_command(msg):
        if stamp_to_ns(msg.header.stamp) != st['k']:
            return  # answer to a resent state already answered
        if st['measuring'] and st['done'] < capacity:
            rtt[st['done']] = time.monotonic_ns() - st['sent_ns']
            st['done'] += 1
        send()

    sub = node.create_subscription(JointState, 'command', on_command, COMMAND_QOS)
    _wait_matched(exe, pub, sub)
    resends = [0]

    def watchdog():  # resend a state lost while discovery completes; also bounds spin_once
        if time.monotonic_ns() - st['sent_ns'] > 100_000_000:
            st['k'] -= 1
            send()
            resends[0] += 1

    create_wall_timer(node, 0.1, watchdog)
    send()
    warm_end = time.monotonic() + 1.0
    while time.monotonic() < warm_end:
        exe.spin_once()
    st['measuring'] = True
    cpu0, t0 = os.times(), time.perf_counter()
    end = time.monotonic() + seconds
    # spin_once() without timeout, as spin() does: rclpy's executor makes an rcl timer for
    # every call with a timeout, which would penalise it unfairly
    while time.monotonic() < end:
        exe.spin_once()
    elapsed = time.perf_counter() - t0
    cpu1 = os.times()
    exe.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    n = st['done']
    return {'elapsed': elapsed, 'steps': n, 'resends': resends[0], 'rtt_ns': rtt[:n].tolist(),
            'cpu_s': cpu1.user + cpu1.system - cpu0.user - cpu0.system}


def role_realtime(kind: str, seconds: float, timer: str) -> dict:
    """Plant side of (b): 1 kHz wall timer publishing stamped states, echo latency."""
    import rclpy
    from sensor_msgs.msg import JointState

    from backhoe_dob.nodes.ros_util import (
        arrays_to_joint_state, COMMAND_QOS, STATE_QOS, stamp_to_ns)
    from backhoe_dob.nodes.runtime import create_wall_timer

    rclpy.init()
    node = _node('bench_plant')
    exe = _make_executor(node, kind)
    pub = node.create_publisher(JointState, 'state', STATE_QOS)
    capacity = int(seconds * 1000) + 2000
    stamps = np.zeros(capacity, np.int64)  # wall-clock stamp of each published cycle
    echoed = np.full(capacity, -1, np.int64)  # stamp -> echo latency (ns), -1 if none
    lateness = np.zeros(capacity, np.int64)  # timer lateness behind its grid (ns)
    index_of: dict[int, int] = {}
    st = {'n': 0, 'measuring': False, 'first_due': 0, 'last_slot': -1, 'missed': 0}
    out = JointState()
    q = np.zeros(3)
    v = np.zeros(3)

    def on_tick():
        now_mono = time.monotonic_ns()
        slot = (now_mono - st['first_due']) // PERIOD_NS
        if st['measuring'] and st['n'] < capacity:
            if st['last_slot'] >= 0:
                st['missed'] += max(0, slot - st['last_slot'] - 1)
            st['last_slot'] = slot
            i = st['n']
            lateness[i] = now_mono - (st['first_due'] + slot * PERIOD_NS)
            stamp = time.time_ns()
            stamps[i] = stamp
            index_of[stamp] = i
            st['n'] = i + 1
        else:
            stamp = time.time_ns()
        q[0] = 1e-3 * slot
        pub.publish(arrays_to_joint_state(JOINTS, stamp, position=q, velocity=v, msg=out))

    def on_command(msg):
        received = time.time_ns()
        i = index_of.pop(stamp_to_ns(msg.header.stamp), None)
        if i is not None:
            echoed[i] = received - stamps[i]

    sub = node.create_subscription(JointState, 'command', on_command, COMMAND_QOS)
    _wait_matched(exe, pub, sub)
    if timer == 'deadline':
        tmr = exe.create_deadline_timer(PERIOD_NS * 1e-9, on_tick, busy_wait_sec=100e-6)
        st['first_due'] = tmr.next_ns
    else:
        tmr = create_wall_timer(node, PERIOD_NS * 1e-9, on_tick)
        st['first_due'] = time.monotonic_ns() + tmr.time_until_next_call()
    warm_end = time.monotonic() + 1.0
    while time.monotonic() < warm_end:
        exe.spin_once()
    st['measuring'] = True
    cpu0, t0 = os.times(), time.perf_counter()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        exe.spin_once()  # the 1 kHz timer bounds the wait
    st['measuring'] = False
    elapsed = time.perf_counter() - t0
    cpu1 = os.times()
    grace = time.monotonic() + 0.2  # let the last echoes in
    while time.monotonic() < grace:
        exe.spin_once(timeout_sec=0.05)
    exe.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    n = st['n']
    return {'elapsed': elapsed, 'cycles': n, 'missed_slots': st['missed'],
            'echo_ns': echoed[:n].tolist(), 'tick_late_ns': lateness[:n].tolist(),
            'cpu_s': cpu1.user + cpu1.system - cpu0.user - cpu0.system}


def role_timer(seconds: float, timer: str, slack_ns: int, busy_us: float) -> dict:
    """(c) One process, LeanExecutor, nothing but a 1 kHz timer: how late does it fire?"""
    import rclpy

    from backhoe_dob.nodes.runtime import create_wall_timer
    from backhoe_dob.nodes.lean_executor import LeanExecutor

    rclpy.init()
    node = _node('bench_timer')
    exe = LeanExecutor(node, timer_slack_ns=slack_ns if slack_ns > 0 else None)
    capacity = int(seconds * 1000) + 2000
    lateness = np.zeros(capacity, np.int64)
    st = {'n': 0, 'first_due': 0, 'last_slot': -1, 'missed': 0, 'measuring': False}

    def on_tick():
        now = time.monotonic_ns()
        slot = (now - st['first_due']) // PERIOD_NS
        if st['measuring'] and st['n'] < capacity:
            if st['last_slot'] >= 0:
                st['missed'] += max(0, slot - st['last_slot'] - 1)
            st['last_slot'] = slot
            lateness[st['n']] = now - (st['first_due'] + slot * PERIOD_NS)
            st['n'] += 1

    if timer == 'deadline':
        tmr = exe.create_deadline_timer(PERIOD_NS * 1e-9, on_tick, busy_wait_sec=busy_us * 1e-6)
        st['first_due'] = tmr.next_ns
    else:
        tmr = create_wall_timer(node, PERIOD_NS * 1e-9, on_tick)
        st['first_due'] = time.monotonic_ns() + tmr.time_until_next_call()
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        exe.spin_once()
    st['measuring'] = True
    cpu0, t0 = os.times(), time.perf_counter()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        exe.spin_once()
    elapsed = time.perf_counter() - t0
    cpu1 = os.times()
    exe.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return {'elapsed': elapsed, 'cycles': st['n'], 'missed_slots': st['missed'],
            'tick_late_ns': lateness[:st['n']].tolist(),
            'cpu_s': cpu1.user + cpu1.system - cpu0.user - cpu0.system}


# -- orchestration -------------------------------------------------------------------------

def _env(domain: int) -> dict:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join(
        [str(REPO_ROOT)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    return env


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run_pair(domain: int, kind: str, plant_args: list[str], timeout: float) -> dict:
    """Start controller and plant roles on `domain`; return the plant's result."""
    me = [sys.executable, str(Path(__file__).resolve())]
    env = _env(domain)
    controller = subprocess.Popen(me + ['_role', 'controller', kind], env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  start_new_session=True)
    plant = None
    try:
        if controller.stdout.readline().strip() != 'ready':
            raise RuntimeError(f'controller failed: {controller.stderr.read()}')
        plant = subprocess.Popen(me + ['_role', *plant_args, kind], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 start_new_session=True)
        out, err = plant.communicate(timeout=timeout)
        for line in out.splitlines():
            if line.startswith('RESULT '):
                return json.loads(line[len('RESULT '):])
        raise RuntimeError(f'plant gave no result (rc {plant.returncode}):\n{err}')
    finally:
        if plant is not None:
            _stop(plant)
        _stop(controller)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == '_role':
        role, rest = argv[1], argv[2:]
        if role == 'controller':
            role_controller(rest[0])
            return
        if role == 'lockstep':
            result = role_lockstep(rest[1], float(rest[0]))
        elif role == 'timer':
            result = role_timer(float(rest[0]), rest[1], int(rest[2]), float(rest[3]))
        else:
            result = role_realtime(rest[2], float(rest[0]), rest[1])
        print('RESULT ' + json.dumps(result), flush=True)
        return

    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--lockstep-sec', type=float, default=10.0,
                        help='(a) seconds per executor')
    parser.add_argument('--realtime-sec', type=float, default=20.0,
                        help='(b) seconds per executor')
    parser.add_argument('--timer-sec', type=float, default=5.0,
                        help='(c) timer precision, seconds per row; 0 skips it')
    parser.add_argument('--rounds', type=int, default=4,
                        help='split each duration into this many runs, alternating the '
                             'executors, so a shared machine loads them alike')
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 0)),
                        help='ROS domain id of the runs')
    parser.add_argument('--executors', nargs='+', default=['lean', 'single'],
                        choices=['lean', 'single', 'events'])
    parser.add_argument('--no-deadline', action='store_true',
                        help='skip the lean + DeadlineTimer realtime row')
    parser.add_argument('--json', type=Path, help='also write the summary here')
    opts = parser.parse_args(argv)
    rounds = max(1, opts.rounds)
    me = [sys.executable, str(Path(__file__).resolve()), '_role']
    load_before = os.getloadavg()[0]

    lock_rows = {kind: [] for kind in opts.executors}
    rt_rows = {f'{kind}+rcl': (kind, 'rcl') for kind in opts.executors}
    if 'lean' in opts.executors and not opts.no_deadline:
        rt_rows['lean+deadline'] = ('lean', 'deadline')
    rt_runs = {name: [] for name in rt_rows}
    timer_rows = {'rcl, 50 us slack': ['rcl', '0', '0'],
                  'rcl, 1 us slack': ['rcl', '1000', '0'],
                  'deadline, 1 us slack': ['deadline', '1000', '0'],
                  'deadline + 100 us spin': ['deadline', '1000', '100']}
    timer_runs = {name: [] for name in timer_rows}
    for _ in range(rounds):
        for kind in lock_rows:
            lock_rows[kind].append(run_pair(
                opts.domain, kind, ['lockstep', str(opts.lockstep_sec / rounds)],
                opts.lockstep_sec + 60))
        for name, (kind, timer) in rt_rows.items():
            rt_runs[name].append(run_pair(
                opts.domain, kind, ['realtime', str(opts.realtime_sec / rounds), timer],
                opts.realtime_sec + 60))
        if opts.timer_sec > 0:
            for name, args in timer_rows.items():
                out = subprocess.run(me + ['timer', str(opts.timer_sec / rounds), *args],
                                     env=_env(opts.domain), capture_output=True, text=True,
                                     timeout=opts.timer_sec + 60).stdout
                timer_runs[name].append(json.loads(out.split('RESULT ', 1)[1]))
    load_after = os.getloadavg()[0]

    summary = {'load_before': load_before, 'load_after': load_after,
               'lockstep': {}, 'realtime': {}, 'timer': {}}
    for kind, runs in lock_rows.items():
        rtt = np.concatenate([np.asarray(r['rtt_ns'], np.int64) for r in runs])
        elapsed = sum(r['elapsed'] for r in runs)
        summary['lockstep'][kind] = {
            'steps_per_s': len(rtt) / elapsed, 'rtt_ms': _stats_ms(rtt),
            'resends': sum(r['resends'] for r in runs),
            'cpu': sum(r['cpu_s'] for r in runs) / elapsed}
    for name, runs in rt_runs.items():
        echo = np.concatenate([np.asarray(r['echo_ns'], np.int64) for r in runs])
        tick = np.concatenate([np.asarray(r['tick_late_ns'], np.int64) for r in runs])
        missed = sum(r['missed_slots'] for r in runs)
        late = int(np.count_nonzero((echo < 0) | (echo > PERIOD_NS))) + missed
        elapsed = sum(r['elapsed'] for r in runs)
        summary['realtime'][name] = {
            'cycles': len(echo), 'skipped': missed, 'lost': int(np.count_nonzero(echo < 0)),
            'late_fraction': late / (len(echo) + missed), 'echo_ms': _stats_ms(echo[echo >= 0]),
            'tick_late_ms': _stats_ms(tick), 'cpu': sum(r['cpu_s'] for r in runs) / elapsed}
    for name, runs in timer_runs.items():
        if runs:
            tick = np.concatenate([np.asarray(r['tick_late_ns'], np.int64) for r in runs])
            elapsed = sum(r['elapsed'] for r in runs)
            summary['timer'][name] = {
                'late_ms': _stats_ms(tick), 'skipped': sum(r['missed_slots'] for r in runs),
                'cpu': sum(r['cpu_s'] for r in runs) / elapsed}
    _print(summary, opts, rounds)
    if opts.json:
        opts.json.write_text(json.dumps(summary, indent=2))


def _print(summary: dict, opts, rounds: int) -> None:
    print(f'\nExecutor benchmark: {os.cpu_count()} CPUs, load average '
          f'{summary["load_before"]:.2f} before, {summary["load_after"]:.2f} after; '
          f'each row {rounds} interleaved runs; Fast DDS, two processes, JointState with '
          f'{len(JOINTS)} joints\n')
    print(f'(a) lockstep ping-pong, {opts.lockstep_sec:g} s per executor')
    print(f'{"executor":<10} {"steps/s":>8} {"rtt median":>11} {"p99":>8} {"max":>8} '
          f'{"CPU plant":>10}')
    for kind, r in summary['lockstep'].items():
        rtt = r['rtt_ms']
        print(f'{kind:<10} {r["steps_per_s"]:>8.0f} {rtt["median"]:>8.3f} ms '
              f'{rtt["p99"]:>5.3f} ms {rtt["max"]:>5.2f} ms {100 * r["cpu"]:>9.0f}%')
    print(f'\n(b) 1 kHz wall timer -> echo, {opts.realtime_sec:g} s per row; late = echo more '
          'than 1 period after its stamp, lost, or timer slot skipped')
    print(f'{"executor+timer":<16} {"cycles":>7} {"echo median":>12} {"p99":>8} {"max":>9} '
          f'{"late":>8} {"tick late p99":>14} {"skipped":>8} {"CPU plant":>10}')
    for name, r in summary['realtime'].items():
        e, t = r['echo_ms'], r['tick_late_ms']
        print(f'{name:<16} {r["cycles"]:>7} {e["median"]:>9.3f} ms {e["p99"]:>5.3f} ms '
              f'{e["max"]:>6.2f} ms {100 * r["late_fraction"]:>7.2f}% {t["p99"]:>11.3f} ms '
              f'{r["skipped"]:>8} {100 * r["cpu"]:>9.0f}%')
    if summary['timer']:
        print(f'\n(c) 1 kHz timer alone in one process (LeanExecutor), {opts.timer_sec:g} s '
              'per row: lateness behind its grid')
        print(f'{"timer":<24} {"median":>9} {"p99":>9} {"max":>9} {"skipped":>8} {"CPU":>5}')
        for name, r in summary['timer'].items():
            t = r['late_ms']
            print(f'{name:<24} {1e3 * t["median"]:>6.1f} us {1e3 * t["p99"]:>6.1f} us '
                  f'{1e3 * t["max"]:>6.0f} us {r["skipped"]:>8} {100 * r["cpu"]:>4.0f}%')
    cmd = ' '.join(['.venv/bin/python', 'bench/bench_executor.py',
                    f'--lockstep-sec {opts.lockstep_sec:g}',
                    f'--realtime-sec {opts.realtime_sec:g}',
                    f'--timer-sec {opts.timer_sec:g}', f'--rounds {rounds}',
                    f'--domain {opts.domain}'])
    print(f'\nrerun: cd {REPO_ROOT} && PYTHONPATH=. AMENT_PREFIX_PATH=.venv '
          f'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST {cmd}')


if __name__ == '__main__':
    main()
