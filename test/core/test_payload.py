"""The retained soil as a payload: kernels against Pinocchio, conservation, weighing bounds."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from numpy.testing import assert_allclose

from backhoe_dob.core.model import kernels
from backhoe_dob.core.config import load_config
from backhoe_dob.core.control.payload import (PayloadBodyModel, PayloadEstimator, weigh_run,
                                      weighing_table)
from backhoe_dob.core.sim.plant import Plant
from backhoe_dob.core.sim.simulator import _Run, simulate
from backhoe_dob.core.build import make_cycle, make_nominal_model
from backhoe_dob.core.model.soil import PayloadParams, SoilModel

from ..conftest import URDF
from ..tolerance import assert_close_on_scale, error_on_scale

CFG = load_config(preset='dig-swing-dump')
#: A shorter cycle for the object-by-object runs (both kernels, both integrators).
COMPACT = {'cycle_times': [t * 0.5 for t in CFG.cycle_times], 'swing_dump.swing_time': 1.0,
           'swing_dump.dump_time': 1.6, 'swing_dump.dump_hold': 0.1,
           'swing_dump.transit_time': 1.0, 'swing_dump.cycles': 2}


def _plants(full_model):
    soil = SoilModel(CFG.soil)
    return [Plant(full_model, soil, dt=CFG.dt, kernels=k, payload=CFG.payload)
            for k in ('compiled', 'pinocchio')]


def test_payload_dynamics_compiled_equal_pinocchio_at_a_thousand_states(full_model):
    """q̈ with the payload on the bucket (C: its inertia added after forward kinematics;
    Pinocchio: the bucket inertia of a model copy updated before ABA) and the payload's
    torque, at random states, fills and torques, the soil load included where the tip is
    in the ground."""
    fast, slow = _plants(full_model)
    rng = np.random.default_rng(15)
    worst = {'qdd': 0.0, 'tau_pay': 0.0}
    in_ground = 0
    for _ in range(1000):
        q, v, a = kernels.random_state(full_model.lower, full_model.upper, rng)
        v *= 2.0
        v_d = rng.uniform(0.0, CFG.soil.bucket_volume)
        tau = rng.normal(0.0, 300.0, full_model.nv)
        # on each quantity's scale, floored at 1 rad/s² and 1 N m (a tip at rest)
        worst['qdd'] = max(worst['qdd'], error_on_scale(
            fast.acceleration(q, v, v_d, tau), slow.acceleration(q, v, v_d, tau), floor=1.0))
        worst['tau_pay'] = max(worst['tau_pay'], error_on_scale(
            fast.payload_torque(q, v, a, v_d), slow.payload_torque(q, v, a, v_d), floor=1.0))
        in_ground += slow.load(q, v, v_d)[2] > 0
    assert in_ground > 50  # the soil load took part
    assert max(worst.values()) <= 1e-12, worst


def test_the_payload_torque_is_what_the_heavier_bucket_needs(full_model):
    """RNEA of the arm with the payload = RNEA of the arm alone + the payload's torque."""
    plant = _plants(full_model)[1]
    rng = np.random.default_rng(2)
    heavy = full_model.model.copy()
    jid = plant._pay_jid
    for _ in range(50):
        q, v, a = kernels.random_state(full_model.lower, full_model.upper, rng)
        v_d = rng.uniform(0.01, 0.1)
        m = CFG.soil.density * v_d
        heavy.inertias[jid] = full_model.model.inertias[jid] + plant.payload_inertia(m)
        loaded = pin.rnea(heavy, heavy.createData(), q, v, a)
        want = loaded - full_model.inverse_dynamics(q, v, a)
        # a difference of two RNEAs carries their rounding: judged on the loaded arm's scale
        assert_close_on_scale(plant.payload_torque(q, v, a, v_d), want, rel=1e-12,
                              scale=np.abs(loaded).max())


