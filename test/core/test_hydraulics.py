"""Hydraulic actuation (docs/hydraulics.md): the physics of the cylinder, motor, valve and
chamber models checked against what their equations predict, and the rules of their
parameters."""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from numpy.testing import assert_allclose

from backhoe_dob.core.config import SuiteConfig, load_config
from backhoe_dob.core.errors import ConfigError, InputError
from backhoe_dob.core.model.backhoe import BackhoeModel
from backhoe_dob.core.model.cylinder_pins import PIN_LINKS
from backhoe_dob.core.model.hydraulic_energy import hydraulic_energy
from backhoe_dob.core.model.hydraulics import (ACTUATOR_FIELDS, GLOBAL_FIELDS, HydraulicModel,
                                                HydraulicParams)
from backhoe_dob.core.model.pressure_sensors import PressureSensors
from backhoe_dob.core.model.soil import SoilModel, SoilParams
from backhoe_dob.core.sim.hydraulic_plant import HydraulicPlant

from ..conftest import URDF

NO_SOIL = SoilParams(ground_x=(-1.0, 6.0), ground_z=(-100.0, -100.0))
#: The first dig waypoint (the dig cycle's start).
START = (1.9, 0.45, -1.5708)
FRICTIONLESS = {'coulomb_friction': (0.0,) * 3, 'static_friction': (0.0,) * 3,
                'viscous_friction': (0.0,) * 3}


def plant_on(model: BackhoeModel, params: HydraulicParams | None = None
             ) -> HydraulicPlant:
    return HydraulicPlant(model, SoilModel(NO_SOIL),
                          HydraulicModel(params or HydraulicParams(), model), dt=1e-3)


def start_pose(model: BackhoeModel) -> np.ndarray:
    q = np.zeros(model.nv)
    q[list(model.planar_indices)] = model.planar_inverse(*START)
    return q


def single_joint(joint: str) -> BackhoeModel:
    """The arm with every joint but ``joint`` locked at zero, in zero gravity."""
    model = BackhoeModel(URDF, locked_joints=tuple(
        j for j in ('swing', 'boom', 'stick', 'bucket') if j != joint))
    model.model.gravity = pin.Motion.Zero()
    return model


# -- kinematics ------------------------------------------------------------------------------
def test_cylinder_length_and_lever_are_those_of_the_pins_pinocchio_places(full_model):
    hyd = HydraulicModel(HydraulicParams(), full_model)
    pm, data = full_model.model, full_model.model.createData()
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = rng.uniform(full_model.lower, full_model.upper)
        pin.framesForwardKinematics(pm, data, q)
        for a in hyd.actuators:
            if a.is_motor:
                continue
            parent, child = PIN_LINKS[a.name]
            ax, az, bx, bz = hyd.params.pins(a.name)
            pa = data.oMf[pm.getFrameId(parent)].act(np.array([ax, 0.0, az]))
            pb = data.oMf[pm.getFrameId(child)].act(np.array([bx, 0.0, bz]))
            # η = ∂l/∂q: the pin's velocity along the cylinder for a unit joint rate
            J = pin.computeFrameJacobian(pm, data, q, pm.getFrameId(child),
                                         pin.LOCAL_WORLD_ALIGNED)
            r = pb - data.oMf[pm.getFrameId(child)].translation
            vel = J[:3, a.joint] + np.cross(J[3:, a.joint], r)
            l, eta = a.length_lever(float(q[a.joint]))
            assert l == pytest.approx(np.linalg.norm(pb - pa), rel=1e-12)
            assert eta == pytest.approx(float(vel @ (pb - pa)) / l, rel=1e-9, abs=1e-12)


def test_default_pins_give_a_lever_arm_over_both_cycles_travel():
    """No dead centre where the dig and the dig-swing-dump cycle take the joints (the
    simulator refuses a plan that would), and the levers docs/hydraulics.md tabulates."""
    model = BackhoeModel(URDF)
    hyd = HydraulicModel(HydraulicParams(), model)
    # the joints' travel of both cycles (their reference tables), with a margin
    hyd.check_travel([-0.55, -2.1, -2.25], [1.0, -0.2, 0.0])
    levers = [abs(a.length_lever(q)[1]) for a, q in zip(hyd.actuators, start_pose(model))]
    assert all(0.05 < e < 0.25 for e in levers), levers


