"""``backhoe-dob simulate`` as a user runs it: a subprocess, its JSON, its errors, its plots."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from backhoe_dob.cli import COMMANDS

from .conftest import REPO_ROOT

JSON_KEYS = {'preset', 'dob', 'joints', 'position_rms_rad', 'disturbance_rms_nm',
             'peak_disturbance_nm', 'sim_seconds', 'wall_seconds'}


def simulate(*args: str, cwd=REPO_ROOT) -> subprocess.CompletedProcess:
    env = {**os.environ, 'MPLBACKEND': 'Agg', 'PYTHONPATH': os.pathsep.join(
        [str(REPO_ROOT)] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p])}
    return subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'simulate', *args],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_json_output_has_the_documented_keys():
    out = simulate('--preset', 'tuned', '--duration', '2.0', '--json')
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1, 'one JSON object, nothing else on stdout'
    doc = json.loads(lines[0])
    assert JSON_KEYS <= set(doc)
    assert doc['preset'] == 'tuned' and doc['dob'] is True
    assert doc['joints'] == ['boom', 'stick', 'bucket']
    for key in ('position_rms_rad', 'disturbance_rms_nm', 'peak_disturbance_nm'):
        assert len(doc[key]) == 3 and all(x >= 0 for x in doc[key]), key
    assert doc['sim_seconds'] == pytest.approx(2.0)
    assert doc['wall_seconds'] > 0
    assert max(doc['peak_disturbance_nm']) > 1.0  # 2 s reaches into the ground


def test_no_dob_json_reports_ctc_alone():
    doc = json.loads(simulate('--preset', 'tuned', '--duration', '0.2', '--no-dob',
                              '--json').stdout)
    assert doc['dob'] is False


@pytest.mark.parametrize('args, message', [
    (('--preset', 'paper-real'), "unknown preset 'paper-real'"),
    (('--params', '/nonexistent/params.yaml'), 'not found'),
    (('--set', 'kp=-1'), 'kp'),
    (('--set', 'kq=1'), 'kq'),
    (('--set', 'k0=[1,'), 'k0'),
    (('--duration', '-1'), 'duration'),
    (('--bogus',), 'unrecognized arguments'),
])
def test_bad_input_is_one_stderr_line_and_exit_code_2(args, message):
    out = simulate(*args, '--json')
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert message in lines[0]
    assert 'Traceback' not in out.stderr
    assert out.stdout == ''


def test_unparsable_parameter_file_is_one_stderr_line(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('observer_node:\n  ros__parameters: [k0: 1\n')
    out = simulate('--params', str(bad))
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1 and 'bad.yaml' in out.stderr


def test_plots_writes_the_four_figures(tmp_path):
    out = simulate('--preset', 'tuned', '--duration', '0.3', '--plots', str(tmp_path / 'figs'))
    assert out.returncode == 0, out.stderr
    pngs = sorted(p.name for p in (tmp_path / 'figs').glob('*.png'))
    assert pngs == ['fig6_position_tracking.png', 'fig7_position_error.png',
                    'fig8_disturbance_tracking.png', 'fig9_disturbance_error.png']
    for name in pngs:
        assert (tmp_path / 'figs' / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'CTC + DOB' in out.stdout and 'CTC alone' in out.stdout


def test_a_command_imports_only_its_own_module():
    """The top-level help lists every subcommand without importing any of them, and a
    command builds only its own arguments: the eight modules' imports (Pinocchio, the bag
    reader, ...) took 1.1 s before anything ran."""
    code = ('import sys\nfrom backhoe_dob import cli\n'
            'try:\n    cli.main(sys.argv[1:])\nexcept SystemExit:\n    pass\n'
            'print(sorted(n for n in cli.COMMANDS if "backhoe_dob.commands." + n in sys.modules),'
            ' "pinocchio" in sys.modules)')
    env = {**os.environ, 'PYTHONPATH': str(REPO_ROOT)}

    def loaded(*argv):
        p = subprocess.run([sys.executable, '-c', code, *argv], cwd=REPO_ROOT, env=env,
                           capture_output=True, text=True, timeout=120)
        return p.stdout.strip().splitlines()[-1], p.stdout + p.stderr

    last, out = loaded('--help')
    assert last == '[] False' and all(f'    {name}' in out for name in COMMANDS), out
    last, out = loaded('sweep', '--help')
    assert last == "['sweep'] False" and '--scheduler' in out, out
    last, out = loaded('bogus')
    assert last == '[] False' and "invalid choice: 'bogus'" in out, out
