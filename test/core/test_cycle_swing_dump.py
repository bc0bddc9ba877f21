"""The dig-swing-dump cycle's reference: phases, C², inverse kinematics, limits, config."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from numpy.testing import assert_allclose

from backhoe_dob.core.config import load_config
from backhoe_dob.core.errors import ConfigError
from backhoe_dob.core.build import initial_position, make_cycle, make_reference
from backhoe_dob.core.control.trajectory import SwingDumpCycle

#: Every test here runs on the compiled kernels and on the Pinocchio path.
pytestmark = pytest.mark.usefixtures('both_kernels')

CFG = load_config(preset='dig-swing-dump')
DELTA = 1e-7  # one-sided offset from a knot [s]


@pytest.fixture(scope='module')
def cycle(full_model) -> SwingDumpCycle:
    return SwingDumpCycle(full_model, CFG.cycle_times, CFG.cycle_waypoints, CFG.swing_dump)


@pytest.fixture(scope='module')
def table(cycle):
    return cycle.table(CFG.sample_period)


def test_phases_follow_each_other_in_the_cycles_order(cycle):
    names = [p.name for p in cycle.phases]
    one = ['transit', 'dig', 'swing-out', 'dump', 'dump-hold', 'return', 'swing-back']
    assert names == ['tare-out', 'tare-back'] + one * CFG.swing_dump.cycles
    for a, b in zip(cycle.phases, cycle.phases[1:]):
        assert a.end == pytest.approx(b.start, abs=1e-12)
    assert cycle.phases[0].start == 0.0
    assert cycle.duration == pytest.approx(CFG.cycle_duration, abs=1e-9)
    assert CFG.run_duration == pytest.approx(CFG.cycle_duration + CFG.settle_time)
    sd = CFG.swing_dump
    for p in cycle.phases:
        want = {'swing-out': sd.swing_time, 'tare-out': sd.swing_time,
                'dump': sd.dump_time, 'transit': sd.transit_time,
                'dig': CFG.cycle_times[-1]}.get(p.name)
        if want is not None:
            assert p.end - p.start == pytest.approx(want, abs=1e-9), p.name


def test_task_path_is_c2_and_at_rest_at_every_phase_join(cycle):
    for p in cycle.phases[1:]:
        t = p.start
        before, after = cycle.task.evaluate(t - DELTA), cycle.task.evaluate(t + DELTA)
        for name, b, a, tol in zip(('value', 'rate', 'acceleration'), before, after,
                                   (1e-6, 1e-5, 1e-4)):
            assert_allclose(a, b, rtol=0.0, atol=tol, err_msg=f'{name} jumps at {p.name}')
        _, rate, acc = cycle.task.evaluate(t)
        assert_allclose(rate, 0.0, atol=1e-12)
        assert_allclose(acc, 0.0, atol=1e-12)


def test_swings_move_only_the_swing_and_the_dig_only_the_arm(cycle):
    carry = np.array(CFG.cycle_waypoints[-1])
    for p in cycle.phases:
        ts = np.linspace(p.start, p.end, 41)
        s = cycle.task.evaluate_many(ts)[0]
        if p.name in ('tare-out', 'swing-out', 'tare-back', 'swing-back'):
            assert_allclose(s[:, :3], np.tile(carry, (len(ts), 1)), atol=1e-12)
            out = p.name.endswith('out')
            assert s[0, 3] == pytest.approx(0.0 if out else CFG.swing_dump.swing_angle)
            assert s[-1, 3] == pytest.approx(CFG.swing_dump.swing_angle if out else 0.0)
            assert np.all(np.diff(s[:, 3]) * (1 if out else -1) >= 0)
        elif p.name in ('transit', 'dig'):
            assert_allclose(s[:, 3], 0.0, atol=1e-12)
        else:  # dump, hold, return: at the dump angle
            assert_allclose(s[:, 3], CFG.swing_dump.swing_angle, atol=1e-12)
    hold = next(p for p in cycle.phases if p.name == 'dump-hold')
    assert_allclose(cycle.task.evaluate(hold.start)[0][:3], CFG.swing_dump.dump_pose,
                    atol=1e-12)


def test_the_joint_reference_reaches_the_task_path_in_3d(cycle, table, full_model):
    """IK: Pinocchio's tip of q_d is the task point turned by the swing angle, and the
    tip velocity J(q_d) v_d is the task path's."""
    model, data = full_model.model, full_model.model.createData()
    fid = full_model.tip_frame_id
    ts = table.t_ns[::53] * 1e-9
    s, sd, _ = cycle.task.evaluate_many(ts)
    for k, i in enumerate(range(0, len(table.t_ns), 53)):
        q, v = table.q[i], table.v[i]
        pin.framesForwardKinematics(model, data, q)
        x, z, phi, psi = s[k]
        assert_allclose(data.oMf[fid].translation, [x * np.cos(psi), x * np.sin(psi), z],
                        atol=1e-9)
        assert q[0] == pytest.approx(psi, abs=1e-12)
        assert q[1] + q[2] + q[3] == pytest.approx(phi, abs=1e-9)
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        xd, zd, _, psid = sd[k]
        want = [xd * np.cos(psi) - x * np.sin(psi) * psid,
                xd * np.sin(psi) + x * np.cos(psi) * psid, zd]
        assert_allclose(J @ v, want, atol=1e-8)


