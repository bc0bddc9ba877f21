"""Killed and restarted nodes in realtime mode: every one fails to a known state and back.

Already covered in ``test/nodes/test_graph.py``: a stopped controller (plant holds, then
resumes) and a stopped observer (compensation drops).  Here: SIGKILL (no goodbye) of the
trajectory node, the plant and the observer, each restarted as a new process, with the
transitions read from ``diagnostics`` and the commands checked message by message.

The graph runs at 500 Hz (dt 2 ms): the transitions do not depend on the rate, and half the
CPU of 1 kHz keeps the loop on time on a shared 2-core machine while a restarted process
imports (the 1 kHz figures are ``bench/bench_graph.py``'s job).
"""
from __future__ import annotations

import dataclasses
import re
import signal
import time

import numpy as np
import pytest

from . import (HANG, answered, compensation_terms, decode_states, fault_client,  # noqa: F401
               plan_times, realtime_args, reference_sampler, ros_procs, start_graph)

pytestmark = pytest.mark.ros

DT = 0.002
RATE = 1.0 / DT
# a nominal model 20 % light: the estimate is large everywhere, so its fade shows
MISMATCH = {'nominal_mass_scale': [0.8]}
GAP = 250  # longest run of unanswered states allowed (0.5 s): room for the stalls of a
# loaded shared 2-core machine (0.33 s seen at load 16, with SCHED_FIFO), where a stopped
# controller would leave every state unanswered
ANSWERED = 0.8  # least share of states answered: in realtime the controller answers the
# newest state (keep last 1), so a CPU-starved one skips some by design (89-95 % measured
# at load 9-17, ~100 % on a quiet machine); a stopped one answers none


def _kill(proc) -> float:
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    return time.monotonic()


def _since(rows, t: float):
    return decode_states([r for r in rows if r[0] >= t * 1e9])


def _count_since(rows, t: float) -> int:
    """Messages received after monotonic time `t` (s); rows are in receive order."""
    t_ns = t * 1e9
    n = 0
    for r in reversed(rows):
        if r[0] < t_ns:
            break
        n += 1
    return n


def _start(ros_procs, fault_client, **params):
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from backhoe_dob.nodes.ros_util import COMMAND_QOS, STATE_QOS, TRAJECTORY_QOS, publisher_qos

    args = realtime_args(dt=DT, **params)
    procs = start_graph(ros_procs, *args)
    fault_client.watch_diagnostics()
    # deep reader histories: a busy test process must not drop what it then checks
    deep_cmds, deep_states = publisher_qos(COMMAND_QOS), publisher_qos(STATE_QOS)
    rec = {'cmds': fault_client.record(JointState, 'effort_command', deep_cmds),
           'states': fault_client.record(JointState, 'joint_states', deep_states),
           'est': fault_client.record(JointState, 'disturbance_estimate', deep_states),
           'ref': fault_client.record(JointTrajectory, 'reference_trajectory',
                                      TRAJECTORY_QOS)}
    fault_client.wait_matched()
    n0 = len(rec['cmds'])
    assert fault_client.spin_until(lambda: len(rec['cmds']) > n0 + RATE, HANG), \
        ros_procs.output()
    return procs, args, rec


def _held(client) -> int:
    return client.latest('plant_node').count('cycles_held')


