"""Every input a ROS user gives is used or refused with one line (issue 20): ``--ros-args``,
``-p`` values, parameter files and the launch's arguments; no traceback for any of them.

The tests without the ``ros_cli`` mark start the executables as ``backhoe-dob run`` does
(``python -m backhoe_dob.nodes.entry <executable>``); the ``ros_cli`` ones do the same with
the real ``ros2 run`` and ``ros2 launch`` on a colcon install (they skip without the CLI).
"""
from __future__ import annotations

from pathlib import Path
import re
import subprocess
import sys
import time

import pytest

from rosproc import REPO_ROOT, RosClient, allocate_domain_id, ros_env

EXECUTABLES = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node',
               'recorder_node', 'replay_node', 'haptic_bridge_node', 'frontend_node',
               'composed_node')
LAUNCH = 'ros2 launch backhoe_dob backhoe_dob.launch.py'
READY = {'controller_node': 'controller ready', 'observer_node': 'observer ready',
         'haptic_bridge_node': 'haptic bridge ready', 'plant_node': 'plant ready'}
#: A site directory whose sitecustomize hides the compiled kernels from the process.
NO_KERNELS = '''import sys
class _Hide:
    def find_spec(self, name, path=None, target=None):
        if name == 'backhoe_dob.core.model._kernels':
            raise ImportError('hidden by the test')
sys.meta_path.insert(0, _Hide())
'''


