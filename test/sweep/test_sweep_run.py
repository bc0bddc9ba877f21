"""Sweeps end to end: local pool and Dask, tables read back by independent readers, a row
re-run alone, resume after a kill, Ctrl-C, sensitivity indices."""
from __future__ import annotations

import csv
import json
import math
import os
import re
import shlex
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from backhoe_dob.sweep.spec import load_spec

from .conftest import REPO_ROOT, cli, cli_env

SMALL = '''
name: small
base: {preset: tuned, set: {duration: 4.0, position_noise: 1.0e-4, velocity_noise: 2.0e-3}}
cases:
  - {label: paper, preset: paper-cosim}
  - {label: tuned}
vary:
  nominal_mass_scale: [0.9, 1.1]
  soil.k_p: [0.5, 2.0]
repeats: 2
seed: 11
'''
MEASURES = ('pos_rms_max', 'pos_rms_boom', 'pos_rms_true_stick', 'dis_rms_bucket',
            'tau_peak_max', 'lag_boom', 'sat_max')


@pytest.fixture(scope='module')
def local_sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp('local')
    spec = root / 'small.yaml'
    spec.write_text(SMALL)
    out = root / 'out'
    proc = cli('sweep', str(spec), '--out', str(out), '--workers', '2')
    assert proc.returncode == 0, proc.stderr
    return spec, out, proc


def read_parquet(out: Path) -> list[dict]:
    return pq.read_table(out / 'results.parquet').to_pylist()


def test_local_sweep_writes_every_row_as_parquet_and_csv(local_sweep):
    spec, out, proc = local_sweep
    rows = read_parquet(out)
    assert [r['run'] for r in rows] == list(range(16))
    assert all(r['error'] == '' for r in rows)
    assert {(r['case'], r['nominal_mass_scale'], r['soil.k_p']) for r in rows} == {
        (c, m, k) for c in ('paper', 'tuned') for m in (0.9, 1.1) for k in (0.5, 2.0)}
    assert [r['seed'] for r in rows[:4]] == [11, 12, 11, 12]
    with open(out / 'results.csv', newline='') as f:
        table = list(csv.DictReader(f))
    assert len(table) == 16
    for r, c in zip(rows, table):
        for m in MEASURES:
            assert float(c[m]) == pytest.approx(r[m], rel=1e-15, abs=0)
    # the observer lags by about 1/K_0 (1/5 s with the paper's gains, 1/150 s with ours);
    # on the bucket, whose model error is small next to its soil load, also with the
    # model 10 % off
    lags = {c: [r['lag_bucket'] for r in rows if r['case'] == c] for c in ('paper', 'tuned')}
    assert 0.1 < statistics.median(lags['paper']) < 0.3, lags
    assert 0.003 < statistics.median(lags['tuned']) < 0.015, lags
    assert min(lags['paper']) > max(lags['tuned']), lags
    # the study's first lesson: the paper's gains track orders of magnitude worse
    worst_tuned = max(r['pos_rms_max'] for r in rows if r['case'] == 'tuned')
    best_paper = min(r['pos_rms_max'] for r in rows if r['case'] == 'paper')
    assert worst_tuned < best_paper / 100
    assert '16 of 16 runs finished' in proc.stdout and 'best 5 of 8 design points' in \
        proc.stdout and 'Pareto front' in proc.stdout
    # not a terminal: progress as lines, with rate, speed and ETA
    assert re.search(r'small: 16/16 runs \(100 %\), [\d.]+ runs/s, \d+x real time, ETA 0 s',
                     proc.stderr), proc.stderr
    plots = sorted(p.name for p in (out / 'plots').iterdir())
    assert 'pareto_pos_rms_max_tau_rms_max.png' in plots
    assert 'heatmap_pos_rms_max_nominal_mass_scale_soil.k_p.png' in plots
    assert all((out / 'plots' / p).stat().st_size > 10_000 for p in plots)