def test_killed_trajectory_node_leaves_the_controller_commanding_and_a_restart_republishes(
        ros_procs, fault_client):
    procs, args, rec = _start(ros_procs, fault_client)
    fault_client.wait_status('plant_node', lambda s: s.count('commands_accepted') > 0,
                             timeout=HANG)
    held_before = _held(fault_client)
    t_kill = _kill(procs['trajectory_node'])
    # commands go on without the trajectory node: 1.5 s of them, finite, in order, every
    # state answered
    assert fault_client.spin_until(lambda: _count_since(rec['cmds'], t_kill) >= 1.5 * RATE,
                                   HANG), _count_since(rec['cmds'], t_kill)
    recv, cmds = _since(rec['cmds'], t_kill)
    assert np.all(np.isfinite(cmds.effort)) and np.all(np.diff(cmds.stamp_ns) > 0)
    fraction, gap, n = answered(rec['states'], rec['cmds'], t_kill)
    print(f'trajectory_node dead: {fraction:.1%} of {n} states answered, longest gap {gap}')
    assert fraction > ANSWERED and gap < GAP, (fraction, gap, n)
    ctl = fault_client.wait_status('controller_node', lambda s: True, after=t_kill + 0.2,
                                   timeout=HANG)
    assert ctl.count('references_accepted') == 1
    assert 'joint_states stale' not in ctl.message

    t_restart = time.monotonic()
    ros_procs.start_module('backhoe_dob.nodes.trajectory_node', '--ros-args', *args,
                           name='trajectory_node2')
    traj = fault_client.wait_status('trajectory_node', lambda s: s.count('cycles_published')
                                    >= 1, timeout=HANG, after=t_restart)
    assert traj.count('cycles_published') == 1
    ctl = fault_client.wait_status('controller_node',
                                   lambda s: s.count('references_accepted') >= 2, timeout=HANG,
                                   after=t_restart)
    assert ctl.count('references_accepted') == 2 and ctl.count('references_rejected') == 0
    # commands on the new reference (the cycle again)
    assert fault_client.spin_until(
        lambda: _count_since(rec['cmds'], ctl.wall) >= 0.25 * RATE, HANG)
    # the same cycle again: the reference the controller follows did not move (the test's
    # reader discovers the new publisher on its own schedule: transient local, it gets it)
    assert fault_client.spin_until(lambda: len(rec['ref']) >= 2, HANG), len(rec['ref'])
    (first, _), (second, _) = (reference_sampler(rec['ref'][:1]),
                               reference_sampler(rec['ref'][-1:]))
    assert len(rec['ref']) == 2
    for t in (0.0, 1.0, 4.0, 8.0):
        np.testing.assert_array_equal(first.evaluate(t)[0], second.evaluate(t)[0])
    recv, cmds = _since(rec['cmds'], t_kill - 0.5)
    assert np.all(np.isfinite(cmds.effort))
    fraction, gap, n = answered(rec['states'], rec['cmds'], t_kill - 0.5)
    held = _held(fault_client) - held_before
    print(f'trajectory_node killed and restarted: {fraction:.1%} of {n} states answered, '
          f'longest gap {gap}, plant held {held} cycles, references_accepted 1 -> 2')
    assert fraction > ANSWERED and gap < GAP, (fraction, gap, n)
    # the plant was commanded throughout: a hold means > 50 ms without a command, which the
    # kill does not cause (what little there is comes from CPU stalls of a busy machine)
    assert held < 0.1 * (time.monotonic() - t_kill) * RATE


