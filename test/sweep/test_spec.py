"""The spec: expansion, sampling, resolution as load_config does it, and bad specs refused."""
from __future__ import annotations

import re

import numpy as np
import pytest

from backhoe_dob.cli import main
from backhoe_dob.commands.common import parse_overrides
from backhoe_dob.core.config import load_config
from backhoe_dob.sweep import sampling
from backhoe_dob.sweep.spec import SpecError, load_spec, yaml_value


def test_grid_cases_and_repeats_expand_in_order(write_spec):
    spec = load_spec(write_spec('''
        base: {preset: tuned, set: {duration: 1.0, position_noise: 1.0e-4}}
        cases:
          - {label: paper, preset: paper-cosim}
          - {label: ours}
        vary:
          nominal_mass_scale: [0.8, 1.2]
          kp[stick]: {low: 100, high: 1600, num: 3, log: true}
        repeats: 2
        seed: 40
        '''))
    runs = spec.runs()
    assert len(runs) == spec.size == 2 * 2 * 3 * 2
    assert spec.inputs == ['case', 'nominal_mass_scale', 'kp[stick]']
    first = runs[0]
    assert first.inputs == {'case': 'paper', 'nominal_mass_scale': 0.8, 'kp[stick]': 100.0}
    assert (first.seed, runs[1].seed, runs[1].point, runs[2].point) == (40, 41, 0, 1)
    assert [r.inputs['kp[stick]'] for r in runs[:6:2]] == pytest.approx([100, 400, 1600])
    # a case's preset is applied first; kp[stick] changes one joint of its K_p
    assert first.preset == 'paper-cosim'
    assert first.values['kp'] == [2.0, 100.0, 2.0] and first.values['kd'] == [0.5] * 3
    ours = [r for r in runs if r.case == 'ours'][0]
    assert ours.preset == 'tuned' and ours.values['kp'] == [900.0, 100.0, 900.0]
    assert len({r.key for r in runs}) == len(runs)


def test_each_run_resolves_exactly_as_load_config_of_its_command(write_spec, tmp_path):
    params = tmp_path / 'machine.yaml'
    params.write_text('controller_node:\n  ros__parameters:\n    kd: [50.0, 50.0, 50.0]\n')
    spec = load_spec(write_spec(f'''
        base: {{params: {params.name}, set: {{duration: 0.5}}}}
        vary:
          preset: [paper-sim, tuned]
          k0[bucket]: [20, 300]
          position_noise: [0.0, 1.0e-05]
        '''))
    for run in spec.runs():
        via_cli = load_config(run.params, None, parse_overrides(
            [f'{k}={yaml_value(v)}' for k, v in run.overrides.items()]
            + ([f'preset={run.preset}'] if run.preset else [])))
        assert via_cli.values == {**via_cli.values, **run.values}
        assert dict(via_cli.values) == dict(load_config(run.params, run.preset,
                                                        run.overrides).values)
        assert f'--params {params}' in run.command()


@pytest.mark.parametrize('value', [1e-05, 2.5, 3, True, 'paper', [1e-07, 2.0], -0.0, 1e20])
def test_yaml_values_read_back_as_the_same_value(value):
    assert parse_overrides([f'position_noise={yaml_value(value)}'])['position_noise'] == value


@pytest.mark.parametrize('method,n,expect', [('random', 7, 7), ('lhs', 7, 7), ('sobol', 8, 8),
                                             ('saltelli', 8, 8 * (3 + 2)),
                                             ('morris', 4, 4 * (3 + 1))])
def test_sampled_designs_are_seeded_and_within_bounds(method, n, expect):
    dims = (sampling.Dimension('kp', 10.0, 1000.0, log=True),
            sampling.Dimension('nominal_mass_scale', 0.8, 1.2),
            sampling.Dimension('observer_form', choices=('momentum', 'paper')))
    a = sampling.points(method, n, 3, dims)
    assert len(a) == expect == sampling.size(method, n, len(dims))
    assert a == sampling.points(method, n, 3, dims)
    assert a != sampling.points(method, n, 4, dims)
    kp = np.array([p[0] for p in a])
    ms = np.array([p[1] for p in a])
    assert np.all((kp >= 10) & (kp <= 1000)) and np.all((ms >= 0.8) & (ms <= 1.2))
    assert {p[2] for p in a} == {'momentum', 'paper'}
    if method == 'lhs':  # one point per stratum in every dimension
        strata = np.floor((ms - 0.8) / 0.4 * n).astype(int)
        assert sorted(strata) == list(range(n))


