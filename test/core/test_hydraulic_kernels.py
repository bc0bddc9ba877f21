"""The compiled hydraulics (docs/kernels.md, docs/hydraulics.md "Compiled") against the
Python model, the fused loop against the objects it chains, and the integration's
convergence."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from backhoe_dob.core.build import make_force_loop, make_hydraulic_plant
from backhoe_dob.core.config import load_config
from backhoe_dob.core.control.hydraulic_control import (ForceLoop, compare_force_loops,
                                                        random_force_loop_input)
from backhoe_dob.core.errors import ConfigError, InputError
from backhoe_dob.core.metrics import rms, run_metrics
from backhoe_dob.core.model import kernels
from backhoe_dob.core.model.backhoe import BackhoeModel
from backhoe_dob.core.model.hydraulics import HydraulicModel, HydraulicParams
from backhoe_dob.core.sim.simulator import HYD_SERIES, SERIES, _Run, simulate, simulate_batch

from ..conftest import FULL_CHAIN, URDF

pytestmark = pytest.mark.skipif(not kernels.available(), reason=kernels.UNAVAILABLE)

HYDRAULIC = {'actuation': 'hydraulic'}
#: Every option of the circuit the kernels branch on, off their defaults.
EVERYTHING = {'deadband': 0.05, 'leakage': 2e-13, 'supply': 'load_sensing',
              'valve_model': 'second_order'}
#: (locked joints, hydraulics.* changes): the 4-DOF arm with the swing motor at the
#: defaults, the planar dig with every option.
MODELS = {'full-defaults': ((), {}), 'planar-everything': (('swing',), EVERYTHING)}
TRANSDUCERS = {'hydraulics.pressure_noise': 25e3, 'hydraulics.pressure_offset': 62.5e3,
               'hydraulics.pressure_quantization': 6.1e3}


def hydraulic_model(name: str) -> tuple[BackhoeModel, HydraulicModel]:
    locked, changes = MODELS[name]
    model = BackhoeModel(URDF, locked_joints=locked)
    return model, HydraulicModel(HydraulicParams().replace(**changes), model)


# -- compiled == Python, quantity by quantity ----------------------------------------------
@pytest.mark.parametrize('name', MODELS)
def test_compiled_actuators_equal_the_python_model_at_a_thousand_random_states(name):
    """Torques, pressure rates, spool rates, port flows and the torque from pressures, each
    within 1e-12 of its own scale (measured: 0 but the flows, 4e-16, which the Python
    model sums in another order)."""
    model, hyd = hydraulic_model(name)
    kern = hyd.kernels
    rng = np.random.default_rng(22)
    worst: dict[str, float] = {}
    for _ in range(1000):
        state = kernels.random_hydraulic_state(hyd, model.lower, model.upper, rng)
        for key, err in kernels.compare_hydraulics(kern, hyd, state).items():
            worst[key] = max(worst.get(key, 0.0), err)
    assert set(worst) == {'tau', 'dp_a', 'dp_b', 'dx_v', 'dxd_v', 'flow', 'torque'}
    bad = {k: e for k, e in worst.items() if not e <= 1e-12}
    assert not bad, f'beyond 1e-12 of their scale: {bad}'


@pytest.mark.parametrize('name', MODELS)
@pytest.mark.parametrize('compensation', [True, False])
def test_compiled_force_loop_equals_the_python_one_at_a_thousand_random_inputs(
        name, compensation):
    """Valve commands, force errors, which valves saturate, and the observer's applied
    torque (its average over two samples): within 1e-12 of their scale."""
    model, hyd = hydraulic_model(name)
    loops = [ForceLoop(hyd, force_gain=300.0, deadband_compensation=compensation,
                       friction_scale=0.8, kernels=k) for k in ('compiled', 'pinocchio')]
    rng = np.random.default_rng(23)
    worst: dict[str, float] = {}
    saturated = 0
    for _ in range(1000):
        x = random_force_loop_input(hyd, model.lower, model.upper, rng)
        for key, err in compare_force_loops(*loops, x).items():
            worst[key] = max(worst.get(key, 0.0), err)
        loops[0].update(*x)
        saturated += int(loops[0].saturated.any())
    assert 0 < saturated < 1000  # both sides of the clip were seen
    bad = {k: e for k, e in worst.items() if not e <= 1e-12}
    assert not bad, f'beyond 1e-12 of their scale: {bad}'


@pytest.mark.parametrize('name', MODELS)
def test_one_compiled_plant_step_equals_the_pinocchio_step_at_random_states(name):
    """From random states and commands: the same substep count (adaptive), and q, v,
    pressures, spools and the step's torque within 1e-11 of their scale (the rigid body's
    kernels against Pinocchio's ABA, through one RK4 step)."""
    from backhoe_dob.core.model.soil import SoilModel, SoilParams
    model, hyd = hydraulic_model(name)
    soil = SoilModel(SoilParams())
    plants = [HydraulicPlantFor(model, soil, hyd, k) for k in ('compiled', 'pinocchio')]
    rng = np.random.default_rng(24)
    worst: dict[str, float] = {}
    counts = set()
    for _ in range(100):
        q, v, pa, pb, xv, xd, u = kernels.random_hydraulic_state(hyd, model.lower, model.upper,
                                                                 rng)
        p = np.empty(2 * hyd.n)
        p[0::2], p[1::2] = np.clip(pa, 0.2e6, 19e6), np.clip(pb, 0.2e6, 19e6)
        out = []
        for plant in plants:
            plant.reset(q, 0.1 * v, pressure=p)
            plant.step(u)
            out.append((plant.q, plant.v, plant.pressure, plant.spool, plant.tau,
                        plant.substeps_done))
        counts.add(out[0][5])
        assert out[0][5] == out[1][5]
        for key, a, b in zip(('q', 'v', 'pressure', 'spool', 'tau'), out[0], out[1]):
            worst[key] = max(worst.get(key, 0.0), kernels.rel_own(a, b))
    assert len(counts) > 1  # the count did change with the state
    bad = {k: e for k, e in worst.items() if not e <= 1e-11}
    assert not bad, f'beyond 1e-11 of their scale: {bad}'