def test_joint_rates_and_accelerations_are_the_derivatives_of_the_positions(table):
    t = table.t_ns * 1e-9
    h = 1e-5
    sampler = table.sampler()
    for ti in t[1:-1:97]:
        qm, vm, am = sampler.evaluate(ti - h)
        qp, vp, ap = sampler.evaluate(ti + h)
        q0, v0, a0 = sampler.evaluate(ti)
        assert_allclose((qp - qm) / (2 * h), v0, atol=2e-6)
        assert_allclose((vp - vm) / (2 * h), a0, atol=5e-5)


def test_the_reference_stays_inside_the_joint_and_velocity_limits(table, full_model):
    assert np.all(table.q >= full_model.lower - 1e-12)
    assert np.all(table.q <= full_model.upper + 1e-12)
    assert np.all(np.abs(table.v) <= full_model.velocity_limit)
    assert_allclose(table.v[[0, -1]], 0.0, atol=1e-12)


def test_the_run_starts_at_rest_in_the_carry_pose(full_model, table):
    q0 = initial_position(CFG, full_model)
    assert_allclose(q0, table.q[0], atol=1e-12)
    assert q0[0] == 0.0
    assert_allclose(full_model.planar_forward(q0), CFG.cycle_waypoints[-1], atol=1e-12)


def test_make_reference_dispatches_on_the_cycle():
    planar = make_reference(load_config())
    assert planar.joint_names == ('boom', 'stick', 'bucket')
    whole = make_reference(CFG)
    assert whole.joint_names == ('swing', 'boom', 'stick', 'bucket')
    assert whole.duration == pytest.approx(CFG.cycle_duration, abs=1e-9)
    assert isinstance(make_cycle(CFG), SwingDumpCycle)


def test_without_the_tare_the_run_starts_with_the_transit():
    cfg = CFG.replace(**{'swing_dump.tare': False, 'swing_dump.cycles': 1})
    cyc = make_cycle(cfg)
    assert [p.name for p in cyc.phases][:2] == ['transit', 'dig']
    assert cyc.duration == pytest.approx(cfg.swing_dump.cycle_duration(cfg.cycle_times[-1]))


@pytest.mark.parametrize('overrides, expect', [
    ({'cycle': 'dig-swing-dump', 'joint_names': ['boom', 'bucket', 'stick']},
     'joint_names must name the swing'),
    ({'cycle': 'swing'}, 'cycle must be one of dig, dig-swing-dump'),
    ({'swing_dump.swing_angle': 0.0}, 'swing_angle must be non-zero'),
    ({'swing_dump.cycles': 0}, r'cycles must be within \[1, 1000\]'),
    ({'swing_dump.dump_pose': [1.0, 2.0]}, 'dump_pose needs 3 values'),
    ({'payload.size': [0.4, 0.0, 0.3]}, 'payload.size must be > 0'),
    ({'payload.empty_elevation': 0.5}, 'must be below payload.hold_elevation'),
])
def test_bad_cycle_parameters_are_named(overrides, expect):
    with pytest.raises(ConfigError, match=expect):
        load_config(overrides=overrides)


def test_the_cycle_alone_selects_the_4dof_chain():
    """cycle: dig-swing-dump with the default chain frees the swing (what a launch argument
    or --set can say; rcl cannot pass locked_joints: [] from a parameter file)."""
    cfg = load_config(overrides={'cycle': 'dig-swing-dump', 'kp': [900.0]})
    assert cfg.joint_names == ('swing', 'boom', 'stick', 'bucket')
    assert cfg.locked_joints == ()
    assert make_reference(cfg).joint_names == cfg.joint_names
    assert load_config().joint_names == ('boom', 'stick', 'bucket')


def test_the_whole_cycle_refuses_the_mujoco_plant_and_an_unreachable_dump():
    with pytest.raises(ConfigError, match='engine: pinocchio'):
        load_config(preset='dig-swing-dump', overrides={'engine': 'mujoco'})
    with pytest.raises(ConfigError, match='dump_pose'):
        make_cycle(CFG.replace(**{'swing_dump.dump_pose': [3.5, 0.9, -1.0]}))
    with pytest.raises(ConfigError, match='swing limits'):
        make_cycle(CFG.replace(**{'swing_dump.swing_angle': 2.5}))