def test_killed_plant_stops_the_commands_at_its_last_state_and_a_new_plant_is_commanded(
        ros_procs, fault_client):
    procs, args, rec = _start(ros_procs, fault_client)
    t_kill = _kill(procs['plant_node'])
    stale = fault_client.wait_status('controller_node', lambda s: 'joint_states stale' in
                                     s.message, timeout=HANG, after=t_kill)

    def after():
        return [s for s in fault_client.status['controller_node'] if s.wall >= stale.wall]
    assert fault_client.spin_until(lambda: len(after()) >= 3, HANG), after()
    s_recv, states = decode_states(rec['states'])
    c_recv, cmds = decode_states(rec['cmds'])
    last_state_ns, last_state_recv = int(states.stamp_ns.max()), int(s_recv.max())
    # nothing answers a state that was never sent, and after the last state at most what
    # the controller still had queued (its realtime joint_states reader keeps the newest)
    assert cmds.stamp_ns.max() <= last_state_ns
    recorded = cmds.stamp_ns >= states.stamp_ns.min()
    assert np.all(np.isin(cmds.stamp_ns[recorded], states.stamp_ns))
    late = int((c_recv > last_state_recv).sum())
    assert late <= 10, late
    print(f'plant killed: {late} commands received after the last state, stamps <= the '
          f'last state\'s; "joint_states stale" after {stale.wall - t_kill:.2f} s')
    after = after()
    assert all('joint_states stale' in s.message for s in after)
    assert len({s.count('commands_published') for s in after}) == 1  # not commanding
    assert stale.level == 1  # WARN

    # a new plant starts again at t = 0: the controller re-synchronises and commands it
    t_restart = time.monotonic()
    ros_procs.start_module('backhoe_dob.nodes.plant_node', '--ros-args', *args,
                           name='plant_node2')
    ok = fault_client.wait_status('controller_node', lambda s: 'joint_states' not in s.message,
                                  timeout=HANG, after=t_restart)
    assert fault_client.spin_until(lambda: _count_since(rec['cmds'], t_restart) > 0.3 * RATE,
                                   HANG)
    c_recv, cmds = _since(rec['cmds'], t_restart)
    assert len(cmds) > 0.3 * RATE and cmds.stamp_ns.min() == 0  # the new run from t = 0
    assert np.all(np.isfinite(cmds.effort))
    assert ok.count('commands_published') > stale.count('commands_published')
    plant = fault_client.wait_status('plant_node', lambda s: s.count('commands_accepted')
                                     > 0.3 * RATE, timeout=HANG, after=t_restart)
    assert plant.message != 'hydraulic hold: no fresh effort_command'


def _weight(status) -> float | None:
    """Compensation weight the controller reports: 1.0 when ok, None for other warnings."""
    if status.message == 'ok':
        return 1.0
    m = re.search(r'compensation at (\d+)%', status.message)
    return int(m.group(1)) / 100 if m else None


