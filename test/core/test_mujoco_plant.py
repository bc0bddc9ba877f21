"""MuJoCo plant (``engine: mujoco``) against the Pinocchio plant and Pinocchio's dynamics.

Every comparison names the quantity and the joint that disagree.  Reference numbers of the
closed-loop runs (dt = 1 ms, RK4) are in the README section "MuJoCo plant".
"""
from __future__ import annotations

import math

import numpy as np
import pytest

mujoco = pytest.importorskip('mujoco')

from backhoe_dob.core.config import SuiteConfig, load_config  # noqa: E402
from backhoe_dob.core.errors import ConfigError, InputError, KinematicsError  # noqa: E402
from backhoe_dob.core.metrics import run_metrics  # noqa: E402
from backhoe_dob.core.model.backhoe import BackhoeModel  # noqa: E402
from backhoe_dob.core.sim.mujoco_plant import MujocoPlant  # noqa: E402
from backhoe_dob.core.sim.plant import Measurement, Plant  # noqa: E402
from backhoe_dob.core.sim.simulator import simulate
from backhoe_dob.core.build import (initial_position, make_nominal_model, make_plant,
                                    make_true_model)
from backhoe_dob.core.model.soil import SoilModel  # noqa: E402

from ..tolerance import assert_close_on_scale  # noqa: E402

CHAINS = {
    'planar': {},  # the defaults: swing locked, boom/stick/bucket
    'full': {'locked_joints': [], 'joint_names': ['swing', 'boom', 'stick', 'bucket'],
             'kp': [900.0], 'kd': [60.0], 'k0': [150.0]},
}
FAR_BELOW = {'soil.ground_x': [-1.0, 6.0], 'soil.ground_z': [-100.0, -100.0]}


# -- helpers ------------------------------------------------------------------------------
def assert_close(quantity: str, joints, actual, expected, *, rtol: float, scale: float,
                 where: str = '') -> None:
    """MuJoCo (actual) against Pinocchio (expected) within ``rtol * scale`` (the suite's
    rule, test/tolerance.py); the failure names the quantity and the joint."""
    assert_close_on_scale(actual, expected, rel=rtol, scale=scale, names=joints,
                          err_msg=f'{quantity}, MuJoCo vs Pinocchio'
                          + (f' ({where})' if where else ''))


def config(chain: str = 'planar', **overrides) -> SuiteConfig:
    values = dict(CHAINS[chain])
    values.update(overrides)
    return load_config(overrides=values)


def random_states(model: BackhoeModel, rng: np.random.Generator, count: int):
    """States within the joint limits; rates and torques within the URDF limits."""
    for _ in range(count):
        q = rng.uniform(model.lower, model.upper)
        v = rng.uniform(-1.0, 1.0, model.nv) * model.velocity_limit
        tau = rng.uniform(-1.0, 1.0, model.nv) * model.effort_limit
        yield q, v, tau


def states_in_soil(model: BackhoeModel, rng: np.random.Generator, count: int):
    """States with the bucket tip below the flat ground at z = 0, moving."""
    found = 0
    while found < count:
        x, z = rng.uniform(0.9, 1.9), rng.uniform(-0.2, -0.03)
        try:
            qp = model.planar_inverse(x, z, rng.uniform(-3.4, -2.0))
        except KinematicsError:
            continue
        q = np.zeros(model.nv)
        q[list(model.planar_indices)] = qp
        if 'swing' in model.joint_names:
            q[model.joint_names.index('swing')] = rng.uniform(-1.0, 1.0)
        found += 1
        yield q, rng.uniform(-0.5, 0.5, model.nv), rng.uniform(0.0, 0.09)


@pytest.fixture(scope='module')
def runs():
    """Closed-loop results by (preset, use_dob, engine), each simulated once."""
    cache: dict = {}

    def get(preset: str, dob: bool, engine: str):
        key = (preset, dob, engine)
        if key not in cache:
            cfg = load_config(preset=preset, overrides={'use_dob': dob, 'engine': engine})
            r = simulate(cfg)
            cache[key] = run_metrics(r.joint_names, r.q, r.q_d, r.tau_dis, r.tau_dis_hat)
        return cache[key]
    return get


