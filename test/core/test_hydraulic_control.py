"""The controller's side of hydraulic actuation (docs/hydraulics.md, "Control",
"Figures"): the inner force loop, the torque from measured pressures, the quasi-static
weighing baseline, and the closed loop on the dig against the goals of issue 22."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from backhoe_dob.core.build import (make_force_loop, make_hydraulic_model,
                                    make_hydraulic_plant, make_nominal_model)
from backhoe_dob.core.config import load_config
from backhoe_dob.core.control.hydraulic_control import QuasiStaticWeigher, applied_torque
from backhoe_dob.core.control.payload import PayloadBodyModel
from backhoe_dob.core.errors import InputError
from backhoe_dob.core.metrics import rms
from backhoe_dob.core.sim.hydraulic_plant import energy_per_cycle

#: The closed-loop goals run on the default (compiled) kernels: test_hydraulic_kernels
#: holds them to the Pinocchio path's within 1e-9.
HYDRAULIC = {'actuation': 'hydraulic'}


@pytest.fixture(scope='module', params=['compiled', 'pinocchio'])
def dig_cfg(request):
    """The hydraulic dig on each kernel path."""
    return load_config(preset='tuned', overrides={**HYDRAULIC, 'kernels': request.param})


def test_torque_from_exact_pressure_readings_is_the_torque_the_joints_get(dig_cfg):
    plant = make_hydraulic_plant(dig_cfg)
    hyd = plant.hydraulics
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = plant.q + rng.normal(0.0, 0.1, 3)
        v = rng.normal(0.0, 0.5, 3)
        p = rng.uniform(0.5e6, 15e6, 6)
        tau = hyd.rates(q.tolist(), v.tolist(), p[0::2].tolist(), p[1::2].tolist(),
                        [0.0] * 3, [0.0] * 3, [0.0] * 3)[0]
        assert_allclose(applied_torque(hyd, q, v, p), tau, rtol=1e-12, atol=1e-9)


def test_force_loop_opens_each_valve_towards_its_force_error(dig_cfg):
    loop = make_force_loop(dig_cfg)
    plant = make_hydraulic_plant(dig_cfg)
    q, p = plant.q, plant.pressure
    hold = loop.hyd.torque(q, np.zeros(3), p[0::2], p[1::2])
    zero = np.zeros(3)
    assert_allclose(loop.update(q, zero, p, hold, zero), 0.0, atol=1e-12)
    levers = loop.hyd.levers(q)
    more = loop.update(q, zero, p, hold + 20.0 * np.sign(levers), zero)
    assert np.all(more > 0.0)  # more push on the cap side: supply into the cap
    assert np.all(loop.update(q, zero, p, hold - 20.0 * np.sign(levers), zero) < 0.0)
    huge = loop.update(q, zero, p, hold + 1e6 * np.sign(levers), zero)
    assert_allclose(huge, 1.0)
    assert loop.saturated.all()


@pytest.mark.parametrize('kernels', ['compiled', 'pinocchio'])
def test_deadband_compensation_jumps_over_the_spool_overlap(kernels):
    """An opening of 3 % asked for is commanded as 3 % past the 5 % overlap (the smoothed
    inverse: within 1e-6 once the demand is six smoothing widths away from zero)."""
    cfg = load_config(preset='tuned', overrides={**HYDRAULIC, 'hydraulics.deadband': 0.05,
                                                 'kernels': kernels})
    loop = make_force_loop(cfg)
    plant = make_hydraulic_plant(cfg)
    q, p, zero = plant.q, plant.pressure, np.zeros(3)
    hold = loop.hyd.torque(q, zero, p[0::2], p[1::2])
    push = np.sign(loop.hyd.levers(q))
    loop.deadband_compensation = False
    unit = loop.update(q, zero, p, hold + push, zero)  # linear in a small force error
    plain = loop.update(q, zero, p, hold + push * 0.03 / unit, zero)
    assert_allclose(plain, 0.03, rtol=1e-6)
    loop.deadband_compensation = True
    assert_allclose(loop.update(q, zero, p, hold + push * 0.03 / unit, zero),
                    0.05 + 0.95 * 0.03, rtol=0, atol=1e-6)


def test_force_loop_refuses_a_non_finite_input(dig_cfg):
    loop = make_force_loop(dig_cfg)
    with pytest.raises(InputError):
        loop.update(np.zeros(3), np.zeros(3), np.full(6, np.nan), np.zeros(3), np.zeros(3))
    with pytest.raises(InputError):
        loop.update(np.zeros(3), np.zeros(3), np.ones(4), np.zeros(3), np.zeros(3))


def test_quasi_static_weighing_reads_a_payload_held_at_rest_exactly():
    cfg = load_config(preset='dig-swing-dump', overrides=HYDRAULIC)
    plant = make_hydraulic_plant(cfg)
    q = plant.q
    plant.v_d = 0.05
    weight = plant.payload_torque(q, np.zeros(4), np.zeros(4), plant.v_d)
    pa, pb = plant.hydraulics.holding_pressures(q, plant.model.gravity(q) + weight)
    p = np.empty(8)
    p[0::2], p[1::2] = pa, pb
    plant.reset(q, pressure=p)
    plant.v_d = 0.05
    for _ in range(100):
        plant.step(np.zeros(4))
    nominal = make_nominal_model(cfg)
    weigher = QuasiStaticWeigher(nominal, make_hydraulic_model(cfg, nominal),
                                 PayloadBodyModel(nominal, cfg.payload))
    meas = plant.measure()
    assert weigher.weigh(meas.q, meas.pressure) == pytest.approx(plant.payload_mass,
                                                                 rel=1e-9)


# -- the closed loop on the dig (issue 22's goals) ------------------------------------------
def position_rms(r):
    return rms(r.q_d - r.q)


def test_hydraulic_dig_tracks_within_five_times_the_ideal_actuators(closed_loop):
    """Measured (docs/hydraulics.md): 3.1x, 3.6x, 2.5x the ideal position RMS."""
    hydraulic = position_rms(closed_loop('tuned', **HYDRAULIC))
    ideal = position_rms(closed_loop('tuned'))
    assert np.all(hydraulic <= 5.0 * ideal), hydraulic / ideal


def test_observer_still_makes_tracking_ten_times_better_with_hydraulics(closed_loop):
    """Measured: 16x, 39x, 12x better than CTC alone on the boom, stick and bucket."""
    dob = position_rms(closed_loop('tuned', **HYDRAULIC))
    alone = position_rms(closed_loop('tuned', **HYDRAULIC, use_dob=False))
    assert np.all(alone >= 10.0 * dob), alone / dob


def test_soil_load_estimated_from_pressures_within_5_percent_of_its_peak(closed_loop):
    """Exact model and sensors: measured 0.6 %, 0.5 %, 0.8 % (as good as with ideal
    actuators: the observer's applied torque is the measured one)."""
    r = closed_loop('tuned', **HYDRAULIC)
    error = rms(r.tau_dis - r.tau_dis_hat) / np.max(np.abs(r.tau_dis), axis=0)
    assert np.all(error <= 0.05), error


def test_energy_of_the_dig_cycle_balances_and_no_relief_opens(closed_loop, dig_cfg):
    (row,) = energy_per_cycle(dig_cfg, closed_loop('tuned', **HYDRAULIC))
    spent = sum(row[k] for k in ('throttling', 'relief', 'leakage', 'return_line',
                                 'compression', 'actuator_work'))
    assert spent == pytest.approx(row['pump'], rel=1e-3)
    assert row['relief'] == 0.0 and row['pump'] > 0.0


@pytest.mark.slow
def test_soil_load_from_pressures_within_10_percent_with_a_20_percent_friction_error(
        closed_loop):
    """The observer's friction model 20 % low: measured 8.5 %, 4.3 %, 8.3 %."""
    r = closed_loop('tuned', **HYDRAULIC, **{'hydraulics.nominal_friction_scale': 0.8})
    error = rms(r.tau_dis - r.tau_dis_hat) / np.max(np.abs(r.tau_dis), axis=0)
    assert np.all(error <= 0.10), error


@pytest.mark.slow
def test_halving_a_fixed_substep_changes_the_dig_figures_by_less_than_1e_3(closed_loop):
    """11 and 22 fixed substeps (phase 1's count); measured ~2e-8 relative
    (docs/hydraulics.md, "Integration"; the chosen substeps: test_hydraulic_kernels)."""
    a = closed_loop('tuned', **HYDRAULIC, **{'hydraulics.substeps': 11})
    b = closed_loop('tuned', **HYDRAULIC, **{'hydraulics.substeps': 22})
    for f in (position_rms, lambda r: rms(r.tau_dis - r.tau_dis_hat)):
        assert_allclose(f(a), f(b), rtol=1e-3)


def test_a_hydraulic_run_records_the_actuators_series_step_by_step(dig_cfg):
    from backhoe_dob.core.sim.simulator import simulate
    r = simulate(dig_cfg.replace(duration=0.05))
    assert r.meta['actuation'] == 'hydraulic'
    for key, width in (('pressure', 6), ('pressure_true', 6), ('valve', 3), ('spool', 3),
                       ('tau_applied', 3), ('tau_measured', 3)):
        assert r.hydraulic[key].shape == (50, width), key
    assert_allclose(r.hydraulic['pressure'], r.hydraulic['pressure_true'])  # exact sensors
