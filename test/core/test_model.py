"""BackhoeModel: Pinocchio's dynamics identities, the planar kinematics, construction errors."""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from numpy.testing import assert_allclose

from backhoe_dob.core.errors import ConfigError, KinematicsError
from backhoe_dob.core.model.backhoe import PLANAR_JOINTS, BackhoeModel

from ..conftest import URDF, random_states
from ..tolerance import assert_close_on_scale

G_ACC = 9.81


def urdf_chain() -> dict:
    """Masses, COM offsets, axis inertias and joint offsets of the planar chain, from the URDF.

    Every planar link frame sits on its joint with x along the link (the URDF's comment), so
    each COM and the next joint are given by a distance along x; checked here.
    """
    root = ET.parse(URDF).getroot()
    links = {link.get('name'): link for link in root.iter('link')}
    joints = {j.get('name'): j for j in root.iter('joint')}
    out = {'mass': [], 'com': [], 'iyy': [], 'offset': []}
    for name in PLANAR_JOINTS:
        joint = joints[name]
        child = links[joint.find('child').get('link')]
        inertial = child.find('inertial')
        com = [float(x) for x in inertial.find('origin').get('xyz').split()]
        assert com[1] == com[2] == 0.0, 'COM off the link axis: the hand model needs updating'
        out['mass'].append(float(inertial.find('mass').get('value')))
        out['com'].append(com[0])
        out['iyy'].append(float(inertial.find('inertia').get('iyy')))
        out['offset'].append([float(x) for x in joint.find('origin').get('xyz').split()])
    tip = [float(x) for x in joints['bucket_tip_joint'].find('origin').get('xyz').split()]
    # pivot of the boom (x, z) in the turret frame, then the link lengths a2, a3, a4
    out['pivot'] = (out['offset'][0][0], out['offset'][0][2])
    out['lengths'] = (out['offset'][1][0], out['offset'][2][0], tip[0])
    return out


def hand_gravity(q_planar, masses=None) -> np.ndarray:
    """G_i = g Σ_{k ≥ i} m_k (x_com,k − x_joint,i): weight times horizontal lever.

    x is the horizontal distance in the arm's plane; link angles phi_k are the sums of the
    joint angles (positive lifts the link), so a COM ahead of its joint needs a lifting
    (positive) torque.
    """
    c = urdf_chain()
    m = c['mass'] if masses is None else masses
    phi = np.cumsum(q_planar)
    x_joint = [c['pivot'][0]]
    for k in range(2):
        x_joint.append(x_joint[-1] + c['lengths'][k] * math.cos(phi[k]))
    x_com = [x_joint[k] + c['com'][k] * math.cos(phi[k]) for k in range(3)]
    return np.array([G_ACC * sum(m[k] * (x_com[k] - x_joint[i]) for k in range(i, 3))
                     for i in range(3)])


def planar(model: BackhoeModel, x: np.ndarray) -> np.ndarray:
    return x[list(model.planar_indices)]


# -- dynamics identities ------------------------------------------------------------------
def test_mass_matrix_is_symmetric_positive_definite_within_limits(any_model):
    for q, _, _ in random_states(any_model, 50, seed=1):
        M = any_model.mass_matrix(q)
        assert_allclose(M, M.T, rtol=0.0, atol=1e-12 * np.abs(M).max())
        assert np.linalg.eigvalsh(M).min() > 1e-3, f'M not positive definite at q = {q}'


def test_mdot_minus_two_c_is_skew_symmetric(any_model):
    """Ṁ by a central difference of M along v, against Pinocchio's Coriolis matrix."""
    eps = 1e-6
    for q, v, _ in random_states(any_model, 20, seed=2):
        M_dot = (any_model.mass_matrix(q + eps * v) - any_model.mass_matrix(q - eps * v)) / (
            2 * eps)
        C = any_model.coriolis_matrix(q, v)
        S = M_dot - 2.0 * C
        scale = np.abs(M_dot).max() + np.abs(C).max()
        assert_allclose(S, -S.T, rtol=0.0, atol=1e-7 * scale)
        assert_allclose(M_dot, C + C.T, rtol=0.0, atol=1e-7 * scale)


def test_rnea_equals_mass_matrix_times_acceleration_plus_nonlinear_effects(any_model):
    for q, v, a in random_states(any_model, 30, seed=3):
        tau = any_model.inverse_dynamics(q, v, a)
        expected = any_model.mass_matrix(q) @ a + any_model.nonlinear_effects(q, v)
        # RNEA against a BLAS product: equal to rounding on the torques' scale (an entry
        # near zero carries the rounding of the others)
        assert_close_on_scale(tau, expected, rel=1e-12, err_msg='RNEA vs M a + N')
        # N = C v + G
        assert_close_on_scale(any_model.nonlinear_effects(q, v),
                              any_model.coriolis_matrix(q, v) @ v + any_model.gravity(q),
                              rel=1e-12, err_msg='N vs C v + G')