def _entry(executable: str, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run an executable to its end (it must end by itself: a refused input)."""
    return subprocess.run([sys.executable, '-m', 'backhoe_dob.nodes.entry', executable, *args],
                          env=ros_env(allocate_domain_id()), cwd=REPO_ROOT, text=True,
                          capture_output=True, timeout=timeout)


def _lines(text: str) -> list[str]:
    """The lines a user reads, but ros2 run's own ``[ros2run]: Process exited ...``."""
    return [ln for ln in text.splitlines() if ln.strip() and not ln.startswith('[ros2run]')]


def _one_line(text: str) -> str:
    lines = _lines(text)
    assert len(lines) == 1 and 'Traceback' not in text, text
    return lines[0]


class Rosout:
    """What the nodes of a domain publish on ``/rosout``, read from before they start (the
    topic is transient local, but keeps a message 10 s only)."""

    def __init__(self, domain: int) -> None:
        from rcl_interfaces.msg import Log
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        self.client = RosClient(domain, name='rosout_reader')
        self.msgs: list = []
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.client.node.create_subscription(Log, '/rosout', self.msgs.append, qos)

    def of(self, node: str, text: str) -> list[str]:
        return [m.msg for m in self.msgs if m.name == node and text in m.msg]

    def wait_for(self, node: str, text: str, timeout: float = 60.0) -> list[str]:
        """Every message of `node` holding `text`, once one came and 1 s more passed."""
        self.client.spin_until(lambda: self.of(node, text), timeout)
        self.client.spin_for(1.0)
        return self.of(node, text)

    def close(self) -> None:
        self.client.close()


@pytest.fixture
def rosout(ros_procs):
    reader = Rosout(ros_procs.domain_id)
    try:
        yield reader
    finally:
        reader.close()


# -- --ros-args -------------------------------------------------------------------------
BAD_ROS_ARGS = {
    '--log-level verbose': '--log-level verbose: a log level is one of debug',
    '-r foo': '-r foo: a remap rule is FROM:=TO',
    '--no-such-flag': 'unknown ROS argument --no-such-flag',
    '--log-level': '--log-level needs a value',
}
CASES = [(exe, '-r foo') for exe in EXECUTABLES] + [
    (exe, args) for exe in ('controller_node', 'composed_node') for args in BAD_ROS_ARGS
    if args != '-r foo']


@pytest.mark.parametrize('executable,args', CASES)
def test_bad_ros_args_end_every_executable_with_one_line_and_exit_2(executable, args):
    # rclpy.init raised RCLError (or UnknownROSArgsError): a traceback and exit 1
    r = _entry(executable, '--ros-args', *args.split())
    assert r.returncode == 2, r.stdout + r.stderr
    line = _one_line(r.stdout + r.stderr)
    assert line.startswith('bad --ros-args: ') and BAD_ROS_ARGS[args] in line, line


# -- values a node refuses --------------------------------------------------------------
@pytest.mark.parametrize('executable', EXECUTABLES)
def test_a_wrong_joint_names_is_what_every_executable_names(executable):
    # the controller said `mass_scale and inertia_scale need 1 or 3 values`, the haptic
    # bridge `haptic.joint_scale needs 1 or 1 values`: neither was set
    r = _entry(executable, '--ros-args', '-p', 'joint_names:=[a]', '-p', 'kp:=[1.0,2.0,3.0]')
    assert r.returncode == 2, r.stdout + r.stderr
    line = _one_line(r.stdout + r.stderr)
    assert "joint_names ['a'] do not match the model's moving joints ['boom', 'stick', " \
        "'bucket'] (locked: ['swing'])" in line, line


def test_a_negative_gain_is_refused_as_given(tmp_path):
    # `k0 [-5.0]` was refused as `got [-5.0, -5.0, -5.0]`
    r = _entry('observer_node', '--ros-args', '-p', 'k0:=[-5.0]')
    assert r.returncode == 2, r.stdout + r.stderr
    assert _one_line(r.stderr).endswith('k0 must be >= 0 (each value), got [-5.0]'), r.stderr


def test_a_yaml_error_in_a_parameter_file_names_its_line_and_column(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    kp: [900.0,\n')
    r = _entry('controller_node', '--ros-args', '--params-file', str(bad))
    assert r.returncode == 2, r.stdout + r.stderr
    line = _one_line(r.stderr)
    assert f'cannot parse parameter file {bad} (line 4, column 1)' in line, line


# -- names a node does not read: warned once, on the terminal and /rosout ------------------
TYPO_FILE = '/**:\n  ros__parameters:\n    kpp: 3.0\n'
TYPOS = [
    ('controller_node', '-p kpp:=3', "unknown parameter 'kpp' ignored (did you mean 'kp'?)"),
    ('controller_node', '-p k_0:=[3.0]',
     "unknown parameter 'k_0' ignored (did you mean 'k0'?)"),
    ('haptic_bridge_node', '-p haptic.scal:=0.5',
     "unknown parameter 'haptic.scal' ignored (did you mean 'haptic.scale'?)"),
    ('controller_node', '--params-file typo.yaml',
     "unknown parameter 'kpp' ignored (did you mean 'kp'?)"),
]


def _typo_args(args: str, folder: Path) -> list[str]:
    (folder / 'typo.yaml').write_text(TYPO_FILE)
    return [str(folder / a) if a == 'typo.yaml' else a for a in args.split()]


@pytest.mark.ros
@pytest.mark.parametrize('executable,args,warning', TYPOS, ids=[t[1] for t in TYPOS])
def test_a_typo_is_warned_about_once_on_the_terminal_and_rosout(executable, args, warning,
                                                                ros_procs, rosout, tmp_path):
    p = ros_procs.start_module('backhoe_dob.nodes.entry', executable, '--ros-args',
                               *_typo_args(args, tmp_path), name=executable)
    p.wait_for_line(READY[executable], stream='any')
    assert rosout.wait_for(executable, warning) == [warning]
    assert (p.stdout() + p.stderr()).count(warning) == 1, p.output()


# -- the core's warnings reach the node's logger -------------------------------------------
@pytest.mark.ros
def test_the_missing_kernels_warning_reaches_rosout_and_says_how_to_build_them(
        ros_procs, rosout, tmp_path):
    (tmp_path / 'sitecustomize.py').write_text(NO_KERNELS)
    p = ros_procs.start_module('backhoe_dob.nodes.entry', 'controller_node',
                               name='controller_node',
                               env={'PYTHONPATH': f'{tmp_path}:{REPO_ROOT}'})
    p.wait_for_line('controller ready', stream='any')
    text = 'the compiled kernels are not built (hidden by the test); run `make kernels` in ' \
        'the source tree; running the Pinocchio path (slower)'
    assert rosout.wait_for('controller_node', 'compiled kernels') == [text]
    assert (p.stdout() + p.stderr()).count('compiled kernels') == 1, p.output()


def test_the_kernels_hint_fits_how_the_package_was_installed(tmp_path):
    from backhoe_dob.core.model.kernels import rebuild_hint

    source = tmp_path / 'src' / 'backhoe_dob' / 'core' / 'model'
    source.mkdir(parents=True)
    (source / '_kernels.c').write_text('')
    assert rebuild_hint(str(source / 'kernels.py')) == 'run `make kernels` in the source tree'
    prefix = tmp_path / 'ws' / 'install' / 'backhoe_dob'
    colcon = prefix / 'lib' / 'python3.11' / 'site-packages' / 'backhoe_dob' / 'core' / 'model'
    colcon.mkdir(parents=True)
    (prefix / 'share' / 'colcon-core' / 'packages').mkdir(parents=True)
    (prefix / 'share' / 'colcon-core' / 'packages' / 'backhoe_dob').write_text('rclpy')
    hint = rebuild_hint(str(colcon / 'kernels.py'))
    assert hint.startswith('rebuild the package in its colcon workspace: `colcon build '
                           '--packages-select backhoe_dob`') and str(prefix) in hint, hint
    pip = tmp_path / 'venv' / 'lib' / 'python3.11' / 'site-packages' / 'backhoe_dob' / 'core'
    assert rebuild_hint(str(pip / 'model' / 'kernels.py')).startswith(
        'reinstall the package with pip')


# -- the same with the real ros2 command line -----------------------------------------------
def _ros2_one_line(ros2, command: str, want: str) -> str:
    r = ros2.run(command, timeout=180)
    out = r.stdout + r.stderr
    assert r.returncode == 2 and want in _one_line(out), (command, out)
    return out


@pytest.mark.ros_cli
@pytest.mark.ros
@pytest.mark.parametrize('args,want', [
    ('--ros-args --log-level verbose', 'bad --ros-args: --log-level verbose: a log level'),
    ('--ros-args -r foo', 'bad --ros-args: -r foo: a remap rule is FROM:=TO'),
    ('--ros-args -p "joint_names:=[a]"', "joint_names ['a'] do not match the model's"),
    ('--ros-args --params-file bad.yaml', '(line 4, column 1)'),
], ids=['log-level', 'remap', 'joint_names', 'yaml'])
@pytest.mark.parametrize('exe', ['controller_node', 'composed_node'])
def test_ros2_run_refuses_bad_input_with_one_line_and_exit_2(exe, args, want, ros2):
    (ros2.cwd / 'bad.yaml').write_text('/**:\n  ros__parameters:\n    kp: [900.0,\n')
    _ros2_one_line(ros2, f'ros2 run backhoe_dob {exe} {args}', want)
    assert ros2.leftovers() == []


@pytest.mark.ros_cli
@pytest.mark.ros
def test_ros2_run_refuses_a_negative_gain_as_given(ros2):
    _ros2_one_line(ros2, 'ros2 run backhoe_dob observer_node --ros-args -p "k0:=[-5.0]"',
                   'k0 must be >= 0 (each value), got [-5.0]')


@pytest.mark.ros_cli
@pytest.mark.ros
@pytest.mark.parametrize('executable,args,warning', TYPOS, ids=[t[1] for t in TYPOS])
def test_ros2_run_warns_once_about_a_typo_on_the_terminal_and_rosout(executable, args,
                                                                     warning, ros2):
    reader = Rosout(ros2.domain_id)
    try:
        quoted = ' '.join(f'"{a}"' if '[' in a else a for a in _typo_args(args, ros2.cwd))
        p = ros2.start(f'ros2 run backhoe_dob {executable} --ros-args {quoted}', executable)
        assert ros2.wait_for_log(p, READY[executable], 90), ros2.log(p)
        assert reader.wait_for(executable, warning) == [warning]
        assert ros2.log(p).count(warning) == 1, ros2.log(p)
    finally:
        reader.close()


@pytest.mark.ros_cli
@pytest.mark.ros
def test_ros2_run_on_a_colcon_install_without_kernels_says_to_colcon_build(ros2, tmp_path):
    (tmp_path / 'site').mkdir()
    (tmp_path / 'site' / 'sitecustomize.py').write_text(NO_KERNELS)
    reader = Rosout(ros2.domain_id)
    try:
        p = ros2.start(f'env PYTHONPATH={tmp_path / "site"}:$PYTHONPATH ros2 run backhoe_dob '
                       'controller_node', 'controller_node')
        assert ros2.wait_for_log(p, 'controller ready', 90), ros2.log(p)
        (msg,) = reader.wait_for('controller_node', 'compiled kernels')
        assert '`colcon build --packages-select backhoe_dob`' in msg and \
            str(ros2.install) in msg and 'make' not in msg, msg
    finally:
        reader.close()


@pytest.mark.ros_cli
@pytest.mark.ros
def test_ros2_param_describe_lists_every_preset(ros2):
    from backhoe_dob.core.config import preset_names

    p = ros2.start('ros2 run backhoe_dob plant_node', 'plant')
    assert ros2.wait_for_log(p, 'plant ready', 90), ros2.log(p)
    r = ros2.run('ros2 param describe /plant_node preset', timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    constraints = r.stdout.split('Additional constraints:')[1]
    for preset in preset_names():
        assert re.search(rf'\b{preset}(,|$)', constraints.strip()), (preset, r.stdout)
    assert 'dig-swing-dump-mismatch' in constraints


@pytest.mark.ros_cli
@pytest.mark.ros
def test_the_trajectory_node_reads_the_teleop_twist_best_effort_as_documented(ros2):
    doc = (REPO_ROOT / 'docs' / 'ros2.md').read_text()
    row = next(ln for ln in doc.splitlines() if ln.startswith('| `teleop/bucket_twist` |'))
    assert 'reliable' in row and 'the trajectory node and the bridge read it best effort' \
        in row, row
    p = ros2.start('ros2 run backhoe_dob trajectory_node', 'trajectory')
    assert ros2.wait_for_log(p, 'dig cycle published', 90), ros2.log(p)
    info = ''
    end = time.monotonic() + 60
    while 'Subscription count: 1' not in info and time.monotonic() < end:
        info = ros2.run('ros2 topic info --verbose /teleop/bucket_twist --no-daemon',
                        timeout=60).stdout
    sub = info.split('Subscription count: 1')[1]
    assert 'Node name: trajectory_node' in sub and 'Reliability: BEST_EFFORT' in sub, info


# -- the launch -----------------------------------------------------------------------------
def _launch_refuses(ros2, args: str, *want: str) -> list[str]:
    """The launch with `args` ends with exit code 1 before any node starts, one line per
    bad value (each in `want`, in order)."""
    r = ros2.run(f'{LAUNCH} {args}', timeout=180)
    out = r.stdout + r.stderr
    assert r.returncode == 1 and 'process started' not in out, out
    said = out.split('Caught exception in launch (see debug for traceback): ', 1)[1]
    lines = said.strip().splitlines()
    assert len(lines) == len(want) and all(w in ln for w, ln in zip(want, lines)), out
    assert ros2.leftovers() == []
    return lines


@pytest.mark.ros_cli
@pytest.mark.ros
def test_the_launch_checks_the_whole_configuration_before_any_node_starts(ros2):
    # a bad dt started all four nodes, which printed 12 error lines between them
    (ros2.cwd / 'dt.yaml').write_text('/**:\n  ros__parameters:\n    dt: 5.0\n')
    _launch_refuses(ros2, 'params_file:=dt.yaml', 'dt must be within [1e-05, 0.1], got 5.0')
    (ros2.cwd / 'two.yaml').write_text(
        '/**:\n  ros__parameters:\n    dt: 5.0\n    kp: [-1.0]\n    kpp: 3.0\n')
    _launch_refuses(ros2, 'params_file:=two.yaml', "unknown parameter 'kpp' in block '/**' "
                    "(did you mean 'kp'?)")
    (ros2.cwd / 'two.yaml').write_text('/**:\n  ros__parameters:\n    dt: 5.0\n    kp: [-1.0]\n')
    _launch_refuses(ros2, 'params_file:=two.yaml use_dob:=maybe', 'dt must be within',
                    'kp must be >= 0 (each value), got [-1.0]',
                    "use_dob must be true or false, got 'maybe'")
    (ros2.cwd / 'yaml.yaml').write_text('/**:\n  ros__parameters:\n    dt: [0.001,\n')
    _launch_refuses(ros2, 'params_file:=yaml.yaml', 'yaml.yaml (line 4, column 1)')
    _launch_refuses(ros2, 'use_dob:=maybe', "use_dob must be true or false, got 'maybe'")
    _launch_refuses(ros2, 'use_bod:=false namespace:=rig-1',  # not silently ignored
                    "unknown launch argument 'use_bod' (did you mean 'use_dob'?)",
                    "namespace 'rig-1': Invalid namespace")
    _launch_refuses(ros2, 'preset:=dig-swing-dump cycle:=dig',
                    "cycle:=dig contradicts preset dig-swing-dump, which sets cycle "
                    "'dig-swing-dump'")


def _params(ros2, node: str, *names: str) -> list[str]:
    out = []
    for name in names:
        end = time.monotonic() + 60
        while True:
            r = ros2.run(f'ros2 param get {node} {name}', timeout=60)
            if r.returncode == 0 or time.monotonic() > end:
                break
        assert r.returncode == 0, r.stdout + r.stderr
        out.append(r.stdout.partition(':')[2].strip())
    return out


@pytest.mark.ros_cli
@pytest.mark.ros
def test_a_launch_argument_left_at_its_default_leaves_the_parameter_file_alone(ros2):
    # the launch set mode, use_dob, preset, cycle and exit_when_done on every node: a file's
    # `mode: realtime` ran lockstep, its `use_dob: false` with the observer
    shipped = (ros2.share / 'config' / 'backhoe_dob.yaml').read_text()
    (ros2.cwd / 'rt.yaml').write_text(
        shipped.replace('    mode: lockstep ', '    mode: realtime ')
        + '/controller_node:\n  ros__parameters:\n    use_dob: false\n')
    p = ros2.start(f'{LAUNCH} params_file:=rt.yaml some_other:=1', 'launch_file')
    assert ros2.wait_for_log(p, 'controller ready: realtime', 120), ros2.log(p)[-3000:]
    assert ros2.log(p).count("launch argument 'some_other' is not one of") == 1
    assert _params(ros2, '/plant_node', 'mode', 'exit_when_done', 'cycle') == \
        ['realtime', 'False', 'dig']  # auto: as the file says in realtime
    assert _params(ros2, '/controller_node', 'use_dob', 'preset') == ['False', '']
    ros2.signal_group(p)
    p.wait(60)


@pytest.mark.ros_cli
@pytest.mark.ros
def test_launch_arguments_given_reach_every_node_of_the_composed_process(ros2):
    p = ros2.start(f'{LAUNCH} composed:=true mode:=realtime use_dob:=false preset:=tuned',
                   'launch_composed')
    assert ros2.wait_for_log(p, 'controller ready: realtime', 120), ros2.log(p)[-3000:]
    assert _params(ros2, '/controller_node', 'use_dob', 'mode', 'preset') == \
        ['False', 'realtime', 'tuned']
    assert _params(ros2, '/plant_node', 'mode', 'exit_when_done') == ['realtime', 'False']
    assert _params(ros2, '/observer_node', 'mode') == ['realtime']
    ros2.signal_group(p)
    p.wait(60)
