"""backhoe-dob tune: a small study, resumed on another engine, its best gains loadable by
a node and reproduced by simulate; a trial a killed process left running is asked again."""
from __future__ import annotations

import csv
import json

import pytest

from backhoe_dob.core.config import load_config, read_params_file
from backhoe_dob.core.sim.simulator import simulate
from backhoe_dob.core.metrics import run_metrics
from backhoe_dob.sweep.spec import load_spec
from backhoe_dob.sweep.tuning import parse_tune, run_tune

from .conftest import cli

TUNE = '''
name: gains
base: {preset: paper-cosim, set: {duration: 3.0}}
tune:
  trials: 5
  seed: 3
  params:
    kp: {low: 1, high: 2000, log: true}
    kd: {low: 0.1, high: 100, log: true}
    k0[bucket]: {low: 1, high: 500, log: true}
  objective: pos_rms_max
  reduce: max
  constraints:
    sat_max: {max: 0.0}
  robustness:
    vary: {nominal_mass_scale: [0.9, 1.1]}
'''


def trials_csv(out):
    with open(out / 'trials.csv', newline='') as f:
        return list(csv.DictReader(f))


def test_tune_resumes_and_writes_best_gains_a_node_loads(tmp_path):
    spec = tmp_path / 'gains.yaml'
    spec.write_text(TUNE)
    out = tmp_path / 'out'
    first = cli('tune', str(spec), '--out', str(out), '--workers', '1', '--trials', '3')
    assert first.returncode == 0, first.stderr
    assert '3 trials complete' in first.stdout
    # continued on a Dask LocalCluster (real TCP on loopback): the study is the file's
    again = cli('tune', str(spec), '--out', str(out), '--scheduler', 'local', '--workers',
                '2', '--resume', '--json')
    assert again.returncode == 0, again.stderr
    summary = json.loads(again.stdout)
    assert summary['ran'] == 2 and summary['engine'].startswith('Dask LocalCluster at tcp://')
    trials = trials_csv(out)
    assert [t['state'] for t in trials] == ['COMPLETE'] * 5
    best = summary['best']
    assert best['value'] == min(float(t['value']) for t in trials if t['feasible'] == 'True')

    # the best gains as a ROS parameter file: the node blocks, the gains of the best trial
    # and the preset's K_0 on the joints it did not search are all there
    path = out / 'best.yaml'
    flat = read_params_file(path)
    assert set(flat) == {'kp', 'kd', 'k0'}
    cfg = load_config(path)
    p = best['params']
    assert list(cfg.kp) == [p['kp']] * 3 and list(cfg.kd) == [p['kd']] * 3
    assert list(cfg.k0) == [5.0, 5.0, p['k0[bucket]']]  # paper-cosim's K_0 elsewhere
    # simulate with that file over the robustness cases reproduces the trial's objective
    worst = 0.0
    for scale in (0.9, 1.1):
        r = simulate(load_config(path, overrides={'duration': 3.0,
                                                  'nominal_mass_scale': [scale]}))
        m = run_metrics(r.joint_names, r.q, r.q_d, r.tau_dis, r.tau_dis_hat)
        worst = max(worst, float(max(m.position_rms_rad)))
    assert worst == pytest.approx(best['value'], rel=1e-12)
    assert (out / 'plots' / 'history.png').stat().st_size > 10_000
    rows = __import__('pyarrow.parquet').parquet.read_table(out / 'results.parquet')
    assert rows.num_rows == 5 * 2


def test_a_trial_left_running_by_a_killed_process_is_asked_again(tmp_path):
    import optuna
    spec_path = tmp_path / 'gains.yaml'
    spec_path.write_text(TUNE.replace('trials: 5', 'trials: 2'))
    ts = parse_tune(load_spec(spec_path, tune=True))
    out = tmp_path / 'out'
    o = run_tune(ts, out, workers=1, progress='none', plots=False)
    assert len(o.study.trials) == 2
    # a process that asked a trial and died before telling it
    from backhoe_dob.sweep.tuning import _storage
    study = optuna.load_study(study_name='gains', storage=_storage(out))
    lost = study.ask({'kp': optuna.distributions.FloatDistribution(1, 2000, log=True),
                      'kd': optuna.distributions.FloatDistribution(0.1, 100, log=True),
                      'k0[bucket]': optuna.distributions.FloatDistribution(1, 500, log=True)})
    lost_params = dict(lost.params)
    o = run_tune(ts, out, workers=1, resume=True, trials=3, progress='none', plots=False)
    states = [t.state.name for t in o.study.trials]
    assert states == ['COMPLETE', 'COMPLETE', 'FAIL', 'COMPLETE']
    assert o.study.trials[3].params == lost_params and o.ran == 1


def test_tune_refuses_a_spec_that_varies_outside_its_robustness_set(tmp_path):
    spec = tmp_path / 'bad.yaml'
    spec.write_text(TUNE + 'vary: {kd: [1, 2]}\n')
    proc = cli('tune', str(spec), '--out', str(tmp_path / 'out'))
    assert proc.returncode == 2 and not (tmp_path / 'out').exists()
    assert proc.stderr.strip() == ('backhoe-dob tune: error: vary: a tune spec varies its '
                                   'runs under tune.robustness')
    spec.write_text(TUNE.replace('sat_max: {max: 0.0}', 'sat_max: {below: 0.0}'))
    proc = cli('tune', str(spec), '--out', str(tmp_path / 'out'))
    assert proc.returncode == 2 and 'tune.constraints.sat_max: unknown key' in proc.stderr