BAD = [
    ('vary: {kq: [1, 2]}', 'vary.kq: unknown parameter'),
    ('vary: {kp: {low: 5, high: 1, num: 3}}', 'vary.kp: low must be < high'),
    ('vary: {kp: [-1, 100]}', 'vary.kp: kp = -1: kp must be >= 0'),
    ('vary: {kp: {low: 0, high: 10, num: 3, log: true}}', 'vary.kp.low: must be > 0'),
    ('vary:\n  kp[elbow]: [1, 2]', "vary.kp[elbow]: kp[elbow]: no joint 'elbow'"),
    ('vary:\n  soil.k_s[0]: [1, 2]', 'soil.k_s is not a per-joint vector'),
    ('vary: {seed: [1, 2]}', 'vary.seed: seed cannot be varied'),
    ('vary: {frontend.port: [1, 2]}', 'does not change an offline run'),
    ('vary: {realtime_priority: [0, 10]}', 'realtime_priority does not change an offline'),
    ('vary: {integrator: [rk4, euler]}', "vary.integrator: integrator = 'euler'"),
    ('vary: {dt: []}', 'vary.dt: has no values'),
    ('cases: [{label: a, preset: nope}]', "cases[0]: unknown preset 'nope'"),
    ('base: {preset: nope}', "base.preset: unknown preset 'nope'"),
    ('base: {set: {kd: [1, 2]}}', 'base: kd needs 1 or 3 values'),
    ('sample: {method: sobol, n: 10, params: {kp: {low: 1, high: 2}}}',
     'sample.n: must be a power of two'),
    ('sample: {method: halton, n: 8, params: {kp: {low: 1, high: 2}}}', 'sample.method'),
    ('sample: {method: saltelli, n: 8, params: {kp: {low: 1, high: 2}}}',
     'saltelli needs two or more'),
    ('sample: {n: 8, params: {k0: {low: 1}}}', 'sample.params.k0: a range needs low and high'),
    ('repeats: 0', 'repeats: must be an integer >= 1'),
    ('grid: {kp: [1]}', 'grid: unknown key'),
    ('report: {metrics: [pos_rms_worst]}', "report.metrics[0]: unknown measure"),
    ('vary: {kp: [1, 2]}\nreport: {heatmaps: [{x: kp, y: kd}]}',
     "report.heatmaps[0].y: 'kd' is not an input"),
]


@pytest.mark.parametrize('text,message', BAD, ids=[b[1][:40] for b in BAD])
def test_bad_specs_name_the_field(write_spec, text, message):
    with pytest.raises(SpecError, match=re.escape(message)):
        load_spec(write_spec(text)).runs()


def test_a_combination_the_validator_refuses_is_refused_before_running(write_spec):
    # each alone is valid; the 4-DOF case with three torque limits is not
    spec = load_spec(write_spec('''
        cases:
          - {label: full, locked_joints: [], joint_names: [swing, boom, stick, bucket],
             kp: [900.0], kd: [60.0], k0: [150.0]}
        vary:
          torque_limit: [[3000.0, 3000.0, 3000.0]]
        '''))
    with pytest.raises(SpecError, match=r'run \(case full, torque_limit=.*needs empty, 1 or 4'):
        spec.runs()


@pytest.mark.parametrize('command', ['sweep', 'tune'])
def test_cli_refuses_a_bad_spec_with_one_line_and_exit_2(write_spec, tmp_path, capsys,
                                                         command):
    path = write_spec('vary: {kp: [1, -2]}\ntune: {params: {kd: {low: 1, high: 2}}}')
    out = tmp_path / 'out'
    code = main([command, str(path), '--out', str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f'backhoe-dob {command}: error: ') and 'vary' in err[0]
    assert not out.exists()


def test_cli_refuses_a_missing_or_unparsable_spec(tmp_path, capsys):
    assert main(['sweep', str(tmp_path / 'none.yaml')]) == 2
    bad = tmp_path / 'bad.yaml'
    bad.write_text('vary: [unclosed')
    assert main(['sweep', str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and 'spec file not found' in err[0] and 'cannot parse' in err[1]


@pytest.mark.parametrize('name', ['study', 'tune', 'sensitivity'])
def test_the_documented_specs_are_valid(name):
    from ..conftest import REPO_ROOT
    path = REPO_ROOT / 'docs' / 'sweeps' / f'{name}.yaml'
    spec = load_spec(path, tune=name == 'tune')
    if name == 'tune':
        from backhoe_dob.sweep.tuning import parse_tune
        ts = parse_tune(spec)
        assert len(ts.robust.runs()) == 9
    else:
        assert len(spec.runs()) == {'study': 5 * 9 * 3, 'sensitivity': 64 * 7}[name]
