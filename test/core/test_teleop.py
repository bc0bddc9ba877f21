"""Teleop: command validation, integration within limits, deadman, predicted segments."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from backhoe_dob.core.build import make_nominal_model
from backhoe_dob.core.config import PARAMS, SuiteConfig, load_config
from backhoe_dob.core.errors import ConfigError, InputError, KinematicsError
from backhoe_dob.core.operator.commands import (BucketTwist, FrontendConfig, check_twist_frame,
                                                clamp_twist, parse_twist_json)
from backhoe_dob.core.operator.teleop import (JOINT_MARGIN, TeleopConfig, TeleopIntegrator,
                                              joint_state_of, task_state_of)

MS = 1_000_000
START = (1.9, 0.45, -1.5708)  # the dig cycle's approach pose


@pytest.fixture(scope='module')
def model():
    return make_nominal_model(load_config())


@pytest.fixture
def cfg():
    return TeleopConfig.from_values({p.name: p.default for p in PARAMS})


@pytest.fixture
def integ(model, cfg):
    it = TeleopIntegrator(model, cfg)
    it.reset(0, START)
    return it


def _drive(it, twist, t0_ms, t1_ms, every_ms=20):
    """Send `twist` every `every_ms` and step; returns the visited (t, s, ṡ)."""
    path = []
    for t in range(t0_ms, t1_ms + 1, every_ms):
        if twist is not None:
            it.command(BucketTwist(*twist))
        it.step(t * MS)
        path.append((t, np.array(it.s), np.array(it.sd)))
    return path


# -- commands -----------------------------------------------------------------------------
CLAMP = dict(max_tip_speed=0.5, max_curl_rate=1.0, max_swing_rate=0.4)


def test_clamp_twist_keeps_the_tip_direction_and_bounds_the_curl_and_swing_rates():
    tw = clamp_twist(3.0, 4.0, -9.0, 2.0, **CLAMP)
    assert tw == pytest.approx((0.3, 0.4, -1.0, 0.4))
    assert clamp_twist(0.1, 0.0, 0.2, -0.3, **CLAMP) == (0.1, 0.0, 0.2, -0.3)
    assert clamp_twist(0.1, 0.0, 0.2, -3.0, **CLAMP).wz == -0.4
    assert clamp_twist(0.1, 0.0, 0.2, **CLAMP) == (0.1, 0.0, 0.2, 0.0)  # no swing given


@pytest.mark.parametrize('bad', [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0, 0, -math.inf),
                                 ('1', 0, 0), (True, 0, 0), (None, 0, 0), (0, 0, 0, math.nan),
                                 (0, 0, 0, '0.1')])
def test_clamp_twist_rejects_non_finite_or_non_numbers(bad):
    with pytest.raises(InputError):
        clamp_twist(*bad, **CLAMP)


LIMITS = dict(max_bytes=4096, max_tip_speed=0.3, max_curl_rate=0.8, max_swing_rate=0.6)


@pytest.mark.parametrize('text,expected', [
    ('{"twist": {"linear": {"x": 0.1, "y": 0, "z": -0.05}, "angular": {"y": 0.2}}}',
     (0.1, -0.05, 0.2, 0.0)),
    ('{"header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": ""},'
     ' "twist": {"linear": {"x": 0.1}}}', (0.1, 0.0, 0.0, 0.0)),
    ('{"linear": {"x": 0, "y": 0, "z": 0.1}, "angular": {"x": 0, "y": -0.3, "z": 0.5}}',
     (0.0, 0.1, -0.3, 0.5)),
    ('{"linear": {"x": 30.0, "z": 40.0}, "angular": {"y": 5, "z": -7}}',
     (0.18, 0.24, 0.8, -0.6)),
    ('{"header": {"stamp": {"sec": 3, "nsec": 4}, "frame_id": "base_link"},'
     ' "twist": {"angular": {"y": 0.1}}}', (0.0, 0.0, 0.1, 0.0)),
    ('{"header": {"frame_id": "base_link"}, "twist": {"linear": {"z": 0.1}}}',
     (0.0, 0.1, 0.0, 0.0)),
])
def test_parse_twist_json_reads_twist_and_twist_stamped_and_clamps(text, expected):
    assert parse_twist_json(text.encode(), **LIMITS) == pytest.approx(expected)


@pytest.mark.parametrize('data', [
    b'', b'not json', b'\xff\xfe', b'[1, 2]', b'{"twist": 3}', b'{"foo": 1}',
    b'{"linear": {"x": NaN}}', b'{"linear": {"x": Infinity}}', b'{"linear": {"x": 1e999}}',
    b'{"linear": {"x": "0.1"}}', b'{"linear": {"x": true}}', b'{"linear": [0.1, 0, 0]}',
    b'{"linear": {"x": 0.1, "w": 1}}', b'{"linear": {"x": {"y": 1}}}',
    b'{"linear": {"x": 0.1}}' + b' ' * 5000,
    # unknown fields, at every level
    b'{"twist": {"linear": {"x": 0.1}}, "speed": 2}', b'{"linear": {"x": 0.1}, "mode": "fast"}',
    b'{"linear": {"x": 0.1}, "header": {"frame_id": "base_link"}}',
    b'{"twist": {"linear": {"x": 0.1}, "boost": 1}}',
    b'{"header": {"frame_id": "", "seq": 1}, "twist": {"linear": {"x": 0.1}}}',
    b'{"header": {"stamp": {"sec": 1, "ms": 2}}, "twist": {"linear": {"x": 0.1}}}',
    # frames without a known transform
    b'{"header": {"frame_id": "map"}, "twist": {"linear": {"x": 0.1}}}',
    b'{"header": {"frame_id": "bucket_tip"}, "twist": {"linear": {"x": 0.1}}}',
    b'{"header": {"frame_id": 5}, "twist": {"linear": {"x": 0.1}}}',
    b'{"header": {"stamp": {"sec": 1.5}}, "twist": {"linear": {"x": 0.1}}}',
    b'{"header": [], "twist": {"linear": {"x": 0.1}}}',
])
def test_parse_twist_json_rejects_malformed_or_oversized_messages(data):
    with pytest.raises(InputError):
        parse_twist_json(data, **LIMITS)


@pytest.mark.parametrize('frame,ok', [('base_link', True), ('', True), ('map', False),
                                      ('bucket_tip', False), ('/base_link', False),
                                      (None, False)])
def test_only_base_link_or_no_frame_is_a_teleop_frame(frame, ok):
    if ok:
        check_twist_frame(frame)
    else:
        with pytest.raises(InputError):
            check_twist_frame(frame)


# -- integration --------------------------------------------------------------------------
@pytest.mark.parametrize('twist,axis,sign', [((0.2, 0, 0), 0, 1), ((-0.2, 0, 0), 0, -1),
                                             ((0, 0.2, 0), 1, 1), ((0, -0.2, 0), 1, -1),
                                             ((0, 0, -0.5), 2, -1)])
def test_a_twist_moves_the_tip_in_the_commanded_direction_at_the_commanded_speed(
        integ, twist, axis, sign):
    path = _drive(integ, twist, 20, 500)
    ds = path[-1][1] - np.array(START)
    assert sign * ds[axis] > 0
    others = [i for i in range(3) if i != axis]
    np.testing.assert_allclose(ds[others], 0.0, atol=1e-9)
    np.testing.assert_allclose(path[-1][2], twist, atol=1e-9)  # at speed after the ramp


def test_deadman_brings_the_reference_smoothly_to_rest(integ, cfg):
    _drive(integ, (0.3, 0.0, 0.0), 20, 400)
    assert integ.sd[0] == pytest.approx(0.3)
    t_last = 400
    path = _drive(integ, None, 401, 1200, every_ms=1)
    speeds = np.array([p[2][0] for p in path])
    # held for the deadman window, then braked at the acceleration limit
    t_stop = path[int(np.argmax(speeds == 0.0))][0]
    expected = t_last + cfg.deadman_timeout * 1e3 + 0.3 / cfg.max_tip_accel * 1e3
    assert abs(t_stop - expected) <= 12
    assert np.max(np.abs(np.diff(speeds))) <= cfg.max_tip_accel * 1e-3 + 1e-12
    assert np.all(speeds[path.index(path[-1]) - 10:] == 0.0)
    assert integ.deadman_expired() and integ.at_rest


def test_release_drops_the_command_and_brakes_from_the_next_substep(integ, cfg):
    _drive(integ, (0.3, 0.0, 0.0), 20, 400)
    integ.command(BucketTwist(0.3, 0.0, 0.0))  # pending too: dropped as well
    integ.release()
    assert integ.deadman_expired() and not integ.pending
    integ.step(401 * MS)
    assert integ.sd[0] == pytest.approx(0.3 - cfg.max_tip_accel * 1e-3)  # braking at once


def test_a_deadline_from_the_node_sets_how_long_a_command_holds(integ, cfg):
    """The node's wall-clock deadman hands a deadline in sim time (here: a plant at a tenth
    of real time, 15 ms of sim time for the 150 ms of wall time): the command and the
    prediction hold until it, not until deadman_timeout of sim time."""
    _drive(integ, (0.3, 0.0, 0.0), 20, 400)
    integ.command(BucketTwist(0.3, 0.0, 0.0))
    integ.step(401 * MS, deadline_ns=416 * MS)
    samples = integ.rollout(period=0.001)
    speeds = np.array([p.sd[0] for p in samples])
    assert speeds[15] == pytest.approx(0.3) and speeds[17] < 0.3  # braking after 15 ms
    assert speeds[-1] == 0.0 and samples[-1].t_ns * 1e-9 < cfg.horizon - 0.1
    integ.step(430 * MS)  # substeps of up to 10 ms: the lapse is seen from the next
    assert integ.deadman_expired() and integ.sd[0] < 0.3


def test_a_new_command_applies_from_the_next_step(integ):
    integ.step(10 * MS)
    integ.command(BucketTwist(0.2, 0.0, 0.0))
    assert integ.sd == [0.0, 0.0, 0.0]
    integ.step(20 * MS)
    assert integ.cmd_ns == 20 * MS and integ.s[0] == START[0]
    integ.step(30 * MS)
    assert integ.s[0] > START[0]


def test_random_commands_never_leave_the_workspace_or_the_joint_limits(model, cfg):
    rng = np.random.default_rng(3)
    it = TeleopIntegrator(model, cfg)
    it.reset(0, START)
    ws, pr = cfg.workspace, cfg.phi_range
    idx = list(model.planar_indices)
    prev = np.array(it.sd)
    for k in range(1, 3000):
        if k % 25 == 0 or k == 1:
            tw = rng.uniform(-1, 1, 3) * (0.4, 0.4, 1.0)
        if rng.random() < 0.9:
            it.command(BucketTwist(*tw))
        it.step(k * 10 * MS)
        s = np.array(it.s)
        assert ws[0] - 1e-9 <= s[0] <= ws[1] + 1e-9 and ws[2] - 1e-9 <= s[1] <= ws[3] + 1e-9
        assert pr[0] - 1e-9 <= s[2] <= pr[1] + 1e-9
        q = model.planar_inverse(*s, check_limits=False)
        assert np.all(q >= model.lower[idx]) and np.all(q <= model.upper[idx])
        assert math.hypot(it.sd[0], it.sd[1]) <= cfg.max_tip_speed + 1e-9
        assert abs(it.sd[2]) <= cfg.max_curl_rate + 1e-9
        prev = np.array(it.sd)
    assert np.all(np.isfinite(prev))


def test_the_tip_stops_before_a_joint_limit_without_a_jump(model, cfg):
    it = TeleopIntegrator(model, cfg)
    it.reset(0, START)
    path = _drive(it, (0.0, 0.0, -0.8), 10, 4000, every_ms=10)  # curl in to the limit
    q = model.planar_inverse(*path[-1][1], check_limits=False)
    idx = list(model.planar_indices)
    lo, hi = model.lower[idx], model.upper[idx]
    gap = np.minimum(q - lo, hi - q)
    assert JOINT_MARGIN - 1e-3 < gap.min() < JOINT_MARGIN + 1e-2  # one joint at its stop
    assert np.all(np.abs(it.sd) < 1e-3)
    rates = np.array([p[2][2] for p in path])
    # braking into the limit: bounded deceleration, no step to zero
    assert np.max(np.abs(np.diff(rates))) < 0.1


def test_rollout_predicts_the_integrator_without_further_commands(integ, cfg):
    _drive(integ, (0.2, -0.1, 0.3), 20, 300)
    samples = integ.rollout()
    assert samples[0].t_ns == 0
    np.testing.assert_allclose(samples[-1].sd, 0.0)
    np.testing.assert_allclose(samples[-2].sd, 0.0)
    t0 = integ.t_ns
    for p in samples[1:]:
        integ.step(t0 + p.t_ns)
        np.testing.assert_allclose(integ.s, p.s, atol=1e-12)
        np.testing.assert_allclose(integ.sd, p.sd, atol=1e-12)
    assert samples[-1].t_ns * 1e-9 >= cfg.horizon - cfg.sample_period


def test_segment_is_the_rollout_in_joint_space(model, integ):
    _drive(integ, (0.2, 0.1, -0.3), 20, 200)
    t, q, v, a = integ.segment(knot_period=0.0)
    samples = integ.rollout()
    assert q.shape == (len(samples), model.nv) and t.dtype == np.int64
    for i in (0, len(samples) // 3, len(samples) - 1):
        s, sd = task_state_of(model, q[i], v[i])
        np.testing.assert_allclose(s, samples[i].s, atol=1e-9)
        np.testing.assert_allclose(sd, samples[i].sd, atol=1e-9)
    # accelerations: a central difference of the rates, away from the kinks
    dv = (v[12] - v[10]) / ((t[12] - t[10]) * 1e-9)
    assert np.all(np.isfinite(a)) and np.allclose(a[11], dv, atol=0.05)


def test_segment_knots_are_sparse_and_end_with_the_rollout(integ):
    _drive(integ, (0.2, 0.0, 0.0), 20, 200)
    t, q, v, a = integ.segment(knot_period=0.05)
    full = integ.segment(knot_period=0.0)
    assert len(t) <= len(full[0]) // 4 + 2
    assert t[-1] == full[0][-1] and np.all(np.diff(t) > 0)
    np.testing.assert_allclose(q[-1], full[1][-1])
    np.testing.assert_allclose(v[-1], 0.0, atol=1e-12)


def test_reset_clamps_into_the_workspace_and_rejects_unreachable_poses(model, cfg):
    it = TeleopIntegrator(model, cfg)
    it.reset(0, (1.9, 5.0, -1.5708))
    assert it.s[1] == cfg.workspace[3]
    with pytest.raises(KinematicsError):
        it.reset(0, (0.6, 1.4, -4.5))  # in the box, but beyond the joint limits
    with pytest.raises(KinematicsError):
        joint_state_of(model, (9.0, 0.0, 0.0), (0, 0, 0))


# -- the swing (a chain with a swing joint) ------------------------------------------------
@pytest.fixture(scope='module')
def swing_model():
    return make_nominal_model(load_config(preset='dig-swing-dump'))


def _swing_drive(it, wz, t0_ms, t1_ms, every_ms=20, twist=(0.0, 0.0, 0.0)):
    """Command (twist, wz) every `every_ms` and step each ms; (t, psi, rate, accel) per ms."""
    path = []
    for t in range(t0_ms, t1_ms + 1):
        if wz is not None and (t - t0_ms) % every_ms == 0:
            it.command(BucketTwist(*twist, wz))
        it.step(t * MS)
        path.append((t, *it.psi))
    return np.array(path)


def test_a_swing_command_turns_the_swing_at_its_rate_and_leaves_the_dig_plane_pose(
        swing_model, cfg):
    it = TeleopIntegrator(swing_model, cfg)
    it.reset(0, START, swing=(0.2, 0.0))
    path = _swing_drive(it, -0.3, 0, 1500)
    rate, acc = path[:, 2], path[:, 3]
    assert rate[-1] == pytest.approx(-0.3)  # at the commanded rate
    assert np.max(np.abs(acc)) <= cfg.max_swing_accel + 1e-9  # rate limited from rest
    assert it.swing == pytest.approx(0.2 - 0.3 * (1.5 - 0.5 * 0.3 / cfg.max_swing_accel),
                                     abs=2e-3)
    np.testing.assert_allclose(it.s, START, atol=1e-12)  # the dig-plane pose stays
    # too fast a command is clamped to the swing's limit
    it.command(BucketTwist(0.0, 0.0, 0.0, -5.0))
    assert it.pending_command.wz == -cfg.max_swing_rate


def test_the_swing_stops_before_its_joint_limit_and_the_deadman_brakes_it(swing_model, cfg):
    it = TeleopIntegrator(swing_model, cfg)
    it.reset(0, START)
    i = swing_model.joint_names.index('swing')
    hi = swing_model.upper[i] - JOINT_MARGIN
    path = _swing_drive(it, cfg.max_swing_rate, 0, 6000)
    assert hi - 1e-3 < path[-1, 1] <= hi + 1e-12 and abs(path[-1, 2]) < 1e-3
    assert np.all(path[:, 1] <= hi + 1e-12)
    # braked into it: no step in the rate (the last mrad/s is dropped at the stop)
    assert np.max(np.abs(np.diff(path[:, 2]))) < 3e-3 * cfg.max_swing_accel
    assert 'swing upper' in it.limits
    # away from the limit, the deadman brakes a swinging reference to rest, smoothly
    it.reset(6000 * MS, START)
    path = np.concatenate([_swing_drive(it, -0.5, 6000, 7000),
                           _swing_drive(it, None, 7001, 8500)])
    assert path[1000, 2] == pytest.approx(-0.5) and abs(path[-1, 2]) < 1e-12
    assert np.max(np.abs(path[:, 3])) <= cfg.max_swing_accel + 1e-9


def test_a_segment_carries_the_swing_in_joint_space_and_ends_at_rest(swing_model, cfg):
    it = TeleopIntegrator(swing_model, cfg)
    it.reset(0, START, swing=(-0.4, 0.0))
    _swing_drive(it, 0.4, 0, 500, twist=(0.1, 0.0, 0.0))
    i = swing_model.joint_names.index('swing')
    t, q, v, a = it.segment(knot_period=0.0)
    samples = it.rollout()
    assert len(t) == len(samples)
    np.testing.assert_allclose(q[:, i], [p.swing[0] for p in samples])
    np.testing.assert_allclose(v[:, i], [p.swing[1] for p in samples])
    assert q[0, i] == pytest.approx(it.swing) and v[0, i] == pytest.approx(it.psi[1])
    assert v[-1, i] == 0.0 and a[-1, i] == 0.0 and v[-2, i] == pytest.approx(0.0, abs=1e-12)
    # the planar joints are the dig-plane pose's, whatever the swing
    s, _ = task_state_of(swing_model, q[0], v[0])
    np.testing.assert_allclose(s, it.s, atol=1e-9)
    # the rollout is long enough for the swing to brake from its top rate
    braking = cfg.horizon_of(swing=True) - cfg.deadman_timeout - cfg.sample_period
    assert braking > cfg.horizon - cfg.deadman_timeout and samples[-1].t_ns * 1e-9 >= braking


def test_a_chain_without_a_swing_ignores_the_swing_rate(model, cfg):
    it = TeleopIntegrator(model, cfg)
    it.reset(0, START, swing=(0.5, 0.1))
    _swing_drive(it, 0.5, 0, 300)
    assert it.psi == [0.0, 0.0, 0.0] and it.at_rest


# -- parameters ---------------------------------------------------------------------------
@pytest.mark.parametrize('name,value', [
    ('trajectory_mode', 'joystick'), ('teleop.max_tip_speed', 0.0),
    ('teleop.deadman_timeout', -1.0), ('teleop.workspace', [2.0, 1.0, 0.0, 1.0]),
    ('teleop.workspace', [0.0, 1.0]), ('teleop.phi_range', [0.0, math.nan]),
    ('frontend.port', 70000), ('frontend.port', 8766), ('frontend.host', ''),
    ('frontend.rate', 0.0), ('frontend.max_message_bytes', 10),
    ('frontend.max_tip_speed', math.inf)])
def test_invalid_teleop_or_frontend_parameters_raise_config_error(name, value):
    values = {p.name: p.default for p in PARAMS}
    values[name] = value
    with pytest.raises(ConfigError, match=name.split('.')[0]):
        SuiteConfig.from_values(values)


def test_frontend_defaults_listen_on_localhost_at_100_hz_or_more():
    fc = FrontendConfig.from_values({p.name: p.default for p in PARAMS})
    assert fc.host == '127.0.0.1' and fc.rate >= 100.0 and fc.port != fc.http_port
    assert json.dumps(fc.port)  # plain int