def test_aba_inverts_rnea(any_model):
    for q, v, a in random_states(any_model, 30, seed=4):
        tau = any_model.inverse_dynamics(q, v, a)
        assert_allclose(any_model.forward_dynamics(q, v, tau), a, rtol=1e-9, atol=1e-9)


def test_gravity_torque_matches_hand_derivation_from_urdf(any_model):
    for q, _, _ in random_states(any_model, 30, seed=5):
        G = any_model.gravity(q)
        assert_close_on_scale(planar(any_model, G), hand_gravity(planar(any_model, q)),
                              rel=1e-12)
        if any_model.nv == 4:  # the swing axis is vertical: gravity does no work on it
            assert abs(G[any_model.joint_names.index('swing')]) < 1e-9


# -- scale factors ------------------------------------------------------------------------
def test_uniform_mass_and_inertia_scale_scales_mass_matrix_and_gravity(planar_model):
    scaled = BackhoeModel(URDF, mass_scale=0.9, inertia_scale=0.9)
    for q, _, _ in random_states(planar_model, 10, seed=6):
        # an off-diagonal of M and the bucket's gravity torque cross zero: on scale
        assert_close_on_scale(scaled.mass_matrix(q), 0.9 * planar_model.mass_matrix(q),
                              rel=1e-12)
        assert_close_on_scale(scaled.gravity(q), 0.9 * planar_model.gravity(q), rel=1e-12)


def test_inertia_scale_adds_the_axis_inertias_of_the_links_beyond_each_joint(planar_model):
    """M_ij gains (s − 1) Σ_{k ≥ max(i, j)} I_yy,k; gravity is untouched."""
    s = 1.3
    scaled = BackhoeModel(URDF, inertia_scale=s)
    iyy = urdf_chain()['iyy']
    expected = np.array([[(s - 1.0) * sum(iyy[max(i, j):]) for j in range(3)]
                         for i in range(3)])
    for q, _, _ in random_states(planar_model, 10, seed=7):
        # a difference of two mass matrices carries their rounding: on M's scale
        M = planar_model.mass_matrix(q)
        assert_close_on_scale(scaled.mass_matrix(q) - M, expected, rel=1e-12,
                              scale=np.abs(M).max())
        assert_close_on_scale(scaled.gravity(q), planar_model.gravity(q), rel=1e-12)


@pytest.mark.parametrize('joint', range(3), ids=PLANAR_JOINTS)
def test_per_joint_mass_scale_changes_only_that_links_weight(planar_model, joint):
    scale = [1.0, 1.0, 1.0]
    scale[joint] = 2.0
    scaled = BackhoeModel(URDF, mass_scale=scale)
    masses = [m * f for m, f in zip(urdf_chain()['mass'], scale)]
    for q, _, _ in random_states(planar_model, 10, seed=8):
        assert_close_on_scale(scaled.gravity(q), hand_gravity(q, masses), rel=1e-12)


@pytest.mark.parametrize('kwargs', [
    {'mass_scale': [1.0, 1.0]}, {'inertia_scale': [1.0] * 4}, {'mass_scale': 0.0},
    {'inertia_scale': -1.0}, {'mass_scale': float('nan')}])
def test_bad_scale_factors_raise_config_error(kwargs):
    with pytest.raises(ConfigError, match='scale'):
        BackhoeModel(URDF, **kwargs)


# -- construction errors ------------------------------------------------------------------
def test_missing_urdf_raises_config_error(tmp_path):
    with pytest.raises(ConfigError, match='not found'):
        BackhoeModel(tmp_path / 'nope.urdf')


def test_unparsable_urdf_raises_config_error(tmp_path):
    bad = tmp_path / 'bad.urdf'
    bad.write_text('<robot name="x"><link name="a"></robot')
    with pytest.raises(ConfigError, match='bad.urdf'):
        BackhoeModel(bad)


def test_unknown_locked_joint_raises_config_error_naming_it():
    with pytest.raises(ConfigError, match="'slew'"):
        BackhoeModel(URDF, locked_joints=('slew',))


def test_urdf_without_tip_frame_raises_config_error(tmp_path):
    text = URDF.read_text().replace('bucket_tip', 'bucket_end')
    path = tmp_path / 'no_tip.urdf'
    path.write_text(text)
    with pytest.raises(ConfigError, match='bucket_tip'):
        BackhoeModel(path)


# -- planar kinematics --------------------------------------------------------------------
def test_planar_geometry_is_read_off_the_urdf(planar_model):
    chain = urdf_chain()
    assert_close_on_scale(planar_model.geometry.pivot, chain['pivot'], rel=1e-12)
    assert_close_on_scale(planar_model.geometry.lengths, chain['lengths'], rel=1e-12)


