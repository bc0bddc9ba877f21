"""Disturbance observer: exp(−K0 t) convergence on the moving arm, the paper form's bias,
sample-time checks and reset."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from backhoe_dob.core.config import load_config
from backhoe_dob.core.control.controller import ComputedTorqueController
from backhoe_dob.core.errors import InputError
from backhoe_dob.core.control.observer import DisturbanceObserver
from backhoe_dob.core.sim.plant import Plant
from backhoe_dob.core.build import initial_position, make_reference
from backhoe_dob.core.model.soil import SoilModel, SoilParams

#: Every test here runs on the compiled kernels and on the Pinocchio path.
pytestmark = pytest.mark.usefixtures('both_kernels')

JOINTS = ('boom', 'stick', 'bucket')
K0 = 150.0
T_STEP, T_END = 2.0, 2.6  # the step comes in mid-penetration, with the whole arm moving
DT = 0.001


def dig_with_constant_load(model, tau_dis: np.ndarray, *, form: str = 'momentum') -> dict:
    """CTC + DOB following the dig cycle with ``tau_dis`` acting from T_STEP on, no soil.

    The load enters as ``M a + N = tau − tau_dis``: the plant is driven with
    ``tau − tau_dis`` while the observer and the controller see the command ``tau``.
    """
    cfg = load_config(preset='tuned')
    sampler = make_reference(cfg, model).sampler()
    plant = Plant(model, SoilModel(SoilParams(ground_z=(-100.0, -100.0))), dt=DT)
    plant.reset(initial_position(cfg, model))
    observer = DisturbanceObserver(model, k0=np.full(3, K0), form=form)
    controller = ComputedTorqueController(model, kp=cfg.kp, kd=cfg.kd,
                                          torque_limit=np.full(3, 1e6))
    k_step = int(round(T_STEP / DT))
    tau = np.zeros(3)
    rec = {'t': [], 'hat': [], 'q': [], 'v': []}
    for k in range(int(round(T_END / DT)) + 1):
        meas = plant.measure()
        hat = observer.update(meas.t_ns, meas.q, meas.v, tau)
        ref = sampler.evaluate(meas.t_ns * 1e-9)
        tau = controller.update(meas.q, meas.v, *ref, hat)
        plant.step(tau - (tau_dis if k >= k_step else 0.0))
        for key, val in zip(rec, (meas.t_ns * 1e-9, hat, meas.q, meas.v)):
            rec[key].append(val)
    out = {key: np.array(val) for key, val in rec.items()}
    out['after'] = out['t'] >= T_STEP - 1e-12
    return out


@pytest.fixture(scope='module')
def loads():
    return {j: np.eye(3)[i] * (200.0, 120.0, 40.0)[i] for i, j in enumerate(JOINTS)}


@pytest.fixture(scope='module')
def step_runs(planar_model, loads):
    return {j: dig_with_constant_load(planar_model, d) for j, d in loads.items()}


@pytest.mark.parametrize('joint', JOINTS)
def test_observer_error_decays_at_rate_k0_on_the_moving_arm(step_runs, loads, joint):
    """Step of tau_dis on one joint: every joint's error is d·exp(−K0 (t − t_step)) to 1 %."""
    run, d = step_runs[joint], loads[joint]
    after = run['after']
    expected = d * np.exp(-K0 * (run['t'][after] - T_STEP))[:, None]
    error = d - run['hat'][after]
    assert_allclose(error, expected, rtol=0.0, atol=0.01 * np.abs(d).max())
    # before the step there is nothing to estimate
    assert np.abs(run['hat'][~after]).max() < 0.01 * np.abs(d).max()
    # the arm really moves while the estimate converges (M(q) changes)
    assert np.abs(run['v'][after]).max(axis=0).min() > 0.05