def test_a_row_rerun_alone_with_simulate_gives_the_same_numbers(local_sweep):
    _, out, _ = local_sweep
    row = [r for r in read_parquet(out) if r['case'] == 'paper' and r['repeat'] == 1][-1]
    args = shlex.split(row['command'])
    assert args[:2] == ['backhoe-dob', 'simulate'] and f'seed={row["seed"]}' in args
    proc = cli(*args[1:])
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    for i, j in enumerate(got['joints']):
        assert got['position_rms_rad'][i] == pytest.approx(row[f'pos_rms_{j}'], rel=1e-12)
        assert got['disturbance_rms_nm'][i] == pytest.approx(row[f'dis_rms_{j}'], rel=1e-12)
        assert got['peak_disturbance_nm'][i] == row[f'dis_peak_{j}']


def test_the_same_sweep_on_a_dask_cluster_over_tcp_gives_the_same_rows(local_sweep,
                                                                       tmp_path, monkeypatch):
    distributed = pytest.importorskip('distributed')
    import logging
    spec, out_local, _ = local_sweep
    monkeypatch.setenv('PYTHONPATH', cli_env()['PYTHONPATH'])
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host='127.0.0.1', dashboard_address=None,
                                  silence_logs=logging.ERROR) as cluster:
        address = cluster.scheduler_address
        assert address.startswith('tcp://127.0.0.1:')
        out = tmp_path / 'dask'
        proc = cli('sweep', str(spec), '--out', str(out), '--scheduler', address,
                   '--no-plots', '--json')
        assert proc.returncode == 0, proc.stderr
        summary = json.loads(proc.stdout)
        assert summary['engine'].startswith(f'Dask cluster at {address}')
        with distributed.Client(address) as client:  # the work ran on the cluster's workers
            pids = set(client.run(os.getpid).values())
    rows, local = read_parquet(out), read_parquet(out_local)
    assert {int(r['worker'].rsplit(':', 1)[1]) for r in rows} <= pids
    assert len(rows) == len(local) == 16
    for a, b in zip(rows, local):
        assert a['key'] == b['key']
        for m in MEASURES:
            assert a[m] == b[m] or (math.isnan(a[m]) and math.isnan(b[m])), m


LONG = '''
name: long
base: {{preset: tuned, set: {{duration: 2.0}}}}
vary:
  kp: {{low: 100, high: 2500, num: {n}, log: true}}
chunk: 1
'''


def start(spec: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', 'backhoe_dob.cli', 'sweep', str(spec),
                             '--out', str(out), '--workers', '1', '--no-plots',
                             '--progress', 'none', *extra],
                            cwd=REPO_ROOT, env=cli_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def wait_rows(journal: Path, n: int, proc: subprocess.Popen, deadline: float = 120) -> int:
    end = time.monotonic() + deadline
    while time.monotonic() < end:
        if journal.is_file():
            lines = journal.read_bytes().count(b'\n')
            if lines >= n:
                return lines
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    raise AssertionError(f'{journal} never reached {n} rows')


def test_a_killed_sweep_resumes_without_redoing_finished_rows(tmp_path):
    total = 150
    spec = tmp_path / 'long.yaml'
    spec.write_text(LONG.format(n=total))
    out = tmp_path / 'out'
    proc = start(spec, out)
    try:
        wait_rows(out / 'runs.jsonl', 5, proc)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # parent, fork server and workers: no cleanup
        proc.communicate(timeout=60)
    before = [json.loads(x) for x in (out / 'runs.jsonl').read_text().splitlines()
              if x.endswith('}')]
    assert 5 <= len(before) < total
    assert not (out / 'results.parquet').exists()
    again = cli('sweep', str(spec), '--out', str(out), '--resume', '--no-plots',
                '--workers', '2', '--json')
    assert again.returncode == 0, again.stderr
    done = len({r['key'] for r in before})
    assert f'{done} of {total} runs already done, {total - done} to run' in again.stderr
    summary = json.loads(again.stdout)
    assert summary['ran'] == total - done and summary['finished'] == total
    rows = read_parquet(out)
    assert sorted(r['run'] for r in rows) == list(range(total))
    first = {r['key']: r for r in before}
    kept = [r for r in rows if r['key'] in first]
    assert len(kept) == done
    for r in kept:  # the rows from before the kill were kept, not run again
        assert r['worker'] == first[r['key']]['worker']
        assert r['pos_rms_max'] == first[r['key']]['pos_rms_max']