def test_the_parameter_block_has_the_documented_layout(full_model):
    hyd = HydraulicModel(HydraulicParams(), full_model)
    block = hyd.pack()
    assert block.dtype == np.float64
    assert len(block) == len(GLOBAL_FIELDS) + full_model.nv * len(ACTUATOR_FIELDS)
    assert block[0] == full_model.nv
    row = block[len(GLOBAL_FIELDS) + len(ACTUATOR_FIELDS):][:len(ACTUATOR_FIELDS)]
    assert row[ACTUATOR_FIELDS.index('area_a')] == hyd.actuators[1].area_a  # the boom


# -- static hold -----------------------------------------------------------------------------
@pytest.mark.usefixtures('both_kernels')
def test_static_hold_balances_gravity_at_the_pressures_gravity_over_lever_predicts(
        planar_model):
    plant = plant_on(planar_model)
    hyd = plant.hydraulics
    q0 = start_pose(planar_model)
    plant.reset(q0)
    p0 = plant.pressure
    g = planar_model.gravity(q0)
    for a in hyd.actuators:
        force = a.area_a * p0[2 * a.joint] - a.area_b * p0[2 * a.joint + 1]
        scale = a.area_a * p0[2 * a.joint]
        assert force == pytest.approx(g[a.joint] / a.length_lever(q0[a.joint])[1],
                                      abs=1e-6 * scale)
    for _ in range(500):
        plant.step(np.zeros(3))
    assert_allclose(plant.q, q0, rtol=0, atol=1e-6)
    assert_allclose(plant.pressure, p0, rtol=1e-6)


@pytest.mark.usefixtures('both_kernels')
def test_arm_released_off_balance_settles_where_pressures_balance_gravity(planar_model):
    """Valves closed, the boom's cap 2 % short of its holding pressure: the arm sags,
    rings, and comes to rest where ``η (A_A p_A - A_B p_B) = G(q)`` again."""
    plant = plant_on(planar_model)
    hyd = plant.hydraulics
    q0 = start_pose(planar_model)
    plant.reset(q0)
    p = plant.pressure
    p[0] *= 0.98
    plant.reset(q0, pressure=p)
    for _ in range(3000):
        plant.step(np.zeros(3))
    q, p = plant.q, plant.pressure
    assert np.max(np.abs(plant.v)) < 1e-9
    assert not np.allclose(q, q0, atol=1e-5)  # it did sag
    g = planar_model.gravity(q)
    for a in hyd.actuators:
        force = a.area_a * p[2 * a.joint] - a.area_b * p[2 * a.joint + 1]
        assert force == pytest.approx(g[a.joint] / a.length_lever(q[a.joint])[1],
                                      abs=1e-6 * a.area_a * p[2 * a.joint])


# -- hydraulic natural frequency ---------------------------------------------------------
@pytest.mark.usefixtures('both_kernels')
@pytest.mark.parametrize('joint, q', [('boom', 0.2), ('stick', -1.2), ('bucket', -1.2),
                                      ('swing', 0.3)])
def test_locked_valve_oscillation_rings_at_the_hydraulic_natural_frequency(joint, q):
    """Closed valves, no friction, no gravity: a joint nudged from rest rings at
    ``ω_h² = β η² (A_A²/V_A + A_B²/V_B) / M`` (within 2 %; measured ~1e-6)."""
    model = single_joint(joint)
    plant = plant_on(model, HydraulicParams().replace(**FRICTIONLESS,
                                                      swing_coulomb_friction=0.0,
                                                      swing_viscous_friction=0.0))
    a = plant.hydraulics.actuators[0]
    p_b = 5.0e6
    plant.reset(np.array([q]), v0=np.array([1e-3]),
                pressure=np.array([p_b * a.area_b / a.area_a, p_b]))
    omega = plant.hydraulics.natural_frequencies([q], model.mass_matrix(np.array([q])))[0]
    steps = int(12 * 2 * math.pi / omega / plant.dt)
    v = np.empty(steps)
    for k in range(steps):
        plant.step(np.zeros(1))
        v[k] = plant.v[0]
    t = (np.arange(steps) + 1) * plant.dt
    k = np.nonzero(np.sign(v[1:]) != np.sign(v[:-1]))[0]
    crossings = t[k] - v[k] * plant.dt / (v[k + 1] - v[k])
    assert len(crossings) >= 20
    measured = math.pi / np.mean(np.diff(crossings))
    assert measured == pytest.approx(omega, rel=0.02)