def test_paper_form_is_biased_by_mdot_v_while_the_arm_moves(planar_model, step_runs, loads):
    """Omitting Ṁ v leaves ė = −K0 e + K0 Ṁ v: a bias close to Ṁ v = (C + Cᵀ) v."""
    d = loads['stick']
    paper = dig_with_constant_load(planar_model, d, form='paper')
    exact = step_runs['stick']
    settled = paper['t'] >= T_STEP + 5.0 / K0
    decay = d * np.exp(-K0 * (paper['t'][settled] - T_STEP))[:, None]
    err_paper = d - paper['hat'][settled] - decay
    err_exact = d - exact['hat'][settled] - decay
    m_dot_v = []
    for q, v in zip(paper['q'][settled], paper['v'][settled]):
        C = planar_model.coriolis_matrix(q, v)
        m_dot_v.append((C + C.T) @ v)
    m_dot_v = np.array(m_dot_v)
    rms = lambda x: np.sqrt(np.mean(x * x, axis=0))  # noqa: E731
    assert np.all(rms(err_paper) > 10.0 * rms(err_exact)), (rms(err_paper), rms(err_exact))
    assert rms(err_paper).max() > 0.1  # N m: measurable, not round-off
    assert_allclose(err_paper, m_dot_v, rtol=0.0, atol=0.1 * np.abs(m_dot_v).max())


def test_observer_rejects_samples_that_are_not_after_the_previous_one(planar_model):
    observer = DisturbanceObserver(planar_model, k0=np.full(3, K0))
    q, v, tau = np.array([0.3, -1.2, -1.0]), np.zeros(3), planar_model.gravity(
        np.array([0.3, -1.2, -1.0]))
    observer.update(1_000_000, q, v, tau)
    before = observer.update(2_000_000, q, v, tau + 1.0).copy()
    for t_ns in (2_000_000, 1_500_000):
        with pytest.raises(InputError, match='not after'):
            observer.update(t_ns, q, v, tau)
    assert_allclose(observer.tau_dis_hat, before, rtol=0, atol=0)
    observer.update(3_000_000, q, v, tau + 1.0)  # and carries on
    assert np.all(np.abs(observer.tau_dis_hat - 1.0) < np.abs(before - 1.0))


def test_observer_drops_a_sample_that_would_make_the_estimate_non_finite(planar_model):
    observer = DisturbanceObserver(planar_model, k0=np.full(3, K0))
    q = np.array([0.3, -1.2, -1.0])
    observer.update(0, q, np.zeros(3), np.zeros(3))
    with pytest.raises(InputError):
        observer.update(1_000_000, q, np.zeros(3), np.array([np.nan, 0.0, 0.0]))
    assert np.all(np.isfinite(observer.tau_dis_hat))
    with pytest.raises(InputError):
        observer.update(2_000_000, q, np.zeros(2), np.zeros(3))


def test_reset_forgets_the_past_and_can_start_from_a_given_estimate(planar_model):
    q, v = np.array([0.3, -1.2, -1.0]), np.array([0.1, -0.2, 0.3])
    tau = planar_model.gravity(q) + 5.0
    samples = [(k * 1_000_000, q + 0.001 * k * v, v, tau) for k in range(20)]
    fresh = DisturbanceObserver(planar_model, k0=np.full(3, K0))
    expected = [fresh.update(*s).copy() for s in samples]
    used = DisturbanceObserver(planar_model, k0=np.full(3, 40.0))
    for s in samples:
        used.update(s[0] + 7, *s[1:])
    used.k0 = np.full(3, K0)
    used.reset()
    assert not used.tau_dis_hat.any()
    got = [used.update(*s).copy() for s in samples]
    assert_allclose(got, expected, rtol=0, atol=0)
    start = np.array([1.0, 2.0, 3.0])
    used.reset(start)
    assert_allclose(used.update(*samples[0]), start, rtol=0, atol=0)


def test_unknown_observer_form_is_rejected(planar_model):
    with pytest.raises(InputError, match='form'):
        DisturbanceObserver(planar_model, k0=np.full(3, K0), form='eta')
