"""analyze: every plan of the bag, each state against the plan in force at its stamp.

Bags are written by hand so the right answer is known: states that track the plan in force
with a known offset must give exactly that offset as the position RMS, whatever the other
plans of the bag say.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from backhoe_dob.analysis import analyze_bag, load_run
from backhoe_dob.bag.cdr import encode_joint_state
from backhoe_dob.bag.schemas import BagError
from backhoe_dob.bag.writer import BagWriter
from backhoe_dob.core.metrics import run_metrics
from backhoe_dob.core.control.trajectory import ReferenceTable

NAMES = ('boom', 'stick', 'bucket')
T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def plan(q0, rate, seconds: float = 3.0, knots: int = 31, names=NAMES) -> ReferenceTable:
    """A smooth plan from ``q0`` moving at ``rate`` rad/s with a sine on top."""
    t = np.linspace(0.0, seconds, knots)
    w = 2.0
    q = np.asarray(q0)[None, :] + np.outer(t, rate) + 0.1 * np.sin(w * t)[:, None]
    v = np.broadcast_to(np.asarray(rate, float), q.shape) + 0.1 * w * np.cos(w * t)[:, None]
    a = -0.1 * w * w * np.sin(w * t)[:, None] * np.ones((1, len(names)))
    return ReferenceTable(t_ns=np.round(t * 1e9).astype(np.int64), q=q, v=v, a=a,
                          joint_names=tuple(names))


def plan_message(table: ReferenceTable, stamp_ns: int, order=NAMES) -> dict:
    perm = [list(table.joint_names).index(j) for j in order]
    return {'header': {'stamp': {'sec': stamp_ns // 10**9, 'nanosec': stamp_ns % 10**9}},
            'joint_names': list(order),
            'points': [{'positions': table.q[i, perm], 'velocities': table.v[i, perm],
                        'accelerations': table.a[i, perm],
                        'time_from_start': {'sec': int(t) // 10**9, 'nanosec': int(t) % 10**9}}
                       for i, t in enumerate(table.t_ns)]}


_SAMPLERS: dict[int, tuple[ReferenceTable, object]] = {}  # holds the table: ids stay unique


def in_force(plans: list[tuple[int, ReferenceTable]], stamp: int) -> np.ndarray | None:
    """q_d by brute force: the controller's sampler of the latest plan stamped <= t."""
    best = None
    for start, table in plans:
        if start <= stamp:
            best = (start, table)
    if best is None:
        return None
    start, table = best
    if id(table) not in _SAMPLERS:
        _SAMPLERS[id(table)] = (table, table.sampler())
    return _SAMPLERS[id(table)][1].evaluate((stamp - start) * 1e-9)[0]


def write_run(path: Path, plans: list[tuple[int, ReferenceTable, tuple[str, ...]]],
              n: int, *, offset: float = 0.01, repeat_every: int = 0, track=None,
              **kwargs) -> dict:
    """States every ms for ``n`` ms that track the plan in force (of ``track``, default
    ``plans``) with ``offset``; plans are published (log time) when their stamp comes.
    Returns what the analysis should find."""
    tables = [(s, t) for s, t, _ in (plans if track is None else track)]
    rng = np.random.default_rng(1)
    expected = {'q': [], 'q_d': [], 'dis': [], 'hat': [], 'stamps': []}
    pending = sorted(plans, key=lambda p: p[0])
    with BagWriter(path, **kwargs) as bag:
        for topic in ('joint_states', 'disturbance_estimate', 'disturbance_true'):
            bag.add_topic('/' + topic, 'sensor_msgs/msg/JointState')
        bag.add_topic('/reference_trajectory', 'trajectory_msgs/msg/JointTrajectory')
        for k in range(n):
            stamp = k * MS
            while pending and pending[0][0] <= stamp:
                start, table, order = pending.pop(0)
                bag.write_message('/reference_trajectory', plan_message(table, start, order),
                                  T0 + start)
            log = T0 + stamp
            q_d = in_force(tables, stamp)
            q = (q_d if q_d is not None else np.zeros(3)) + offset
            dis = rng.normal(size=3)
            hat = dis + 0.5
            copies = 2 if repeat_every and k % repeat_every == 0 else 1  # keep-alive repeats
            for c in range(copies):
                bag.write('/joint_states', encode_joint_state(stamp, NAMES, q, q, q), log + c)
                bag.write('/disturbance_estimate',
                          encode_joint_state(stamp, NAMES, effort=hat + c), log + c)
                bag.write('/disturbance_true', encode_joint_state(stamp, NAMES, effort=dis),
                          log + c)
            if q_d is not None:
                for key, value in (('q', q), ('q_d', q_d), ('dis', dis), ('hat', hat),
                                   ('stamps', stamp)):
                    expected[key].append(value)
        for start, table, order in pending:  # plans stamped after the last state
            bag.write_message('/reference_trajectory', plan_message(table, start, order),
                              T0 + n * MS)
    return {k: np.array(v) for k, v in expected.items()}


