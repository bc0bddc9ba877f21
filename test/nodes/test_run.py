"""``backhoe-dob run`` as a user runs it (issue 11): composed realtime, a progress watchdog
instead of a wall budget, and a killed observer that degrades the run instead of ending it.

Real processes over Fast DDS; faults are injected into the nodes ``run`` starts, found by
their ROS domain (each test has its own).  Realtime runs use ``realtime_priority`` 10
(SCHED_FIFO where permitted), as the deployment would.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rosproc import HANG, REPO_ROOT, allocate_domain_id, node_pids, ros_env  # noqa: E402

pytestmark = pytest.mark.ros

RT = ('--mode', 'realtime', '--set', 'realtime_priority=10')


def start_run(*args, domain: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', 'backhoe_dob.cli', 'run', *args],
                            env=ros_env(domain), cwd=REPO_ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def finish(proc: subprocess.Popen, timeout: float = 600.0) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        raise AssertionError(f'run did not end in {timeout} s\n{err}') from None
    return proc.returncode, out, err


def node_pid(name: str, domain: int, timeout: float = HANG) -> int:
    """Pid of the ``backhoe_dob.nodes.<name>`` process on ROS domain ``domain``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        pids = node_pids(name, domain)
        if pids:
            return pids[0]
        time.sleep(0.05)
    raise AssertionError(f'no {name} on domain {domain} in {timeout} s')


def states_and_commands(bag: Path):
    from backhoe_dob.bag.reader import open_bag

    b = open_bag(bag)
    try:
        return b.joint_states('joint_states'), b.joint_states('effort_command')
    finally:
        b.close()


def test_composed_realtime_run_finishes_and_keeps_sim_time(tmp_path):
    bag = tmp_path / 'bag'
    code, out, err = finish(start_run('--composed', *RT, '--duration', '1.5', '--bag',
                                      str(bag), '--json', domain=allocate_domain_id()))
    assert code == 0, err
    result = json.loads(out)
    assert result['composed'] and result['mode'] == 'realtime'
    # (the last state published may be some periods before the end: a late last tick
    # integrates the rest of the run and publishes nothing, as the plant's last step does)
    assert result['sim_seconds'] == pytest.approx(1.5, abs=0.1)
    states, cmds = states_and_commands(bag)
    stamps = np.unique(states.stamp_ns)
    # every state is stamped on the dt grid (late ticks integrate whole periods), and the
    # commands answer states
    assert np.all(stamps % 1_000_000 == 0)  # dt = 1 ms
    assert np.all(np.isin(np.unique(cmds.stamp_ns), stamps))
    assert np.all(np.isfinite(np.array(result['disturbance_rms_nm'])))


def test_run_waits_for_a_slowed_plant_as_long_as_it_progresses(tmp_path):
    """The plant is stopped for 1 s out of every 1.5 s: the run takes longer than its
    `--timeout` of 8 s (a fixed budget would give up) but progresses within it, so it
    finishes.  (After a stop a reliable DDS stream may wait for the writer's next
    heartbeat to repair what the stopped process missed: 0.1 s with the suite's profile, up
    to 3 s without it: hence 8 s.)  4 s of sim at a third of the pace outlast 8 s of wall
    time whatever the start-up costs."""
    domain = allocate_domain_id()
    run = start_run('--duration', '4.0', '--timeout', '8', '--json', domain=domain)
    plant = node_pid('plant_node', domain)
    from rosproc import RosClient
    from sensor_msgs.msg import JointState

    # once it steps, slow it down
    with RosClient(domain) as client:
        assert len(client.wait_for_messages(JointState, 'joint_states', 5, qos=100)) == 5
    pauses = 0
    try:
        while run.poll() is None:
            time.sleep(0.5)
            try:
                os.kill(plant, signal.SIGSTOP)
                time.sleep(1.0)
                os.kill(plant, signal.SIGCONT)
                pauses += 1
            except ProcessLookupError:
                break
    finally:
        try:
            os.kill(plant, signal.SIGCONT)
        except ProcessLookupError:
            pass
    code, out, err = finish(run)
    assert code == 0, err
    result = json.loads(out)
    assert result['samples'] == 4000
    print(f'slowed plant: {pauses} pauses of 1 s, run took {result["wall_seconds"]:.1f} s')
    assert pauses >= 2 and result['wall_seconds'] > 8.0