def test_ctrl_c_stops_cleanly_and_keeps_what_finished(tmp_path):
    spec = tmp_path / 'long.yaml'
    spec.write_text(LONG.format(n=400))
    out = tmp_path / 'out'
    proc = start(spec, out, '--progress', 'bar')
    wait_rows(out / 'runs.jsonl', 3, proc)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert 'Traceback' not in stderr and 'stopping: finishing the running chunks' in stderr
    # the bar: runs done of 400, rate and time left
    assert re.search(r'long: +\d+%.*\| *\d+/400 \[[\d:]+<[\d:]+, *[\d.]+ *run/s', stderr), \
        stderr[-500:]
    journal = [json.loads(x) for x in (out / 'runs.jsonl').read_text().splitlines()]
    rows = read_parquet(out)
    assert 3 <= len(rows) == len(journal) < 400
    assert 'interrupted' in stdout and f'--out {out} --resume' in stdout


def test_an_out_folder_is_never_overwritten_or_mixed_with_another_sweep(local_sweep,
                                                                        tmp_path, capsys):
    from backhoe_dob.cli import main
    spec, out, _ = local_sweep
    assert main(['sweep', str(spec), '--out', str(out), '--no-plots']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pass --resume' in err[0]
    other = tmp_path / 'other.yaml'
    other.write_text(SMALL.replace('repeats: 2', 'repeats: 3'))
    assert main(['sweep', str(other), '--out', str(out), '--resume', '--no-plots']) == 2
    assert 'holds a different sweep' in capsys.readouterr().err
    assert main(['sweep', str(spec), '--out', str(out), '--resume', '--no-plots']) == 0
    assert 'every row was already there' in capsys.readouterr().out
    assert len(read_parquet(out)) == 16


def test_a_saltelli_design_gives_sobol_indices_and_their_bar_chart(tmp_path):
    from backhoe_dob.sweep.driver import run_sweep
    spec_path = tmp_path / 'sobol.yaml'
    spec_path.write_text('''
name: sobol
base: {preset: tuned, set: {duration: 2.5}}
sample:
  method: saltelli
  n: 16
  seed: 5
  params:
    k0: {low: 2, high: 300, log: true}
    soil.beta: {low: 0.1, high: 0.45}
report:
  sensitivity: {metrics: [dis_rms_max, lag_max]}
''')
    spec = load_spec(spec_path)
    runs = spec.runs()
    assert len(runs) == 16 * (2 + 2)
    o = run_sweep(spec, runs, tmp_path / 'out', workers=2, progress='none')
    sens = o.report['sensitivity']
    st = sens[(sens['index'] == 'ST') & (sens['metric'] == 'log10 lag_max')].set_index(
        'param')['value']
    # the lag is the observer's: K_0 explains it, the soil's tilt hardly
    assert st['k0'] > 0.8 and st['soil.beta'] < 0.2
    assert (tmp_path / 'out' / 'sensitivity.csv').is_file()
    assert (tmp_path / 'out' / 'plots' / 'sensitivity_00.png').stat().st_size > 10_000
    assert 'sensitivity ST of log10 lag_max: k0' in o.report['summary']


def test_a_latin_hypercube_gives_delta_indices(tmp_path):
    from backhoe_dob.sweep.driver import run_sweep
    spec_path = tmp_path / 'lhs.yaml'
    spec_path.write_text('''
name: lhs
base: {preset: tuned, set: {duration: 2.5}}
sample:
  method: lhs
  n: 40
  seed: 2
  params:
    k0: {low: 2, high: 300, log: true}
    soil.beta: {low: 0.1, high: 0.45}
report:
  sensitivity: {metrics: [lag_max]}
''')
    spec = load_spec(spec_path)
    o = run_sweep(spec, spec.runs(), tmp_path / 'out', workers=2, progress='none',
                  plots=False)
    sens = o.report['sensitivity'].set_index(['index', 'param'])['value']
    assert set(sens.index.get_level_values(0)) == {'delta', 'S1'}
    assert sens[('delta', 'k0')] > 2 * sens[('delta', 'soil.beta')]
    assert sens[('S1', 'k0')] > 0.8