def test_a_plan_stamped_later_takes_over_at_its_stamp_only(tmp_path):
    # the case: one extra plan stamped 2 s later moved the RMS from 1e-5 to 0.3 rad
    first = plan([0.5, -0.5, -1.0], [0.05, 0.02, -0.03])
    second = plan([0.8, -0.2, -1.4], [-0.04, 0.03, 0.01])
    expected = write_run(tmp_path / 'two', [(0, first, NAMES), (2000 * MS, second, NAMES)],
                         3500)
    result = analyze_bag(tmp_path / 'two', keep_series=True)
    np.testing.assert_allclose(result.metrics.position_rms_rad, 0.01, rtol=1e-9)
    np.testing.assert_allclose(result.series.q_d, expected['q_d'], rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.metrics.disturbance_rms_nm, 0.5, rtol=1e-9)
    assert result.meta['plans'] == 2 and result.samples == 3500 and not result.notes


def test_teleop_segments_every_20_ms_are_each_in_force_until_the_next(tmp_path):
    rng = np.random.default_rng(5)
    plans = []
    for k in range(60):  # a segment every 20 ms, each 0.3 s long, overlapping the next
        plans.append((k * 20 * MS, plan(rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.2,
                                        seconds=0.3, knots=16), NAMES))
    expected = write_run(tmp_path / 'teleop', plans, 1500)
    series = load_run(tmp_path / 'teleop')
    np.testing.assert_allclose(series.q_d, expected['q_d'], rtol=0, atol=1e-12)
    np.testing.assert_allclose(series.q - series.q_d, 0.01, atol=1e-12)
    assert series.meta['plans'] == 60


def test_states_before_the_first_plan_are_left_out_and_counted(tmp_path):
    late = plan([0.5, -0.5, -1.0], [0.05, 0.02, -0.03])
    write_run(tmp_path / 'late', [(300 * MS, late, NAMES)], 1000)
    result = analyze_bag(tmp_path / 'late')
    assert result.samples == 700 and result.meta['uncovered'] == 300
    assert result.notes == ['300 states before the first reference_trajectory have no plan '
                            'and were left out']
    np.testing.assert_allclose(result.metrics.position_rms_rad, 0.01, rtol=1e-9)


def test_a_bag_whose_plan_comes_after_every_state_is_one_clear_error(tmp_path):
    write_run(tmp_path / 'never', [(5000 * MS, plan([0, 0, 0], [0, 0, 0]), NAMES)], 500)
    with pytest.raises(BagError, match='500 came before the first reference_trajectory'):
        analyze_bag(tmp_path / 'never')


def test_a_plan_the_controller_rejects_is_skipped_and_the_previous_stays(tmp_path):
    good = plan([0.5, -0.5, -1.0], [0.05, 0.02, -0.03])
    wrong = plan([0.1, 0.1, 0.1], [0, 0, 0], names=('boom', 'stick', 'shovel'))
    expected = write_run(tmp_path / 'good', [(0, good, NAMES)], 2000)
    # the same states, plus a plan for other joints stamped at 1 s: nothing changes
    write_run(tmp_path / 'with_bad', [(0, good, NAMES), (1000 * MS, wrong, wrong.joint_names)],
              2000, track=[(0, good, NAMES)])
    result = analyze_bag(tmp_path / 'with_bad', keep_series=True)
    np.testing.assert_allclose(result.series.q_d, expected['q_d'], atol=1e-12)
    np.testing.assert_allclose(result.metrics.position_rms_rad, 0.01, rtol=1e-9)
    assert result.meta['plans_rejected'] == 1 and 'would reject' in result.notes[0]


def test_plans_naming_the_joints_in_another_order_are_mapped_by_name(tmp_path):
    first = plan([0.5, -0.5, -1.0], [0.05, 0.02, -0.03])
    second = plan([0.8, -0.2, -1.4], [-0.04, 0.03, 0.01])
    write_run(tmp_path / 'order', [(0, first, ('bucket', 'boom', 'stick')),
                                   (1000 * MS, second, ('stick', 'bucket', 'boom'))], 2000)
    result = analyze_bag(tmp_path / 'order')
    assert result.metrics.joints == NAMES
    np.testing.assert_allclose(result.metrics.position_rms_rad, 0.01, rtol=1e-9)


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_streamed_metrics_equal_those_of_the_whole_series(tmp_path, compression):
    first = plan([0.5, -0.5, -1.0], [0.05, 0.02, -0.03], seconds=10.0, knots=101)
    second = plan([0.8, -0.2, -1.4], [-0.04, 0.03, 0.01], seconds=10.0, knots=101)
    path = tmp_path / compression
    expected = write_run(path, [(0, first, NAMES), (2500 * MS, second, NAMES)], 6000,
                         offset=0.003, repeat_every=7, compression=compression,
                         flush_period_s=0.01)
    # tiny batches: 600 chunks streamed in many batches, repeats across batch boundaries
    streamed = analyze_bag(path, batch_bytes=20_000)
    whole = load_run(path)
    assert streamed.samples == len(whole.t) == 6000
    m = run_metrics(whole.joint_names, whole.q, whole.q_d, whole.tau_dis, whole.tau_dis_hat)
    np.testing.assert_allclose(streamed.metrics.position_rms_rad, m.position_rms_rad,
                               rtol=1e-12)
    np.testing.assert_allclose(streamed.metrics.disturbance_rms_nm, m.disturbance_rms_nm,
                               rtol=1e-12)
    np.testing.assert_array_equal(streamed.metrics.peak_disturbance_nm,
                                  m.peak_disturbance_nm)
    # the first message of a repeated stamp counts (the estimate repeats differ by 1)
    np.testing.assert_allclose(whole.tau_dis_hat, expected['hat'], atol=1e-12)
    assert streamed.sim_seconds == pytest.approx(6.0)


