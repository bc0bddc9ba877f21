"""Nothing `backhoe-dob run` starts outlives it, and it leaves no temporary directory.

`run` is killed the ways a user kills it: SIGKILL (its nodes must still end: they asked the
kernel for a SIGTERM when it dies), two Ctrl-Cs in a row (the second must not cut the
orderly stop short: every node ends, the bag is complete, exit 130), and a normal end.
"""
from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

from rosproc import REPO_ROOT, allocate_domain_id, ros_env

pytestmark = pytest.mark.ros


def _stat(pid: int) -> tuple[int, int, str] | None:
    """(ppid, pgrp, state) of a live process."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return None
    return int(fields[1]), int(fields[2]), fields[0]


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            st = _stat(int(entry.name))
            if st and st[0] == pid and st[2] != 'Z':
                out.append(int(entry.name))
    return out


def _alive(pids) -> list[int]:
    return [p for p in pids if (st := _stat(p)) is not None and st[2] != 'Z']


def _wait(condition, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            return False
        time.sleep(0.1)
    return True


def _start_run(tmp_path: Path, *args: str) -> tuple[subprocess.Popen, dict]:
    tmp = tmp_path / 'tmp'
    tmp.mkdir(exist_ok=True)
    env = ros_env(allocate_domain_id(), {'TMPDIR': str(tmp)})
    log = open(tmp_path / 'run.log', 'wb')
    p = subprocess.Popen([sys.executable, '-m', 'backhoe_dob.cli', 'run', *args], cwd=REPO_ROOT,
                         env=env, stdout=log, stderr=subprocess.STDOUT,
                         stdin=subprocess.DEVNULL, start_new_session=True)
    log.close()
    return p, env


READY = {'plant_node': 'plant ready', 'trajectory_node': 'dig cycle published',
         'controller_node': 'controller ready', 'observer_node': 'observer ready'}


def _nodes_of(p: subprocess.Popen, tmp_path: Path) -> list[int]:
    """The node processes of a run, once each has said it is ready (in run's log dir)."""
    def ready() -> bool:
        for work in (tmp_path / 'tmp').glob('backhoe_run_*'):
            logs = {n: work / f'{n}.log' for n in READY}
            if all(f.is_file() and READY[n] in f.read_text(errors='replace')
                   for n, f in logs.items()):
                return True
        return p.poll() is not None
    assert _wait(ready, 90) and p.poll() is None, (tmp_path / 'run.log').read_text()
    kids = _children(p.pid)
    assert len(kids) == len(READY), (kids, (tmp_path / 'run.log').read_text())
    return kids


def _leftover_dirs(tmp_path: Path) -> list[Path]:
    return sorted((tmp_path / 'tmp').glob('backhoe_run_*'))


def test_sigkill_of_run_ends_every_node_it_started(tmp_path):
    p, _ = _start_run(tmp_path, '--duration', '60')
    try:
        nodes = _nodes_of(p, tmp_path)
        # one process group of their own: a terminal's Ctrl-C reaches run only
        groups = {_stat(n)[1] for n in nodes}
        assert len(groups) == 1 and groups != {os.getpgid(p.pid)}, groups
        p.send_signal(signal.SIGKILL)
        p.wait(10)
        assert _wait(lambda: not _alive(nodes), 30), f'orphans: {_alive(nodes)}'
    finally:
        for pid in _alive(_children(p.pid)):
            os.kill(pid, signal.SIGKILL)


def test_two_ctrl_c_stop_run_in_order_and_leave_no_directory(tmp_path):
    bag = tmp_path / 'bag'
    p, _ = _start_run(tmp_path, '--duration', '60', '--bag', str(bag))
    try:
        nodes = _nodes_of(p, tmp_path)
        # well into the cycle: the recorder's chunks (flushed every 0.1 s) are on disk
        assert _wait(lambda: sum(f.stat().st_size for f in bag.glob('*.mcap')) > 200_000, 60)
        os.killpg(p.pid, signal.SIGINT)  # the terminal's Ctrl-C: run's group only
        time.sleep(0.2)
        os.killpg(p.pid, signal.SIGINT)
        assert p.wait(60) == 130, (tmp_path / 'run.log').read_text()
        out = (tmp_path / 'run.log').read_text()
        assert 'interrupted' in out and 'Traceback' not in out, out
        assert _wait(lambda: not _alive(nodes), 15), f'orphans: {_alive(nodes)}'
        assert _leftover_dirs(tmp_path) == []
    finally:
        for pid in _alive(_children(p.pid)):
            os.kill(pid, signal.SIGKILL)
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        states = [c for c in reader.connections if c.topic == '/joint_states']
        assert states and sum(c.msgcount for c in states) > 100  # the summary is there


def test_a_finished_run_removes_its_directory(tmp_path):
    p, _ = _start_run(tmp_path, '--duration', '0.3', '--json')
    assert p.wait(120) == 0, (tmp_path / 'run.log').read_text()
    assert _leftover_dirs(tmp_path) == []
