"""Soil-bucket load, eqs. (2)-(5): magnitude, direction, filling, and eq. (3) against Jᵀ F_L."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from backhoe_dob.core.sim.plant import Plant
from backhoe_dob.core.model.soil import SoilModel, SoilParams

from ..conftest import random_states
from ..tolerance import assert_close_on_scale

#: Every test here runs on the compiled kernels and on the Pinocchio path.
pytestmark = pytest.mark.usefixtures('both_kernels')

P = SoilParams()


def resistance(p: SoilParams, h: float, v_d: float) -> float:
    """Eq. (5), past the fade-in depth."""
    return p.k_p * (p.k_s * p.width * h + p.mu * p.pressure_force
                    + p.eps * (1.0 + p.prism_volume / p.bucket_volume) * v_d)


@pytest.mark.parametrize('z', [0.0, 1e-9, 0.3])
def test_load_is_zero_on_and_above_the_ground(z):
    assert SoilModel(P).load(1.5, z, -0.3, -0.2, 0.05) == (0.0, 0.0, 0.0, 0.0)


def test_resistance_follows_eq5_and_rises_with_depth():
    soil = SoilModel(P)
    depths = [0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.4]
    F_r = [soil.load(1.5, -h, -1.0, 0.0, 0.0)[2] for h in depths]
    assert np.all(np.diff(F_r) > 0), F_r
    for h, f in zip(depths, F_r):
        if h >= P.fade_depth:
            assert f == pytest.approx(resistance(P, h, 0.0), rel=1e-12)


def test_resistance_rises_with_collected_soil_at_the_eq5_rate():
    soil = SoilModel(P)
    v_d = np.linspace(0.0, P.bucket_volume, 6)
    F_r = np.array([soil.load(1.5, -0.1, -1.0, 0.0, x)[2] for x in v_d])
    slope = P.k_p * P.eps * (1.0 + P.prism_volume / P.bucket_volume)
    assert_allclose(np.diff(F_r) / np.diff(v_d), slope, rtol=1e-9)


def test_load_fades_in_continuously_from_the_surface():
    soil = SoilModel(P)
    assert soil.load(1.5, -1e-6, -1.0, 0.0, 0.05)[2] < 1e-6 * resistance(P, 0.0, 0.05)
    just_past = soil.load(1.5, -P.fade_depth * (1 + 1e-9), -1.0, 0.0, 0.05)[2]
    assert just_past == pytest.approx(resistance(P, P.fade_depth, 0.05), rel=1e-6)


@pytest.mark.parametrize('direction', [1.0, -1.0], ids=['forward', 'towards_machine'])
@pytest.mark.parametrize('beta', [0.1, 0.3, 0.45])
@pytest.mark.parametrize('theta_deg', [10.0, 30.0, 60.0])
def test_load_components_are_eq4_for_a_downward_cut(theta_deg, beta, direction):
    """Cut at theta_dg below the horizontal: F_x = ±F_r cos(θ−β), F_z = −F_r sin(θ−β).

    ``direction`` −1 is the backhoe's own case (the bucket drawn towards the machine): the
    horizontal component mirrors, the vertical one does not.  The speed regularization
    ``|ṗ| / sqrt(|ṗ|² + v_eps²)`` is the only factor besides eq. (4).
    """
    soil = SoilModel(replace(P, beta=beta))
    theta = math.radians(theta_deg)
    speed = 0.8
    xd, zd = direction * speed * math.cos(theta), -speed * math.sin(theta)
    Fx, Fz, F_r, _ = soil.load(1.5, -0.1, xd, zd, 0.02)
    rho = speed / math.hypot(speed, P.v_eps)
    assert F_r == pytest.approx(resistance(P, 0.1, 0.02), rel=1e-12)
    # the components on the resistance's scale: one of them is small where theta ~ beta
    assert_close_on_scale([Fx, Fz], [direction * rho * F_r * math.cos(theta - beta),
                                     -rho * F_r * math.sin(theta - beta)], rel=1e-12,
                          scale=F_r)
    # the resultant is tilted by beta from the direction of travel, towards the upward normal
    cos_angle = (Fx * xd + Fz * zd) / (math.hypot(Fx, Fz) * speed)
    assert math.acos(min(1.0, cos_angle)) == pytest.approx(beta, abs=1e-9)


def test_filling_rate_is_cut_area_times_speed_until_the_bucket_is_full():
    soil = SoilModel(P)
    h, xd, zd = 0.1, -0.3, -0.4
    fill = soil.load(1.5, -h, xd, zd, 0.5 * P.bucket_volume)[3]
    assert fill == pytest.approx(P.width * h * 0.5, rel=1e-12)
    assert soil.load(1.5, -h, xd, zd, P.bucket_volume)[3] == 0.0


def test_plant_caps_collected_soil_at_the_bucket_volume(planar_model):
    plant = Plant(planar_model, SoilModel(P), dt=0.001)
    q = planar_model.planar_inverse(1.4, -0.15, -2.6)
    # drag the bucket through the soil with a full bucket's worth almost collected
    J, _ = planar_model.planar_jacobian(q)
    plant.reset(q, np.linalg.solve(J, [-0.5, 0.0, 0.0]))
    plant.v_d = P.bucket_volume - 1e-6
    for _ in range(20):
        plant.step(planar_model.gravity(plant.q))
        assert plant.v_d <= P.bucket_volume
    assert plant.v_d == P.bucket_volume


def test_ground_profile_is_piecewise_linear_and_flat_beyond_its_ends():
    soil = SoilModel(replace(P, ground_x=(0.0, 1.0, 2.0), ground_z=(0.0, -0.2, 0.1)))
    assert [soil.ground_height(x) for x in (-5.0, 0.5, 1.0, 1.5, 9.0)] == pytest.approx(
        [0.0, -0.1, -0.2, -0.05, 0.1], abs=1e-15)
    assert soil.depth(1.5, -0.25) == pytest.approx(0.2)
    assert soil.depth(1.5, 0.0) == 0.0


@pytest.mark.parametrize('joint', range(3), ids=['boom', 'stick', 'bucket'])
def test_eq3_keeps_only_the_own_link_term_of_the_jacobian_transpose(planar_model, joint):
    """How the paper's eq. (3) relates to eq. (2), ``tau_dis = J(q)ᵀ F_L``.

    Planar chain, link angles ``phi_k`` (boom, boom + stick, boom + stick + bucket; counted
    from +x towards +z), lengths ``a_k``.  The tip Jacobian's column i is
    ``Σ_{k ≥ i} a_k (−sin phi_k, cos phi_k)``.  Let the cut run along
    ``t = (cos θ_dg, sin θ_dg)`` (θ_dg counted like phi, i.e. negative for a downward
    cut), ``n = (−sin θ_dg, cos θ_dg)``, and let ``F_t = F_s·t``, ``F_n = F_s·n`` be the
    components of the soil's force on the bucket, ``F_s = −F_L``.  With
    ``(−sin φ, cos φ)·t = −sin(φ − θ)`` and ``(−sin φ, cos φ)·n = cos(φ − θ)``::

        (Jᵀ F_L)_i = Σ_{k=i}^{bucket} a_k [F_t sin(phi_k − θ_dg) − F_n cos(phi_k − θ_dg)]

    Each row of eq. (3) is the k = i term alone: a_2[...](θ_2), a_3[...](θ_23), and the
    bucket row a_4(−F_t sin θ_b + F_n cos θ_b) with θ_b = phi_4 + π − θ_dg, the angle of
    the bucket's tip-to-pivot line from the cut direction.  So eq. (3) equals
    Jᵀ F_L for the bucket, and leaves out the load's moment through the distal links
    (k > i) for the boom and the stick.  The simulator uses Jᵀ F_L.
    """
    soil = SoilModel(P)
    a = planar_model.geometry.lengths
    rng = np.random.default_rng(20 + joint)
    for q, _, _ in random_states(planar_model, 10, seed=30 + joint):
        theta = -rng.uniform(0.1, 1.2)  # a downward cut
        speed = rng.uniform(0.2, 1.0)
        Fx, Fz, _, _ = soil.load(1.5, -0.1, speed * math.cos(theta), speed * math.sin(theta),
                                 0.03)
        F_L = np.array([Fx, Fz])
        J = planar_model.tip_jacobian(q)[[0, 2]]  # x and z rows, base frame
        tau = J.T @ F_L
        F_s = -F_L
        F_t = F_s @ [math.cos(theta), math.sin(theta)]
        F_n = F_s @ [-math.sin(theta), math.cos(theta)]
        phi = np.cumsum(q)
        terms = a * (F_t * np.sin(phi - theta) - F_n * np.cos(phi - theta))
        # Pinocchio's Jacobian against the hand sum: on the torques' scale, |a| |F_L|
        scale = np.abs(a).sum() * np.abs(F_L).max()
        assert_close_on_scale(terms[joint:].sum(), tau[joint], rel=1e-12, scale=scale)
        eq3_row = terms[joint]
        if joint == 2:
            theta_b = phi[2] + math.pi - theta
            assert_close_on_scale(eq3_row, a[2] * (-F_t * math.sin(theta_b)
                                                   + F_n * math.cos(theta_b)), rel=1e-12,
                                  scale=scale)
            assert_close_on_scale(eq3_row, tau[joint], rel=1e-12, scale=scale)
        else:
            # what eq. (3) leaves out is the distal links' moment: a difference of torques,
            # equal to rounding on their scale
            assert_close_on_scale(abs(eq3_row - tau[joint]), abs(terms[joint + 1:].sum()),
                                  rel=1e-12, scale=scale)
            assert abs(terms[joint + 1:].sum()) > 1e-3 * abs(tau[joint])