def HydraulicPlantFor(model, soil, hyd, kernels_):
    from backhoe_dob.core.sim.hydraulic_plant import HydraulicPlant
    return HydraulicPlant(model, soil, hyd, dt=1e-3, kernels=kernels_)


def test_the_compiled_actuators_are_checked_when_first_used():
    model, hyd = hydraulic_model('full-defaults')
    assert kernels.check_hydraulics(hyd.kernels, hyd, model.lower, model.upper) <= 1e-12
    wrong = kernels.HydraulicKernels(hyd)
    wrong.block[kernels.offset('HydP', 'beta')] *= 1.001  # a block that is not the model
    with pytest.raises(ConfigError, match='disagree with the Python model'):
        kernels.check_hydraulics(wrong, hyd, model.lower, model.upper)


# -- fused == objects, bit for bit ---------------------------------------------------------
def assert_same_run(a, b):
    for key in SERIES:
        assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert set(a.hydraulic) == set(b.hydraulic) == set(HYD_SERIES)
    for key in HYD_SERIES:
        assert_array_equal(a.hydraulic[key], b.hydraulic[key], err_msg=key)
    assert a.meta['substeps'] == b.meta['substeps']


@pytest.mark.parametrize('overrides', [
    {}, {'position_noise': 1e-4, 'velocity_noise': 2e-3, **TRANSDUCERS},
    {'hydraulics.valve_model': 'second_order'}, {'hydraulics.supply': 'load_sensing'},
    {'hydraulics.deadband': 0.05, 'hydraulics.leakage': 2e-13}, {'use_dob': False},
    {'hydraulics.substeps': 3}, FULL_CHAIN], ids=str)
def test_fused_hydraulic_loop_equals_the_objects_called_one_by_one(overrides):
    cfg = load_config(preset='tuned', overrides={**HYDRAULIC, 'duration': 1.5, **overrides})
    fused, objects = simulate(cfg), simulate(cfg, fused=False)
    assert fused.meta['loop'] == 'fused' and objects.meta['loop'] == 'objects'
    assert objects.meta['kernels'] == 'compiled'
    assert_same_run(fused, objects)


def test_fused_hydraulic_loop_equals_the_objects_on_the_loaded_swing_with_noise():
    """dig-swing-dump with its payload and the mismatch preset's noise, past the dig."""
    cfg = load_config(preset='dig-swing-dump-mismatch',
                      overrides={**HYDRAULIC, 'duration': 13.0, **TRANSDUCERS})
    fused, objects = simulate(cfg), simulate(cfg, fused=False)
    assert fused.payload.max() > 30.0  # soil in the bucket: the payload's body in the plant
    assert_same_run(fused, objects)


