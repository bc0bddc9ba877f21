"""Closed loop on the dig cycle: CTC + DOB against CTC alone, accuracy, determinism."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from backhoe_dob.core.config import load_config
from backhoe_dob.core.metrics import rms, run_metrics
from backhoe_dob.core.sim.simulator import simulate

from ..tolerance import assert_close_on_scale

SERIES = ('t', 'q', 'v', 'q_d', 'v_d', 'tau', 'tau_dis', 'tau_dis_hat', 'force')


def metrics(r):
    return run_metrics(r.joint_names, r.q, r.q_d, r.tau_dis, r.tau_dis_hat)


@pytest.mark.parametrize('preset', ['paper-sim', 'paper-cosim'])
def test_dob_beats_ctc_alone_on_every_joint(closed_loop, preset):
    """Eq. (15) per joint.  With the paper's co-simulation gains (K_p = 2, K_0 = 5) this
    depends on the soil: the observer lags the load by 1/K_0 = 0.2 s and the soft loop turns
    a few N m of residual into tenths of a rad, so a much stiffer soil can reverse it."""
    with_dob = metrics(closed_loop(preset, use_dob=True))
    alone = metrics(closed_loop(preset, use_dob=False))
    assert np.all(with_dob.position_rms_rad < alone.position_rms_rad), (
        with_dob.position_rms_rad, alone.position_rms_rad)


def test_tuned_exact_model_tracks_within_a_milliradian_and_estimates_within_2_percent(
        closed_loop):
    m = metrics(closed_loop('tuned'))
    assert np.all(m.position_rms_rad <= 1e-3), m.position_rms_rad
    assert np.all(m.disturbance_rms_fraction <= 0.02), m.disturbance_rms_fraction
    assert np.all(m.peak_disturbance_nm > 10.0)  # the load is real: tens of N m


def test_observer_cuts_the_position_error_fivefold_on_the_mismatched_noisy_model(closed_loop):
    with_dob = metrics(closed_loop('tuned-mismatch', use_dob=True))
    alone = metrics(closed_loop('tuned-mismatch', use_dob=False))
    assert np.all(with_dob.position_rms_rad <= alone.position_rms_rad / 5.0), (
        with_dob.position_rms_rad, alone.position_rms_rad)


def test_same_configuration_gives_bit_identical_runs():
    cfg = load_config(preset='tuned-mismatch', overrides={'duration': 1.0})
    a, b = simulate(cfg), simulate(cfg)
    for name in SERIES:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    other = simulate(cfg.replace(seed=cfg.seed + 1))
    assert not np.array_equal(a.q, other.q)  # the noise is really there, and seeded


def test_result_rows_line_up_with_the_time_grid(closed_loop):
    r = closed_loop('tuned')
    steps = int(round(8.5 / 0.001))
    assert r.t.shape == (steps,) and r.force.shape == (steps, 3)
    for name in SERIES[1:-1]:
        assert getattr(r, name).shape == (steps, 3), name
    assert_allclose(np.diff(r.t), 0.001, rtol=1e-9)
    assert r.sim_seconds == pytest.approx(8.5)
    assert r.wall_seconds > 0.0


def test_true_load_is_jacobian_transpose_of_the_recorded_force(closed_loop, planar_model):
    r = closed_loop('tuned')
    for k in range(0, len(r.t), 250):
        J = planar_model.tip_jacobian(r.q[k])
        # the compiled run against Pinocchio's Jacobian: on the torques' scale
        assert_close_on_scale(r.tau_dis[k], J.T @ r.force[k], rel=1e-9)


def test_metrics_are_eq15_and_eq16():
    rng = np.random.default_rng(60)
    q, q_d, d, d_hat = (rng.normal(size=(200, 3)) for _ in range(4))
    m = run_metrics(('a', 'b', 'c'), q, q_d, d, d_hat)
    assert_allclose(m.position_rms_rad, np.sqrt(((q_d - q) ** 2).sum(0) / 200), rtol=1e-12)
    assert_allclose(m.disturbance_rms_nm, rms(d - d_hat), rtol=1e-12)
    assert_allclose(m.peak_disturbance_nm, np.abs(d).max(0), rtol=0)


def test_a_joint_that_carried_no_load_has_no_share_of_its_peak():
    """The dig's swing (or a run that ended before the soil) has a peak loading torque of
    rounding only: its eq. (16) share is NaN and the table prints n/a, not 6.4e+07 %."""
    from backhoe_dob.core.metrics import format_table
    t = np.linspace(0.0, 1.0, 11)[:, None]
    tau_dis = np.hstack([np.zeros_like(t) + 4e-55, 100.0 * t])
    m = run_metrics(('swing', 'boom'), np.zeros((11, 2)), np.zeros((11, 2)), tau_dis,
                    tau_dis + np.hstack([np.zeros_like(t) + 1e-12, np.ones_like(t)]))
    frac = m.disturbance_rms_fraction
    assert np.isnan(frac[0]) and frac[1] == pytest.approx(0.01)
    line = next(ln for ln in format_table([('CTC + DOB', m)]).splitlines()
                if 'as % of peak' in ln)
    assert line.split()[-2:] == ['n/a', '1']
