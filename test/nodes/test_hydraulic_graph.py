"""The hydraulic backhoe on the node graph (issue 22, phase 2b): the plant on valves, the
controller's inner force loop and the observer's torque from the pressures, over DDS.

Real processes over Fast DDS, each graph on its own ROS domain (``test/rosproc.py``).
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rosproc import HANG, REPO_ROOT, allocate_domain_id, ros_env  # noqa: E402

pytestmark = pytest.mark.ros

DURATION = 2.5  # s of sim time: the approach and the first second in the soil
HYDRAULIC = ('--set', 'actuation=hydraulic')


def cli(*args, timeout=600):
    return subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', *args],
                          env=ros_env(allocate_domain_id()), cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope='module')
def hydraulic_run(tmp_path_factory):
    """One lockstep run of the four node processes on valves, recorded, and the offline
    run of the same configuration."""
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.sim.simulator import simulate

    bag = tmp_path_factory.mktemp('hydraulic') / 'bag'
    r = cli('run', *HYDRAULIC, '--duration', str(DURATION), '--bag', str(bag), '--json')
    assert r.returncode == 0, r.stderr
    cfg = load_config(overrides={'duration': DURATION, 'actuation': 'hydraulic'})
    return bag, json.loads(r.stdout), cfg, simulate(cfg)


def test_hydraulic_lockstep_run_equals_the_offline_simulation(hydraulic_run):
    """Bit for bit, the pressures and the valve commands included: the nodes call the
    core objects one by one in the offline loop's order (the observer's torque from the
    pressures, the CTC law, the force loop, the plant on valves), offline runs them fused."""
    from backhoe_dob.analysis import hydraulic_series, load_run

    bag, summary, cfg, off = hydraulic_run
    assert off.meta['actuation'] == 'hydraulic' and off.meta['loop'] == 'fused'
    ros = load_run(bag)
    assert len(ros.t) == len(off.t) == int(DURATION / cfg.dt) == summary['samples']
    np.testing.assert_array_equal(ros.t, off.t)
    for name in ('q', 'v', 'tau_dis', 'tau_dis_hat'):
        np.testing.assert_array_equal(getattr(ros, name), getattr(off, name), err_msg=name)
    # joint_states' effort is the torque the cylinders applied over the step
    np.testing.assert_array_equal(ros.tau, off.hydraulic['tau_applied'])
    h = hydraulic_series(bag, tuple(cfg.joint_names))
    np.testing.assert_array_equal(h['t'], off.t)
    np.testing.assert_array_equal(h['pressure'], off.hydraulic['pressure'])
    np.testing.assert_array_equal(h['valve'], off.hydraulic['valve'])
    # the soil was reached and the valves work: the comparison covers the loaded part
    assert np.max(np.abs(off.tau_dis)) > 10.0
    assert np.max(np.abs(off.hydraulic['valve'])) > 0.01


def test_hydraulic_lockstep_run_on_the_python_kernels_equals_the_offline_simulation(tmp_path):
    """The same on ``kernels: pinocchio`` (the Python plant on valves, force loop and
    observer; offline the object loop), over the first 0.4 s (the Python plant is slow)."""
    from backhoe_dob.analysis import hydraulic_series, load_run
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.sim.simulator import simulate

    bag = tmp_path / 'pinocchio'
    r = cli('run', *HYDRAULIC, '--set', 'kernels=pinocchio', '--duration', '0.4', '--bag',
            str(bag), '--json')
    assert r.returncode == 0, r.stderr
    cfg = load_config(overrides={'duration': 0.4, 'actuation': 'hydraulic',
                                 'kernels': 'pinocchio'})
    off = simulate(cfg)
    assert off.meta['loop'] == 'objects' and off.meta['kernels'] == 'pinocchio'
    ros = load_run(bag)
    assert len(ros.t) == len(off.t) == 400
    for name in ('q', 'v', 'tau_dis', 'tau_dis_hat'):
        np.testing.assert_array_equal(getattr(ros, name), getattr(off, name), err_msg=name)
    h = hydraulic_series(bag, tuple(cfg.joint_names))
    np.testing.assert_array_equal(h['pressure'], off.hydraulic['pressure'])
    np.testing.assert_array_equal(h['valve'], off.hydraulic['valve'])


def test_analyze_reports_the_energy_of_a_hydraulic_bag(hydraulic_run):
    """analyze (and run, of the bag it recorded) prints the energy per cycle from the bag's
    measured pressures and valve commands: exactly the figure of the offline series it recorded, and within 2 % of the
    one simulate prints from the true pressures and spools."""
    from backhoe_dob.core.sim.hydraulic_plant import energy_of_cycles, energy_per_cycle

    bag, summary, cfg, off = hydraulic_run
    r = cli('analyze', str(bag), '--json')
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)['energy_cycles']
    assert summary['energy_cycles'] == rows  # run prints what analyze of its bag does
    same = energy_of_cycles(cfg, off.t, off.q, off.v, off.hydraulic['pressure'],
                            off.hydraulic['valve'])
    assert rows == json.loads(json.dumps(same))
    truth = energy_per_cycle(cfg, off)
    assert [row['cycle'] for row in rows] == [row['cycle'] for row in truth] == ['dig']
    print(f'pump: bag {rows[0]["pump"]:.1f} J, offline true state {truth[0]["pump"]:.1f} J')
    assert rows[0]['pump'] > 100.0
    assert rows[0]['pump'] == pytest.approx(truth[0]['pump'], rel=0.02)
    assert rows[0]['throttling'] == pytest.approx(truth[0]['throttling'], rel=0.02)
    text = cli('analyze', str(bag))
    assert text.returncode == 0, text.stderr
    assert 'energy, dig (0-2.499 s): pump' in text.stdout, text.stdout


def test_simulate_bag_of_a_hydraulic_run_is_the_node_graphs_bag(hydraulic_run, tmp_path):
    """``simulate --bag`` writes the pressures and valve commands as the plant and the
    controller publish them: the same series, and analyze reads the same energy."""
    from backhoe_dob.analysis import analyze_bag, energy_cycles, hydraulic_series
    from backhoe_dob.sim_bag import simulate_to_bag

    bag, _, cfg, _ = hydraulic_run
    offline = tmp_path / 'offline'
    simulate_to_bag(cfg, offline)
    names = tuple(cfg.joint_names)
    ros, off = hydraulic_series(bag, names), hydraulic_series(offline, names)
    for key in ('t', 'q', 'v', 'pressure', 'valve'):
        np.testing.assert_array_equal(ros[key], off[key], err_msg=key)
    assert energy_cycles(offline, analyze_bag(offline)) == energy_cycles(bag, analyze_bag(bag))


def test_realtime_hydraulic_run_completes_and_tracks(tmp_path):
    """Realtime on valves: the plant steps on a wall-clock timer with the newest valve
    command (a hold closes the valves); the run ends by itself at its duration and its
    error stays bounded (no timing is asserted: the machine is shared)."""
    bag = tmp_path / 'rt'
    # at 500 Hz, as test_run's realtime runs: at 1 kHz the plant's thread alone used 70 % of
    # a core here (its messages, not its 36 us step), and the four processes more than the
    # two cores have
    r = cli('run', *HYDRAULIC, '--mode', 'realtime', '--set', 'realtime_priority=10',
            '--set', 'dt=0.002', '--duration', '2.0', '--bag', str(bag), '--json')
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout)
    assert result['mode'] == 'realtime'
    # the plant's states run from 0 to the duration and stop there (a realtime bag holds
    # one state a tick, so the count is not asserted; the analysed rows can start late
    # when the observer's first estimates are)
    from backhoe_dob.bag.reader import open_bag
    b = open_bag(bag)
    try:
        stamps = np.unique(b.joint_states('joint_states').stamp_ns)
    finally:
        b.close()
    assert stamps.min() == 0 and 2.0e9 - 4_000_000 <= stamps.max() <= 2.0e9, stamps.max()
    assert 1.0 < result['sim_seconds'] <= 2.0 + 1e-9, result['sim_seconds']
    rms = np.array(result['position_rms_rad'])
    print(f'realtime hydraulic: position RMS {rms.tolist()} rad, degraded '
          f'{result["degraded"]}')
    # bounded, not tight: a stall of the loop closes the valves while the reference runs
    # on (at 1 kHz, runs of 0.1-0.9 s of sim time between two states in the bag and
    # 0.03-0.18 rad; at 500 Hz 8e-4 to 0.027 rad: docs/hydraulics.md, "Realtime"), against
    # 1e-4 in lockstep
    assert np.all(np.isfinite(rms)) and rms.max() < 0.5
    from backhoe_dob.analysis import hydraulic_series
    h = hydraulic_series(bag, ('boom', 'stick', 'bucket'))
    assert len(h['t']) > 100 and np.all(np.isfinite(h['pressure']))
    assert np.all(np.abs(h['valve']) <= 1.0)


def _valve(stamp_ns: int, u, names=('boom', 'stick', 'bucket')):
    from sensor_msgs.msg import JointState

    m = JointState()
    m.name = list(names)
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    m.position = [float(x) for x in u]
    return m


def test_plant_rejects_valve_commands_that_are_not_finite_or_out_of_range(ros_procs,
                                                                           ros_client):
    """NaN, ±Inf and a spool beyond ±1 are rejected and counted (commands_rejected), the
    state never leaves the finite, and a good command then steps the plant."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    ros_procs.start_module('backhoe_dob.nodes.plant_node', '--ros-args', '-p',
                           'actuation:=hydraulic', name='plant_node')
    node = ros_client.node
    states, pressures, diags = [], [], []
    node.create_subscription(JointState, 'joint_states', states.append, 100)
    node.create_subscription(JointState, 'chamber_pressures', pressures.append, 100)
    node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 50)
    pub = node.create_publisher(JointState, 'valve_command', 10)
    assert ros_client.spin_until(lambda: states and pressures, HANG)  # the state at t = 0
    assert pressures[0].name == ['boom_cap', 'boom_rod', 'stick_cap', 'stick_rod',
                                 'bucket_cap', 'bucket_rod']
    assert min(pressures[0].effort) > 0.0
    bad = ([math.nan, 0.0, 0.0], [0.0, math.inf, 0.0], [0.0, 0.0, -math.inf],
           [1.5, 0.0, 0.0], [0.0, -1.0000001, 0.0])
    for u in bad:
        pub.publish(_valve(0, u))

    def counts():
        for m in reversed(diags):
            for s in m.status:
                if s.name.endswith('plant_node'):
                    return {kv.key: kv.value for kv in s.values}
        return {}
    assert ros_client.spin_until(lambda: int(counts().get('commands_rejected', 0))
                                 >= len(bad), HANG), counts()
    assert int(counts().get('commands_accepted', 0)) == 0
    assert {m.header.stamp.nanosec for m in states} == {0}  # it did not step
    pub.publish(_valve(0, [1.0, -0.2, 0.1]))  # the bounds themselves are commands
    assert ros_client.spin_until(lambda: any(m.header.stamp.nanosec == 1_000_000
                                             for m in states), HANG)
    for m in (*states, *pressures):
        assert all(map(math.isfinite, (*m.position, *m.velocity, *m.effort)))
    assert ros_client.spin_until(lambda: int(counts().get('commands_accepted', 0)) == 1,
                                 HANG), counts()
    assert int(counts()['commands_rejected']) == len(bad)