def test_hooks_see_the_valves_torque_and_the_pressures_on_the_fused_loop():
    cfg = load_config(preset='tuned', overrides={**HYDRAULIC, 'duration': 0.2,
                                                 **TRANSDUCERS})
    seen = {True: [], False: []}
    for fused in (True, False):
        simulate(cfg, fused=fused, on_step=lambda m, hat, ref, tau, rows=seen[fused]: rows.append(
            (m.t_ns, m.q.copy(), m.tau.copy(), m.pressure.copy(), hat.copy(), tau.copy())))
    assert len(seen[True]) == len(seen[False]) == 200
    for a, b in zip(seen[True], seen[False]):
        assert a[0] == b[0]
        for x, y in zip(a[1:], b[1:]):
            assert_array_equal(x, y)


def test_batch_of_hydraulic_and_ideal_runs_equals_single_runs():
    cfgs = [load_config(preset='tuned', overrides={**HYDRAULIC, 'duration': 1.0}),
            load_config(preset='tuned', overrides={'duration': 1.0}),
            load_config(preset='tuned', overrides={**HYDRAULIC, 'duration': 1.0,
                                                   'hydraulics.force_gain': 150.0,
                                                   **TRANSDUCERS}),
            load_config(preset='tuned', overrides={**HYDRAULIC, 'duration': 0.5})]
    rows = simulate_batch(cfgs, record=True)
    for cfg, row in zip(cfgs, rows):
        single = simulate(cfg)
        for key in SERIES:
            assert_array_equal(getattr(row.result, key), getattr(single, key), err_msg=key)
        if cfg.actuation == 'hydraulic':
            for key in HYD_SERIES:
                assert_array_equal(row.result.hydraulic[key], single.hydraulic[key])
        else:
            assert row.result.hydraulic is None
        m = run_metrics(cfg.joint_names, single.q, single.q_d, single.tau_dis,
                        single.tau_dis_hat)
        np.testing.assert_allclose(row.position_rms_rad, m.position_rms_rad, rtol=1e-12)
    kept = simulate_batch(cfgs[:1], keep=('pressure', 'tau'))[0].series
    assert set(kept) == {'pressure', 'tau'} and kept['pressure'].shape == (1000, 6)


#: A stiff relief (ten times the rated flow: β/V K_R ~ 1e5 1/s) set below the pressure that
#: holds the boom at the dig's start: open from the first step.
STIFF_RELIEF = {'hydraulics.supply_pressure': 1.0e6, 'hydraulics.relief_pressure': 1.2e6,
                'hydraulics.relief_flow': 5e-3}


@pytest.mark.parametrize('fused', [True, False])
def test_a_step_too_long_for_the_pressure_dynamics_stops_the_run_and_says_why(fused):
    """One fixed substep on a stiff relief: refused with the way out, on both loops; the
    chosen substeps (the default) run it."""
    cfg = load_config(preset='tuned', overrides={**HYDRAULIC, **STIFF_RELIEF,
                                                 'duration': 0.2, 'hydraulics.substeps': 1})
    with pytest.raises(InputError, match='raise hydraulics.substeps'):
        simulate(cfg, fused=fused)
    r = simulate(load_config(preset='tuned', overrides={**HYDRAULIC, **STIFF_RELIEF,
                                                        'duration': 0.2}), fused=fused)
    assert r.meta['substeps'] > 3.0 and np.isfinite(r.hydraulic['pressure_true']).all()


# -- the compiled objects ------------------------------------------------------------------
def test_compiled_plant_refuses_what_the_python_plant_refuses():
    cfg = load_config(preset='tuned', overrides=HYDRAULIC)
    plant = make_hydraulic_plant(cfg)
    assert plant.kernels == 'compiled'
    q = plant.q
    for bad in ([np.nan, 0.0, 0.0], [0.0, 0.0], [[0.0, 0.0, 0.0, 0.0]], 'open'):
        with pytest.raises(InputError):
            plant.step(bad)
    assert_array_equal(plant.q, q)
    plant.step([[0.1, 0.0, -0.1]])  # any shape of three, as the Python plant takes it
    assert plant.substeps_done >= 1


def test_compiled_force_loop_refuses_what_the_python_one_refuses():
    cfg = load_config(preset='tuned', overrides=HYDRAULIC)
    loop = make_force_loop(cfg)
    assert loop.kernels == 'compiled'
    z = np.zeros(3)
    with pytest.raises(InputError):
        loop.update(z, z, np.full(6, np.nan), z, z)
    with pytest.raises(InputError):
        loop.update(z, z, np.ones(4), z, z)
    with pytest.raises(InputError):
        loop.update(z, z, np.ones(6), 'abc', z)