def test_killed_observer_fades_the_compensation_out_and_a_restart_fades_it_back(
        ros_procs, fault_client):
    fade = 2.5  # s: over twice the 1 s diagnostics period, so the ramps show on it
    procs, args, rec = _start(ros_procs, fault_client, estimate_fade_time=fade,
                              **MISMATCH)
    fault_client.wait_status('controller_node', lambda s: s.message == 'ok', timeout=HANG)
    # a second of compensated commands before the kill
    t_ok = time.monotonic()
    assert fault_client.spin_until(lambda: _count_since(rec['cmds'], t_ok) >= RATE, HANG)
    before = fault_client.latest('controller_node')
    t_kill = _kill(procs['observer_node'])
    fault_client.wait_status('controller_node', lambda s: _weight(s) == 0.0, timeout=HANG,
                             after=t_kill)
    t_restart = time.monotonic()
    ros_procs.start_module('backhoe_dob.nodes.observer_node', '--ros-args', *args,
                           name='observer_node2')
    back = fault_client.wait_status('controller_node', lambda s: s.message == 'ok',
                                    timeout=HANG, after=t_restart)
    # the commands after it, for the comparison with the estimate below
    assert fault_client.spin_until(lambda: _count_since(rec['cmds'], back.wall) >= 150, HANG)

    # diagnostics: down through intermediate values to 0 %, back up through them to ok
    def weights(t0, t1):
        return [w for s in fault_client.status['controller_node']
                if t0 < s.wall <= t1 and (w := _weight(s)) is not None]
    down, up = weights(t_kill, t_restart), weights(t_restart, back.wall)
    assert down[-1] == 0.0 and all(a >= b for a, b in zip(down, down[1:])), down
    assert any(0.0 < w < 1.0 for w in down), down
    assert all(a <= b for a, b in zip(up, up[1:])) and up[-1] == 1.0, up
    assert any(0.0 < w < 1.0 for w in up), up
    assert back.count('estimates_accepted') > before.count('estimates_accepted')

    # the commands themselves: finite, in order, and the compensation term (command minus
    # the CTC recomputed from the state it answers) ramps with the weight, without a jump
    _, states = decode_states(rec['states'])
    e_recv, est = decode_states(rec['est'])
    recv, cmds = decode_states(rec['cmds'])
    moving = cmds.stamp_ns[cmds.stamp_ns > 0]  # (t = 0 is answered again while it waits)
    assert np.all(np.isfinite(cmds.effort)) and np.all(np.diff(moving) > 0)
    fraction, gap, n = answered(rec['states'], rec['cmds'], t_kill - 0.5)
    assert fraction > ANSWERED and gap < GAP, (fraction, gap, n)  # CTC alone goes on
    sampler, start = reference_sampler(rec['ref'])
    win = recv >= (t_kill - 0.3) * 1e9
    recv, cmds = recv[win], dataclasses.replace(cmds, stamp_ns=cmds.stamp_ns[win],
                                                position=cmds.position[win],
                                                velocity=cmds.velocity[win],
                                                effort=cmds.effort[win])
    stamps, comp, sat = compensation_terms(states, cmds, sampler, start, **MISMATCH,
                                           estimate_fade_time=fade)
    assert len(stamps) > 0.9 * len(cmds.stamp_ns)
    t_cmd = recv[np.isin(cmds.stamp_ns, stamps)] * 1e-9
    # the estimate the controller holds once the observer is dead: the last one it got
    frozen = est.effort[e_recv < t_kill * 1e9][-1]
    assert frozen.dot(frozen) > 100.0  # the mass mismatch makes it large throughout
    w = comp.dot(frozen) / frozen.dot(frozen)
    out = (t_cmd > t_kill + 0.1) & (t_cmd < t_restart) & ~sat
    assert out.sum() > 100
    w_out = w[out]
    t_out = t_cmd[out]
    ramp = t_out[w_out < 0.05][0] - t_out[w_out < 0.95][0]
    print(f'observer killed: diagnostics {down}, restarted: {up}; compensation weight '
          f'{w_out[0]:.3f} -> {w_out[-1]:.3f}, 95 % -> 5 % in {ramp:.2f} s (fade {fade} s), '
          f'largest step {np.abs(np.diff(w_out)).max():.4f}')
    assert abs(w_out[0] - 1.0) < 0.1 and abs(w_out[-1]) < 0.01, (w_out[0], w_out[-1])
    assert abs(ramp - 0.9 * fade) < 0.3, ramp
    assert np.all(np.diff(w_out) <= 0.01)  # never rises while the observer is dead
    gaps = np.diff(t_cmd[out])
    assert np.all(np.abs(np.diff(w_out)) <= gaps / fade + 0.02)  # a ramp, not a step
    # back in: the compensation ends equal to the latest estimate the controller received
    tail = slice(-100, None)
    e_idx = np.searchsorted(e_recv, t_cmd[tail] * 1e9) - 1
    ratio = [c.dot(est.effort[i]) / est.effort[i].dot(est.effort[i])
             for c, i, s in zip(comp[tail], e_idx, sat[tail]) if not s]
    print(f'observer back: compensation / latest estimate = {np.median(ratio):.3f}')
    assert len(ratio) > 50 and abs(np.median(ratio) - 1.0) < 0.05, np.median(ratio)


def _stamp_of_last(rows) -> float:
    """Sim time (s) of the last recorded JointState."""
    from backhoe_dob.bag.cdr import decode_joint_states

    if not rows:
        return 0.0
    data = rows[-1][1]
    return decode_joint_states(data, [0], [len(data)]).stamp_ns[0] * 1e-9


def _estimate_error(rec):
    """Estimate minus true load at each stamp both were recorded for: stamps (s), (N, 3)."""
    _, est = decode_states(rec['est'])
    _, true = decode_states(rec['true'])
    e_stamps, e_first = np.unique(est.stamp_ns, return_index=True)
    t_stamps, t_first = np.unique(true.stamp_ns, return_index=True)
    both, ei, ti = np.intersect1d(e_stamps, t_stamps, return_indices=True)
    return (both * 1e-9, est.effort[e_first[ei]] - true.effort[t_first[ti]],
            true.effort[t_first[ti]])


