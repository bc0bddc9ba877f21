"""Dig-cycle reference: C² task path, consistent joint derivatives, limits, the sampled table."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from backhoe_dob.core.config import load_config
from backhoe_dob.core.errors import ConfigError
from backhoe_dob.core.control.trajectory import (DigCycle, PiecewiseQuintic, ReferenceTable,
                                                with_rest_to_rest)

from ..tolerance import assert_close_on_scale

#: Every test here runs on the compiled kernels and on the Pinocchio path.
pytestmark = pytest.mark.usefixtures('both_kernels')

CFG = load_config()
DELTA = 1e-7  # one-sided offset from a knot [s]


@pytest.fixture(scope='module')
def cycle(planar_model) -> DigCycle:
    return DigCycle(planar_model, CFG.cycle_times, CFG.cycle_waypoints)


@pytest.fixture(scope='module')
def table(cycle) -> ReferenceTable:
    return cycle.table(CFG.sample_period)


@pytest.fixture(scope='module')
def fine_table(cycle) -> ReferenceTable:
    return cycle.table(0.002)


@pytest.mark.parametrize('knot', range(1, len(CFG.cycle_times) - 1))
def test_task_path_is_c2_across_waypoints(cycle, knot):
    t = CFG.cycle_times[knot]
    before, after = cycle.task.evaluate(t - DELTA), cycle.task.evaluate(t + DELTA)
    for name, b, a, tol in zip(('value', 'rate', 'acceleration'), before, after,
                               (1e-6, 1e-5, 1e-4)):
        assert_allclose(a, b, rtol=0.0, atol=tol, err_msg=f'{name} jumps at t = {t} s')
    assert_allclose(cycle.task.evaluate(t)[0], CFG.cycle_waypoints[knot], atol=1e-12)


@pytest.mark.parametrize('knot', range(1, len(CFG.cycle_times) - 1))
def test_joint_reference_is_c2_across_waypoints(cycle, knot):
    t = CFG.cycle_times[knot]
    before, after = cycle.joint_reference(t - DELTA), cycle.joint_reference(t + DELTA)
    for name, b, a, tol in zip(('q_d', 'v_d', 'a_d'), before, after, (1e-6, 1e-5, 1e-4)):
        assert_allclose(a, b, rtol=0.0, atol=tol, err_msg=f'{name} jumps at t = {t} s')


def test_sampled_reference_is_c2_between_and_across_samples(table):
    sampler = table.sampler()
    for t_ns in table.t_ns[1:-1:37]:
        t = t_ns * 1e-9
        for b, a, tol in zip(sampler.evaluate(t - DELTA), sampler.evaluate(t + DELTA),
                             (1e-6, 1e-5, 1e-4)):
            assert_allclose(a, b, rtol=0.0, atol=tol)


def test_joint_rates_and_accelerations_agree_with_finite_differences(cycle):
    h = 1e-5
    for t in np.random.default_rng(50).uniform(0.01, cycle.duration - 0.01, 40):
        q_m, v_m, _ = cycle.joint_reference(t - h)
        q_p, v_p, _ = cycle.joint_reference(t + h)
        _, v, a = cycle.joint_reference(t)
        assert_allclose(v, (q_p - q_m) / (2 * h), rtol=0.0, atol=1e-6)
        assert_allclose(a, (v_p - v_m) / (2 * h), rtol=0.0, atol=1e-5)


def test_sampler_rates_and_accelerations_agree_with_finite_differences(table):
    sampler, h = table.sampler(), 1e-5
    for t in np.random.default_rng(51).uniform(0.01, table.duration - 0.01, 40):
        q_m, v_m, _ = sampler.evaluate(t - h)
        q_p, v_p, _ = sampler.evaluate(t + h)
        _, v, a = sampler.evaluate(t)
        assert_allclose(v, (q_p - q_m) / (2 * h), rtol=0.0, atol=1e-6)
        assert_allclose(a, (v_p - v_m) / (2 * h), rtol=0.0, atol=1e-5)


def test_joint_reference_maps_back_onto_the_task_path(cycle, planar_model):
    for t in np.linspace(0.0, cycle.duration, 33):
        s, sd, _ = cycle.task.evaluate(t)
        q, v, _ = cycle.joint_reference(t)
        assert_allclose(planar_model.planar_forward(q), s, rtol=0.0, atol=1e-12)
        assert_allclose(planar_model.planar_jacobian(q)[0] @ v, sd, rtol=0.0, atol=1e-12)


def test_reference_stays_within_the_joint_limits(fine_table, planar_model):
    assert np.all(fine_table.q >= planar_model.lower)
    assert np.all(fine_table.q <= planar_model.upper)


@pytest.mark.parametrize('end', ['start', 'end'])
def test_reference_starts_and_ends_at_rest(table, cycle, end):
    i, t = (0, 0.0) if end == 'start' else (-1, cycle.duration)
    assert_allclose(table.v[i], 0.0, atol=1e-12)
    assert_allclose(table.a[i], 0.0, atol=1e-12)
    _, v, a = cycle.joint_reference(t)
    assert_allclose(v, 0.0, atol=1e-12)
    assert_allclose(a, 0.0, atol=1e-12)


def test_path_enters_the_ground_near_30_degrees(fine_table, planar_model):
    """Table 2's 30° penetration angle: the tip's direction of travel where it crosses the
    ground surface, and its mean direction (chord) over the first 0.15 m of depth, are
    within 5° of 30° below the horizontal, heading towards the machine."""
    tip = np.array([planar_model.planar_forward(q)[:2] for q in fine_table.q])
    ground = np.flatnonzero((tip[:-1, 1] > 0.0) & (tip[1:, 1] <= 0.0))
    assert len(ground) == 1, 'the tip should cross the ground once on the way down'
    k = ground[0] + 1
    J, _ = planar_model.planar_jacobian(fine_table.q[k])
    xd, zd, _ = J @ fine_table.v[k]
    assert xd < 0 and zd < 0, 'the cut runs down and towards the machine'
    assert math.degrees(math.atan2(-zd, -xd)) == pytest.approx(30.0, abs=5.0)
    deep = k + int(np.argmax(tip[k:, 1] <= -0.15))
    assert deep > k, 'the cut should reach 0.15 m'
    dx, dz = tip[deep] - tip[k]
    assert math.degrees(math.atan2(-dz, -dx)) == pytest.approx(30.0, abs=5.0)


def test_sampler_is_exact_at_the_samples(table):
    sampler = table.sampler()
    # the sampler's polynomial at its knots against the stored samples: on each
    # quantity's scale (at least 1 rad, rad/s, rad/s², the 1e-12 this held before)
    for i in range(0, len(table.t_ns), 7):
        q, v, a = sampler.evaluate(table.t_ns[i] * 1e-9)
        assert_close_on_scale(q, table.q[i], rel=1e-12, floor=1.0)
        assert_close_on_scale(v, table.v[i], rel=1e-12, floor=1.0)
        assert_close_on_scale(a, table.a[i], rel=1e-12, floor=1.0)


def test_sampler_holds_the_end_values_outside_the_table(table):
    sampler = table.sampler()
    for t, i in ((-1.0, 0), (table.duration + 1.0, -1)):
        q, v, a = sampler.evaluate(t)
        assert_allclose(q, table.q[i], rtol=0, atol=0)
        assert not v.any() and not a.any()


def test_table_samples_every_period_and_ends_at_the_cycle_end(table, cycle):
    step = int(round(CFG.sample_period * 1e9))
    assert table.t_ns[0] == 0 and table.t_ns[-1] == int(round(cycle.duration * 1e9))
    assert np.all(np.diff(table.t_ns)[:-1] == step)
    assert table.joint_names == ('boom', 'stick', 'bucket')


def test_four_joint_model_gets_the_same_planar_reference_with_swing_held(full_model, table):
    full = DigCycle(full_model, CFG.cycle_times, CFG.cycle_waypoints).table(CFG.sample_period)
    swing = full_model.joint_names.index('swing')
    idx = list(full_model.planar_indices)
    assert not full.q[:, swing].any() and not full.v[:, swing].any()
    # the 4-DOF inverse kinematics against the planar one: the tolerances these held,
    # as fractions of each quantity's scale (at least 1 rad, rad/s, rad/s²)
    assert_close_on_scale(full.q[:, idx], table.q, rel=1e-12, floor=1.0)
    assert_close_on_scale(full.v[:, idx], table.v, rel=1e-10, floor=1.0)
    assert_close_on_scale(full.a[:, idx], table.a, rel=1e-9, floor=1.0)


@pytest.mark.parametrize('kwargs, message', [
    ({'q': np.zeros((3, 2))}, 'reference q has shape'),
    ({'v': np.full((3, 3), np.nan)}, 'reference v has non-finite'),
    ({'t_ns': np.array([0, 10, 10])}, 'strictly increasing'),
])
def test_reference_table_rejects_inconsistent_data(kwargs, message):
    good = dict(t_ns=np.array([0, 10, 20]), q=np.zeros((3, 3)), v=np.zeros((3, 3)),
                a=np.zeros((3, 3)), joint_names=('boom', 'stick', 'bucket'))
    good.update(kwargs)
    with pytest.raises(ConfigError, match=message):
        ReferenceTable(**good)


def test_unreachable_waypoint_is_a_config_error_naming_it(planar_model):
    waypoints = [list(w) for w in CFG.cycle_waypoints]
    waypoints[3] = [9.0, 0.0, -3.0]
    with pytest.raises(ConfigError, match='waypoint 3'):
        DigCycle(planar_model, CFG.cycle_times, waypoints)


def test_knot_times_must_increase():
    with pytest.raises(ConfigError):
        PiecewiseQuintic(np.array([0.0, 1.0, 1.0]), np.zeros((3, 1)), np.zeros((3, 1)),
                         np.zeros((3, 1)))


def test_vectorized_sampling_equals_pointwise_sampling_in_any_order():
    from backhoe_dob.core.config import load_config
    from backhoe_dob.core.build import make_reference

    sampler = make_reference(load_config()).sampler()
    rng = np.random.default_rng(3)
    t = np.concatenate([rng.uniform(-1.0, 9.0, 2000), sampler.t[:5], [sampler.end, 99.0]])
    rng.shuffle(t)
    many = sampler.evaluate_many(t)
    one = [np.array(x) for x in zip(*(sampler.evaluate(x) for x in t))]
    # vectorized numpy against scalar evaluation: q, v and a each on its own scale
    for name, m, o in zip(('q', 'v', 'a'), many, one):
        assert_close_on_scale(m, o, rel=1e-10, floor=1.0, err_msg=name)


def test_a_joint_moved_rest_to_rest_over_a_table_leaves_the_others_and_is_smooth():
    """The teleop-to-cycle lead-in brings the swing back to zero this way."""
    t = np.arange(0, 2_000_000_001, 10_000_000, dtype=np.int64)
    m = len(t)
    base = ReferenceTable(t_ns=t, q=np.tile([0.0, 0.3, -1.0], (m, 1)), v=np.zeros((m, 3)),
                          a=np.zeros((m, 3)), joint_names=('swing', 'boom', 'stick'))
    out = with_rest_to_rest(base, 0, 0.8, 0.0)
    assert_allclose(out.q[:, 1:], base.q[:, 1:])
    assert out.q[0, 0] == 0.8 and out.q[-1, 0] == pytest.approx(0.0, abs=1e-15)
    assert_allclose([out.v[0, 0], out.v[-1, 0], out.a[0, 0], out.a[-1, 0]], 0.0, atol=1e-12)
    assert np.min(out.v[:, 0]) == pytest.approx(-1.875 * 0.8 / 2.0, rel=1e-3)
    h = 0.01
    assert_allclose(np.gradient(out.q[:, 0], h)[1:-1], out.v[1:-1, 0], atol=2e-4)
    assert_allclose(np.gradient(out.v[:, 0], h)[1:-1], out.a[1:-1, 0], atol=2e-3)
    assert base.q[0, 0] == 0.0  # the table given is not changed