def test_run_gives_up_when_nothing_progresses(tmp_path):
    domain = allocate_domain_id()
    run = start_run('--duration', '30', '--timeout', '10', '--json', domain=domain)
    plant = node_pid('plant_node', domain)
    from rosproc import RosClient
    from sensor_msgs.msg import JointState

    # stop the plant once it steps: from then on nothing progresses
    with RosClient(domain) as client:
        got = client.wait_for_messages(JointState, 'joint_states', 20, qos=100)
        assert len(got) == 20
    os.kill(plant, signal.SIGSTOP)
    try:
        code, out, err = finish(run, timeout=120)
    finally:
        try:
            os.kill(plant, signal.SIGCONT)
        except ProcessLookupError:
            pass
    assert code == 2, (out, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'no progress' in lines[0], err
    assert 'Traceback' not in err


@pytest.mark.parametrize('managed', [(), ('--managed',)], ids=['autostart', 'managed'])
def test_killed_observer_degrades_the_run_which_finishes_and_says_so(tmp_path, managed):
    """SIGKILL of the observer halfway: CTC alone goes on (the compensation fades out),
    run starts the observer again (--managed: and brings it up again through its lifecycle
    services), the compensation comes back, the run completes and its JSON lists what
    degraded; the plant never lacks a command long enough to hold."""
    domain = allocate_domain_id()
    bag = tmp_path / 'bag'
    # at 500 Hz: the four processes need ~1.5 CPUs at 1 kHz (bench/bench_graph.py), more
    # than a shared 2-core machine has to spare
    run = start_run(*RT, '--set', 'dt=0.002', '--duration', '12.0', '--bag', str(bag),
                    '--json', *managed, domain=domain)
    observer = node_pid('observer_node', domain)
    from rosproc import RosClient
    from sensor_msgs.msg import JointState

    with RosClient(domain) as client:
        sim = {'t': 0.0}

        def on_state(m):
            sim['t'] = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        client.node.create_subscription(JointState, 'joint_states', on_state, 10)
        assert client.spin_until(lambda: sim['t'] > 2.0, HANG), sim
    os.kill(observer, signal.SIGKILL)
    code, out, err = finish(run)
    assert code == 0, err
    result = json.loads(out)
    what = [e['what'] for e in result['degraded']]
    print(f'degraded: {result["degraded"]}')
    assert any('observer_node exited with code -9' in w for w in what), what
    fade = what.index('controller_node: disturbance_estimate stale')
    assert 'controller_node: ok again' in what[fade:], what
    # the run completed: the plant's states reach its duration; the analysed rows (states
    # with an estimate) cover nearly all of it (0.16 s at one end lacked estimates once, in
    # a fresh clone's CI on two workers: not understood yet, see the note)
    assert result['sim_seconds'] > 11.5, result['sim_seconds']
    # the commands went on: nearly every state after the kill was answered, and no stretch
    # without a command came near the 2.1 s gap of before (the bound leaves room for the
    # stalls of a loaded shared 2-core machine, a third of a second seen; the 2-period goal
    # is bench/bench_run.py's figure)
    states, cmds = states_and_commands(bag)
    kill_sim = next(e['sim_time'] for e in result['degraded'] if 'exited' in e['what'])
    stamps = np.unique(states.stamp_ns)
    assert stamps.max() >= 12.0e9 - 2_000_000, stamps.max()  # dt 2 ms: the last step's state
    stamps = stamps[(stamps >= kill_sim * 1e9) & (stamps < stamps.max())]
    answered = np.isin(stamps, cmds.stamp_ns)
    gaps = np.diff(np.r_[stamps[answered], stamps.max()]) // 1_000_000  # ms
    print(f'after the kill: {answered.mean():.1%} of {len(stamps)} states answered, longest '
          f'stretch without a command {gaps.max()} ms of sim time')
    assert answered.mean() > 0.9
    assert gaps.max() < 1000


def test_a_node_asked_to_start_idle_starts_in_sched_idle_and_spins_normally(ros_procs):
    """What ``run`` asks of a node it restarts (BACKHOE_START_IDLE=1): the import and the
    model build in SCHED_IDLE, behind the loop nodes still running; every thread back to
    SCHED_OTHER once it spins (DDS's threads, made meanwhile, inherited SCHED_IDLE)."""
    from backhoe_dob.nodes.entry import START_IDLE_ENV, may_leave_idle

    if not may_leave_idle():
        pytest.skip('this user may not go back from SCHED_IDLE (needs root or RLIMIT_NICE)')
    probe = subprocess.run(
        [sys.executable, '-c', 'import os; from backhoe_dob.nodes import entry; '
         'print(entry.start_idle(), os.sched_getscheduler(0) == os.SCHED_IDLE)'],
        env=dict(os.environ, **{START_IDLE_ENV: '1'}), capture_output=True, text=True,
        cwd=REPO_ROOT, timeout=60)
    assert probe.stdout.split() == ['True', 'True'], probe
    node = ros_procs.start_module('backhoe_dob.nodes.entry', 'observer_node',
                                  env={START_IDLE_ENV: '1'}, name='observer')
    node.wait_for_line(r'start-up in SCHED_IDLE over: normal scheduling on (\d+) threads',
                       stream='any', timeout=60)
    tasks = os.listdir(f'/proc/{node.popen.pid}/task')
    assert len(tasks) > 3  # the executor's and DDS's threads
    assert {os.sched_getscheduler(int(t)) for t in tasks} == {os.SCHED_OTHER}
