"""Weighing on any motion (docs/payload.md): one tare, three loaded swings of different
carry pose, swing angle and swing time, offline; the bucket's weight message read back from
a bag; bad inputs refused with one line."""
from __future__ import annotations

import math

import numpy as np
import pytest

from backhoe_dob.core.build import make_cycle, make_nominal_model
from backhoe_dob.core.config import load_config
from backhoe_dob.core.control.payload import (PayloadEstimator, read_weight, weigh_run,
                                              weight_message, weighing_table)
from backhoe_dob.core.errors import BackhoeError, ConfigError
from backhoe_dob.core.model.soil import PayloadParams
from backhoe_dob.core.sim.simulator import simulate

#: The tare as the compact cycles of test_payload (1.5708 rad in 1 s, the dig's carry
#: pose, the dig at twice its speed), then three loaded cycles unlike it and each other.
VARIED = {'cycle_times': [0.0, 0.75, 1.15, 1.65, 2.5, 3.25, 4.0],
          'swing_dump.swing_time': 1.0, 'swing_dump.dump_time': 1.6,
          'swing_dump.dump_hold': 0.1, 'swing_dump.transit_time': 1.0,
          'swing_dump.cycles': 3, 'swing_dump.swing_angles': [1.2, 0.6, 1.5],
          'swing_dump.swing_times': [1.6, 0.9, 1.3],
          'swing_dump.carry_poses': [1.2, 0.7, -4.05, 0.7, 0.2, -4.25, 1.0, 1.0, -4.1]}
NOISELESS = {'position_noise': 0.0, 'velocity_noise': 0.0}


def _weigh(cfg, run, **changes):
    cfg = cfg.replace(**changes) if changes else cfg
    est, _ = weigh_run(cfg, make_nominal_model(cfg), run.t, run.q, run.v, run.tau_dis_hat)
    return est, weighing_table(est.weighings, lambda t: run.payload[int(round(t * 1e-6))])


@pytest.fixture(scope='module')
def runs():
    out = {}
    for name, preset, extra in (('exact', 'dig-swing-dump', {}),
                                ('mismatch', 'dig-swing-dump-mismatch', {}),
                                ('noiseless', 'dig-swing-dump-mismatch', NOISELESS)):
        cfg = load_config(preset=preset, overrides={**VARIED, **extra})
        out[name] = (cfg, simulate(cfg))
    return out


@pytest.fixture(scope='module')
def weighed(runs):
    """Each run weighed with the default tare model (links): estimator and rows."""
    return {name: _weigh(*run) for name, run in runs.items()}


def test_the_varied_cycles_move_as_asked(runs):
    """Each loaded swing carries in its own pose, swings its own angle in its own time."""
    cfg, run = runs['exact']
    cycle = make_cycle(cfg, make_nominal_model(cfg))
    swings = [p for p in cycle.phases if p.name == 'swing-out']
    assert [round(p.end - p.start, 9) for p in swings] == [1.6, 0.9, 1.3]
    assert [p.name for p in cycle.phases if p.cycle == 1][:3] == ['transit', 'dig', 'lift']
    s = cycle.task
    for p, angle, pose in zip(swings, [1.2, 0.6, 1.5], np.reshape(VARIED[
            'swing_dump.carry_poses'], (3, 3))):
        start, end = s.evaluate(p.start)[0], s.evaluate(p.end)[0]
        np.testing.assert_allclose(start, [*pose, 0.0], atol=1e-12)
        np.testing.assert_allclose(end, [*pose, angle], atol=1e-12)
    assert len(run.t) == int(round(cfg.run_duration / cfg.dt))
    assert run.payload.max() == pytest.approx(130.0, rel=1e-3)


@pytest.mark.parametrize('name, goal', [('exact', 1e-4), ('mismatch', 1.0)])
def test_one_tare_weighs_three_different_swings(weighed, name, goal):
    """The goal (≤ 1 % exact, ≤ 3 % mismatch + noise) with a margin: the exact model to
    1e-4 %, the mismatched one to 1 % (measured: ≤ 0.03 %) and within 4σ."""
    _, rows = weighed[name]
    assert [r['cycle'] for r in rows] == [1, 2, 3]
    for r in rows:
        assert r['true_kg'] == pytest.approx(130.0, rel=1e-3)
        assert abs(r['error_pct']) <= goal, rows
        if name == 'mismatch':
            assert abs(r['estimated_kg'] - r['true_kg']) <= 4.0 * r['std_kg'], rows