def test_sim_seconds_of_a_realtime_bag_count_one_period_not_its_first_interval(tmp_path):
    """A realtime bag holds the last state of each tick: after a stall at the start its
    first interval was 0.86 s, and the run's 2 s came out as 2.86 (counted as the period
    added to first-to-last).  The period is the smallest interval, in the streamed
    analysis and the loaded series alike."""
    table = plan([0.5, -0.5, -1.0], [0.05, 0.02, -0.03], seconds=2.0, knots=21)
    # a stall, then ticks of one step and of three (a late tick publishes its last state)
    steps = np.r_[0, np.arange(860, 1400), np.arange(1400, 2000, 3), 1999]
    with BagWriter(tmp_path / 'rt', flush_period_s=0.01) as bag:
        for topic in ('joint_states', 'disturbance_estimate', 'disturbance_true'):
            bag.add_topic('/' + topic, 'sensor_msgs/msg/JointState')
        bag.add_topic('/reference_trajectory', 'trajectory_msgs/msg/JointTrajectory')
        bag.write_message('/reference_trajectory', plan_message(table, 0), T0)
        for k in steps:
            stamp, log = int(k) * MS, T0 + int(k) * MS + MS
            q = in_force([(0, table)], stamp)
            bag.write('/joint_states', encode_joint_state(stamp, NAMES, q, q, q), log)
            bag.write('/disturbance_true', encode_joint_state(stamp, NAMES, effort=q), log + 1)
            bag.write('/disturbance_estimate', encode_joint_state(stamp, NAMES, effort=q),
                      log + 2)
    streamed = analyze_bag(tmp_path / 'rt', batch_bytes=5_000)
    assert streamed.samples == len(np.unique(steps))
    assert streamed.sim_seconds == pytest.approx(2.0)
    assert load_run(tmp_path / 'rt').sim_seconds == pytest.approx(2.0)


def test_a_state_the_lockstep_plant_sends_again_is_one_sample(tmp_path):
    """Lockstep: a state nobody answered is sent again every 0.2 s (same stamp, same reading)
    until its command comes, and the observer answers each copy.  A 1 s run is 1000 samples
    however many copies the bag holds and wherever the batches cut them; the first estimate
    of a stamp is the one kept.  (Checked when `run --haptic` reported 3060 samples for a
    3 s run: the analysis was not it; another session's graph on the same ROS domain was.)"""
    table = plan([0.5, -0.5, -1.0], [0.05, 0.02, -0.03], seconds=2.0, knots=21)
    rng = np.random.default_rng(4)
    want_hat, copies_written = [], 0
    log = T0
    with BagWriter(tmp_path / 'resent', flush_period_s=0.01) as bag:
        for topic in ('joint_states', 'disturbance_estimate', 'disturbance_true'):
            bag.add_topic('/' + topic, 'sensor_msgs/msg/JointState')
        bag.add_topic('/reference_trajectory', 'trajectory_msgs/msg/JointTrajectory')
        bag.write_message('/reference_trajectory', plan_message(table, 0), log)
        for k in range(1000):
            stamp = k * MS
            q = in_force([(0, table)], stamp) + 0.01
            dis = rng.normal(size=3)
            copies = 1 + (k % 97 == 0) * 4  # a stalled loop: sent again 4 times
            for c in range(copies):
                log += 200 * MS if c else MS
                bag.write('/joint_states', encode_joint_state(stamp, NAMES, q, q, q), log)
                bag.write('/disturbance_true', encode_joint_state(stamp, NAMES, effort=dis),
                          log + 1)
                # the observer answers each copy (only the first answer is the run's)
                bag.write('/disturbance_estimate',
                          encode_joint_state(stamp, NAMES, effort=dis + 0.5 + c), log + 2)
                copies_written += 1
            want_hat.append(dis + 0.5)
    assert copies_written > 1000
    streamed = analyze_bag(tmp_path / 'resent', batch_bytes=5_000)  # copies across batches
    whole = load_run(tmp_path / 'resent')
    assert streamed.samples == len(whole.t) == 1000
    assert whole.meta['states'] == 1000
    np.testing.assert_array_equal(np.round(whole.t * 1e9).astype(np.int64),
                                  np.arange(1000) * MS)
    np.testing.assert_array_equal(whole.tau_dis_hat, np.array(want_hat))
    assert streamed.sim_seconds == pytest.approx(1.0)
    np.testing.assert_allclose(streamed.metrics.position_rms_rad, 0.01, rtol=1e-9)