def test_composed_hydraulic_run_gives_the_same_numbers(hydraulic_run):
    """The four nodes in one process (``run --composed``) on valves: the same figures."""
    _, four_processes, _, _ = hydraulic_run
    r = cli('run', '--composed', *HYDRAULIC, '--duration', str(DURATION), '--json')
    assert r.returncode == 0, r.stderr
    one = json.loads(r.stdout)
    assert one['samples'] == four_processes['samples'] == int(DURATION / 0.001)
    for key in ('position_rms_rad', 'disturbance_rms_nm', 'peak_disturbance_nm'):
        assert one[key] == four_processes[key], key


def test_realtime_plant_on_valves_holds_when_the_controller_dies_and_resumes(ros_procs,
                                                                              ros_client):
    """No fresh valve command: the valves close (hydraulic hold), the arm rests on its oil
    (finite, barely moving), and the plant resumes when a controller returns."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    args = ('--ros-args', '-p', 'mode:=realtime', '-p', 'duration:=60.0', '-p',
            'realtime_priority:=10', '-p', 'actuation:=hydraulic')
    procs = {node: ros_procs.start_module(f'backhoe_dob.nodes.{node}', *args, name=node)
             for node in ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')}
    diags, states = [], []
    ros_client.node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 50)
    ros_client.node.create_subscription(JointState, 'joint_states', states.append, 100)

    def plant_status():
        for m in reversed(diags):
            for s in m.status:
                if s.name.endswith('plant_node'):
                    return s.message, {kv.key: kv.value for kv in s.values}
        return None

    assert ros_client.spin_until(lambda: (s := plant_status()) is not None
                                 and int(s[1].get('commands_accepted', 0)) > 500, HANG)
    procs['controller_node'].stop()
    assert ros_client.spin_until(lambda: 'hydraulic hold: no fresh valve_command'
                                 in plant_status()[0], HANG)
    states.clear()

    def stamp(m):
        return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
    # on its oil: once the closed valves have stopped the moving arm (the oil's spring
    # took it 2-10 mrad in the first 0.1 s of sim time), within 1 mrad over 0.1 s; by the
    # stamps, since a late realtime plant publishes one state for several steps
    assert ros_client.spin_until(
        lambda: len(states) > 1 and stamp(states[-1]) - stamp(states[0]) > 600_000_000, HANG)
    held = [m for m in states if stamp(m) >= stamp(states[-1]) - 100_000_000]
    q = np.array([m.position for m in held])
    assert len(q) >= 10 and np.all(np.isfinite(q)) and np.ptp(q, axis=0).max() < 1e-3
    assert all(m.header.frame_id == 'hydraulic_hold' for m in states)
    ros_procs.start_module('backhoe_dob.nodes.controller_node', *args, name='controller2')
    assert ros_client.spin_until(lambda: 'resumed' in plant_status()[0], HANG)
