"""What sweeps add to the batch kernel: kept series, refused runs kept apart, a shared
cache, the estimate lag, and the worker's rows."""
from __future__ import annotations

import re

import numpy as np
import pytest

from backhoe_dob.core.config import load_config
from backhoe_dob.core.errors import ConfigError, InputError
from backhoe_dob.core.sim.simulator import simulate_batch
from backhoe_dob.sweep.worker import estimate_lag, metric_names, next_fast_len, run_chunk

#: gains that blow the loop up within a few steps (the loop refuses the state)
WILD = {'kp': [1e9], 'kd': [0.0], 'torque_limit': [1e12, 1e12, 1e12]}


@pytest.fixture(scope='module')
def cfgs():
    base = load_config(preset='tuned-mismatch', overrides={'duration': 2.5})
    return [base, base.replace(kp=[400.0], seed=3), base.replace(**WILD)]


def test_kept_series_equal_the_full_records_and_sums_are_unchanged(cfgs):
    full = simulate_batch(cfgs[:2], record=True)
    kept = simulate_batch(cfgs[:2], keep=('tau_dis', 'tau_dis_hat'))
    for f, k in zip(full, kept):
        assert set(k.series) == {'tau_dis', 'tau_dis_hat'} and k.result is None
        for name in k.series:
            np.testing.assert_array_equal(k.series[name], getattr(f.result, name))
        np.testing.assert_array_equal(k.position_rms_rad, f.position_rms_rad)
        assert k.steps_done == k.steps == 2500 and k.wall_seconds > 0


def test_a_refused_run_is_kept_apart_and_the_others_are_unaffected(cfgs):
    with pytest.raises(InputError, match=r'\(step \d+\)'):
        simulate_batch(cfgs)
    rows = simulate_batch(cfgs, errors='keep', keep=('tau_dis',), progress=lambda f: None)
    alone = simulate_batch(cfgs[:2])
    assert [r.error for r in rows[:2]] == ['', '']
    assert re.search(r'\(step \d+\)$', rows[2].error)
    assert 0 < rows[2].steps_done < 100 and len(rows[2].series['tau_dis']) == rows[2].steps_done
    for r, a in zip(rows[:2], alone):
        np.testing.assert_array_equal(r.position_rms_rad, a.position_rms_rad)
        np.testing.assert_array_equal(r.torque_peak_nm, a.torque_peak_nm)


def test_a_cache_shared_across_calls_gives_the_same_numbers(cfgs):
    cache: dict = {}
    a = simulate_batch(cfgs[:1], cache=cache)[0]
    models = {k: v for k, v in cache.items() if k[0] in ('true', 'nominal')}
    b = simulate_batch(cfgs[:1], cache=cache)[0]
    assert models and all(cache[k] is v for k, v in models.items())
    np.testing.assert_array_equal(a.position_rms_rad, b.position_rms_rad)
    np.testing.assert_array_equal(a.disturbance_rms_nm, b.disturbance_rms_nm)


def test_bad_batch_options_are_refused(cfgs):
    with pytest.raises(ConfigError, match="keep: unknown series 'tau_hat'"):
        simulate_batch(cfgs[:1], keep=('tau_hat',))
    with pytest.raises(ConfigError, match='errors must be'):
        simulate_batch(cfgs[:1], errors='ignore')


def test_estimate_lag_finds_a_known_delay_between_steps():
    t = np.arange(6000) * 1e-3
    s = np.sin(2 * np.pi * 0.6 * t) * ((t > 0.5) & (t < 4.5))
    x = np.stack([s, s, np.zeros_like(s)], axis=1)
    y = np.stack([np.interp(t - 0.0373, t, s), np.interp(t - 0.25, t, s), s], axis=1)
    lag = estimate_lag(x, y, 1e-3)
    assert lag[0] == pytest.approx(0.0373, abs=2e-4) and lag[1] == pytest.approx(0.25, abs=2e-4)
    assert np.isnan(lag[2])  # no load on that joint: no lag to speak of


def test_the_momentum_observer_lags_by_about_one_over_k0():
    cfg = load_config(preset='tuned', overrides={'duration': 4.0, 'k0': [50.0]})
    row = run_chunk([(0, dict(cfg.values))])['rows'][0]
    for j in cfg.joint_names:
        assert row[f'lag_{j}'] == pytest.approx(1 / 50.0, rel=0.1)


def test_worker_rows_have_every_measure_and_failed_runs_say_why(cfgs):
    res = run_chunk([(7, dict(cfgs[0].values)), (9, dict(cfgs[2].values)),
                     (11, {**cfgs[0].values, 'dt': -1.0})])
    rows = res['rows']
    assert set(rows) == {7, 9, 11} and res['cpu_s'] > 0 and ':' in res['worker']
    assert set(metric_names(cfgs[0].joint_names)) <= set(rows[7])
    assert rows[7]['error'] == '' and rows[7]['sim_s'] == 2.5
    assert rows[7]['pos_rms_max'] == max(rows[7][f'pos_rms_{j}'] for j in cfgs[0].joint_names)
    # the command's rate, from the kept torque series
    tau = simulate_batch(cfgs[:1], record=True)[0].result.tau
    rate = np.sqrt(np.mean((np.diff(tau, axis=0) / cfgs[0].dt) ** 2, axis=0))
    assert [rows[7][f'tau_rate_rms_{j}'] for j in cfgs[0].joint_names] == pytest.approx(
        rate, rel=1e-12)
    assert re.search(r'\(step \d+\)$', rows[9]['error']) and np.isnan(rows[9]['pos_rms_max'])
    assert 'dt must be within' in rows[11]['error']


def test_next_fast_len_is_scipys_for_a_real_transform():
    """The worker's FFT length (numpy's FFT: scipy.fft's import cost a worker 0.6 s)."""
    from scipy.fft import next_fast_len as scipy_len
    assert [next_fast_len(n) for n in range(1, 5000)] == [
        scipy_len(n, real=True) for n in range(1, 5000)]
    assert next_fast_len(np.int64(17001)) == scipy_len(17001, real=True)


def test_an_engine_started_in_the_background_reports_its_error_and_closes_once():
    from backhoe_dob.sweep.engine import StartingEngine, SweepError
    bad = StartingEngine(None, 0)
    with pytest.raises(SweepError, match='--workers must be >= 1'):
        bad.get()
    bad.close()
    bad.close()
    good = StartingEngine(None, 1)
    engine = good.get()
    assert engine.kind == 'local' and len(engine.pool._processes) == 1
    good.close()
    good.close()
    assert engine.pool._shutdown_thread


def test_the_commands_fork_their_workers_from_the_server_they_started_first():
    """`cli.main` starts the fork server before it builds its parser, for the local pool
    of `sweep` and `tune` only; the engine's workers then fork from that server."""
    import os
    from multiprocessing import forkserver as mp_forkserver

    from backhoe_dob.sweep import forkserver
    from backhoe_dob.sweep.engine import LocalEngine
    for argv in (['simulate'], [], ['sweep', 's.yaml', '--scheduler', 'local'],
                 ['tune', 's.yaml', '--scheduler=tcp://10.0.0.1:8786'], ['sweep', '-h']):
        assert not forkserver.prestart(argv), argv
    assert forkserver.prestart(['sweep', 's.yaml', '--workers', '1'])
    server = mp_forkserver._forkserver._forkserver_pid  # the stdlib's own record of it
    engine = LocalEngine(1)
    try:
        assert engine.pool.submit(os.getppid).result() == server
    finally:
        engine.close()