def test_stalled_controller_makes_a_hold_and_the_estimate_stays_true(ros_procs, fault_client):
    """SIGSTOP of the controller for 0.3 s in the soil: the plant holds (no command for
    command_timeout) and resumes; the observer, told of the hold by the state's frame_id,
    restarts from rest instead of reading the lock's reaction (its gravity load) as soil.
    Before, the estimate was off by up to 750 N m here (true peak ~60 N m)."""
    from sensor_msgs.msg import JointState

    from backhoe_dob.nodes.ros_util import STATE_QOS, publisher_qos

    procs, args, rec = _start(ros_procs, fault_client)
    rec['true'] = fault_client.record(JointState, 'disturbance_true', publisher_qos(STATE_QOS))
    # into the soil (the bucket enters it at ~1.5 s of the cycle)
    assert fault_client.spin_until(lambda: _stamp_of_last(rec['states']) > 2.0, HANG)
    # the plant's diagnostics (once a second of wall time) may not have reached us yet on a
    # loaded machine: wait for one rather than read none
    held_before = fault_client.wait_status('plant_node', lambda s: True,
                                           timeout=HANG).count('cycles_held')
    ctl = procs['controller_node']
    ctl.send_signal(signal.SIGSTOP)
    try:
        fault_client.spin_for(0.3)  # the stall itself
    finally:
        ctl.send_signal(signal.SIGCONT)
    t_cont = _stamp_of_last(rec['states'])
    # the plant resumes, and the estimate is followed for a second of sim time after it
    fault_client.wait_status('plant_node', lambda s: s.message == 'commands resumed'
                             and s.count('cycles_held') > held_before, timeout=HANG)
    assert fault_client.spin_until(lambda: _stamp_of_last(rec['est']) > t_cont + 1.0, HANG)
    obs = fault_client.wait_status('observer_node', lambda s: True, after=time.monotonic(),
                                   timeout=HANG)
    # held states by the plant's mark (a late tick that ends a hold publishes one state
    # for its held and its commanded steps: marked, but no longer at rest)
    from backhoe_dob.bag.cdr import decode_joint_state

    marked = [decode_joint_state(data) for _, data in rec['states']]
    hold_stamps = np.array([m.stamp_ns for m in marked if m.frame_id == 'hydraulic_hold'],
                           dtype=np.int64) * 1e-9
    assert len(hold_stamps) > 0, obs.values
    t_hold, t_release = hold_stamps.min(), hold_stamps.max()
    stamps, err, true = _estimate_error(rec)
    peak = np.abs(true).max(axis=0)
    est = err + true
    settle = 5.0 / 150.0  # 5/K0: the observer's error decays by exp(-5) in it
    around = (stamps >= t_hold - 0.05) & (stamps <= t_release + 1.0)
    # the true load itself jumps when the lock stops the bucket (it fades at rest) and
    # when it moves again: the estimate follows each jump within 5/K0
    after = (((stamps >= t_hold + settle) & (stamps <= t_release))
             | ((stamps >= t_release + settle) & (stamps <= t_release + 1.0)))
    largest = np.abs(est[around]).max(axis=0)
    settled = np.abs(err[after]).max(axis=0)
    print(f'controller stalled 0.3 s: hold {t_hold:.3f}-{t_release:.3f} s '
          f'({len(hold_stamps)} held states), observer restarts {obs.values}; largest '
          f'|estimate| around the hold {np.round(largest, 2).tolist()} N m (true peak '
          f'{np.round(peak, 1).tolist()} N m), |estimate - true| from 5/K0 after the hold '
          f'begins and after it ends {np.round(settled, 2).tolist()} N m')
    assert around.sum() > 100 and after.sum() > 100
    assert np.all(largest < 1.25 * peak + 2.0), (largest, peak)  # no spike
    assert np.all(settled < 0.1 * peak + 1.0), (settled, peak)
    assert obs.count('restarts_hold') >= 1, obs.values