def test_the_link_model_carries_the_tare_where_replaying_it_does_not(runs, weighed):
    """Without noise the 10 % light model's bias is exactly the links' own dynamics times
    their error, so the links tare model weighs to 1e-4 % on poses and timings the tare
    never saw, and finds that error (1/0.9 - 1 per link); replaying the tare against the
    time into the swing (motion) is off by ~0.1 %, and no tare by ~2.5 %."""
    cfg, run = runs['noiseless']
    est, rows = weighed['noiseless']
    np.testing.assert_allclose(est.tare_coefficients, 1.0 / 0.9 - 1.0, rtol=1e-4)
    assert max(abs(r['error_pct']) for r in rows) <= 1e-4
    _, arm = _weigh(cfg, run, **{'payload.tare_model': 'arm'})
    assert max(abs(r['error_pct']) for r in arm) <= 1e-4
    _, motion = _weigh(cfg, run, **{'payload.tare_model': 'motion'})
    assert max(abs(r['error_pct']) for r in motion) >= 0.03
    _, untared = _weigh(cfg, run, **{'swing_dump.tare': False})
    assert min(abs(r['error_pct']) for r in untared[1:]) >= 1.5


def _operator_script(cfg):
    """An operator's dig cycle as teleop twists (held per leg, sent at 50 Hz): swing out
    and back empty, dig along the cycle's waypoints at the teleop speed limits, swing out
    loaded.  Returns the script and its length [s]."""
    w = [np.array(p) for p in cfg.cycle_waypoints]
    t = cfg.cycle_times
    legs = [(2.5, (0, 0, 0, 0.5)), (0.6, (0, 0, 0, 0)), (2.5, (0, 0, 0, -0.5)),
            (0.6, (0, 0, 0, 0))]
    for i in range(len(w) - 1):
        d = w[i + 1] - w[i]
        dur = max(t[i + 1] - t[i], math.hypot(d[0], d[1]) / 0.28, abs(d[2]) / 0.75)
        legs.append((dur, (*(d / dur), 0.0)))
    legs += [(0.6, (0, 0, 0, 0)), (2.5, (0, 0, 0, 0.5)), (1.0, (0, 0, 0, 0))]
    ends = np.cumsum([leg[0] for leg in legs])

    def script(time_s):
        return legs[min(int(np.searchsorted(ends, time_s, side='right')), len(legs) - 1)][1]
    return script, float(ends[-1])


def test_an_operator_swinging_by_teleop_starts_the_weighing(tmp_path):
    """Teleop's swing rate (angular.z) swings the arm, and the estimator weighs whoever
    swings: the tare made in the dig's start pose, the load weighed in the carry pose the
    operator curled up to, at 0.5 rad/s (mismatched model and sensor noise)."""
    from backhoe_dob.core.sim.teleop_dig import teleop_dig

    cfg = load_config(preset='dig-swing-dump-mismatch')
    script, seconds = _operator_script(cfg)
    start = cfg.cycle_waypoints[0]
    steps = list(teleop_dig(cfg, script, start, seconds))
    t = np.array([s.t_ns for s in steps])
    q, v, tau_hat = (np.array([getattr(s, k) for s in steps]) for k in ('q', 'v', 'tau_hat'))
    est, _ = weigh_run(cfg, make_nominal_model(cfg), t, q, v, tau_hat)
    kinds = [w.kind for w in est.weighings]
    assert kinds == ['tare', 'loaded'], est.weighings
    tare, loaded = est.weighings
    model = make_nominal_model(cfg)
    at = lambda w: model.planar_forward(q[int(np.searchsorted(t, w.start_ns))])  # noqa: E731
    assert np.hypot(*(at(tare) - at(loaded))[:2]) > 0.9  # the carry pose is not the tare's
    true = steps[int(np.searchsorted(t, loaded.end_ns))].payload
    assert true > 100.0  # the operator's dig filled the bucket
    assert abs(loaded.mass - true) <= 0.03 * true, (loaded, true)  # the mismatch goal
    assert abs(tare.mass) > 1.0  # the tare did have a bias to take out


