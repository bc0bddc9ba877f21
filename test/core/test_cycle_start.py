"""The planner of a cycle started on request: transit from where the arm is, stop to rest."""
from __future__ import annotations

import numpy as np
import pytest

from backhoe_dob.core.build import make_nominal_model, make_reference
from backhoe_dob.core.config import load_config
from backhoe_dob.core.control.cycle_start import (CYCLE, HOLDING, STOPPING, TRANSIT,
                                                  CyclePlanner, StartRefused, StartSettings)

EPOCH = 1_766_577_600_000_000_000  # a wall-clock stamp [ns]: 2025-12-24 12:00 UTC
#: start poses (x, z, bucket angle) away from the cycle's first waypoint (1.90, 0.45, -1.57)
POSES = [(1.5, 0.6, -2.0), (2.1, 0.2, -1.2), (1.2, 0.9, -3.0)]
FINE = 1e-4  # s: the reference as the controller evaluates it, between the samples


@pytest.fixture(scope='module', params=['dig', 'dig-swing-dump'])
def setup(request):
    cfg = load_config(overrides={'cycle_start': 'on_request', 'cycle': request.param})
    model = make_nominal_model(cfg)
    cycle = make_reference(cfg, model)
    # as the node makes it: with the arm's model, so transits move the tip on a line
    return model, cycle, CyclePlanner(cycle, model.lower, model.upper,
                                      StartSettings.from_values(cfg.values), model=model)


def pose_q(model, pose):
    q = np.zeros(model.nv)
    q[list(model.planar_indices)] = model.planar_inverse(*pose)
    return q


def fine(plan, start_s=0.0, end_s=None):
    """Times [s from the plan's stamp] and the reference there, every FINE."""
    end_s = plan.table.duration if end_s is None else end_s
    t = np.arange(start_s, end_s, FINE)
    return (t, *plan.table.sampler(kernels='pinocchio').evaluate_many(t))


@pytest.mark.parametrize('pose', POSES)
def test_transit_is_rest_to_rest_within_the_cycles_own_limits_then_the_cycle(setup, pose):
    model, cycle, planner = setup
    q0 = pose_q(model, pose)
    plan = planner.start(q0, np.zeros(model.nv), EPOCH, EPOCH + 2_000_000)
    assert plan.start_ns == EPOCH + 2_000_000
    transit = (plan.phase_ns - plan.start_ns) * 1e-9
    assert transit > 0.2  # these poses are far from the start
    t, q, v, a = fine(plan, 0.0, transit + FINE)
    np.testing.assert_allclose(q[0], q0, atol=1e-12)
    q_end, v_end, a_end = plan.table.sampler(kernels='pinocchio').evaluate(transit)
    np.testing.assert_allclose(q_end, cycle.q[0], atol=1e-12)
    assert np.abs(v[0]).max() == 0.0 and np.abs(v_end).max() == 0.0  # rest to rest
    assert np.abs(a[0]).max() == 0.0 and np.abs(a_end).max() == 0.0
    assert np.all(np.abs(v) <= planner.v_max * (1 + 1e-6))
    assert np.all(np.abs(a) <= planner.a_max * (1 + 1e-3))
    assert np.all((q >= model.lower) & (q <= model.upper))
    # then the cycle, sample for sample, shifted to the transit's end
    k = len(plan.table.t_ns) - len(cycle.t_ns)
    np.testing.assert_array_equal(plan.table.t_ns[k:] - plan.table.t_ns[k], cycle.t_ns)
    np.testing.assert_array_equal(plan.table.q[k:], cycle.q)
    assert plan.state_at(plan.start_ns) == TRANSIT
    assert plan.state_at(plan.phase_ns) == CYCLE
    assert plan.state_at(plan.end_ns) == HOLDING


def test_a_start_at_the_cycles_first_waypoint_has_a_transit_of_one_sample(setup):
    model, cycle, planner = setup
    plan = planner.start(cycle.q[0], np.zeros(model.nv), 0, 0)
    assert plan.phase_ns - plan.start_ns == int(round(planner.settings.sample_period * 1e9))
    np.testing.assert_array_equal(plan.table.q[0], cycle.q[0])


@pytest.mark.parametrize('when', [0.3, 0.6, 0.45])  # share of the cycle (mid-dig and more)
def test_stop_follows_the_reference_then_decelerates_to_rest_within_the_limits(setup, when):
    model, cycle, planner = setup
    plan = planner.start(pose_q(model, POSES[0]), np.zeros(model.nv), EPOCH, EPOCH)
    t_req = plan.phase_ns + int(when * cycle.duration * 1e9)
    assert plan.state_at(t_req) == CYCLE
    stop = planner.stop(plan, t_req)
    assert stop.state_at(t_req) == STOPPING and stop.state_at(stop.end_ns) == HOLDING
    # no step: until the deceleration the stop's reference is the running one
    off = (stop.start_ns - plan.start_ns) * 1e-9
    # (from one step after its first sample: at a table's first sample it reads at rest,
    # and that sample is two before the request, older than any state to answer)
    t, q, v, a = fine(stop, FINE)
    _, q1, v1, a1 = fine(plan, off + FINE, off + stop.table.duration)
    n = min(len(t), len(q1))
    keep = t[:n] <= (stop.phase_ns - stop.start_ns) * 1e-9
    assert (t_req - stop.start_ns) * 1e-9 < t[:n][keep][-1]  # covers the request's time
    for mine, theirs, scale in ((q, q1, 1.0), (v, v1, 1.0), (a, a1, 10.0)):
        np.testing.assert_allclose(mine[:n][keep], theirs[:n][keep], atol=1e-12 * scale)
    # from there on to rest, continuous in q, v and a, within the cycle's own limits
    assert np.all(np.abs(a) <= planner.a_max * (1 + 1e-3))
    assert np.all(np.abs(v) <= planner.v_max * (1 + 1e-6))
    assert np.abs(np.diff(a, axis=0)).max() < planner.a_max.max() * 0.05
    sampler = stop.table.sampler(kernels='pinocchio')
    q_end, v_end, a_end = sampler.evaluate(stop.table.duration)
    assert np.abs(v_end).max() == 0.0 and np.abs(a_end).max() == 0.0
    # and it holds there
    q_hold, v_hold, _ = sampler.evaluate(stop.table.duration + 5.0)
    np.testing.assert_array_equal(q_hold, q_end)
    assert np.abs(v_hold).max() == 0.0