def test_one_kg_body_kernels_equal_pinocchio(full_model):
    """The weighing regressor's observer terms: M v, Cᵀ v and G of the 1 kg body."""
    body = PayloadBodyModel(full_model, CFG.payload)
    rng = np.random.default_rng(3)
    for _ in range(300):
        q, v, _ = kernels.random_state(full_model.lower, full_model.upper, rng)
        p, ctv, g = body.kernels.momentum_terms(q, v)
        assert_close_on_scale(p, body.mass_matrix(q) @ v, floor=1.0, err_msg='M v')
        assert_close_on_scale(ctv, body.coriolis_matrix(q, v).T @ v, floor=1.0,
                              err_msg='Cᵀ v')
        assert_close_on_scale(g, body.gravity(q), floor=1.0, err_msg='G')
    # its weight: G is the gradient of 1 kg's potential energy at the payload's centre
    q = np.array([0.3, 0.2, -1.5, -1.2])
    data = body.model.createData()

    def height(x):
        pin.forwardKinematics(body.model, data, x)
        return data.oMi[body.link].act(np.array(CFG.payload.com))[2]

    h = 1e-6
    grad = [(height(q + h * e) - height(q - h * e)) / (2 * h) for e in np.eye(4)]
    assert_allclose(body.gravity(q), 9.81 * np.array(grad), atol=1e-6)


def test_capacity_holds_all_when_curled_and_nothing_when_opened():
    p = PayloadParams()
    carry = CFG.cycle_waypoints[-1][2]
    assert p.capacity_fraction(carry) == 1.0          # opening 30 deg up
    assert p.capacity_fraction(-np.pi) == 1.0         # opening straight up
    assert p.capacity_fraction(CFG.swing_dump.dump_pose[2]) == 0.0  # facing down
    phis = np.linspace(-np.pi, -1.0, 200)
    caps = [p.capacity_fraction(x) for x in phis]
    assert np.all(np.diff(caps) <= 0) and 0 < min(c for c in caps if c > 0) < 1


@pytest.fixture(scope='module', params=['compiled', 'pinocchio'])
def volumes(request):
    """Soil in the bucket, dug and dumped at every step of two compact cycles."""
    cfg = load_config(preset='dig-swing-dump',
                      overrides={**COMPACT, 'kernels': request.param})
    run = _Run.build(cfg)
    plant, smp, obs, ctrl = run.plant, run.sampler, run.observer, run.controller
    rows = []
    for _ in range(int(round(cfg.cycle_duration / cfg.dt))):
        m = plant.measure()
        hat = obs.update(m.t_ns, m.q, m.v, m.tau)
        tau = ctrl.update(m.q, m.v, *smp.evaluate(m.t_ns * 1e-9), hat)
        rows.append((plant.v_d, plant.dug, plant.dumped, plant.payload_mass))
        plant.step(tau)
    return cfg, make_cycle(cfg), np.array(rows)


def test_payload_is_conserved_dug_equals_carried_equals_dumped(volumes):
    cfg, cycle, x = volumes
    v_d, dug, dumped, mass = x.T
    k = lambda t: int(round(t / cfg.dt))  # noqa: E731 - step at a phase boundary
    assert_allclose(mass, cfg.soil.density * v_d, rtol=0, atol=0)
    assert_allclose(v_d, dug - dumped, rtol=0, atol=1e-15)
    phases = {(p.name, p.cycle): p for p in cycle.phases}
    for c in range(1, cfg.swing_dump.cycles + 1):
        dig, swing = phases['dig', c], phases['swing-out', c]
        dump, hold = phases['dump', c], phases['dump-hold', c]
        dug_here = dug[k(swing.start)] - dug[k(dig.start)]
        carried = v_d[k(swing.start):k(swing.end)]
        fell = dumped[k(hold.end)] - dumped[k(dump.start)]
        assert v_d[k(dig.start)] == 0.0            # empty before it digs
        assert dug_here > 0.09                     # a (nearly) full bucket: 0.1 m³
        assert np.all(carried == carried[0])       # nothing in, nothing out on the swing
        assert carried[0] == pytest.approx(dug_here, rel=0, abs=1e-15)
        assert fell == pytest.approx(carried[0], rel=1e-12)
        assert v_d[k(hold.end)] == 0.0             # the dump empties it
        # nothing fell out before the dump (the dig, the lift, the swing)
        assert dumped[k(dump.start)] == dumped[k(dig.start)]