@pytest.mark.parametrize('pause', [True, False], ids=['paused', 'runs-on'])
def test_a_hold_pauses_the_plan_and_the_arm_resumes_from_where_it_stopped(
        ros_procs, fault_client, pause):
    """SIGSTOP of the controller for 0.4 s in the soil: the plant holds.  With
    ``hold_pauses_plan`` (the default) the reference waits through the hold, so after it the
    arm follows the reference delayed by the hold, from where it stopped, without the
    torque limits; with it off the reference runs on and the paused one is left behind."""
    from backhoe_dob.bag.cdr import decode_joint_state
    from backhoe_dob.core.control.supervision import HOLD_FRAME

    procs, args, rec = _start(ros_procs, fault_client,
                              hold_pauses_plan='true' if pause else 'false')
    assert fault_client.spin_until(lambda: _stamp_of_last(rec['states']) > 2.0, HANG)
    saturated = fault_client.wait_status('controller_node', lambda s: True,
                                         timeout=HANG).count('commands_saturated')
    t_stop = _stamp_of_last(rec['states']) * 1e9
    ctl = procs['controller_node']
    ctl.send_signal(signal.SIGSTOP)
    try:
        fault_client.spin_for(0.4)
    finally:
        ctl.send_signal(signal.SIGCONT)
    t_cont = _stamp_of_last(rec['states'])
    assert fault_client.spin_until(lambda: _stamp_of_last(rec['states']) > t_cont + 2.0, HANG)
    after = time.monotonic()
    ctl_status = fault_client.wait_status('controller_node', lambda s: True, after=after,
                                          timeout=HANG)
    sampler, start_ns = reference_sampler(rec['ref'])
    seen = {}
    for _, data in rec['states']:
        m = decode_joint_state(data)
        seen.setdefault(m.stamp_ns, m.frame_id == HOLD_FRAME)
    _, states = decode_states(rec['states'])
    stamps, first = np.unique(states.stamp_ns, return_index=True)
    held = np.array([seen[s] for s in stamps.tolist()])
    q = states.position[first]
    # the reference's time as the controller's clock had it, over the states it answered
    plan = plan_times(states, stamps, first, decode_states(rec['cmds'])[1])
    stall = held & (stamps >= t_stop)
    assert stall.any(), 'no hold'
    t_hold, t_release = stamps[stall].min(), stamps[stall].max()
    paused_ns = int((stamps - plan)[-1])

    def error(times, window):
        q_d = np.array([sampler.evaluate((t - start_ns) * 1e-9)[0] for t in
                        times[window].tolist()])
        return np.abs(q[window] - q_d).max()

    before = (stamps >= t_hold - 1e9) & (stamps < t_hold - 0.1e9)
    later = (stamps >= t_release + 1e9) & (stamps <= t_release + 2e9)
    envelope = error(stamps, before)
    paused, runs_on = error(plan, later), error(stamps, later)
    print(f'hold {(t_release - t_hold) * 1e-9:.3f} s (plan paused {paused_ns * 1e-9:.3f}'
          f' s), |q - q_d| before {envelope:.4f} rad; 1-2 s after: '
          f'{paused:.4f} against the paused reference, {runs_on:.4f} against the one that ran '
          f'on; commands saturated {saturated} -> {ctl_status.count("commands_saturated")}')
    assert before.sum() > 100 and later.sum() > 100
    if pause:
        assert paused_ns > 0.2e9, paused_ns
    # the controller, stalled, sees one held state for the whole stall and takes the plant's
    # command_timeout out of it; the test sees every state: a period or so apart (0.01 rad:
    # 20 ms of 0.5 rad/s; 0.0000 measured)
    slack = 0.01
    if pause:
        assert paused <= 3.0 * envelope + slack, (paused, envelope)
        assert runs_on > 3.0 * paused, (runs_on, paused)
        assert ctl_status.count('commands_saturated') == saturated
    else:
        # (mirrored: tracked as closely as before against the reference that ran on, and far
        # from the paused one.  Not "far against the envelope": a loaded machine's own short
        # hold in the second before leaves the arm behind there, 0.066 rad measured once)
        assert runs_on <= 3.0 * envelope + slack, (runs_on, envelope)
        assert paused > 3.0 * runs_on + slack, (paused, runs_on)