def test_a_stop_after_the_end_keeps_the_plan(setup):
    model, cycle, planner = setup
    plan = planner.start(cycle.q[0], np.zeros(model.nv), 0, 0)
    assert planner.stop(plan, plan.end_ns + 1) is plan


def test_start_is_refused_while_the_arm_moves(setup):
    model, cycle, planner = setup
    v = np.zeros(model.nv)
    v[-1] = 0.05
    with pytest.raises(StartRefused, match=r'the arm is moving: bucket at 0\.050 rad/s'):
        planner.start(cycle.q[0], v, EPOCH, EPOCH)
    v[-1] = 0.01  # below start.max_speed 0.02: at rest
    planner.start(cycle.q[0], v, EPOCH, EPOCH)


def test_start_is_refused_on_a_stale_state(setup):
    model, cycle, planner = setup
    with pytest.raises(StartRefused, match=r'stale: 0\.600 s old \(start\.state_timeout 0\.5'):
        planner.start(cycle.q[0], np.zeros(model.nv), EPOCH, EPOCH + 600_000_000)


def test_start_is_refused_outside_the_joint_limits_or_on_a_non_finite_state(setup):
    model, cycle, planner = setup
    q = cycle.q[0].copy()
    q[-1] = model.upper[-1] + 0.1
    with pytest.raises(StartRefused, match='bucket at .* is outside its limits'):
        planner.start(q, np.zeros(model.nv), 0, 0)
    q[-1] = np.nan
    with pytest.raises(StartRefused, match='not finite'):
        planner.start(q, np.zeros(model.nv), 0, 0)


@pytest.mark.parametrize('pose', POSES + [(2.3, 0.05, -1.0), (1.0, -0.2, -2.5)])
def test_the_transit_moves_the_bucket_tip_on_a_straight_line(setup, pose):
    """Never lower than the lower of where it starts and where the cycle starts: the
    joint-space line from (2.1, 0.2) m to the swing-dump cycle's carry pose took the teeth
    0.28 m down through the soil (and the empty tare swing weighed 32.5 kg of it)."""
    model, cycle, planner = setup
    q0 = pose_q(model, pose)
    plan = planner.start(q0, np.zeros(model.nv), EPOCH, EPOCH)
    transit = (plan.phase_ns - plan.start_ns) * 1e-9
    _t, q, _v, _a = fine(plan, 0.0, transit + FINE)
    tips = np.array([model.tip_position(x) for x in q[::10]])
    x0, z0 = model.tip_position(q0)[[0, 2]]
    x1, z1 = model.tip_position(cycle.q[0])[[0, 2]]
    assert tips[:, 2].min() >= min(z0, z1) - 1e-6
    # on the line through both ends (the fine samples between the table's, interpolated)
    d = np.array([x1 - x0, z1 - z0]) / np.hypot(x1 - x0, z1 - z0)
    off = (tips[:, 0] - x0) * d[1] - (tips[:, 2] - z0) * d[0]
    assert np.abs(off).max() < 2e-3, np.abs(off).max()
    # the straight joint-space line of a planner without the model dips on the swing-dump
    # cycle from the low start
    if cycle.q.shape[1] == 4 and pose == (2.1, 0.2, -1.2):
        bare = CyclePlanner(cycle, model.lower, model.upper, planner.settings)
        q_line = bare.transit(q0).q
        assert min(model.tip_position(x)[2] for x in q_line) < z0 - 0.25


def test_a_start_whose_tip_line_leaves_the_reach_is_refused_with_the_reason():
    cfg = load_config(overrides={'cycle_start': 'on_request'})  # the dig
    model = make_nominal_model(cfg)
    planner = CyclePlanner(make_reference(cfg, model), model.lower, model.upper,
                           StartSettings.from_values(cfg.values), model=model)
    q0 = pose_q(model, (2.2, -0.8, -0.5))  # deep and far: the line cuts the reach's edge
    with pytest.raises(StartRefused, match=r"the straight bucket-tip path from \(2\.20, "
                       r"-0\.80\) m to the cycle's start .* leaves the arm's reach or "
                       r"limits"):
        planner.start(q0, np.zeros(model.nv), EPOCH, EPOCH)
