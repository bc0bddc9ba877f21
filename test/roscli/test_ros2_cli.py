"""The package under the real ROS 2 command line (colcon, ros2 run/launch/param/topic).

Skipped without the CLI (see ``conftest.py``). The package is colcon-built once into a
temporary workspace (with ``--packages-select``); each test runs on its own ROS domain from
a directory that looks like that workspace's root, and ends every process group it started
(and the ros2 daemon). Every ``ros2``/``colcon`` example of the README and docs/ is run here
exactly as written (`EXAMPLES` must hold each of them).
"""
from __future__ import annotations

import re
import signal
import time
from pathlib import Path

import pytest

from rosproc import REPO_ROOT

from .examples import examples, kind

pytestmark = [pytest.mark.ros_cli, pytest.mark.ros]

EXECUTABLES = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node',
               'recorder_node', 'replay_node', 'haptic_bridge_node', 'frontend_node',
               'composed_node', 'backhoe-dob')
GRAPH = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')
BAD = ('Traceback', 'KeyboardInterrupt', 'Failed to publish log message', 'exit code -')
CFG = 'src/backhoe_dob/config/backhoe_dob.yaml'
LAUNCH = 'ros2 launch backhoe_dob backhoe_dob.launch.py'


def _wait(condition, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < end, f'timed out waiting for {what}'
        time.sleep(0.2)


def _bag_size(path) -> int:
    return sum(f.stat().st_size for f in path.glob('*.mcap')) if path.is_dir() else 0


def _read_bag(path) -> dict[str, int]:
    """Message count per topic from the bag's summary, read by rosbags (which refuses a
    bag whose metadata says nothing was recorded)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert sum(1 for _ in reader.messages()) == sum(counts.values())
    return counts


def _param(ros2, node: str, name: str) -> str:
    r = ros2.run(f'ros2 param get {node} {name}', timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout.strip()


def _node_up(ros2, fqn: str, timeout: float = 60.0) -> None:
    """Until `fqn` is in ``ros2 node list``, through the ros2 daemon (which the first call
    starts) as the commands that follow will ask it."""
    _wait(lambda: fqn in ros2.run('ros2 node list', timeout=60).stdout.split(),
          timeout, f'{fqn} in ros2 node list')


def _clean_exit(ros2, p, text: str = '') -> str:
    log = ros2.log(p)
    assert p.returncode == 0, log[-4000:]
    assert not [b for b in BAD if b in log], log[-4000:]
    return log


def _stop(ros2, p, twice: bool = True) -> str:
    """Ctrl-C in a terminal: SIGINT to the whole process group (twice: launch forwards the
    terminal's to its nodes as well, and a user presses it again)."""
    ros2.signal_group(p)
    if twice:
        time.sleep(0.2)
        ros2.signal_group(p)
    p.wait(60)
    return _clean_exit(ros2, p)


# -- the docs' examples ----------------------------------------------------------------------
def check_build(ros2):
    r = ros2.run('colcon build --packages-select backhoe_dob && source install/setup.bash',
                 timeout=600, cwd=ros2.ws)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert 'Finished <<< backhoe_dob' in r.stdout


def check_executables(ros2):
    r = ros2.run('ros2 pkg executables backhoe_dob')
    assert r.returncode == 0, r.stderr
    assert sorted(ln.split()[1] for ln in r.stdout.splitlines()) == sorted(EXECUTABLES)


def check_show_args(ros2):
    r = ros2.run(f'{LAUNCH} --show-args')
    assert r.returncode == 0, r.stderr
    for arg in ('params_file', 'preset', 'mode', 'cycle', 'use_dob', 'actuation', 'record',
                'bag_path', 'namespace', 'exit_when_done', 'composed', 'use_sim_time'):
        assert f"'{arg}'" in r.stdout, arg
    assert 'lockstep or realtime' in r.stdout and 'dig-swing-dump-mismatch' in r.stdout


def check_launch_to_the_end(ros2):
    p = ros2.start(f'{LAUNCH} preset:=tuned record:=true', 'launch')
    p.wait(300)
    log = _clean_exit(ros2, p)
    for node in GRAPH + ('recorder_node',):
        assert re.search(rf'\[{node}-\d+\]: process has finished cleanly', log), node
    (bag,) = (ros2.cwd / 'bags').glob('backhoe_*')
    assert _read_bag(bag)['/joint_states'] >= 8500
    from backhoe_dob.analysis import load_run

    assert len(load_run(bag).t) == 8500  # the whole cycle: a state for every step


def _log_times(bag, topic: str) -> list[int]:
    from mcap.reader import make_reader
    out = []
    for path in sorted(Path(bag).glob('*.mcap')):
        with open(path, 'rb') as f:
            out += [m.log_time for _s, c, m in make_reader(f).iter_messages(topics=[topic])]
    return out


def check_sim_time_launch(ros2):
    p = ros2.start(f'{LAUNCH} use_sim_time:=true record:=true bag_path:=bags/sim', 'launch_sim')
    p.wait(300)
    _clean_exit(ros2, p)
    logs = _log_times(ros2.cwd / 'bags' / 'sim', '/joint_states')
    # on the plant's /clock: the 8.5 s cycle from 0, not the wall clock's epoch
    assert len(logs) >= 8500 and 0 <= min(logs) and max(logs) < 9_000_000_000, (
        len(logs), min(logs), max(logs))


def check_realtime_ctrl_c(ros2):
    p = ros2.start(f'{LAUNCH} mode:=realtime record:=true bag_path:=bags/rt', 'launch_rt')
    bag = ros2.cwd / 'bags' / 'rt'
    _wait(lambda: _bag_size(bag) > 500_000 or p.poll() is not None, 120, 'the bag to grow')
    log = _stop(ros2, p)
    for node in GRAPH + ('recorder_node',):
        assert re.search(rf'\[{node}-\d+\]: process has finished cleanly', log), node
    assert _read_bag(bag)['/joint_states'] > 100
    assert ros2.leftovers() == []


def check_two_namespaces(ros2):
    rigs = [ros2.start(f'{LAUNCH} namespace:={ns} mode:=realtime', f'launch_{ns}')
            for ns in ('rig1', 'rig2')]
    topics = []

    def both_publish():
        r = ros2.run('ros2 topic list', timeout=60)
        topics[:] = r.stdout.split()
        return {'/rig1/joint_states', '/rig2/joint_states', '/rig1/effort_command',
                '/rig2/effort_command'} <= set(topics)
    _wait(both_publish, 120, 'both graphs in ros2 topic list')
    assert '/joint_states' not in topics  # nothing outside the namespaces
    for p in rigs:
        _stop(ros2, p)


def check_controller_override(ros2, command):
    p = ros2.start(command, 'controller')
    _node_up(ros2, '/controller_node')
    assert _param(ros2, '/controller_node', 'use_dob') == 'Boolean value is: False'
    if 'kp:=' in command:
        assert _param(ros2, '/controller_node', 'kp') == \
            'Double values are: [400.0, 400.0, 400.0]'
        r = ros2.run('ros2 param describe /controller_node kp')
        assert r.returncode == 0 and 'Type: double array' in r.stdout and \
            'Min value: 0.0' in r.stdout, r.stdout
    _stop(ros2, p)


def check_replay(ros2, command):
    r = ros2.run(command, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert 'Traceback' not in r.stderr + r.stdout


def check_params_at_run_time(ros2):
    p = ros2.start(f'{LAUNCH} mode:=realtime record:=true bag_path:=bags/rt', 'launch_rt')
    _node_up(ros2, '/controller_node')
    _node_up(ros2, '/plant_node')
    assert _param(ros2, '/controller_node', 'torque_limit') == 'Double values are: []'
    r = ros2.run('ros2 param set /controller_node kp "[400, 400, 400]"')
    assert 'Set parameter successful' in r.stdout, r.stdout + r.stderr
    assert _param(ros2, '/controller_node', 'kp') == 'Double values are: [400.0, 400.0, 400.0]'
    r = ros2.run('ros2 param set /controller_node kp 5.0')  # one value for every joint
    assert 'Set parameter successful' in r.stdout, r.stdout + r.stderr
    assert _param(ros2, '/controller_node', 'kp') == 'Double values are: [5.0]'
    r = ros2.run('ros2 param set /controller_node use_dob 1')
    assert 'Setting parameter failed' in r.stdout + r.stderr and \
        'Wrong parameter type' in r.stdout + r.stderr, r.stdout + r.stderr
    r = ros2.run('ros2 param describe /plant_node soil.k_s')
    assert 'Read only: true' in r.stdout and 'Min value: 0.0' in r.stdout, r.stdout
    r = ros2.run('ros2 param set /plant_node soil.k_s 300.0')
    assert 'read-only' in r.stdout + r.stderr, r.stdout + r.stderr
    r = ros2.run('ros2 param dump /controller_node > controller.yaml')
    assert r.returncode == 0, r.stderr
    dump = (ros2.cwd / 'controller.yaml').read_text()
    assert 'torque_limit: []' in dump and 'null' not in dump, dump
    _stop(ros2, p)
    # the dump loads back: the same node from it alone has the set gains
    again = ros2.start('ros2 run backhoe_dob controller_node --ros-args --params-file '
                       'controller.yaml', 'controller_again')
    _node_up(ros2, '/controller_node')
    assert _param(ros2, '/controller_node', 'kp') == 'Double values are: [5.0]'
    assert _param(ros2, '/controller_node', 'mode') == 'String value is: realtime'
    _stop(ros2, again)


def check_ros2_control(ros2, command):
    p = ros2.start(command, 'controller_rc')
    assert ros2.wait_for_log(p, 'commands on /effort_controller/commands', 60), ros2.log(p)
    _wait(lambda: 'std_msgs/msg/Float64MultiArray' in ros2.run(
        'ros2 topic info /effort_controller/commands --no-daemon', timeout=60).stdout,
        60, 'the commands topic')
    _stop(ros2, p)


#: docs/ros2.md, "Trajectories from anyone" (and "On a topic-based ros2_control robot")
TRAJECTORY_PUB = ('ros2 topic pub --once -w 1 /controller_node/joint_trajectory '
                  'trajectory_msgs/msg/JointTrajectory "{joint_names: [bucket, boom, stick], '
                  'points: [{positions: [-0.9, 0.45, -1.3], time_from_start: {sec: 2}}]}"')
REFERENCE_PUB = ('ros2 topic pub --once -w 1 --qos-durability transient_local '
                 '--qos-reliability reliable /reference_trajectory '
                 'trajectory_msgs/msg/JointTrajectory "{joint_names: [boom, stick, bucket], '
                 'points: [{positions: [0.45, -1.3, -0.9], time_from_start: {sec: 2}}]}"')
TAKEN = 'reference received: 1 points (spline, from the running reference), 2.00 s from'
ROBOT_STATES = ('ros2 topic pub -r 100 /robot_joint_states sensor_msgs/msg/JointState '
                '"{header: {stamp: now}, name: [stick, bucket, boom], position: [-1.265, '
                '-0.808, 0.502], velocity: [0.0, 0.0, 0.0]}"')
ROBOT_COMMANDS = 'ros2 topic echo --once /robot_joint_commands'


def check_joint_trajectory(ros2):
    p = ros2.start(f'{LAUNCH} mode:=realtime', 'launch_jtc')
    _node_up(ros2, '/controller_node')
    assert ros2.wait_for_log(p, 'reference received', 60), ros2.log(p)[-3000:]
    for command in (TRAJECTORY_PUB, REFERENCE_PUB):
        before = ros2.log(p).count(TAKEN)
        r = ros2.run(command, timeout=60)
        assert r.returncode == 0 and 'publishing #1' in r.stdout, r.stdout + r.stderr
        _wait(lambda: ros2.log(p).count(TAKEN) > before, 60, 'the trajectory taken')
    assert 'rejected reference_trajectory' not in ros2.log(p)
    _stop(ros2, p)


def check_topic_based(ros2, command):
    p = ros2.start(command, 'controller_tb')
    assert ros2.wait_for_log(p, 'commands on /robot_joint_commands', 60), ros2.log(p)
    robot = ros2.start(ROBOT_STATES, 'robot_states')
    r = ros2.run(TRAJECTORY_PUB, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    r = ros2.run(ROBOT_COMMANDS, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert '- boom\n- stick\n- bucket' in out and 'position: []' in out and \
        'velocity: []' in out, out
    efforts = [float(ln[2:]) for ln in out.split('effort:')[1].split('---')[0].splitlines()
               if ln.startswith('- ')]
    assert len(efforts) == 3 and all(abs(e) < 1e4 for e in efforts), out
    ros2.signal_group(robot)  # ros2 topic pub ends on Ctrl-C (its exit code is its own)
    robot.wait(60)
    _stop(ros2, p)


def check_realtime_priority(ros2, command):
    # docs/realtime.md: "with realtime_priority etc. set"
    (ros2.cwd / 'my_params.yaml').write_text(
        '/**:\n  ros__parameters:\n    realtime_priority: 10\n    lock_memory: true\n')
    p = ros2.start(command, 'launch_rt_priority')
    for node in ('/plant_node', '/controller_node', '/observer_node', '/trajectory_node'):
        _node_up(ros2, node)
    assert ros2.wait_for_log(p, 'controller ready: realtime', 60), ros2.log(p)[-3000:]
    assert _param(ros2, '/plant_node', 'realtime_priority') == 'Integer value is: 10'
    # one Ctrl-C: at SCHED_FIFO the nodes end within the 0.2 s before a second one, so
    # ros2 launch has put Python's SIGINT handler back when it comes and dies of it (-2, on
    # the unchanged code too); two Ctrl-C are check_realtime_ctrl_c's
    log = _stop(ros2, p, twice=False)
    for node in GRAPH:
        assert re.search(rf'\[{node}-\d+\]: process has finished cleanly', log), node


def check_composed(ros2):
    # the launch's composed argument (docs/ros2.md's table): one process, ends by itself
    p = ros2.start(f'{LAUNCH} composed:=true record:=true bag_path:=bags/composed',
                   'launch_composed')
    p.wait(300)
    log = _clean_exit(ros2, p)
    assert re.search(r'\[composed_node-\d+\]: process has finished cleanly', log), log[-3000:]
    from backhoe_dob.analysis import load_run

    assert len(load_run(ros2.cwd / 'bags' / 'composed').t) == 8500


def check_hydraulic_launch(ros2):
    # docs/ros2.md, "Hydraulic actuation": the cycle on valves, to its end, recorded
    p = ros2.start(f'{LAUNCH} actuation:=hydraulic record:=true bag_path:=bags/hydraulic',
                   'launch_hydraulic')
    p.wait(600)
    log = _clean_exit(ros2, p)
    for node in GRAPH + ('recorder_node',):
        assert re.search(rf'\[{node}-\d+\]: process has finished cleanly', log), node
    bag = ros2.cwd / 'bags' / 'hydraulic'
    counts = _read_bag(bag)
    assert counts['/chamber_pressures'] >= 8500 and counts['/valve_command'] >= 8500, counts
    from backhoe_dob.analysis import analyze_bag, energy_cycles

    run = analyze_bag(bag)
    assert run.samples == 8500
    assert [row['cycle'] for row in energy_cycles(bag, run)] == ['dig']


def check_lifecycle(ros2, command):
    # docs/ros2.md, "Lifecycle": a managed controller brought up and held by hand
    p = ros2.start(command, 'controller_managed')
    assert ros2.wait_for_log(p, 'lifecycle managed: unconfigured', 60), ros2.log(p)
    steps = (('get', 'unconfigured [1]'), ('set', 'configure', 'Transitioning successful'),
             ('get', 'inactive [2]'), ('set', 'activate', 'Transitioning successful'),
             ('get', 'active [3]'), ('set', 'cleanup', 'Unknown transition requested'),
             ('get', 'active [3]'), ('set', 'deactivate', 'Transitioning successful'),
             ('get', 'inactive [2]'))
    for verb, *transition, said in steps:
        r = ros2.run(' '.join(['ros2 lifecycle', verb, '/controller_node', *transition]),
                     timeout=60)
        assert said in r.stdout + r.stderr, (verb, r.stdout + r.stderr, ros2.log(p))
    r = ros2.run('ros2 topic info /effort_command --no-daemon', timeout=60)
    assert 'Publisher count: 1' in r.stdout, r.stdout + r.stderr  # configured: its writer
    log = _stop(ros2, p)
    assert 'controller ready' in log and 'inactive: holding' in log, log[-3000:]


def check_managed_launch(ros2, command):
    # the launch configures and activates the two, and the cycle runs to its end
    p = ros2.start(command, 'launch_managed')
    p.wait(300)
    log = _clean_exit(ros2, p)
    for node in ('controller_node', 'observer_node'):
        assert re.search(rf'\[{node}-\d+\]: process has finished cleanly', log), node
        assert f'[{node}]: configured' in log and f'[{node}]: active' in log, log[-3000:]
    from backhoe_dob.analysis import load_run

    assert len(load_run(ros2.cwd / 'bags' / 'managed').t) == 8500
    # a configure that fails ends the launch, naming the node: the controller alone (its
    # own block) on a URDF whose joints are named but that no parser builds
    (ros2.cwd / 'bad.urdf').write_text((REPO_ROOT / 'config' / 'backhoe.urdf').read_text()
                                       .replace('<parent link="stick_link"/>',
                                                '<parent link="nowhere"/>'))
    (ros2.cwd / 'bad_controller.yaml').write_text(
        'controller_node:\n  ros__parameters:\n    urdf_path: bad.urdf\n')
    r = ros2.run(f'{LAUNCH} lifecycle:=managed params_file:=bad_controller.yaml',
                 timeout=180)
    out = r.stdout + r.stderr
    assert r.returncode == 1 and 'controller_node failed to configure' in out, out[-4000:]
    assert 'configure failed: cannot parse URDF' in out, out[-4000:]
    assert ros2.leftovers() == []


EXAMPLES = {
    'colcon build --packages-select backhoe_dob && source install/setup.bash': check_build,
    'ros2 pkg executables backhoe_dob': check_executables,
    f'{LAUNCH} --show-args': check_show_args,
    f'{LAUNCH} preset:=tuned record:=true': check_launch_to_the_end,
    f'{LAUNCH} mode:=realtime record:=true bag_path:=bags/rt': check_realtime_ctrl_c,
    f'{LAUNCH} use_sim_time:=true record:=true bag_path:=bags/sim': check_sim_time_launch,
    f'{LAUNCH} namespace:=rig1 mode:=realtime': check_two_namespaces,
    f'{LAUNCH} namespace:=rig2 mode:=realtime': check_two_namespaces,
    'ros2 topic list': check_two_namespaces,
    f'ros2 run backhoe_dob controller_node --ros-args --params-file {CFG} -p use_dob:=false':
        check_controller_override,
    f'ros2 run backhoe_dob controller_node --ros-args --params-file {CFG} -p use_dob:=false '
    '-p kp:=[400.0,400.0,400.0]': check_controller_override,
    'ros2 param describe /controller_node kp': check_controller_override,
    f'ros2 run backhoe_dob replay_node --ros-args --params-file {CFG} '
    '-p bag:=src/backhoe_dob/bags/sample_dig -p exit_when_done:=true': check_replay,
    'ros2 param get /controller_node torque_limit': check_params_at_run_time,
    'ros2 param set /controller_node kp "[400, 400, 400]"': check_params_at_run_time,
    'ros2 param set /controller_node kp 5.0': check_params_at_run_time,
    'ros2 param set /controller_node use_dob 1': check_params_at_run_time,
    'ros2 param describe /plant_node soil.k_s': check_params_at_run_time,
    'ros2 param dump /controller_node > controller.yaml': check_params_at_run_time,
    f'ros2 run backhoe_dob controller_node --ros-args --params-file {CFG} -p mode:=realtime '
    '-p command_interface:=forward_command -p command_controller:=effort_controller '
    '-p "command_joints:=[bucket, stick, boom]"': check_ros2_control,
    f'{LAUNCH} mode:=realtime params_file:=my_params.yaml': check_realtime_priority,
    TRAJECTORY_PUB: check_joint_trajectory,
    REFERENCE_PUB: check_joint_trajectory,
    f'ros2 run backhoe_dob controller_node --ros-args --params-file {CFG} -p mode:=realtime '
    '-p command_interface:=topic_based -p joint_commands_topic:=/robot_joint_commands '
    '-p "command_joints:=[boom, stick, bucket]" -r joint_states:=/robot_joint_states':
        check_topic_based,
    ROBOT_STATES: check_topic_based,
    ROBOT_COMMANDS: check_topic_based,
    f'{LAUNCH} actuation:=hydraulic record:=true bag_path:=bags/hydraulic':
        check_hydraulic_launch,
    f'ros2 run backhoe_dob controller_node --ros-args --params-file {CFG} '
    '-p lifecycle:=managed': check_lifecycle,
    'ros2 lifecycle get /controller_node': check_lifecycle,
    'ros2 lifecycle set /controller_node configure': check_lifecycle,
    'ros2 lifecycle set /controller_node activate': check_lifecycle,
    'ros2 lifecycle set /controller_node deactivate': check_lifecycle,
    f'{LAUNCH} lifecycle:=managed record:=true bag_path:=bags/managed': check_managed_launch,
}
DOC_EXAMPLES = sorted({c for _, c in examples() if kind(c) == 'ros2'})


def test_every_ros2_example_of_the_docs_is_checked_here():
    # no find_ros2_env: this one holds without the CLI too
    assert sorted(EXAMPLES) == DOC_EXAMPLES


@pytest.mark.parametrize('check', sorted({f.__name__: f for f in EXAMPLES.values()}.items()),
                         ids=lambda item: item[0])
def test_docs_example(check, ros2):
    name, func = check
    commands = [c for c, f in EXAMPLES.items() if f is func]
    if func.__code__.co_argcount == 2:
        for command in commands:
            if command.startswith(('ros2 run', 'ros2 launch')):
                func(ros2, command)
    else:
        func(ros2)


@pytest.mark.parametrize('exe', EXECUTABLES)
def test_ros2_run_starts_every_executable_and_ctrl_c_ends_it(exe, ros2, tmp_path):
    if exe == 'backhoe-dob':
        r = ros2.run('ros2 run backhoe_dob backhoe-dob simulate --duration 0.2 --json')
        assert r.returncode == 0 and '"position_rms_rad"' in r.stdout, r.stdout + r.stderr
        return
    args = {'replay_node': f'-p bag:={REPO_ROOT / "bags" / "sample_dig"} -p loop:=true',
            'recorder_node': f'-p bag_path:={tmp_path / "bag"}',
            'frontend_node': '-p frontend.port:=0 -p frontend.http_port:=0'}.get(exe, '')
    p = ros2.start(f'ros2 run backhoe_dob {exe} --ros-args {args}'.strip(), exe)
    _node_up(ros2, '/plant_node' if exe == 'composed_node' else f'/{exe}')
    log = _stop(ros2, p)
    if exe == 'replay_node':  # interrupted, it says how far it got (and nothing fails)
        assert 'replay stopped: published' in log, log[-4000:]


def test_a_bad_launch_argument_leaves_nothing_running(ros2):
    for arg, words in (('use_dob:=maybe', "use_dob must be true or false, got 'maybe'"),
                       ('preset:=nope', "unknown preset 'nope'"),
                       ('record:=yes', "record must be one of true, false, got 'yes'"),
                       ('params_file:=/no/such.yaml', 'parameter file not found'),
                       ('lifecycle:=sometimes', 'lifecycle must be one of autostart, managed'),
                       ('lifecycle:=managed composed:=true',
                        'lifecycle managed: this launch drives one lifecycle node per process')):
        r = ros2.run(f'{LAUNCH} {arg}', timeout=120)
        out = r.stdout + r.stderr
        assert r.returncode == 1 and words in out, (arg, out)
        assert [ln for ln in out.splitlines() if '[ERROR]' in ln or words in ln] == \
            [ln for ln in out.splitlines() if words in ln], (arg, out)  # said once
        assert 'process started' not in out, arg
        assert ros2.leftovers() == [], arg


def test_a_node_that_refuses_its_parameters_ends_the_launch(ros2):
    # a waypoint out of reach: only the trajectory node, with the arm's model, can tell
    (ros2.cwd / 'bad.yaml').write_text(
        '/**:\n  ros__parameters:\n    cycle_waypoints: [9.0, 0.45, -1.5708, 1.95, 0.06, '
        '-2.0944, 1.75, -0.055, -2.3562, 1.50, -0.20, -2.618, 1.00, -0.22, -3.0543, 0.80, '
        '-0.02, -4.0143, 0.90, 0.45, -4.1888]\n')
    r = ros2.run(f'{LAUNCH} params_file:=bad.yaml', timeout=180)
    out = r.stdout + r.stderr
    assert r.returncode == 1, out
    assert 'is out of reach' in out and 'trajectory_node exited with code 2' in out, out
    assert ros2.leftovers() == []


def test_the_composed_launch_runs_the_cycle_in_one_process_and_ends(ros2):
    check_composed(ros2)


def test_exit_when_done_false_keeps_a_lockstep_launch_running(ros2):
    p = ros2.start(f'{LAUNCH} exit_when_done:=false', 'launch_stay')
    assert ros2.wait_for_log(p, 'done: 8500 steps', 240), ros2.log(p)[-3000:]
    time.sleep(2.0)  # not a timing assertion: the launch must not end on its own now
    assert p.poll() is None, ros2.log(p)[-3000:]
    _stop(ros2, p)
