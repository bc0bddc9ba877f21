"""The node graph over real Fast DDS: lockstep equals offline, realtime fails to known states."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rosproc import REPO_ROOT, allocate_domain_id, ros_env  # noqa: E402
from tolerance import assert_close_on_scale  # noqa: E402

pytestmark = pytest.mark.ros

NODES = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')
DURATION = 2.5  # s of sim time: approach and the first second in the soil
HANG = 60.0  # s: deadline of every wait on a condition; it only bounds a hang
# realtime graphs run at SCHED_FIFO priority 10 where permitted, so other work on a shared
# machine does not starve them (elsewhere the nodes warn once and run normally)
REALTIME = ('--ros-args', '-p', 'mode:=realtime', '-p', 'duration:=60.0',
            '-p', 'realtime_priority:=10')


def cli(*args, timeout=300, domain=None, env=None):
    env = ros_env(domain if domain is not None else allocate_domain_id(), env)
    return subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', *args], env=env,
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope='module', params=['compiled', 'pinocchio'])
def lockstep_bag(request, tmp_path_factory):
    """One lockstep run of the four node processes, recorded, on each kernels path."""
    bag = tmp_path_factory.mktemp('lockstep') / 'bag'
    r = cli('run', '--duration', str(DURATION), '--bag', str(bag), '--json',
            '--set', f'kernels={request.param}')
    assert r.returncode == 0, r.stderr
    return bag, json.loads(r.stdout), request.param


def test_lockstep_run_equals_the_offline_simulation(lockstep_bag):
    """Bit for bit: the nodes call the objects one by one, offline runs the fused loop
    (compiled) or the same objects (pinocchio)."""
    from backhoe_dob.analysis import load_run
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.sim.simulator import simulate

    bag, summary, kernels = lockstep_bag
    ros = load_run(bag)
    off = simulate(load_config(overrides={'duration': DURATION, 'kernels': kernels}))
    assert off.meta['kernels'] == kernels
    assert len(ros.t) == len(off.t) == int(DURATION / 0.001)
    np.testing.assert_array_equal(ros.t, off.t)
    for name in ('q', 'v', 'tau_dis', 'tau_dis_hat'):
        np.testing.assert_array_equal(getattr(ros, name), getattr(off, name), err_msg=name)
    # q_d of a bag is the recorded plan re-sampled by the analysis (numpy, vectorized), not
    # the controller's own evaluation: equal to rounding on q_d's scale (a joint angle
    # crossing zero is not held to 1e-15 rad, a few ulps of the others)
    assert_close_on_scale(ros.q_d, off.q_d, rel=1e-14, err_msg='q_d')
    # the soil was reached, so the comparison covers the loaded part of the cycle
    assert np.max(np.abs(off.tau_dis)) > 10.0
    assert summary['joints'] == ['boom', 'stick', 'bucket']


def test_lockstep_run_under_rclpy_events_executor_equals_the_offline_simulation(tmp_path):
    """Every node under ``rclpy.experimental.EventsExecutor`` (issue 21; it hung before
    runtime.spin stopped calling its busy-waiting ``spin()``): the same numbers, bit for bit."""
    from backhoe_dob.analysis import load_run
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.sim.simulator import simulate

    bag = tmp_path / 'events'
    r = cli('run', '--duration', str(DURATION), '--bag', str(bag), '--json',
            env={'BACKHOE_EXECUTOR': 'events'})
    assert r.returncode == 0, r.stderr
    ros = load_run(bag)
    off = simulate(load_config(overrides={'duration': DURATION}))
    assert len(ros.t) == len(off.t) == int(DURATION / 0.001)
    for name in ('q', 'v', 'tau_dis', 'tau_dis_hat'):
        np.testing.assert_array_equal(getattr(ros, name), getattr(off, name), err_msg=name)
    assert np.max(np.abs(off.tau_dis)) > 10.0


def test_lockstep_run_with_sensor_noise_equals_the_offline_simulation(tmp_path):
    """Noise is drawn once per step: a state the plant re-sends while it waits for its
    command is the same reading (it used to draw new noise, so a noisy run drifted)."""
    from backhoe_dob.analysis import load_run
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.sim.simulator import simulate

    bag = tmp_path / 'noisy'
    r = cli('run', '--preset', 'tuned-mismatch', '--duration', '1.0', '--bag', str(bag),
            '--json')
    assert r.returncode == 0, r.stderr
    ros = load_run(bag)
    off = simulate(load_config(preset='tuned-mismatch', overrides={'duration': 1.0}))
    assert len(ros.t) == len(off.t) == 1000
    for name in ('q', 'v', 'tau_dis', 'tau_dis_hat'):
        np.testing.assert_array_equal(getattr(ros, name), getattr(off, name), err_msg=name)


# This lost nearly all of one writer's messages after the stall (the controller's or the
# observer's: 2-70 of 8,000 rows left, the plant's whole) in about 1 run in 4, XFAIL from
# 2026-12-24 until the cause was found the same day: Fast DDS's shared-memory transport.
# With rmw's transports (shared memory on) it failed 5 of 10 runs, with the suite's
# UDP-only profile 0 of 10 in the same conditions.  The earlier runs that seemed to rule
# shared memory out had not turned it off (in the LOCALHOST range rmw_fastrtps adds its
# own shared-memory transport to any profile's: docs/ros2.md, "Discovery and the Fast DDS
# profile").
@pytest.mark.parametrize('deployment', [(), ('--composed',)], ids=['four', 'composed'])
def test_a_stalled_recorder_loses_nothing_of_a_lockstep_run(tmp_path, deployment):
    """Lockstep runs as fast as the loop can; the recorder (in `run`) stopped for 4 s must
    still get every state once it goes on (the writers keep 10,000, the recorder reads
    KEEP_ALL): stopped for 4 s, it used to lose 1,200-2,700 of 8,000 states.  Composed, the
    loop's messages go to the recorder over DDS and to the process's own nodes directly
    (nodes/intra_process.py): once each either way."""
    import signal
    from backhoe_dob.analysis import load_run

    bag = tmp_path / 'stalled'
    env = ros_env(allocate_domain_id())
    proc = subprocess.Popen([sys.executable, '-m', 'backhoe_dob.cli', 'run', '--duration',
                             '8.0', '--bag', str(bag), '--json', *deployment], env=env,
                            cwd=REPO_ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 120
        while not list(bag.glob('*.mcap')) or list(bag.glob('*.mcap'))[0].stat().st_size < 1e5:
            assert proc.poll() is None and time.monotonic() < end, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(signal.SIGSTOP)
        time.sleep(4.0)
        proc.send_signal(signal.SIGCONT)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    ros = load_run(bag)
    assert len(ros.t) == 8000 and len(np.unique(ros.t)) == 8000
    assert json.loads(out)['samples'] == 8000


def test_lockstep_run_tracks_and_the_estimate_converges(lockstep_bag):
    _, summary, _ = lockstep_bag
    assert max(summary['position_rms_rad']) < 1e-3
    peaks = np.array(summary['peak_disturbance_nm'])
    assert np.all(np.array(summary['disturbance_rms_nm']) < 0.05 * np.maximum(peaks, 1.0))


def test_run_twice_gives_bit_identical_results(lockstep_bag, tmp_path):
    from backhoe_dob.analysis import load_run

    bag, _, kernels = lockstep_bag
    again = tmp_path / 'again'
    r = cli('run', '--duration', str(DURATION), '--bag', str(again), '--json',
            '--set', f'kernels={kernels}')
    assert r.returncode == 0, r.stderr
    a, b = load_run(bag), load_run(again)
    for name in ('q', 'v', 'tau_dis_hat'):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.parametrize('node', NODES)
def test_bad_parameter_file_stops_the_node_with_one_clear_line(node, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('controller_node:\n  ros__parameters:\n    kp: [1.0, 2.0\n')
    missing = tmp_path / 'missing.yaml'
    wrong = tmp_path / 'wrong.yaml'
    wrong.write_text('/**:\n  ros__parameters:\n    kp: [-5.0, 1.0, 1.0]\n    k0: [1.0, 2.0]\n'
                     '    urdf_path: /no/such.urdf\n')
    env = ros_env(allocate_domain_id())
    # one line per bad value the node reads: kp is the controller's, k0 the observer's (and
    # [1.0, 2.0] is good for it alone: its length is checked once the others are good)
    own = {'controller_node': ['urdf_path', 'kp']}.get(node, ['urdf_path'])
    for path, expect in ((bad, ['cannot parse']), (missing, ['not found']), (wrong, own)):
        r = subprocess.run([sys.executable, '-m', f'backhoe_dob.nodes.{node}', '--ros-args',
                            '--params-file', str(path)], env=env, capture_output=True,
                           text=True, timeout=60, cwd=REPO_ROOT)
        assert r.returncode == 2, (path.name, r.stderr)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) == len(expect), r.stderr
        for line, name in zip(lines, expect):
            assert 'configuration error' in line and name in line, r.stderr
        assert 'Traceback' not in r.stderr


def test_unknown_preset_and_invalid_gain_stop_the_controller(tmp_path):
    env = ros_env(allocate_domain_id())
    for arg, expect in (('preset:=nope', 'preset must be one of'), ('kd:=[1.0, 2.0]', 'kd needs'),
                        ('dt:=-1.0', 'dt')):
        r = subprocess.run([sys.executable, '-m', 'backhoe_dob.nodes.controller_node',
                            '--ros-args', '-p', arg], env=env, capture_output=True, text=True,
                           timeout=60, cwd=REPO_ROOT)
        assert r.returncode != 0 and expect in r.stderr, (arg, r.stderr)
        assert 'Traceback' not in r.stderr


def test_runtime_gain_change_is_validated_like_the_file(ros_procs, ros_client):
    ros_procs.start_module('backhoe_dob.nodes.controller_node', '--ros-args',
                           name='controller')
    assert ros_client.spin_until(
        lambda: 'controller_node' in ros_client.node.get_node_names(), timeout=60)
    bad = ros_client.set_parameters('controller_node', {'kp': [-1.0, 1.0, 1.0]})
    assert not bad[0].successful and 'kp must be >= 0' in bad[0].reason
    wrong_len = ros_client.set_parameters('controller_node', {'kd': [1.0, 2.0]})
    assert not wrong_len[0].successful and 'kd needs' in wrong_len[0].reason
    good = ros_client.set_parameters('controller_node', {'kp': [400.0, 400.0, 400.0]})
    assert good[0].successful
    (value,) = ros_client.get_parameters('controller_node', ['kp'])
    assert list(value) == [400.0, 400.0, 400.0]
    read_only = ros_client.set_parameters('controller_node', {'dt': 0.002})
    assert not read_only[0].successful


def test_colcon_build_installs_every_executable_where_ros2_run_looks(tmp_path):
    colcon = Path(sys.executable).with_name('colcon')
    if not colcon.exists():
        pytest.skip('colcon is not installed in this environment')
    src = tmp_path / 'src'
    src.mkdir()
    (src / 'backhoe_dob').symlink_to(REPO_ROOT)
    # --packages-select, as the docs have it: needs colcon-package-selection (requirements-dev)
    r = subprocess.run([str(colcon), 'build', '--packages-select', 'backhoe_dob', '--base-paths',
                        'src', '--build-base', 'build', '--install-base', 'install'], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    lib = tmp_path / 'install' / 'backhoe_dob' / 'lib' / 'backhoe_dob'
    site = next((tmp_path / 'install' / 'backhoe_dob' / 'lib').glob('python3*/site-packages'))
    env = ros_env(allocate_domain_id())
    env['PYTHONPATH'] = str(site)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        [str(tmp_path / 'install' / 'backhoe_dob'), env.get('AMENT_PREFIX_PATH', '')])
    # the compiled kernels are built into the install and used from there
    model = site / 'backhoe_dob' / 'core' / 'model'  # where _kernels.c and kernels.py live
    assert list(model.glob('_kernels*.so'))
    probe = subprocess.run(
        [sys.executable, '-c', 'import backhoe_dob.core.model.kernels as k; print(k.available(), '
         'k.__file__)'], env=env, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert probe.stdout.split() == ['True', str(model / 'kernels.py')]
    share = tmp_path / 'install' / 'backhoe_dob' / 'share' / 'backhoe_dob'
    assert (share / 'config' / 'backhoe.urdf').is_file()
    assert (share / 'config' / 'presets' / 'paper-sim.yaml').is_file()
    assert (share / 'launch' / 'backhoe_dob.launch.py').is_file()
    for exe in NODES + ('recorder_node', 'composed_node'):
        path = lib / exe
        assert path.is_file() and os.access(path, os.X_OK), exe
        # starting it with an invalid value proves it imports, declares and validates
        r = subprocess.run([str(path), '--ros-args', '-p', 'preset:=no-such-preset'],
                           env=env, capture_output=True, text=True, timeout=60,
                           cwd=tmp_path)
        assert r.returncode == 2 and 'preset must be one of' in r.stderr, (exe, r.stderr)


def _diag_values(msg, node):
    for st in msg.status:
        if st.name.endswith(node):
            return st.message, {kv.key: kv.value for kv in st.values}
    return None


def test_realtime_plant_holds_when_the_controller_dies_and_resumes(ros_procs, ros_client):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    args = REALTIME
    procs = {node: ros_procs.start_module(f'backhoe_dob.nodes.{node}', *args, name=node)
             for node in NODES}
    diags = []
    ros_client.node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 50)
    states = []
    ros_client.node.create_subscription(JointState, 'joint_states', states.append, 100)

    def plant_status():
        for m in reversed(diags):
            got = _diag_values(m, 'plant_node')
            if got:
                return got
        return None

    assert ros_client.spin_until(lambda: (s := plant_status()) is not None
                                 and int(s[1].get('commands_accepted', 0)) > 500, HANG)
    procs['controller_node'].stop()
    assert ros_client.spin_until(lambda: 'hydraulic hold' in plant_status()[0], HANG)
    # held: the joints do not move
    states.clear()
    assert ros_client.spin_until(lambda: len(states) >= 100, HANG)
    q = np.array([m.position for m in states[-100:]])
    assert np.ptp(q, axis=0).max() < 1e-9
    ros_procs.start_module('backhoe_dob.nodes.controller_node', *args, name='controller2')
    assert ros_client.spin_until(lambda: 'resumed' in plant_status()[0], HANG)


def test_realtime_controller_fades_compensation_when_the_observer_dies(ros_procs, ros_client):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    args = (*REALTIME, '-p', 'estimate_fade_time:=0.2')
    procs = {node: ros_procs.start_module(f'backhoe_dob.nodes.{node}', *args, name=node)
             for node in NODES}
    diags, cmds = [], []
    ros_client.node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 50)
    ros_client.node.create_subscription(JointState, 'effort_command', cmds.append, 1000)
    assert ros_client.spin_until(lambda: len(cmds) > 1000, HANG)
    procs['observer_node'].stop()
    assert ros_client.spin_until(lambda: any(
        (d := _diag_values(m, 'controller_node')) and 'stale' in d[0] for m in diags), HANG)
    # commands keep coming (CTC alone), finite and without a jump
    n = len(cmds)
    assert ros_client.spin_until(lambda: len(cmds) - n > 300, HANG)
    tail = np.array([m.effort for m in cmds[n - 200:]])
    assert np.all(np.isfinite(tail))
    assert np.abs(np.diff(tail, axis=0)).max() < 50.0


def test_composed_single_process_run_gives_the_same_numbers(lockstep_bag):
    _, four_processes, kernels = lockstep_bag
    r = cli('run', '--composed', '--duration', str(DURATION), '--json',
            '--set', f'kernels={kernels}')
    assert r.returncode == 0, r.stderr
    one = json.loads(r.stdout)
    assert one['samples'] == four_processes['samples'] == int(DURATION / 0.001)
    for key in ('position_rms_rad', 'disturbance_rms_nm', 'peak_disturbance_nm'):
        assert one[key] == four_processes[key], key