@pytest.fixture(scope='module')
def exact_run():
    r = simulate(CFG)
    est, readings = weigh_run(CFG, make_nominal_model(CFG), r.t, r.q, r.v, r.tau_dis_hat)
    return r, est, readings


def _truth(r):
    return lambda t_ns: r.payload[int(round(t_ns * 1e-6))]


def test_exact_model_weighs_within_one_percent_at_the_end_of_each_loaded_swing(exact_run):
    r, est, readings = exact_run
    rows = weighing_table(est.weighings, _truth(r))
    assert len(rows) == CFG.swing_dump.cycles
    for row in rows:
        assert row['true_kg'] == pytest.approx(130.0, rel=1e-3)
        assert abs(row['error_pct']) <= 1.0, row          # the goal
        # and the design: the estimate and the regressor run the same filter, so on an
        # exact model without noise nothing but rounding is left
        assert abs(row['error_pct']) <= 1e-4, row
    tare = [w for w in est.weighings if w.kind == 'tare']
    assert len(tare) == 1 and abs(tare[0].mass) < 1e-3   # an exact model has no bias
    finals = [x for x in readings if x.final]
    assert [x.mass for x in finals] == [w.mass for w in est.weighings if w.kind == 'loaded']


def test_readings_come_every_publish_period_during_the_loaded_swing_only(exact_run):
    r, est, readings = exact_run
    period = int(round(CFG.payload.publish_period * 1e9))
    loaded = [w for w in est.weighings if w.kind == 'loaded']
    for x in readings:
        w = next(w for w in loaded if w.start_ns <= x.t_ns <= w.end_ns)
        assert x.cycle == w.cycle
        assert x.final == (x.t_ns == w.end_ns)
        assert x.final or x.t_ns % period == 0
    per_window = (loaded[0].end_ns - loaded[0].start_ns) // period
    assert abs(sum(1 for x in readings if x.cycle == 1) - per_window) <= 2
    cycle = make_cycle(CFG)
    swings = [p for p in cycle.phases if p.name == 'swing-out']
    for w, p in zip(loaded, swings):  # the windows are the loaded swings
        assert p.start < w.start_ns * 1e-9 < w.end_ns * 1e-9 < p.end


def test_mismatched_model_weighs_within_three_percent_after_the_tare():
    """10 % light model and encoder noise: the tare swing learns the bias."""
    cfg = load_config(preset='dig-swing-dump-mismatch')
    r = simulate(cfg)
    model = make_nominal_model(cfg)
    est, _ = weigh_run(cfg, model, r.t, r.q, r.v, r.tau_dis_hat)
    rows = weighing_table(est.weighings, _truth(r))
    assert len(rows) == cfg.swing_dump.cycles
    untared, _ = weigh_run(cfg.replace(**{'swing_dump.tare': False}), model, r.t, r.q,
                           r.v, r.tau_dis_hat)
    # without a tare the first outward swing (the tare's) is weighed too
    raw = weighing_table(untared.weighings, _truth(r))[1:]
    for row, unt in zip(rows, raw):
        assert abs(row['error_pct']) <= 3.0, row                       # the goal
        assert abs(row['estimated_kg'] - row['true_kg']) <= 4.0 * row['std_kg'] + 0.05
        assert 0.0 < row['std_kg'] < 1.0
        # the tare is what makes it: untared, the bias reads as ~3 kg of soil
        assert abs(unt['error_pct']) > 10 * abs(row['error_pct'])
        assert unt['estimated_kg'] - row['estimated_kg'] == pytest.approx(
            row['tare_kg'], abs=0.5)