# -- relief -------------------------------------------------------------------------------
@pytest.mark.usefixtures('both_kernels')
@pytest.mark.parametrize('case', ['swing motor', 'boom cylinder'])
def test_closed_valve_under_a_moving_load_reaches_the_relief_pressure_and_not_beyond(
        case, planar_model, full_model):
    """A joint moving when its valve closes: the chamber it compresses rises to the relief
    setting and stops within the override (the relief passes less than its rated flow);
    with the relief set out of reach the same stop overshoots it."""
    if case == 'swing motor':
        model, v0, chamber, base = full_model, [1.2, 0, 0, 0], slice(0, 2), {}
    else:
        model, v0, chamber = planar_model, [-0.6, 0, 0], slice(0, 1)
        base = {'supply_pressure': 5.0e6, 'relief_flow': 5.0e-4}
    peaks = {}
    for relief in ('set', 'out of reach'):
        params = HydraulicParams().replace(**base)
        setting = params.relief_pressure if case == 'swing motor' else 6.0e6
        params = params.replace(relief_pressure=setting if relief == 'set' else 80.0e6)
        plant = plant_on(model, params)
        plant.reset(start_pose(model), v0=np.array(v0, dtype=float))
        peak = 0.0
        for _ in range(1000):
            plant.step(np.zeros(model.nv))
            peak = max(peak, float(np.max(plant.pressure[chamber])))
        peaks[relief] = peak
    assert setting <= peaks['set'] <= setting + params.relief_override
    assert peaks['out of reach'] > setting + params.relief_override


# -- flow continuity ------------------------------------------------------------------------
def test_flow_continuity_volume_in_is_piston_displacement_plus_compression(full_model):
    """At random states, valve openings and pressures: the net flow into each chamber is
    ``A l̇ + (V/β) ṗ`` to rounding."""
    hyd = HydraulicModel(HydraulicParams().replace(leakage=2e-13, deadband=0.05),
                         full_model)
    rng = np.random.default_rng(3)
    n = full_model.nv
    for _ in range(200):
        q = rng.uniform(full_model.lower, full_model.upper)
        v = rng.normal(0.0, 1.0, n)
        pa, pb = rng.uniform(-0.5e6, 22e6, n), rng.uniform(-0.5e6, 22e6, n)
        xv = rng.uniform(-1.2, 1.2, n)
        _, dpa, dpb, _, _ = hyd.rates(q.tolist(), v.tolist(), pa.tolist(), pb.tolist(),
                                      xv.tolist(), [0.0] * n, [0.0] * n)
        fl = hyd.flows(q, v, pa, pb, xv)
        for a in hyd.actuators:
            i = a.joint
            va, vb = a.volumes(a.length_lever(float(q[i]))[0])
            into_a = (fl['supply_a'][i] - fl['tank_a'][i] - fl['relief_a'][i]
                      + fl['makeup_a'][i] - fl['leak'][i])
            into_b = (fl['supply_b'][i] - fl['tank_b'][i] - fl['relief_b'][i]
                      + fl['makeup_b'][i] + fl['leak'][i])
            scale = abs(fl['piston_a'][i]) + abs(into_a) + 1e-9
            assert into_a == pytest.approx(fl['piston_a'][i] + va * dpa[i] / hyd.beta,
                                           abs=1e-12 * scale)
            scale = abs(fl['piston_b'][i]) + abs(into_b) + 1e-9
            assert into_b == pytest.approx(-fl['piston_b'][i] + vb * dpb[i] / hyd.beta,
                                           abs=1e-12 * scale)


