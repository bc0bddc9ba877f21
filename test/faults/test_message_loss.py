"""Lost and delayed messages between plant and controller: tracking degrades, boundedly, and
the plant says so on ``diagnostics``.

A relay process (``test.faults.RELAY``) sits between the plant and the controller (the
controller's ``joint_states`` and ``effort_command`` are remapped onto ``relay/...``) and
drops a fraction of either stream or delays both by a few milliseconds.  Each condition is
a fresh realtime run (250 Hz: little CPU, so a shared machine's load disturbs it less) over
the same first ``SIM_SECONDS`` of the dig cycle, approach and the first second in the soil;
the position error q - q_d at every state is compared with a run through a relay that passes
everything.  A run in which the plant held (a CPU stall of 50 ms, which these loss rates
cannot cause) is repeated once and the run with fewer holds is kept.
"""
from __future__ import annotations

import sys

import numpy as np
import pytest

from rosproc import ProcessSet  # noqa: I100 - on sys.path via test.faults

from . import (REALTIME_PRIORITY, RELAY, FaultClient, decode_states, held_states,
               realtime_args, reference_sampler, relay_counts, start_graph, tracking_error)

pytestmark = pytest.mark.ros

DT = 0.004
SIM_SECONDS = 3.0
WINDOW = (0.1, SIM_SECONDS)  # s of sim time compared
# A hydraulic hold (more than command_timeout = 50 ms without a command: never from these
# loss rates, 0.2 ** 25 per cycle, but from a CPU stall on a loaded machine) locks the joints
# while the reference moves on; the error is compared outside holds and this long after
# each, and the holds are counted and bounded separately.
HOLD_SETTLE = 0.35  # s: the critically damped error (omega_n 30 rad/s) decays by 1e-3 in it
ATTEMPTS = 2
# states compared, at least: the plant publishes one per tick, and a tick that comes late
# (a busy machine) integrates several periods and publishes one state for them
MIN_SAMPLES = 200
REMAP = ['-r', 'joint_states:=relay/joint_states', '-r', 'effort_command:=relay/effort_command']


def run_through_relay(log_dir, drop_states=0.0, drop_commands=0.0, delay_ms=0.0) -> dict:
    """Realtime runs through the relay (a second one if the first held): errors, plant and
    controller counters of the run with fewer holds."""
    runs = []
    for attempt in range(ATTEMPTS):
        runs.append(_one_run(log_dir / f'attempt{attempt}', drop_states, drop_commands,
                             delay_ms))
        if runs[-1]['held'] == 0:
            break
    best = min(runs, key=lambda r: r['held'])
    best['attempts'] = len(runs)
    return best


def _one_run(log_dir, drop_states, drop_commands, delay_ms) -> dict:
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from backhoe_dob.bag.cdr import decode_joint_states
    from backhoe_dob.nodes.ros_util import STATE_QOS, TRAJECTORY_QOS, publisher_qos

    procs = ProcessSet(log_dir)
    client = None
    try:
        client = FaultClient(procs.domain_id)
        client.watch_diagnostics()
        # a deep reader history: a busy test process must not drop states it then compares
        states = client.record(JointState, 'joint_states', publisher_qos(STATE_QOS))
        ref = client.record(JointTrajectory, 'reference_trajectory', TRAJECTORY_QOS)
        relay = procs.start([sys.executable, '-c', RELAY, str(drop_states), str(drop_commands),
                             str(delay_ms), '7', str(REALTIME_PRIORITY)], name='relay')
        relay.wait_for_line('relay ready')
        # the plant starts once its writer matched the relay, the observer and this client
        # (a reader that sees the writer is not yet seen by it: 80 % of a run's states were
        # lost to the comparison once, on a quiet machine)
        start_graph(procs, *realtime_args(dt=DT), extra={
            'controller_node': REMAP, 'plant_node': ['-p', 'wait_for_subscribers:=3']})
        client.wait_matched()

        def sim_time() -> float:
            if not states:
                return 0.0
            data = states[-1][1]
            return decode_joint_states(data, [0], [len(data)]).stamp_ns[0] * 1e-9
        assert client.spin_until(lambda: sim_time() >= SIM_SECONDS, 90), procs.output()
        at = client.latest('plant_node').wall if client.latest('plant_node') else 0.0
        plant = client.wait_status('plant_node', lambda s: True, after=at)
        ctl = client.wait_status('controller_node', lambda s: True, after=plant.wall - 1.0)
        procs.close()
        _, arr = decode_states(states)
        sampler, start = reference_sampler(ref)
        err = tracking_error(arr, sampler, start, *WINDOW, skip_holds=HOLD_SETTLE)
        steps = round(plant.stamp_ns * 1e-9 / DT)  # plant cycles run (sim time / dt)
        return {'err': err, 'rms': np.sqrt(np.mean(err ** 2, axis=0)),
                'max': np.abs(err).max(axis=0), 'p99': np.percentile(np.abs(err), 99, axis=0),
                'plant': plant, 'controller': ctl,
                'relay': relay_counts(relay), 'samples': len(err), 'steps': steps,
                'late': plant.count('cycles_late_command'),
                'held': plant.count('cycles_held'), 'hold_at': _holds(arr)}
    finally:
        if client is not None:
            client.close()
        procs.close()


