"""Damaged and wrong bags through ``backhoe-dob analyze`` and ``backhoe-dob replay``.

Every case must end, within a time limit, either with one clear line on stderr and exit
code 2, or with a result and (for a damaged file) a recovery note, never with a traceback
or a hang.  ``test/bag`` fuzzes the reader itself; this is the user's end of it: the commands,
over a real recorded run (``simulate --bag``), truncated at random offsets, bit-flipped,
overwritten, emptied, with the wrong schema, or not a bag at all.

``analyze`` runs in-process for the many fuzz cases (``cli.main`` with stdout/stderr
captured and a SIGALRM deadline) and as a real process for one case of each kind; ``replay``
starts rclpy, so every replay case is a real process (a bounded number, in parallel).
"""
from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import warnings

import numpy as np
import pytest

from rosproc import REPO_ROOT, allocate_domain_id, ros_env  # noqa: I100 - via test.faults

CASE_TIMEOUT = 20  # s per case
N_CUTS, N_FLIPS = 24, 24


@pytest.fixture(scope='module')
def source(tmp_path_factory):
    """A real 0.3 s run recorded with every topic of a ROS run: (bag dir, mcap bytes)."""
    from backhoe_dob.sim_bag import simulate_to_bag
    from backhoe_dob.core.config import load_config

    bag = tmp_path_factory.mktemp('src') / 'run'
    simulate_to_bag(load_config(overrides={'duration': 0.3}), bag)
    mcap = next(bag.glob('*.mcap'))
    return bag, mcap.read_bytes()


def _as_bag(root: Path, name: str, source, data: bytes) -> Path:
    """A bag directory like the source, its .mcap replaced by ``data``."""
    bag, _ = source
    out = root / name
    out.mkdir()
    shutil.copy(bag / 'metadata.yaml', out / 'metadata.yaml')
    (out / next(bag.glob('*.mcap')).name).write_bytes(data)
    return out


def _foreign(path: Path, topics: list[tuple[str, str, str]]) -> Path:
    """An MCAP written by mcap_ros2 with the given (topic, type, definition) and one empty
    message each: a bag of the wrong schema."""
    from mcap_ros2.writer import Writer

    path.mkdir()
    with open(path / f'{path.name}_0.mcap', 'wb') as f:
        w = Writer(f)
        for topic, msgtype, definition in topics:
            schema = w.register_msgdef(msgtype, definition)
            w.write_message(topic, schema, {}, log_time=1, sequence=0)
        w.finish()
    return path


def damaged_cases(root: Path, source) -> list[tuple[str, Path, str]]:
    """(name, path, kind): kind 'cut' must recover or fail cleanly, 'flip' may also read as
    intact, 'bad' must fail cleanly."""
    from backhoe_dob.bag.schemas import message_definition

    _, data = source
    rng = np.random.default_rng(2024)
    cases = []
    cuts = sorted({0, 4, 8, 9, 64, len(data) - 1, len(data) - 30,
                   *rng.integers(10, len(data), N_CUTS - 7).tolist()})
    for cut in cuts:
        cases.append((f'cut{cut}', _as_bag(root, f'cut{cut}', source, data[:cut]), 'cut'))
    for i in range(N_FLIPS):
        damaged = bytearray(data)
        for pos in rng.integers(0, len(data), int(rng.integers(1, 9))):
            damaged[pos] ^= 1 << int(rng.integers(0, 8))
        if i % 6 == 5:  # a whole region of garbage
            start = int(rng.integers(0, len(data) - 500))
            damaged[start:start + 500] = rng.integers(0, 256, 500, dtype=np.uint8).tobytes()
        cases.append((f'flip{i}', _as_bag(root, f'flip{i}', source, bytes(damaged)), 'flip'))
    # not a bag, or an empty one
    empty_dir = root / 'empty_dir'
    empty_dir.mkdir()
    cases.append(('empty_dir', empty_dir, 'bad'))
    notabag = root / 'notabag'
    notabag.mkdir()
    (notabag / 'README.txt').write_text('hello\n')
    (notabag / 'data.csv').write_text('t,q\n0,1\n')
    cases.append(('not_a_bag_dir', notabag, 'bad'))
    (root / 'zero.mcap').write_bytes(b'')
    cases.append(('zero_bytes', root / 'zero.mcap', 'bad'))
    (root / 'text.mcap').write_text('this is not an mcap file\n' * 20)
    cases.append(('text_file', root / 'text.mcap', 'bad'))
    cases.append(('missing', root / 'no_such_bag', 'bad'))
    garbage_meta = root / 'garbage_meta'
    garbage_meta.mkdir()
    (garbage_meta / 'metadata.yaml').write_text('{{{ not: yaml ::\n')
    cases.append(('garbage_metadata_only', garbage_meta, 'bad'))
    from backhoe_dob.bag.writer import BagWriter
    with BagWriter(root / 'no_messages') as w:
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    cases.append(('no_messages', root / 'no_messages', 'bad'))
    # the wrong schema
    js = 'sensor_msgs/msg/JointState'
    cases.append(('joint_states_as_string', _foreign(root / 'as_string', [
        ('/joint_states', 'std_msgs/msg/String', message_definition('std_msgs/msg/String'))]),
        'bad'))
    cases.append(('joint_state_other_definition', _foreign(root / 'other_def', [
        ('/joint_states', js, 'float64 x\n'),
        ('/disturbance_estimate', js, 'float64 x\n'),
        ('/disturbance_true', js, 'float64 x\n'),
        ('/reference_trajectory', 'trajectory_msgs/msg/JointTrajectory', 'int32 y\n')]),
        'bad'))
    cases.append(('uninstalled_type', _foreign(root / 'uninstalled', [
        ('/joint_states', 'nonexistent_msgs/msg/Thing', 'int32 a\n')]), 'bad'))
    return cases


