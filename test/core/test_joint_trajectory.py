"""Any joint trajectory, tracked as joint_trajectory_controller does (core)."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from backhoe_dob.core.build import make_nominal_model, make_reference
from backhoe_dob.core.config import load_config
from backhoe_dob.core.control.joint_trajectory import (JointTrajectoryTracker, TrajectoryInput,
                                                       TrajectoryRefused, from_wire, wire_start)
from backhoe_dob.core.control.trajectory import quintic_coefficients

CFG = load_config()
MODEL = make_nominal_model(CFG)
NAMES = list(MODEL.joint_names)
TABLE = make_reference(CFG, MODEL)
S = 1_000_000_000
TOL = 0.1


def tracker(kernels: str = 'compiled') -> JointTrajectoryTracker:
    return JointTrajectoryTracker(NAMES, MODEL.lower, MODEL.upper, MODEL.velocity_limit, TOL,
                                  kernels=kernels)


def cycle_input() -> TrajectoryInput:
    stamp, shift = wire_start(0)
    return TrajectoryInput(NAMES, stamp, (TABLE.t_ns + shift).tolist(), TABLE.q, TABLE.v,
                           TABLE.a)


def running(now_ns: int = 0) -> JointTrajectoryTracker:
    tr = tracker()
    tr.receive(cycle_input(), now_ns, TABLE.q[0])
    return tr


def traj(times_s, q, v=None, a=None, *, stamp_ns=0, names=NAMES) -> TrajectoryInput:
    m = len(times_s)
    return TrajectoryInput(names, stamp_ns, [int(round(t * 1e9)) for t in times_s], q,
                           v if v is not None else [[]] * m, a if a is not None else [[]] * m)


@pytest.mark.parametrize('kernels', ['compiled', 'pinocchio'])
def test_the_dig_cycle_from_t0_is_sampled_bit_for_bit_as_its_table(kernels):
    tr = tracker(kernels)
    got = tr.receive(cycle_input(), 0, TABLE.q[0])
    assert got['start_ns'] == -1 and got['interpolation'] == 'quintic'
    sampler = TABLE.sampler(kernels=kernels)
    for stamp in range(0, int(TABLE.duration * 1e9) + 5_000_000, 997_000):
        for x, y in zip(tr.sample(stamp), sampler.evaluate(stamp * 1e-9)):
            np.testing.assert_array_equal(x, y)


def test_t0_is_written_one_ns_early_because_a_zero_stamp_means_now():
    assert wire_start(0) == (-1, 1)
    assert wire_start(5) == (5, 0)
    start, t = from_wire(-1, [1, 11])
    assert start == 0 and t.tolist() == [0, 10]


def test_a_zero_stamp_starts_now_and_joints_come_in_any_order():
    q0 = TABLE.q[0]
    goal = q0 + 0.05
    order = [2, 0, 1]
    names = [NAMES[i] for i in order]
    a, b = tracker(), tracker()
    a.receive(traj([0.0, 1.0], [q0, goal]), 7 * S, q0)
    b.receive(traj([0.0, 1.0], [q0[order], goal[order]], names=names), 7 * S, q0)
    for t in (7 * S, 7 * S + S // 3, 8 * S, 9 * S):
        for x, y in zip(a.sample(t), b.sample(t)):
            np.testing.assert_array_equal(x, y)
    assert_allclose(a.sample(8 * S)[0], goal, atol=1e-12)
    assert_allclose(a.sample(7 * S)[0], q0, atol=1e-12)
    # a stamp: starts there, whatever now is
    c = tracker()
    assert c.receive(traj([0.0, 1.0], [q0, goal], stamp_ns=9 * S), 7 * S, q0)['start_ns'] == 9 * S
    assert_allclose(c.sample(10 * S)[0], goal, atol=1e-12)


def test_quintic_with_accelerations_cubic_with_velocities_spline_with_positions_only():
    q0 = TABLE.q[0]
    q1 = q0 + np.array([0.1, -0.05, 0.08])
    q2 = q0 + np.array([0.15, -0.1, 0.1])
    v1 = np.array([0.05, -0.04, 0.02])
    a1 = np.array([0.01, 0.02, -0.03])
    z = np.zeros(3)
    ts = [0.0, 1.0, 2.0]
    # quintic: the pieces are quintic Hermite through (q, v, a)
    tr = tracker()
    tr.receive(traj(ts, [q0, q1, q2], [z, v1, z], [z, a1, z]), 0, q0)
    c = quintic_coefficients(q0, z, z, q1, v1, a1, 1.0)
    s = 0.37
    assert_allclose(tr.sample(int(s * S))[0], sum(c[k] * s ** k for k in range(6)), atol=1e-12)
    assert_allclose(tr.sample(S)[2], a1, atol=1e-12)
    # cubic: acceleration linear in each piece, rates met at the points
    tr = tracker()
    got = tr.receive(traj(ts, [q0, q1, q2], [z, v1, z]), 0, q0)
    assert got['interpolation'] == 'cubic'
    acc = [tr.sample(int(t * S))[2] for t in (0.2, 0.4, 0.6)]
    assert_allclose(acc[1] - acc[0], acc[2] - acc[1], atol=1e-9)
    assert_allclose(tr.sample(S)[1], v1, atol=1e-12)
    # positions only: through the points, at rest at both ends, C² (rate and acceleration
    # continuous at the interior point)
    tr = tracker()
    assert tr.receive(traj(ts, [q0, q1, q2]), 0, q0)['interpolation'] == 'spline'
    assert_allclose(tr.sample(S)[0], q1, atol=1e-12)
    assert_allclose(tr.sample(0)[1], z, atol=1e-12)
    assert_allclose(tr.sample(2 * S)[1], z, atol=1e-12)
    before, after = tr.sample(S - 1000), tr.sample(S + 1000)
    assert_allclose(before[1], after[1], atol=1e-5)
    assert_allclose(before[2], after[2], atol=1e-4)


@pytest.mark.parametrize('first_at', [0.0, 0.5])
def test_a_trajectory_sent_now_takes_over_from_the_running_sample_without_a_step(first_at):
    """The old reference rules before the start, the new one from there; at the start q, v
    and a continue (a first point at 0 within start_tolerance is replaced by the sample)."""
    tr = running()
    now = 3 * S
    old = [tr.sample(t) for t in (now - 5_000_000, now)]
    q_now = old[1][0]
    goal = q_now + np.array([0.05, 0.03, -0.04])
    first = q_now + 0.02 if first_at == 0.0 else goal
    tr.receive(traj([first_at, first_at + 1.5], [first, goal]), now, q_now)
    for t, want in zip((now - 5_000_000, now), old):  # before and at the start: the old
        for x, y in zip(tr.sample(t), want):
            assert_allclose(x, y, atol=1e-12)
    eps = 10  # 10 ns after the start: q, v, a continue
    after = tr.sample(now + eps)
    for x, y in zip(after, old[1]):
        assert_allclose(x, y, atol=1e-3 * 1e-3 + 1e-6)
    assert_allclose(tr.sample(now + int((first_at + 1.5) * S))[0], goal, atol=1e-12)


def test_a_later_start_keeps_the_old_reference_until_then():
    tr = running()
    q5 = tr.sample(5 * S)[0]
    tr.receive(traj([0.0, 1.0], [q5, q5 + 0.04], stamp_ns=5 * S), 3 * S, tr.sample(3 * S)[0])
    ref = running()
    for t in (3 * S, 4 * S, 5 * S - 1000):
        for x, y in zip(tr.sample(t), ref.sample(t)):
            assert_allclose(x, y, atol=1e-12)
    assert_allclose(tr.sample(6 * S)[0], q5 + 0.04, atol=1e-12)


def test_a_past_start_that_would_step_the_reference_now_is_refused():
    tr = running()
    q2 = tr.sample(2 * S)[0]
    with pytest.raises(TrajectoryRefused, match='from the running reference now'):
        tr.receive(traj([0.0, 0.5], [q2, q2], stamp_ns=2 * S), 4 * S, tr.sample(4 * S)[0])
    # the same cycle again (a restarted trajectory node's): taken, nothing moves
    before = tr.sample(4 * S)
    tr.receive(cycle_input(), 4 * S, before[0])
    for x, y in zip(tr.sample(4 * S), before):
        assert_allclose(x, y, atol=1e-12)


BAD = [
    ('missing', lambda q: traj([0.0, 1.0], [q[:2], q[:2]], names=NAMES[:2]),
     r"joints \['bucket'\] missing.*subset is refused"),
    ('unknown', lambda q: traj([0.0, 1.0], [[*q, 0.0]] * 2, names=[*NAMES, 'swing']),
     r"unknown joints \['swing'\]"),
    ('repeated', lambda q: traj([0.0, 1.0], [q, q], names=['boom', 'boom', 'stick']),
     'repeat'),
    ('empty', lambda q: traj([], []), 'no points'),
    ('short positions', lambda q: traj([0.0, 1.0], [q, q[:2]]),
     'point 1 has 2 positions, expected 3'),
    ('some velocities', lambda q: traj([0.0, 1.0], [q, q], [np.zeros(3), []]),
     'point 1 has 0 velocities.*or none at every point'),
    ('acc without vel', lambda q: traj([0.0, 1.0], [q, q], None, [np.zeros(3)] * 2),
     'accelerations without velocities'),
    ('nan', lambda q: traj([0.0, 1.0], [q, [np.nan, 0.0, 0.0]]),
     'point 1 has non-finite positions'),
    ('inf velocity', lambda q: traj([0.0, 1.0], [q, q], [np.zeros(3), [np.inf, 0, 0]]),
     'non-finite velocities'),
    ('time back', lambda q: traj([0.0, 1.0, 0.5], [q, q, q]),
     'time_from_start does not increase at point 2'),
    ('time equal', lambda q: traj([0.0, 1.0, 1.0], [q, q, q]), 'does not increase'),
    ('negative time', lambda q: traj([-0.5, 1.0], [q, q]), 'negative'),
    ('not at rest', lambda q: traj([0.0, 1.0], [q, q], [np.zeros(3), [0.1, 0, 0]]),
     'does not come to rest'),
    ('far', lambda q: traj([0.0, 1.0], [q + [0.0, 0.2, 0.0], q]),
     r'starts 0.200 rad from the running reference at stick \(start_tolerance 0.1 rad\)'),
    ('below limit', lambda q: traj([1.0], [[MODEL.lower[0] - 0.1, q[1], q[2]]]),
     'boom below its lower limit'),
    ('too fast', lambda q: traj([0.1], [q + [0.0, 0.0, 0.5]]),
     'bucket faster than its velocity limit'),
]


@pytest.mark.parametrize('case,make,reason', BAD, ids=[b[0] for b in BAD])
def test_bad_trajectories_are_refused_with_the_reason_and_change_nothing(case, make, reason):
    tr = running()
    now = 3 * S
    q = tr.sample(now)[0]
    plan = tr.plan
    with pytest.raises(TrajectoryRefused, match=reason):
        tr.receive(make(q), now, q)
    assert tr.plan is plan


def test_the_first_trajectory_is_checked_against_the_measured_state():
    q = TABLE.q[0]
    with pytest.raises(TrajectoryRefused, match='from the measured state'):
        tracker().receive(traj([0.0, 1.0], [q + 0.3, q]), 0, q)
    # reached from the state instead (a first point later than 0): taken, from q at rest
    tr = tracker()
    assert tr.receive(traj([1.0], [q + 0.05]), 2 * S, q)['lead_in']
    assert_allclose(tr.sample(2 * S)[0], q, atol=1e-12)
    assert_allclose(tr.sample(3 * S)[0], q + 0.05, atol=1e-12)


def test_a_check_of_the_caller_can_refuse():
    def no(q):
        raise TrajectoryRefused(f'cylinder dead centre (saw {q.shape[1]} joints)')

    tr = running()
    with pytest.raises(TrajectoryRefused, match='dead centre'):
        tr.receive(traj([1.0], [TABLE.q[0]]), 0, TABLE.q[0], check=no)