@pytest.mark.usefixtures('both_kernels')
def test_energy_of_a_run_balances(planar_model):
    """Pump energy = throttling + relief + leakage + return line + compression + work on
    the arm, from the sampled series (to the trapezoid rule's error)."""
    plant = plant_on(planar_model, HydraulicParams().replace(leakage=1e-13))
    plant.reset(start_pose(planar_model))
    t, q, v, p, xv = [], [], [], [], []
    for k in range(600):
        t.append(k * plant.dt)
        q.append(plant.q)
        v.append(plant.v)
        p.append(plant.pressure)
        xv.append(plant.spool)
        plant.step(0.3 * np.sin(2 * math.pi * np.array([1.0, 1.5, 2.0]) * k * plant.dt))
    e = hydraulic_energy(plant.hydraulics, np.array(t), np.array(q), np.array(v),
                         np.array(p), np.array(xv))
    assert e['pump'] > 0 and e['throttling'] > 0
    spent = sum(e[k] for k in ('throttling', 'relief', 'leakage', 'return_line',
                               'compression', 'actuator_work'))
    assert spent == pytest.approx(e['pump'], rel=0.02)


# -- integration ----------------------------------------------------------------------------
def test_chosen_substeps_follow_the_stiffest_rate_the_step_can_reach(planar_model):
    """Without friction, one substep at rest with the valves closed; as many as the
    laminar slope of a valve opening wide on a small pressure drop asks (β/V k/√p_tr dt);
    the relief's where a chamber is within reach of it; the oscillatory second-order
    spool's 2 ω_v dt; and with friction, its slope at rest on the joint's least inertia."""
    plant = plant_on(planar_model, HydraulicParams().replace(**FRICTIONLESS))
    hyd = plant.hydraulics
    q0 = start_pose(planar_model)
    plant.reset(q0)
    p = plant.pressure
    pa, pb, z = p[0::2].tolist(), p[1::2].tolist(), [0.0] * 3
    args = (q0.tolist(), z, z, pa, pb, z, z)
    assert hyd.substeps_at(1e-3, *args, z, z, z) == 1
    rough = HydraulicModel(HydraulicParams(), planar_model)
    a = rough.actuators[2]  # the bucket: the lightest joint
    e = a.length_lever(q0[2])[1]
    stick_slip = e * e * a.f_static / a.v_smooth / rough.inertia_floor[2]
    assert rough.substeps_at(1e-3, *args, z, z, z) >= stick_slip * 1e-3 > 1.0
    a = hyd.actuators[0]
    va = a.volumes(a.length_lever(q0[0])[0])[0]
    laminar = hyd.beta / va * a.k_valve / math.sqrt(math.sqrt(hyd.p_laminar2))
    assert hyd.substeps_at(1e-3, *args, [1.0, 0.0, 0.0], z, z) >= laminar * 1e-3
    near = [hyd.p_relief - 1e3] + pa[1:]
    relief = hyd.beta / va * hyd.k_relief
    assert hyd.substeps_at(1e-3, q0.tolist(), z, z, near, pb, z, z, z, z, z) \
        >= relief * 1e-3
    second = HydraulicModel(HydraulicParams().replace(valve_model='second_order',
                                                      **FRICTIONLESS), planar_model)
    assert second.substeps_at(1e-3, *args, z, z, z) == math.ceil(2 * second.omega_v * 1e-3)
    factor = HydraulicModel(HydraulicParams().replace(substep_factor=3, **FRICTIONLESS),
                            planar_model)
    assert factor.step_substeps(hyd.substeps_at(1e-3, *args, z, z, z)) == 3


@pytest.mark.usefixtures('both_kernels')
def test_the_plant_takes_the_chosen_substeps_or_the_fixed_ones(planar_model):
    for fixed, expect in ((0, None), (7, 7)):
        plant = plant_on(planar_model, HydraulicParams().replace(substeps=fixed,
                                                                 substep_factor=2))
        plant.reset(start_pose(planar_model))
        plant.step([0.0, 0.0, 0.0])
        plant.step([1.0, 0.0, 0.0])
        if expect:
            assert plant.substeps_done == 2 * 2 * expect
        else:
            assert plant.substeps_done > 2 * 2  # the wide-open valve took more than one


# -- sensors, inputs ------------------------------------------------------------------------
def test_pressure_sensors_are_seeded_offset_noisy_and_quantized():
    params = HydraulicParams().replace(pressure_noise=5e4, pressure_offset=1e5,
                                       pressure_quantization=2.5e4)
    a, b = PressureSensors(params, 6, seed=3), PressureSensors(params, 6, seed=3)
    p = np.full(6, 10e6)
    ra, rb = a.read(p), b.read(p)
    assert_allclose(ra, rb, rtol=0, atol=0)
    assert_allclose(ra / 2.5e4, np.round(ra / 2.5e4), rtol=0, atol=1e-9)
    assert not np.allclose(ra, p, rtol=1e-6)
    exact = PressureSensors(HydraulicParams(), 6, seed=3)
    assert_allclose(exact.read(p), p, rtol=0, atol=0)