def test_compiled_and_pinocchio_weigh_alike():
    cfgs = [load_config(preset='dig-swing-dump-mismatch',
                        overrides={**COMPACT, 'swing_dump.cycles': 1, 'kernels': k})
            for k in ('compiled', 'pinocchio')]
    out = []
    for cfg in cfgs:
        r = simulate(cfg)
        est, readings = weigh_run(cfg, make_nominal_model(cfg), r.t, r.q, r.v,
                                  r.tau_dis_hat)
        out.append((r, est, readings))
    (ra, ea, xa), (rb, eb, xb) = out
    # different code on each side: equal to rounding on the payload's scale (130 kg), not
    # entry by entry (the first grams dug are zero up to that rounding: 4.6e-5 kg differed
    # by 9e-17 kg, 1.9e-12 of itself, on one CPU and not on another)
    assert_close_on_scale(ra.payload, rb.payload, rel=1e-12, err_msg='true payload')
    assert ra.payload.max() > 100.0  # the bucket was filled: the scale is the payload's
    assert [x.t_ns for x in xa] == [x.t_ns for x in xb]
    # the estimate goes through the closed loop and the observer: 1e-9 of its scale
    assert_close_on_scale([x.mass for x in xa], [x.mass for x in xb], rel=1e-9,
                          err_msg='payload readings')
    assert len(ea.weighings) == len(eb.weighings) == 2


def _swing_samples(est: PayloadEstimator, start_ns: int, rates, q0=None):
    q = np.array([0.0, -0.17, -1.97, -2.05]) if q0 is None else q0
    out = []
    for k, rate in enumerate(rates):
        v = np.array([rate, 0.0, 0.0, 0.0])
        out.append(est.update(start_ns + k * 1_000_000, q, v, np.zeros(4)))
    return out


def test_a_twitch_and_a_swing_back_are_not_weighed(full_model):
    est = PayloadEstimator(full_model, CFG.payload, k0=np.full(4, 150.0), swing_angle=1.57,
                           tare=False)
    _swing_samples(est, 0, [0.0] * 10 + [0.2] * 100 + [0.0] * 10)      # 0.1 s: a twitch
    _swing_samples(est, 200_000_000, [-0.5] * 600 + [0.0] * 10)         # back, 0.6 s
    assert est.weighings == [] and est.state == 'idle'
    got = _swing_samples(est, 1_000_000_000, [0.5] * 600 + [0.0] * 10)  # out, 0.6 s
    assert [w.kind for w in est.weighings] == ['loaded'] and est.weighings[0].cycle == 1
    assert sum(1 for x in got if x is not None and x.final) == 1


def test_the_tare_is_the_first_outward_swing_and_only_that(full_model):
    est = PayloadEstimator(full_model, CFG.payload, k0=np.full(4, 150.0), swing_angle=-1.0,
                           tare=True)
    _swing_samples(est, 0, [0.5] * 600 + [0.0] * 10)         # positive: back, for -1 rad
    assert not est.tared
    _swing_samples(est, 1_000_000_000, [-0.5] * 600 + [0.0] * 10)
    _swing_samples(est, 2_000_000_000, [0.5] * 600 + [0.0] * 10)          # back
    _swing_samples(est, 3_000_000_000, [-0.5] * 600 + [0.0] * 10)
    assert [w.kind for w in est.weighings] == ['tare', 'loaded'] and est.tared