# -- rigid-body dynamics ------------------------------------------------------------------
@pytest.mark.parametrize('chain', sorted(CHAINS))
def test_mass_matrix_and_bias_forces_equal_pinocchio(chain):
    cfg = config(chain)
    model = make_true_model(cfg)
    plant = MujocoPlant(cfg, model)
    j = model.joint_names
    for k, (q, v, _) in enumerate(random_states(model, np.random.default_rng(1), 25)):
        where = f'sample {k}, q = {np.round(q, 3).tolist()}'
        M_ref = model.mass_matrix(q)
        assert_close('M(q)', j, plant.mass_matrix(q), M_ref, rtol=1e-6,
                     scale=np.max(np.abs(M_ref)), where=where)
        N_ref = model.nonlinear_effects(q, v)
        assert_close('N(q, v)', j, plant.nonlinear_effects(q, v), N_ref, rtol=1e-6,
                     scale=max(np.max(np.abs(N_ref)), 1.0), where=where)
        G_ref = model.gravity(q)
        assert_close('G(q)', j, plant.nonlinear_effects(q, np.zeros_like(v)), G_ref,
                     rtol=1e-6, scale=max(np.max(np.abs(G_ref)), 1.0), where=where)


@pytest.mark.parametrize('chain', sorted(CHAINS))
def test_forward_dynamics_equals_pinocchio_aba(chain):
    cfg = config(chain)
    model = make_true_model(cfg)
    plant = MujocoPlant(cfg, model)
    for k, (q, v, tau) in enumerate(random_states(model, np.random.default_rng(2), 25)):
        a_ref = model.forward_dynamics(q, v, tau)
        assert_close('q̈', model.joint_names, plant.forward_dynamics(q, v, tau), a_ref,
                     rtol=1e-6, scale=max(np.max(np.abs(a_ref)), 1.0), where=f'sample {k}')


@pytest.mark.parametrize('chain', sorted(CHAINS))
def test_soil_load_at_the_tip_equals_pinocchio_plant(chain):
    cfg = config(chain)
    model = make_true_model(cfg)
    plant = MujocoPlant(cfg, model)
    ref = Plant(model, SoilModel(cfg.soil), dt=cfg.dt)
    loaded = 0
    for k, (q, v, v_d) in enumerate(states_in_soil(model, np.random.default_rng(3), 20)):
        tau_dis, F, fill = plant.load(q, v, v_d)
        tau_ref, F_ref, fill_ref = ref.load(q, v, v_d)
        loaded += bool(np.any(F_ref))
        scale = max(np.max(np.abs(tau_ref)), 1.0)
        assert_close('tau_dis', model.joint_names, tau_dis, tau_ref, rtol=1e-6, scale=scale,
                     where=f'sample {k}')
        assert_close('F_L', ('x', 'y', 'z'), F, F_ref, rtol=1e-6,
                     scale=max(np.max(np.abs(F_ref)), 1.0), where=f'sample {k}')
        assert fill == pytest.approx(fill_ref, rel=1e-6, abs=1e-12), f'dv_d/dt, sample {k}'
    assert loaded == 20


# -- integration --------------------------------------------------------------------------
@pytest.mark.parametrize('integrator', ['rk4', 'semi_implicit'])
@pytest.mark.parametrize('chain', sorted(CHAINS))
def test_free_fall_stays_with_pinocchio_plant_for_2_s(chain, integrator):
    cfg = config(chain, integrator=integrator, **FAR_BELOW)
    model = make_true_model(cfg)
    mj = MujocoPlant(cfg, model)
    pin_plant = Plant(model, SoilModel(cfg.soil), dt=cfg.dt, integrator=integrator)
    q0 = 0.5 * (model.lower + model.upper)
    v0 = 0.2 * model.velocity_limit * np.where(np.arange(model.nv) % 2, -1.0, 1.0)
    mj.reset(q0, v0)
    pin_plant.reset(q0, v0)
    zero = np.zeros(model.nv)
    steps = int(round(2.0 / cfg.dt))
    for k in range(steps):
        mj.step(zero)
        pin_plant.step(zero)
        if k % 100 == 99 or k == steps - 1:
            t = f't = {(k + 1) * cfg.dt:.3f} s, {integrator}'
            assert_close('q (free fall)', model.joint_names, mj.q, pin_plant.q, rtol=1e-9,
                         scale=1.0, where=t)
            assert_close('v (free fall)', model.joint_names, mj.v, pin_plant.v, rtol=1e-8,
                         scale=1.0, where=t)
    assert mj.t_ns == pin_plant.t_ns == steps * mj.dt_ns
    assert np.max(np.abs(mj.q - q0)) > 0.5  # it did fall