def _holds(states) -> list[float]:
    """Sim times (s) where holds began."""
    stamps, first = np.unique(states.stamp_ns, return_index=True)
    held = held_states(states)[first] & (stamps > 0)
    starts = held & ~np.concatenate([[False], held[:-1]])
    return (stamps[starts] * 1e-9).round(3).tolist()


@pytest.fixture(scope='module')
def baseline(tmp_path_factory):
    """The undisturbed run: the relay passes every message at once."""
    return run_through_relay(tmp_path_factory.mktemp('baseline'))


def _report(name, r, base) -> str:
    return (f'{name}: rms {np.round(r["rms"] * 1e3, 3).tolist()} mrad (baseline '
            f'{np.round(base["rms"] * 1e3, 3).tolist()}), max '
            f'{np.round(r["max"] * 1e3, 3).tolist()} mrad (baseline '
            f'{np.round(base["max"] * 1e3, 3).tolist()}), p99 '
            f'{np.round(r["p99"] * 1e3, 3).tolist()} mrad (baseline '
            f'{np.round(base["p99"] * 1e3, 3).tolist()}), late {r["late"]}/{r["steps"]} '
            f'cycles (baseline {base["late"]}/{base["steps"]}), held {r["held"]}, '
            f'at {r["hold_at"]} ({r["attempts"]} run(s)), relay {r["relay"]}')


def test_the_baseline_relay_passes_everything_and_tracks(baseline):
    print(_report('baseline', baseline, baseline))
    relay = baseline['relay']
    assert relay['states_in'] > SIM_SECONDS / DT * 0.9 and relay['states_dropped'] == 0
    assert relay['commands_in'] > 0 and relay['commands_dropped'] == 0
    assert baseline['samples'] >= MIN_SAMPLES
    assert baseline['held'] < 0.1 * baseline['steps']
    assert np.all(baseline['p99'] < 2e-3), _report('baseline', baseline, baseline)


@pytest.mark.parametrize('drop_states, drop_commands, delay_ms', [
    (0.05, 0.0, 0.0), (0.2, 0.0, 0.0), (0.0, 0.2, 0.0), (0.0, 0.0, 3.0)],
    ids=['5%-states', '20%-states', '20%-commands', '3ms-delay'])
def test_lost_or_late_messages_degrade_tracking_boundedly_and_show_on_diagnostics(
        baseline, tmp_path, drop_states, drop_commands, delay_ms):
    r = run_through_relay(tmp_path, drop_states, drop_commands, delay_ms)
    report = _report(f'drop states {drop_states:.0%} commands {drop_commands:.0%} delay '
                     f'{delay_ms:g} ms', r, baseline)
    print(report)
    relay = r['relay']
    # the relay did what it was asked (binomial, 4 sigma)
    for key, frac in (('states', drop_states), ('commands', drop_commands)):
        n = relay[f'{key}_in']
        assert abs(relay[f'{key}_dropped'] - frac * n) <= 4 * np.sqrt(n * frac) + 2, relay
    # the controller answered only what reached it
    ctl = r['controller']
    assert ctl.count('states_accepted') <= relay['states_in'] - relay['states_dropped']
    # the plant counts each cycle that lacks the command for its previous state: every lost
    # state or command makes one; with a delay longer than a period it is nearly every cycle
    expect = 0.9 if delay_ms else 0.8 * max(drop_states, drop_commands)
    assert r['late'] >= expect * r['steps'], report
    # losses this rare never stop the commands for 50 ms: holds only from CPU stalls
    assert r['held'] < 0.1 * r['steps'], report
    # tracking outside holds: bounded, within a few times the undisturbed error
    assert r['samples'] >= MIN_SAMPLES, report
    assert np.all(r['p99'] < 3.0 * baseline['p99'] + 5e-4), report
    assert np.all(r['rms'] < 3.0 * baseline['rms'] + 3e-4), report
    assert np.all(r['max'] < 5e-3), report