@pytest.mark.parametrize('tare', [True, False])
def test_a_swing_that_pauses_and_goes_on_is_one_bucket(full_model, tare):
    """A hold (a link cut, a stall, the operator's stop) halts the swing: when it goes on
    with no swing back in between, it is the same bucket (or the same tare): one weighing,
    revised with the samples of both parts, and the next bucket after a swing back is the
    next cycle."""
    est = PayloadEstimator(full_model, CFG.payload, k0=np.full(4, 150.0), swing_angle=1.0,
                           tare=tare)
    if tare:
        _swing_samples(est, 0, [0.5] * 300 + [0.0] * 300 + [0.5] * 300 + [0.0] * 10)
        assert [w.kind for w in est.weighings] == ['tare']
        _swing_samples(est, 1_000_000_000, [-0.5] * 600 + [0.0] * 10)     # back
    t0 = 2_000_000_000
    got = _swing_samples(est, t0, [0.5] * 400 + [0.0] * 300 + [0.5] * 400 + [0.0] * 10)
    finals = [x for x in got if x is not None and x.final]
    assert [x.cycle for x in finals] == [1, 1]  # published at the pause, revised at the end
    loaded = [w for w in est.weighings if w.kind == 'loaded']
    assert len(loaded) == 1 and loaded[0].cycle == 1
    assert loaded[0].start_ns == t0 and loaded[0].end_ns == finals[-1].t_ns
    assert loaded[0].samples > 700  # both parts of the swing
    _swing_samples(est, 4_000_000_000, [-0.5] * 600 + [0.0] * 10)          # back
    _swing_samples(est, 5_000_000_000, [0.5] * 600 + [0.0] * 10)
    assert [w.cycle for w in est.weighings if w.kind == 'loaded'] == [1, 2]


@pytest.mark.parametrize('kernels_', ['compiled', 'pinocchio'])
def test_the_hydraulic_lock_holds_the_loaded_arm_still(full_model, kernels_):
    """What a held plant reports applying carries the payload's weight too: under it the
    loaded arm at rest does not accelerate."""
    from backhoe_dob.core.control.supervision import holding_torque

    plant = Plant(full_model, SoilModel(CFG.soil), dt=CFG.dt, kernels=kernels_,
                  payload=CFG.payload)
    q = np.array([0.4, -0.17, -1.97, -2.05])  # carry pose, swung
    plant.reset(q)
    plant.v_d = 0.1
    tau = holding_torque(plant)
    assert_allclose(plant.acceleration(q, np.zeros(4), 0.1, tau), 0.0, atol=1e-9)
    empty = np.asarray(full_model.gravity(q))
    assert np.abs(tau - empty).max() > 500.0  # 130 kg of soil is not nothing


def test_an_offline_bag_gives_analyze_the_same_weighing(tmp_path):
    """simulate --bag records the payload topics as the nodes publish them; analyze's
    per-cycle table equals simulate's, and an independent reader (rosbags) decodes them."""
    from backhoe_dob.analysis import analyze_bag, payload_cycles
    from backhoe_dob.sim_bag import simulate_to_bag

    cfg = load_config(preset='dig-swing-dump-mismatch',
                      overrides={**COMPACT, 'swing_dump.cycles': 1})
    r = simulate_to_bag(cfg, tmp_path / 'bag')
    est, _ = weigh_run(cfg, make_nominal_model(cfg), r.t, r.q, r.v, r.tau_dis_hat)
    (want,) = weighing_table(est.weighings, _truth(r))
    (got,) = payload_cycles(analyze_bag(tmp_path / 'bag'))
    for key in ('cycle', 'estimated_kg', 'std_kg', 'true_kg', 'error_pct'):
        assert got[key] == want[key], key
    assert got['end_s'] == pytest.approx(want['end_s'], abs=1e-12)
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([tmp_path / 'bag'], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as rd:
        conns = [c for c in rd.connections if c.topic == '/payload_estimate']
        masses = [rd.deserialize(raw, c.msgtype).inertia.m
                  for c, _, raw in rd.messages(connections=conns)]
    assert masses[-1] == want['estimated_kg'] and len(masses) > 50