@pytest.mark.parametrize('integrator', ['rk4', 'semi_implicit'])
def test_pushing_through_the_soil_stays_with_pinocchio_plant(integrator):
    cfg = config(integrator=integrator)
    model = make_true_model(cfg)
    mj = MujocoPlant(cfg, model)
    pin_plant = Plant(model, SoilModel(cfg.soil), dt=cfg.dt, integrator=integrator)
    q0 = model.planar_inverse(1.6, -0.08, -2.6)
    v0 = np.array([-0.05, -0.2, -0.3])  # drags the tip back towards the machine
    mj.reset(q0, v0)
    pin_plant.reset(q0, v0)
    for k in range(300):
        m1, m2 = mj.measure(), pin_plant.measure()
        if k == 0:
            assert np.any(m2.force), 'the test state must start in the soil'
        scale = max(np.max(np.abs(m2.tau_dis)), 1.0)
        assert_close('tau_dis', model.joint_names, m1.tau_dis, m2.tau_dis, rtol=1e-6,
                     scale=scale, where=f'step {k}')
        tau = model.gravity(pin_plant.q) + np.array([40.0, 20.0, 5.0])
        mj.step(tau)
        pin_plant.step(tau)
    assert_close('q (in soil)', model.joint_names, mj.q, pin_plant.q, rtol=1e-8, scale=1.0)
    assert_close('v (in soil)', model.joint_names, mj.v, pin_plant.v, rtol=1e-7, scale=1.0)
    assert pin_plant.v_d > 1e-4
    assert mj.v_d == pytest.approx(pin_plant.v_d, rel=1e-7), 'v_d (soil in the bucket)'


# -- drop-in for Plant --------------------------------------------------------------------
def test_make_plant_builds_a_mujoco_plant_at_the_start_of_the_cycle():
    cfg = config(engine='mujoco')
    plant = make_plant(cfg)
    assert isinstance(plant, MujocoPlant)
    model = plant.model
    np.testing.assert_allclose(plant.q, initial_position(cfg, model), atol=0.0)
    np.testing.assert_array_equal(plant.v, np.zeros(model.nv))
    for name in ('q', 'v', 'v_d', 't_ns', 'dt', 'dt_ns', 'tau', 'held', 'model', 'soil'):
        assert hasattr(plant, name), name
    assert (plant.t_ns, plant.dt, plant.dt_ns, plant.v_d, plant.held) == (
        0, cfg.dt, 1_000_000, 0.0, False)
    assert plant.mj_model.opt.timestep == cfg.dt
    assert plant.mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    np.testing.assert_array_equal(plant.mj_model.opt.gravity, [0.0, 0.0, -9.81])


def test_measure_reports_like_plant_with_the_same_noise():
    cfg = config(position_noise=1e-3, velocity_noise=2e-2, seed=7)
    model = make_true_model(cfg)
    mj = MujocoPlant(cfg, model)
    ref = Plant(model, SoilModel(cfg.soil), dt=cfg.dt, position_noise=1e-3,
                velocity_noise=2e-2, seed=7)
    q0 = model.planar_inverse(1.6, -0.08, -2.6)
    for plant in (mj, ref):
        plant.reset(q0, np.array([0.0, -0.2, -0.3]))
    for _ in range(3):
        a, b = mj.measure(), ref.measure()
        assert isinstance(a, Measurement)
        assert a.t_ns == b.t_ns
        for field in ('q', 'v', 'tau', 'tau_dis', 'force'):
            # the engines' readings of one state: on each quantity's scale (at least 1)
            assert_close_on_scale(getattr(a, field), getattr(b, field), rel=1e-9,
                                  floor=1.0, err_msg=field)
        tau = model.gravity(ref.q)
        mj.step(tau)
        ref.step(tau)
    np.testing.assert_array_equal(mj.tau, tau)
    mj.reset(q0)  # reseeds the noise generator, as Plant does
    ref.reset(q0)
    np.testing.assert_allclose(mj.measure().q, ref.measure().q, rtol=0.0, atol=1e-12)