@pytest.mark.parametrize('where, value, words', [
    (('HydP', 'n_act'), 4.0, 'n_act'), (('HydP', 'n_act'), np.nan, 'n_act'),
    (('HydP', 'spool_order'), 3.0, 'spool_order'), (('HydP', 'load_sensing'), 0.5, 'load'),
    (('HydP', 'act', 'kind'), 2.0, 'actuator 0 kind'),
    (('HydP', 'act', 'joint'), 1.0, 'actuator 0 joint'),
    (('HydPlantP', 'substeps'), 1e300, 'substeps'),
    (('HydPlantP', 'substep_factor'), 0.0, 'substep_factor'),
    (('HydPlantP', 'sens_exact'), -1.0, 'sens_exact')], ids=str)
def test_bad_indices_of_the_hydraulic_blocks_are_refused(where, value, words):
    cfg = load_config(preset='tuned', overrides={**HYDRAULIC, 'duration': 0.01})
    run = _Run.build(cfg)
    plant = run.plant
    H = plant._H.copy()
    off = kernels.offset('HydPlantP', 'hyd') if where[0] == 'HydP' else 0
    off += kernels.offset('HydP' if where[0] == 'HydP' else 'HydPlantP', where[1])
    if len(where) == 3:
        off += kernels.offset('HydAct', where[2])
    H[off] = value
    with pytest.raises(kernels.kernel_input_error(), match=words):
        kernels._k.hyd_plant_step(plant._P, H, plant._S, plant._X, np.zeros(3))
    d = run.loop_dict(None, None)
    d['hyd_plant_p'] = H
    with pytest.raises(InputError, match=words):
        kernels.run([d], 1)
    d = run.loop_dict(None, None)
    del d['hyd_plant_p']
    with pytest.raises(InputError, match='no hyd_plant_p'):
        kernels.run([d], 1)


# -- the closed loop -------------------------------------------------------------------------
def test_compiled_hydraulic_dig_equals_the_pinocchio_path(closed_loop):
    """The RMS figures of the dig, compiled (fused) against Pinocchio (the objects from
    Python): measured 4e-13 relative."""
    compiled = closed_loop('tuned', **HYDRAULIC)
    slow = closed_loop('tuned', **HYDRAULIC, kernels='pinocchio')
    assert compiled.meta['loop'] == 'fused' and slow.meta['kernels'] == 'pinocchio'
    a, b = (run_metrics(r.joint_names, r.q, r.q_d, r.tau_dis, r.tau_dis_hat)
            for r in (compiled, slow))
    for key in ('position_rms_rad', 'disturbance_rms_nm', 'peak_disturbance_nm'):
        np.testing.assert_allclose(getattr(a, key), getattr(b, key), rtol=1e-9, err_msg=key)
    assert compiled.meta['substeps'] == slow.meta['substeps']


def figures(r):
    return rms(r.q_d - r.q), rms(r.tau_dis - r.tau_dis_hat)


def test_halving_the_chosen_substeps_changes_the_dig_figures_by_less_than_1e_3(closed_loop):
    """Adaptive substeps (the default) against every step's count doubled: measured 1.0e-4
    (position RMS, boom) and 1.2e-5 (disturbance RMS); and against 44 fixed substeps."""
    a = closed_loop('tuned', **HYDRAULIC)
    b = closed_loop('tuned', **HYDRAULIC, **{'hydraulics.substep_factor': 2})
    assert b.meta['substeps'] == pytest.approx(2.0 * a.meta['substeps'])
    assert a.meta['substeps'] < 1.2  # about one substep per step on the dig
    for x, y in zip(figures(a), figures(b)):
        np.testing.assert_allclose(x, y, rtol=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize('overrides', [
    {'preset': 'dig-swing-dump'}, {'hydraulics.valve_model': 'second_order'},
    {'hydraulics.deadband': 0.05}], ids=str)
def test_halving_the_chosen_substeps_changes_the_other_cycles_figures_by_less_than_1e_3(
        overrides):
    """Measured (docs/hydraulics.md): 2.8e-6, 1.2e-4, 4.2e-5."""
    overrides = dict(overrides)
    preset = overrides.pop('preset', 'tuned')
    runs = [simulate(load_config(preset=preset, overrides={
        **HYDRAULIC, **overrides, 'hydraulics.substep_factor': f})) for f in (1, 2)]
    for x, y in zip(figures(runs[0]), figures(runs[1])):
        np.testing.assert_allclose(x, y, rtol=1e-3)