def test_inverse_kinematics_round_trips_forward_kinematics(any_model):
    for q, _, _ in random_states(any_model, 100, seed=9):
        x, z, phi = any_model.planar_forward(q)
        assert_allclose(any_model.planar_inverse(x, z, phi), planar(any_model, q),
                        rtol=0.0, atol=1e-9)


def test_planar_forward_agrees_with_pinocchio_tip_position(any_model):
    for q, _, _ in random_states(any_model, 30, seed=10):
        x, z, _ = any_model.planar_forward(q)
        p = any_model.tip_position(q)
        assert_close_on_scale([math.hypot(p[0], p[1]), p[2]], [x, z], rel=1e-12, floor=1.0)


def test_planar_jacobian_matches_finite_differences(any_model):
    h = 1e-6
    idx = list(any_model.planar_indices)
    for q, _, _ in random_states(any_model, 30, seed=11):
        J, phi = any_model.planar_jacobian(q)
        assert_allclose(phi, np.cumsum(q[idx]), rtol=0.0, atol=1e-15)
        for col, i in enumerate(idx):
            dq = np.zeros(any_model.nv)
            dq[i] = h
            fd = (any_model.planar_forward(q + dq) - any_model.planar_forward(q - dq)) / (2 * h)
            assert_allclose(J[:, col], fd, rtol=0.0, atol=1e-8)


def test_planar_bias_acceleration_matches_second_difference_along_v(any_model):
    """J̇ v = d²/dt² f(q + t v) at t = 0 (zero joint acceleration)."""
    eps = 1e-4
    for q, v, _ in random_states(any_model, 30, seed=12):
        f0 = any_model.planar_forward(q)
        fd = (any_model.planar_forward(q + eps * v) - 2 * f0
              + any_model.planar_forward(q - eps * v)) / eps ** 2
        assert_allclose(any_model.planar_bias_acceleration(q, v), fd, rtol=0.0, atol=1e-5)


def test_planar_tip_state_reproduces_pinocchio_frame_kinematics(any_model):
    """The plant's float-only kinematics: position, rates and the in-plane Jacobian rows."""
    assert any_model.planar_exact
    for q, v, _ in random_states(any_model, 30, seed=13):
        x, z, xd, zd, jx, jz = any_model.planar_tip_state(q.tolist(), v.tolist())
        p, J = any_model.tip_kinematics(q)
        s = q[any_model.joint_names.index('swing')] if any_model.nv == 4 else 0.0
        e = np.array([math.cos(s), math.sin(s)])
        # float-only Python against Pinocchio: on each quantity's scale (at least 1 m,
        # 1 m/s), which is the 1e-12 these held before
        assert_close_on_scale([x, z], [e @ p[:2], p[2]], rel=1e-12, floor=1.0)
        assert_close_on_scale([xd, zd], [e @ (J[:2] @ v), J[2] @ v], rel=1e-12, floor=1.0)
        assert_close_on_scale(jx, e @ J[:2], rel=1e-12, floor=1.0)
        assert_close_on_scale(jz, J[2], rel=1e-12, floor=1.0)


def test_tip_off_the_bucket_axis_disables_the_planar_shortcut(tmp_path):
    """A chain the planar helpers cannot describe is detected, so the plant uses Pinocchio."""
    text = URDF.read_text().replace('<origin xyz="0.55 0 0" rpy="0 0 0"/>',
                                    '<origin xyz="0.55 0 0.08" rpy="0 0 0"/>')
    assert text != URDF.read_text()
    path = tmp_path / 'bent.urdf'
    path.write_text(text)
    assert not BackhoeModel(path).planar_exact


def test_inverse_kinematics_rejects_unreachable_and_out_of_limit_poses(planar_model):
    with pytest.raises(KinematicsError, match='out of reach'):
        planar_model.planar_inverse(10.0, 0.0, 0.0)
    x, z, phi = planar_model.planar_forward(np.array([0.0, -0.5, 0.55]))
    with pytest.raises(KinematicsError, match='bucket'):
        planar_model.planar_inverse(x, z, phi + 0.2)  # bucket past its 0.60 rad limit
    q = planar_model.planar_inverse(x, z, phi + 0.2, check_limits=False)
    assert q[2] > planar_model.upper[2]
    assert_allclose(planar_model.planar_forward(q), [x, z, phi + 0.2], rtol=0.0, atol=1e-12)


def test_energy_functions_are_consistent_with_mass_matrix_and_gravity(planar_model):
    for q, v, _ in random_states(planar_model, 10, seed=14):
        assert planar_model.kinetic_energy(q, v) == pytest.approx(
            0.5 * v @ planar_model.mass_matrix(q) @ v, rel=1e-12)
        # G = ∂U/∂q
        h = 1e-6
        grad = [(planar_model.potential_energy(q + h * e) - planar_model.potential_energy(
            q - h * e)) / (2 * h) for e in np.eye(3)]
        assert_allclose(grad, planar_model.gravity(q), rtol=1e-7, atol=1e-6)