def test_hold_locks_the_joints_where_they_are():
    cfg = config()
    model = make_true_model(cfg)
    plant = MujocoPlant(cfg, model)
    q0 = initial_position(cfg, model)
    plant.reset(q0, np.array([0.3, -0.2, 0.1]))
    plant.step(model.gravity(q0))
    q1 = plant.q.copy()
    plant.hold()
    assert plant.held and plant.t_ns == 2 * plant.dt_ns
    np.testing.assert_array_equal(plant.q, q1)
    np.testing.assert_array_equal(plant.v, np.zeros(3))
    np.testing.assert_array_equal(plant.tau, np.zeros(3))
    plant.step(model.gravity(q1))  # gravity compensated from rest: stays put
    assert not plant.held
    np.testing.assert_allclose(plant.q, q1, atol=1e-9)


def test_step_rejects_a_non_finite_torque():
    cfg = config()
    plant = MujocoPlant(cfg, make_true_model(cfg))
    with pytest.raises(InputError, match='finite torques'):
        plant.step(np.array([0.0, math.nan, 0.0]))


def test_a_model_with_scaled_inertias_is_refused():
    cfg = config(nominal_mass_scale=[0.9])
    with pytest.raises(ConfigError, match='true model'):
        MujocoPlant(cfg, make_nominal_model(cfg))


def test_the_passive_callback_is_only_borrowed_during_a_step():
    cfg = config()
    plant = MujocoPlant(cfg, make_true_model(cfg))
    other_model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint/><geom size=".1"/></body></worldbody></mujoco>')
    seen = []

    def theirs(m, d):
        seen.append(d)

    assert mujoco.get_mjcb_passive() is None
    mujoco.set_mjcb_passive(theirs)
    try:
        plant.step(np.zeros(3))
        assert mujoco.get_mjcb_passive() is theirs
        assert not seen  # not called on the plant's data
        mujoco.mj_step(other_model, mujoco.MjData(other_model))
        assert len(seen) == 1
    finally:
        mujoco.set_mjcb_passive(None)


# -- closed loop (section 4.2) ------------------------------------------------------------
def test_dig_cycle_on_mujoco_tracks_with_the_tuned_gains(runs):
    m = runs('tuned', True, 'mujoco')
    assert np.all(m.position_rms_rad < 1e-3), m.position_rms_rad
    assert np.all(m.disturbance_rms_fraction < 0.02), m.disturbance_rms_fraction
    assert np.all(m.peak_disturbance_nm > 5.0), 'the bucket must dig'


@pytest.mark.parametrize('dob', [True, False], ids=['ctc+dob', 'ctc'])
@pytest.mark.parametrize('preset', ['tuned', 'paper-cosim'])
def test_dig_cycle_metrics_agree_between_engines(runs, preset, dob):
    a, b = runs(preset, dob, 'mujoco'), runs(preset, dob, 'pinocchio')
    j = a.joints
    assert_close(f'position RMS, {preset}', j, a.position_rms_rad, b.position_rms_rad,
                 rtol=1e-3, scale=max(np.max(b.position_rms_rad), 1e-4))
    assert_close(f'disturbance RMS, {preset}', j, a.disturbance_rms_nm, b.disturbance_rms_nm,
                 rtol=1e-3, scale=np.max(b.disturbance_rms_nm))
    assert_close(f'peak |tau_dis|, {preset}', j, a.peak_disturbance_nm,
                 b.peak_disturbance_nm, rtol=1e-3, scale=np.max(b.peak_disturbance_nm))


@pytest.mark.parametrize('preset', ['tuned', 'paper-cosim'])
def test_dob_beats_ctc_alone_on_every_joint_on_mujoco(runs, preset):
    with_dob, alone = runs(preset, True, 'mujoco'), runs(preset, False, 'mujoco')
    worse = [f'{j} ({a:.4f} vs {b:.4f} rad)' for j, a, b in zip(
        with_dob.joints, with_dob.position_rms_rad, alone.position_rms_rad) if not a < b]
    assert not worse, f'CTC + DOB tracks no better than CTC alone on {", ".join(worse)}'
