"""Computed-torque controller: exact tracking, the estimate's sign, saturation, bad input."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from backhoe_dob.core.control.controller import ComputedTorqueController
from backhoe_dob.core.errors import InputError

from ..conftest import NO_SOIL, random_states
from ..tolerance import assert_close_on_scale

#: Every test here runs on the compiled kernels and on the Pinocchio path.
pytestmark = pytest.mark.usefixtures('both_kernels')

JOINTS = ('boom', 'stick', 'bucket')
INPUTS = ('q', 'v', 'q_d', 'v_d', 'a_d', 'tau_dis_hat')
KP, KD = np.full(3, 900.0), np.full(3, 60.0)


def controller(model, limit=1e6, use_dob=True) -> ComputedTorqueController:
    return ComputedTorqueController(model, kp=KP, kd=KD, torque_limit=np.full(3, limit),
                                    use_dob=use_dob)


def sample_inputs(model, seed: int) -> dict:
    (q, v, _), (q_d, v_d, a_d) = random_states(model, 2, seed)
    return dict(q=q, v=v, q_d=q_d, v_d=v_d, a_d=a_d,
                tau_dis_hat=np.random.default_rng(seed).normal(0, 50, 3))


def test_perfect_model_without_disturbance_tracks_the_reference(closed_loop):
    """Exact model, no soil, no observer: only the 1 ms zero-order hold leaves an error
    (about 2e-6 rad, against 1e-3 to 1e-2 rad with the soil load and no observer)."""
    r = closed_loop('tuned', use_dob=False, duration=4.0, **NO_SOIL)
    assert not np.abs(r.tau_dis).any()
    assert np.abs(r.q_d - r.q).max() < 1e-5
    assert np.abs(r.v_d - r.v).max() < 1e-4


def test_command_is_the_computed_torque_law(planar_model):
    """tau = M (a_d + Kp e + Kd ė) + N + tau_dis_hat."""
    ctl = controller(planar_model)
    for seed in range(10):
        x = sample_inputs(planar_model, seed)
        a_ref = x['a_d'] + KP * (x['q_d'] - x['q']) + KD * (x['v_d'] - x['v'])
        expected = (planar_model.mass_matrix(x['q']) @ a_ref
                    + planar_model.nonlinear_effects(x['q'], x['v']) + x['tau_dis_hat'])
        # the controller's kernels against Pinocchio and a BLAS product: M a_ref alone
        # reaches 1e7 N m here, so a torque near zero carries ~1e-9 of rounding
        assert_close_on_scale(ctl.update(**x), expected, rel=1e-12)
        assert not ctl.saturated.any()


def test_estimate_is_added_with_dob_and_ignored_without(planar_model):
    x = sample_inputs(planar_model, 3)
    hat = x.pop('tau_dis_hat')
    with_dob, without = controller(planar_model), controller(planar_model, use_dob=False)
    base = with_dob.update(**x)
    # a difference of two commands carries their rounding: on the commands' scale
    assert_close_on_scale(with_dob.update(**x, tau_dis_hat=hat) - base, hat, rel=1e-12,
                          scale=np.abs(base).max())
    assert_allclose(without.update(**x, tau_dis_hat=hat), base, rtol=0, atol=0)


@pytest.mark.parametrize('joint', range(3), ids=JOINTS)
def test_saturation_clamps_only_the_joint_over_its_limit(planar_model, joint):
    x = sample_inputs(planar_model, 4)
    free = controller(planar_model).update(**x)
    limit = np.full(3, 1e6)
    limit[joint] = 0.5 * abs(free[joint])
    ctl = ComputedTorqueController(planar_model, kp=KP, kd=KD, torque_limit=limit)
    out = ctl.update(**x)
    expected = free.copy()
    expected[joint] = math.copysign(limit[joint], free[joint])
    assert_allclose(out, expected, rtol=1e-12, atol=1e-9)
    assert ctl.saturated.tolist() == [i == joint for i in range(3)]
    ctl.torque_limit = np.full(3, 1e6)  # limits changed at run time take effect
    assert_allclose(ctl.update(**x), free, rtol=0, atol=0)
    assert not ctl.saturated.any()


@pytest.mark.filterwarnings('ignore:invalid value:RuntimeWarning')
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize('name', INPUTS)
def test_controller_rejects_non_finite_input(planar_model, name, bad):
    x = sample_inputs(planar_model, 5)
    x[name] = x[name].copy()
    x[name][1] = bad
    with pytest.raises(InputError, match='non-finite'):
        controller(planar_model).update(**x)


@pytest.mark.parametrize('name', INPUTS)
def test_controller_rejects_wrong_sizes(planar_model, name):
    x = sample_inputs(planar_model, 6)
    x[name] = np.zeros(4)
    with pytest.raises(InputError):
        controller(planar_model).update(**x)


finite = st.floats(-1e6, 1e6, allow_nan=False)
anything = st.one_of(finite, st.sampled_from([math.nan, math.inf, -math.inf, 1e300]))


@pytest.mark.filterwarnings('ignore::RuntimeWarning')
@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(st.lists(anything, min_size=18, max_size=18))
def test_controller_never_returns_a_non_finite_command(planar_model, values):
    x = dict(zip(INPUTS, np.array(values).reshape(6, 3)))
    x['q'] = np.clip(x['q'], -10, 10) if np.all(np.isfinite(x['q'])) else x['q']
    try:
        out = controller(planar_model, limit=3000.0).update(**x)
    except InputError:
        return
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= 3000.0)


def test_tracking_error_obeys_the_closed_loop_dynamics(planar_model):
    """With an exact model, ë + Kd ė + Kp e = M⁻¹(tau_dis − tau_dis_hat) (here: 0)."""
    ctl = controller(planar_model)
    for q, v, _ in random_states(planar_model, 5, seed=7):
        q_d, v_d, a_d = q + 0.01, v - 0.02, np.array([0.3, -0.1, 0.2])
        tau = ctl.update(q, v, q_d, v_d, a_d, np.zeros(3))
        a = planar_model.forward_dynamics(q, v, tau)
        e, e_dot, e_ddot = q_d - q, v_d - v, a_d - a
        assert_allclose(e_ddot + KD * e_dot + KP * e, 0.0, atol=1e-8)