def test_the_weight_message_reads_back_bit_for_bit(weighed):
    est, rows = weighed['mismatch']
    tare = est.tare
    for w, row in zip([w for w in est.weighings if w.kind == 'loaded'], rows):
        msg = weight_message(w, tare, est.tare_model, est.tare_coefficients, 'bucket_link')
        (status,) = msg['status']
        assert status['level'] == 0 and f'bucket {w.cycle}:' in status['message']
        stamp = msg['header']['stamp']
        stamp_ns = stamp['sec'] * 1_000_000_000 + stamp['nanosec']
        got = read_weight(stamp_ns, {kv['key']: kv['value'] for kv in status['values']})
        assert got['end_ns'] == w.end_ns
        for key in ('cycle', 'estimated_kg', 'std_kg', 'tare_kg', 'samples'):
            assert got[key] == row[key], key
        assert got['tare_model'] == 'links'
    bad = weight_message(est.weighings[-1].__class__(
        'loaded', 4, 0, 10, math.nan, math.inf, 0), None, 'links', [], 'bucket_link')
    assert bad['status'][0]['level'] == 2
    assert read_weight(10, {kv['key']: kv['value'] for kv in bad['status'][0]['values']})[
        'tare_kg'] is None


def test_simulate_bag_carries_the_weights_analyze_reports(tmp_path):
    """simulate --bag writes payload_weight as the observer node does; analyze reads it
    back: the offline weighings, the tare included, bit for bit (the run ends 0.4 s after
    the first loaded swing)."""
    from backhoe_dob.analysis import analyze_bag, payload_cycles
    from backhoe_dob.sim_bag import simulate_to_bag

    cfg = load_config(preset='dig-swing-dump-mismatch', overrides={
        **VARIED, 'duration': 10.0, 'record_topics': [
            'joint_states', 'reference_trajectory', 'disturbance_estimate',
            'disturbance_true', 'payload_weight', 'payload_true']})
    result = simulate_to_bag(cfg, tmp_path / 'bag')
    _, want = _weigh(cfg, result)
    got = payload_cycles(analyze_bag(tmp_path / 'bag'))
    assert len(got) == len(want) == 1
    for g, w in zip(got, want):
        for key in ('cycle', 'estimated_kg', 'std_kg', 'tare_kg', 'true_kg', 'error_pct',
                    'samples'):
            assert g[key] == w[key], key
        assert g['tare_model'] == 'links'


@pytest.mark.parametrize('change, words', [
    ({'swing_dump.carry_poses': [1.0, 0.5, -4.1, 1.0]}, 'triples'),
    ({'swing_dump.swing_angles': [1.0, -1.0]}, 'swing the way'),
    ({'swing_dump.swing_angles': [1.0, 0.0]}, 'non-zero'),
    ({'swing_dump.swing_angles': [2.0]}, 'outside the swing limits'),
    ({'swing_dump.swing_times': [0.05]}, 'swing_times'),
    ({'swing_dump.carry_poses': [3.0, 0.0, -4.0]}, 'carry_poses'),
    ({'payload.tare_model': 'pose'}, 'tare_model'),
])
def test_bad_motions_and_tare_models_are_refused_with_one_line(change, words):
    with pytest.raises(BackhoeError) as info:
        cfg = load_config(preset='dig-swing-dump', overrides=change)
        make_cycle(cfg, make_nominal_model(cfg))
    text = str(info.value)
    assert words in text and '\n' not in text, text


def test_the_estimator_refuses_an_unknown_tare_model():
    cfg = load_config(preset='dig-swing-dump')
    with pytest.raises(ConfigError, match='tare_model must be one of') as info:
        PayloadEstimator(make_nominal_model(cfg), PayloadParams(tare_model='pose'),
                         k0=cfg.k0)
    assert '\n' not in str(info.value)


def test_a_payload_weight_without_its_keys_is_refused_with_one_line(tmp_path):
    """A bag whose payload_weight lacks the weighing's keys: analyze says so in one line."""
    from backhoe_dob.analysis import _weights
    from backhoe_dob.bag.reader import open_bag
    from backhoe_dob.bag.schemas import BagError
    from backhoe_dob.bag.writer import BagWriter

    with BagWriter(tmp_path / 'bag') as bag:
        bag.add_topic('/payload_weight', 'diagnostic_msgs/msg/DiagnosticArray')
        bag.write_message('/payload_weight', {
            'header': {'stamp': {'sec': 1, 'nanosec': 0}, 'frame_id': 'bucket_link'},
            'status': [{'level': 0, 'name': 'backhoe_dob/bucket_weight', 'message': '',
                        'hardware_id': '', 'values': [{'key': 'mass_kg', 'value': '1.0'}]}]},
            1)
    reader = open_bag(tmp_path / 'bag')
    try:
        with pytest.raises(BagError) as info:
            _weights(reader, 'payload_weight')
    finally:
        reader.close()
    assert 'payload_weight' in str(info.value) and '\n' not in str(info.value)