@contextlib.contextmanager
def _deadline(seconds: int, what: str):
    def on_alarm(*_):
        raise TimeoutError(f'{what}: no answer in {seconds} s')
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def analyze_in_process(path: Path) -> tuple[int, str, str]:
    from backhoe_dob import cli

    out, err = io.StringIO(), io.StringIO()
    with _deadline(CASE_TIMEOUT, str(path)), contextlib.redirect_stdout(out), \
            contextlib.redirect_stderr(err), warnings.catch_warnings():
        warnings.simplefilter('default')
        try:
            rc = cli.main(['analyze', str(path)])
        except SystemExit as exc:
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def _check(command: str, name: str, kind: str, rc, out: str, err: str) -> str:
    """The outcome of one case, or an AssertionError saying what is wrong with it."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert 'Traceback' not in err + out, f'{name}: traceback\n{err}'
    if rc == 2:
        assert len(lines) == 1, f'{name}: exit 2 with {len(lines)} lines:\n{err}'
        assert 'error' in lines[0] and len(lines[0]) < 400, f'{name}: {lines[0]}'
        return 'error'
    assert rc == 0, f'{name}: exit {rc}\n{err}'
    assert kind != 'bad', f'{name}: a bad input was accepted\n{out}'
    if command == 'analyze':
        assert 'samples:' in out, f'{name}: no result\n{out}'
        noted = 'note:' in err
    else:
        noted = 'truncated' in err or 'recovered' in err
    if kind == 'cut':
        assert noted, f'{name}: a cut file read without a recovery note\n{err}'
    return 'recovered' if noted else 'read'


def test_analyze_on_damaged_bags_gives_a_result_with_a_note_or_one_clear_error(
        source, tmp_path):
    outcomes = {}
    for name, path, kind in damaged_cases(tmp_path, source):
        rc, out, err = analyze_in_process(path)
        outcomes[name] = _check('analyze', name, kind, rc, out, err)
    print(sorted(outcomes.items()))
    values = list(outcomes.values())
    # the fuzz reached both ends: files recovered and files refused
    assert values.count('recovered') >= 5 and values.count('error') >= 15, outcomes
    assert outcomes['cut0'] == 'error' and outcomes[f'cut{len(source[1]) - 1}'] == 'recovered'


def _run(argv, env, cwd):
    return subprocess.Popen(argv, env=env, cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _finish(proc, name):
    try:
        out, err = proc.communicate(timeout=CASE_TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise AssertionError(f'{name}: hung for more than {CASE_TIMEOUT} s') from None
    return proc.returncode, out, err


# one case of each kind, as the user runs the command
REAL = ('cut0', 'cut9', 'flip0', 'flip5', 'zero_bytes', 'not_a_bag_dir', 'missing',
        'joint_state_other_definition', 'uninstalled_type')


@pytest.mark.parametrize('command', ['analyze', 'replay'])
def test_the_commands_as_processes_end_with_exit_0_or_2_and_no_traceback(
        source, tmp_path, command):
    cases = {name: (path, kind) for name, path, kind in damaged_cases(tmp_path, source)}
    _, data = source
    cut = f'cut{len(data) - 30}'
    names = list(REAL) + [cut]
    env = ros_env(allocate_domain_id())
    extra = ['--rate', '20'] if command == 'replay' else []
    outcomes = {}
    pending = []
    for name in names:
        path, kind = cases[name]
        argv = [sys.executable, '-m', 'backhoe_dob.cli', command, str(path), *extra]
        pending.append((name, kind, _run(argv, env, REPO_ROOT)))
        if len(pending) >= 3:
            n, k, p = pending.pop(0)
            outcomes[n] = _check(command, n, k, *_finish(p, n))
    for n, k, p in pending:
        outcomes[n] = _check(command, n, k, *_finish(p, n))
    print(command, outcomes)
    assert outcomes[cut] == 'recovered' and outcomes['cut0'] == 'error'
    assert outcomes['missing'] == 'error' and outcomes['uninstalled_type'] == 'error'


def test_a_chunk_corrupt_deep_in_a_clean_bag_stops_replay_with_one_line_and_exit_2(
        source, tmp_path):
    # replay streams the bag, so such damage shows only when it gets there: it still ends
    # with one line and status 2 (after saying how much it published), never a traceback
    from backhoe_dob.bag.reader import open_bag

    bag, data = source
    with open_bag(bag) as b:
        last = max(b.index.chunks, key=lambda c: c.offset)
        at = last.records_start + last.compressed_size // 2
    damaged = bytearray(data)
    damaged[at] ^= 0x55
    path = _as_bag(tmp_path, 'deep', source, bytes(damaged))
    env = ros_env(allocate_domain_id())
    rc, out, err = _finish(_run([sys.executable, '-m', 'backhoe_dob.cli', 'replay', str(path),
                                 '--rate', '20'], env, REPO_ROOT), 'deep')
    assert rc == 2 and 'Traceback' not in err + out, err
    errors = [ln for ln in err.splitlines() if 'error' in ln]
    assert len(errors) == 1 and 'fails its CRC' in errors[0] and 'after' in errors[0], err
    assert 'replay failed: published' in err
    rc, out, err = analyze_in_process(path)
    assert rc == 2 and 'fails its CRC' in err and len(err.strip().splitlines()) == 1