@pytest.mark.usefixtures('both_kernels')
def test_plant_refuses_a_non_finite_or_misshapen_valve_command(planar_model):
    plant = plant_on(planar_model)
    q = plant.q
    for bad in ([np.nan, 0.0, 0.0], [0.0, 0.0], [[0.0, 0.0, 0.0, 0.0]], 'open'):
        with pytest.raises(InputError):
            plant.step(bad)
    assert_allclose(plant.q, q, rtol=0, atol=0)


# -- parameters -----------------------------------------------------------------------------
HYDRAULIC = {'actuation': 'hydraulic', 'kernels': 'pinocchio'}


@pytest.mark.parametrize('values, names', [
    ({'hydraulics.bore': [-0.05, 0.04, 0.04]}, ('hydraulics.bore',)),
    ({'hydraulics.valve_area': [0.0, 1e-6, 1e-6]}, ('hydraulics.valve_area',)),
    ({'hydraulics.rod': [0.06, 0.022, 0.022]}, ('hydraulics.rod', 'hydraulics.bore')),
    ({'hydraulics.relief_pressure': 15e6}, ('hydraulics.relief_pressure',
                                            'hydraulics.supply_pressure')),
    ({'hydraulics.boom_pins': [0.15, 0.80, 0.0, 0.0]}, ('hydraulics.boom_pins',)),
    ({'hydraulics.bucket_pins': [0.699, 0.0, 0.0, 0.0]}, ('hydraulics.bucket_pins',)),
    ({'hydraulics.static_friction': [50.0, 120.0, 120.0]}, ('hydraulics.static_friction',)),
    ({'hydraulics.deadband': 0.7}, ('hydraulics.deadband',)),
])
def test_bad_hydraulic_parameters_are_refused_with_one_line(values, names):
    with pytest.raises(ConfigError) as info:
        SuiteConfig.from_values({**HYDRAULIC, **values})
    lines = info.value.lines()
    assert len(lines) == 1, lines
    assert all(name in lines[0] for name in names), lines[0]


def test_pins_that_meet_are_refused_only_when_hydraulic_actuation_reads_them():
    SuiteConfig.from_values({'hydraulics.boom_pins': [0.15, 0.80, 0.0, 0.0]})


def test_hydraulic_actuation_runs_fused_on_the_compiled_kernels():
    from backhoe_dob.core.sim.simulator import simulate
    r = simulate(load_config(overrides={'actuation': 'hydraulic', 'duration': 0.01}))
    assert r.meta['loop'] == 'fused' and r.meta['actuation'] == 'hydraulic'


def test_the_nodes_plant_factory_builds_the_plant_on_valves_with_hydraulic_actuation():
    """make_plant (the plant node's) gives the offline loop's HydraulicPlant: same state."""
    from backhoe_dob.core.build import make_hydraulic_plant, make_plant
    from backhoe_dob.core.sim.hydraulic_plant import HydraulicPlant
    cfg = load_config(overrides=HYDRAULIC)
    plant, twin = make_plant(cfg), make_hydraulic_plant(cfg)
    assert isinstance(plant, HydraulicPlant)
    np.testing.assert_array_equal(plant.pressure, twin.pressure)
    np.testing.assert_array_equal(plant.q, twin.q)


def test_a_second_order_spool_is_read_only_with_its_model_and_hydraulic_actuation():
    from backhoe_dob.core.config import PARAM_BY_NAME, not_read
    spec = PARAM_BY_NAME['hydraulics.valve_frequency']
    assert 'actuation' in not_read(spec, {'offline'}, {'actuation': 'ideal',
                                                       'hydraulics.valve_model':
                                                       'second_order'})
    assert 'valve_model' in not_read(spec, {'offline'}, {'actuation': 'hydraulic',
                                                         'hydraulics.valve_model':
                                                         'first_order'})
    assert not not_read(spec, {'offline'}, {'actuation': 'hydraulic',
                                            'hydraulics.valve_model': 'second_order'})
