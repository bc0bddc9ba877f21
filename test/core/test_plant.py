"""Plant: energy of the unforced arm, the soil load as Jᵀ F_L, sensors, hold."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from backhoe_dob.core.errors import ConfigError
from backhoe_dob.core.model.backhoe import BackhoeModel
from backhoe_dob.core.sim.plant import INTEGRATORS, Plant
from backhoe_dob.core.model.soil import SoilModel, SoilParams

from ..conftest import URDF, random_states
from ..tolerance import assert_close_on_scale

#: Every test here runs on the compiled kernels and on the Pinocchio path.
pytestmark = pytest.mark.usefixtures('both_kernels')

FAR_BELOW = SoilParams(ground_z=(-100.0, -100.0))


def energy(model: BackhoeModel, q, v) -> float:
    return model.kinetic_energy(q, v) + model.potential_energy(q)


def free_swing(model: BackhoeModel, integrator: str, seconds: float = 2.0) -> np.ndarray:
    """Energy along an unforced, frictionless, soil-free swing from rest (1 ms steps)."""
    plant = Plant(model, SoilModel(FAR_BELOW), dt=0.001, integrator=integrator)
    q0 = np.zeros(model.nv)
    q0[list(model.planar_indices)] = [0.5, -1.25, -0.8]
    v0 = np.zeros(model.nv)
    if model.nv == 4:
        v0[model.joint_names.index('swing')] = 0.5  # exercise the swing coupling too
    plant.reset(q0, v0)
    zero = np.zeros(model.nv)
    out = [energy(model, plant.q, plant.v)]
    for _ in range(int(round(seconds / plant.dt))):
        plant.step(zero)
        out.append(energy(model, plant.q, plant.v))
    assert np.abs(plant.v).max() > 5.0, 'the arm should be swinging hard'
    return np.array(out)


def test_rk4_conserves_energy_of_the_unforced_arm(any_model):
    E = free_swing(any_model, 'rk4')
    assert np.abs(E - E[0]).max() <= 1e-9 * abs(E[0])


def test_semi_implicit_energy_error_stays_bounded(any_model):
    """Symplectic Euler: an O(dt) oscillating error, no drift over the run."""
    E = free_swing(any_model, 'semi_implicit')
    err = np.abs(E - E[0])
    assert err.max() <= 1e-2 * abs(E[0])
    half = len(E) // 2
    assert err[half:].max() <= 2.0 * err[:half].max()


def test_unknown_integrator_raises_config_error(planar_model):
    with pytest.raises(ConfigError, match='euler'):
        Plant(planar_model, SoilModel(SoilParams()), dt=0.001, integrator='euler')


@pytest.mark.parametrize('bent', [False, True], ids=['planar_shortcut', 'pinocchio_path'])
def test_load_is_jacobian_transpose_of_the_soil_force(tmp_path, bent):
    """tau_dis = J(q)ᵀ F_L with F_L from the soil model at Pinocchio's tip state (eq. 2).

    ``bent`` moves the tip off the bucket axis, which turns the planar shortcut off: the
    plant must then still give eq. (2) through Pinocchio's Jacobian.
    """
    urdf = URDF
    if bent:
        urdf = tmp_path / 'bent.urdf'
        urdf.write_text(URDF.read_text().replace('<origin xyz="0.55 0 0" rpy="0 0 0"/>',
                                                 '<origin xyz="0.55 0 0.08" rpy="0 0 0"/>'))
    model = BackhoeModel(urdf)
    assert model.planar_exact is not bent
    soil = SoilModel(SoilParams(ground_z=(1.0, 1.0)))  # high ground: the tip is buried
    plant = Plant(model, soil, dt=0.001)
    hits = 0
    for q, v, _ in random_states(model, 30, seed=40):
        p, J = model.tip_kinematics(q)
        pd = J @ v
        Fx, Fz, _, fill = soil.load(p[0], p[2], pd[0], pd[2], 0.02)
        tau_dis, F, rate = plant.load(q, v, 0.02)
        # the plant's kernels against Pinocchio's tip state: on the force's and the
        # torques' scale (a torque J^T F crossing zero carries |J| |F| of rounding)
        assert_close_on_scale(F, [Fx, 0.0, Fz], rel=1e-10, err_msg='F_L')
        assert_close_on_scale(tau_dis, J.T @ [Fx, 0.0, Fz], rel=1e-10, err_msg='tau_dis')
        assert rate == pytest.approx(fill, rel=1e-10, abs=1e-15)
        hits += Fx != 0.0
    assert hits > 20


def test_swing_plane_load_has_no_swing_torque(full_model):
    soil = SoilModel(SoilParams(ground_z=(1.0, 1.0)))
    plant = Plant(full_model, soil, dt=0.001)
    swing = full_model.joint_names.index('swing')
    for q, v, _ in random_states(full_model, 20, seed=41):
        tau_dis, F, _ = plant.load(q, v, 0.0)
        _, J = full_model.tip_kinematics(q)
        assert_close_on_scale(tau_dis, J.T @ F, rel=1e-10)
        # zero up to rounding, and rounding is on the scale of the torques and the force
        assert abs(tau_dis[swing]) <= 1e-12 * np.abs(tau_dis).max()
        # the load lies in the arm's vertical plane
        s = q[swing]
        assert abs(F[0] * math.sin(s) - F[1] * math.cos(s)) <= 1e-12 * np.abs(F).max()


def test_load_is_zero_out_of_the_ground(planar_model):
    plant = Plant(planar_model, SoilModel(FAR_BELOW), dt=0.001)
    for q, v, _ in random_states(planar_model, 5, seed=42):
        tau_dis, F, fill = plant.load(q, v, 0.05)
        assert not tau_dis.any() and not F.any() and fill == 0.0


def test_measurement_noise_is_seeded_and_never_enters_the_state(planar_model):
    def readings(seed):
        plant = Plant(planar_model, SoilModel(FAR_BELOW), dt=0.001, position_noise=1e-3,
                      velocity_noise=1e-2, seed=seed)
        plant.reset(np.array([0.3, -1.2, -1.0]))
        out = []
        for _ in range(50):
            m = plant.measure()
            out.append((m.q - plant.q, m.v - plant.v))
            plant.step(planar_model.gravity(plant.q))
        return np.array(out)

    a, b, c = readings(7), readings(7), readings(8)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    assert 0.5e-3 < a[:, 0].std() < 2e-3 and 0.5e-2 < a[:, 1].std() < 2e-2


def test_measurement_reports_the_torque_of_the_previous_step(planar_model):
    plant = Plant(planar_model, SoilModel(FAR_BELOW), dt=0.001)
    plant.reset(np.array([0.3, -1.2, -1.0]))
    tau = planar_model.gravity(plant.q) + 1.0
    m0 = plant.measure()
    assert m0.t_ns == 0 and not m0.tau.any()
    plant.step(tau)
    m1 = plant.measure()
    assert m1.t_ns == 1_000_000
    assert_allclose(m1.tau, tau, rtol=0, atol=0)
    m1.q[0] = 99.0  # a reading is a copy
    assert plant.q[0] != 99.0
    with pytest.raises(AttributeError):
        m1.t_ns = 5


def test_hold_locks_the_joints_for_one_step(planar_model):
    plant = Plant(planar_model, SoilModel(FAR_BELOW), dt=0.001)
    q0 = np.array([0.3, -1.2, -1.0])
    plant.reset(q0, np.array([0.5, 0.5, 0.5]))
    plant.hold()
    assert plant.held and plant.t_ns == 1_000_000
    assert_allclose(plant.q, q0, rtol=0, atol=0)
    assert not plant.v.any() and not plant.tau.any()
    plant.step(planar_model.gravity(q0))
    assert not plant.held
    assert_allclose(plant.v, 0.0, atol=1e-9)  # gravity held: stays at rest


@pytest.mark.parametrize('integrator', INTEGRATORS)
def test_gravity_compensation_holds_the_arm_at_rest(planar_model, integrator):
    plant = Plant(planar_model, SoilModel(FAR_BELOW), dt=0.001, integrator=integrator)
    q0 = np.array([0.2, -1.0, -1.5])
    plant.reset(q0)
    for _ in range(200):
        plant.step(planar_model.gravity(plant.q))
    assert_allclose(plant.q, q0, rtol=0, atol=1e-10)


def test_step_n_equals_n_steps_bit_for_bit(planar_model):
    """A late realtime tick catches up with step_n; it must be the same as stepping."""
    soil = SoilModel(SoilParams())
    a = Plant(planar_model, soil, dt=0.001)
    b = Plant(planar_model, soil, dt=0.001)
    q0 = planar_model.planar_inverse(1.75, -0.1, -2.3562)  # tip 10 cm deep in the soil
    J, _ = planar_model.planar_jacobian(q0)
    v0 = np.linalg.solve(J, [-0.3, 0.0, -0.2])  # dragging towards the machine
    for p in (a, b):
        p.reset(q0, v0)
    tau = planar_model.gravity(q0) + np.array([30.0, -20.0, 5.0])
    for _ in range(37):
        a.step(tau)
    b.step_n(tau, 37)
    assert a.t_ns == b.t_ns == 37_000_000
    for key in ('q', 'v', 'tau'):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert a.v_d == b.v_d > 0.0
