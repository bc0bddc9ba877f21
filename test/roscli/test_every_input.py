"""Every input a ROS user gives is used or refused with one line (issue 20): ``--ros-args``,
``-p`` values, parameter files and the launch's arguments; no traceback for any of them.

The tests without a mark start the executables as ``backhoe-dob run`` does (``python -m
backhoe_dob.nodes.entry <executable>``); the ``ros_cli`` ones repeat what matters with the
real ``ros2 run`` and ``ros2 launch`` from a colcon install.
"""
from __future__ import annotations

import subprocess
import sys

import pytest

from rosproc import REPO_ROOT, allocate_domain_id, ros_env

EXECUTABLES = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node',
               'recorder_node', 'replay_node', 'haptic_bridge_node', 'frontend_node',
               'composed_node')


def _entry(executable: str, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run an executable to its end (it must end by itself: a refused input)."""
    return subprocess.run([sys.executable, '-m', 'backhoe_dob.nodes.entry', executable, *args],
                          env=ros_env(allocate_domain_id()), cwd=REPO_ROOT, text=True,
                          capture_output=True, timeout=timeout)


def _one_line(r: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and 'Traceback' not in r.stderr, r.stdout + r.stderr
    return lines[0]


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
    r = _entry(executable, '--ros-args', *args.split())
    assert r.returncode == 2, r.stdout + r.stderr
    line = _one_line(r)
    assert line.startswith('bad --ros-args: ') and BAD_ROS_ARGS[args] in line, line


@pytest.mark.parametrize('executable', EXECUTABLES)
def test_a_wrong_joint_names_is_what_every_executable_names(executable):
    # the controller said `mass_scale and inertia_scale need 1 or 3 values`, the haptic
    # bridge `haptic.joint_scale needs 1 or 1 values`: neither was set
    r = _entry(executable, '--ros-args', '-p', 'joint_names:=[a]', '-p', 'kp:=[1.0,2.0,3.0]')
    assert r.returncode == 2, r.stdout + r.stderr
    line = _one_line(r)
    assert "joint_names ['a'] do not match the model's moving joints ['boom', 'stick', " \
        "'bucket'] (locked: ['swing'])" in line, line
