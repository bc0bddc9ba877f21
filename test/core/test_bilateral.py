"""Bilateral teleop mapping: device pose and clutch -> bucket twist, both modes, by hand.

Force Dimension frame (the ``forcedimension`` preset): x towards the operator, y to the
operator's right, z up, so a hand pushed away from the operator (-x) drives the bucket
forward (+x of the base) and a hand raised (+z) raises it.  Defaults: gain 10 (m/s)/m,
deadband 5 mm, radius 50 mm, 0.3 m/s.
"""
from __future__ import annotations

import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from backhoe_dob.core.config import PARAMS
from backhoe_dob.core.errors import ConfigError, InputError
from backhoe_dob.core.operator.bilateral import BilateralConfig, BilateralMapping
from backhoe_dob.core.operator.commands import ZERO_TWIST
from backhoe_dob.core.operator.haptic import HapticConfig, bucket_velocity_from_hand

MS = 1_000_000
P0 = (0.01, 0.02, 0.03)


def _values(**changes):
    values = {p.name: p.default for p in PARAMS}
    values['haptic.device'] = changes.pop('device', 'forcedimension')
    values['haptic.bilateral'] = changes.pop('mode', 'rate')
    values.update({f'haptic.bilateral_{k}': v for k, v in changes.items()})
    return values


def _cfg(**changes) -> BilateralConfig:
    values = _values(**changes)
    hc = HapticConfig.from_values(values, n_joints=3)  # the preset's axis map, relations
    return BilateralConfig.from_values(values, hc.axis_map)


def _engaged(cfg=None, **changes) -> BilateralMapping:
    m = BilateralMapping(cfg or _cfg(**changes))
    assert m.update(0, P0, True) == ZERO_TWIST  # engaged here: no offset yet
    return m


def _at(*d):
    return tuple(p + x for p, x in zip(P0, d))


def test_defaults_keep_bilateral_off():
    values = {p.name: p.default for p in PARAMS}
    hc = HapticConfig.from_values(values, n_joints=3)
    assert not BilateralConfig.from_values(values, hc.axis_map).on


@pytest.mark.parametrize('d, expected', [
    ((-0.02, 0.0, 0.0), (0.15, 0.0)),     # 20 mm away from the operator: 10 x 15 mm forward
    ((0.0, 0.0, 0.003), (0.0, 0.0)),      # 3 mm up: inside the deadband
    ((0.0, 0.0, -0.010), (0.0, -0.05)),   # 10 mm down: 10 x 5 mm down
    ((0.0, 0.0, 0.045), (0.0, 0.3)),      # 10 x 40 mm = 0.4 m/s, saturated at 0.3
    ((-0.03, 0.0, 0.04), (0.18, 0.24)),   # |e| 50 mm: 0.45 m/s along (0.6, 0.8), at 0.3
    ((0.0, 0.03, 0.0), (0.0, 0.0)),       # to the operator's right: out of the dig plane
])
def test_position_rate_by_hand(d, expected):
    tw = _engaged().update(10 * MS, _at(*d), True)
    assert tw.vx == pytest.approx(expected[0], abs=1e-12)
    assert tw.vz == pytest.approx(expected[1], abs=1e-12)
    assert tw.wy == 0.0


@pytest.mark.parametrize('mode', ['rate', 'position'])
@pytest.mark.parametrize('device', ['forcedimension', 'geomagic_touch'])
def test_the_hand_sideways_swings_the_arm_its_way(mode, device):
    """Left (base +y) is counterclockwise (+angular.z), in both modes, for both presets;
    the rate is continuous at the deadband, and a swing gain of 0 swings nothing."""
    cfg = _cfg(mode=mode, device=device)
    A = np.asarray(cfg.axis_map).reshape(3, 3)
    for side in (+1.0, -1.0):
        d = A @ (0.0, side * 0.02, 0.0)  # 20 mm to the base's left / right, device frame
        tw = _engaged(cfg).update(10 * MS, _at(*d), True)
        assert tw.wz == pytest.approx(side * 12.0 * 0.015)
        assert math.hypot(tw.vx, tw.vz) == pytest.approx(0.0, abs=1e-12)
    m = _engaged(cfg)
    assert m.update(MS, _at(*(A @ (0.0, 0.0049, 0.0))), True).wz == 0.0
    assert m.update(2 * MS, _at(*(A @ (0.0, 0.0051, 0.0))), True).wz == pytest.approx(12e-4, rel=1e-9)
    off = _engaged(mode=mode, device=device, swing_gain=0.0)
    assert off.update(MS, _at(*(A @ (0.0, 0.03, 0.0))), True).wz == 0.0


def test_the_deadband_is_continuous():
    m = _engaged()
    just_in = m.update(MS, _at(0.0, 0.0, 0.005), True)
    just_out = m.update(2 * MS, _at(0.0, 0.0, 0.0051), True)
    assert just_in == ZERO_TWIST
    assert just_out.vz == pytest.approx(10 * 0.0001)


def test_geomagic_touch_frame_forward_is_forward():
    m = _engaged(device='geomagic_touch')  # x forward (away from the operator), z up
    tw = m.update(MS, _at(0.02, 0.0, 0.0), True)
    assert tw.vx == pytest.approx(0.15) and tw.vz == 0.0


def test_the_radius_clamps_the_device_displacement():
    # 200 mm up, clamped to 50 mm: 10 x 45 mm = 0.45 m/s (not 1.95), below a 5 m/s cap
    tw = _engaged(max_speed=5.0).update(MS, _at(0.0, 0.0, 0.2), True)
    assert tw.vz == pytest.approx(0.45)
    # clamped in 3D: 100 mm to the side and 10 mm up is scaled to 50 mm, whose vertical
    # part (4.975 mm) is inside the deadband, so the tip does not move (0.05 m/s
    # unclamped); the sideways 49.75 mm swings it right at 12 x 44.75 mm
    tw = _engaged(max_speed=5.0).update(MS, _at(0.0, 0.1, 0.01), True)
    assert (tw.vx, tw.vz, tw.wy) == (0.0, 0.0, 0.0)
    assert tw.wz == pytest.approx(-12.0 * (0.1 * 0.05 / math.hypot(0.1, 0.01) - 0.005))


def test_the_bucket_goes_where_the_hand_goes():
    """The twist is along ``Aᵀ d`` (the force channel's teleop mapping, under which the
    rendered reaction resists the motion), for both presets."""
    for device in ('forcedimension', 'geomagic_touch'):
        cfg = _cfg(device=device, max_speed=5.0)
        d = (0.011, -0.004, 0.017)
        tw = _engaged(cfg).update(MS, _at(*d), True)
        v = bucket_velocity_from_hand(cfg.axis_map, d)
        cos = (tw.vx * v[0] + tw.vz * v[2]) / (math.hypot(tw.vx, tw.vz) * math.hypot(v[0], v[2]))
        assert cos == pytest.approx(1.0)


def test_clutch_release_sends_one_zero_then_nothing_and_reengaging_reindexes():
    m = _engaged()
    assert m.update(MS, _at(-0.02, 0.0, 0.0), True).vx == pytest.approx(0.15)
    assert m.update(2 * MS, _at(-0.02, 0.0, 0.0), False) == ZERO_TWIST   # released
    assert m.update(3 * MS, _at(-0.02, 0.0, 0.0), False) is None          # then nothing
    # engaged again where the hand is now: that is the new zero
    assert m.update(4 * MS, _at(-0.02, 0.0, 0.0), True) == ZERO_TWIST
    assert m.update(5 * MS, _at(-0.04, 0.0, 0.0), True).vx == pytest.approx(0.15)
    assert m.engagements == 2
    # a stale pose (None) releases as the clutch does
    assert m.update(6 * MS, None, True) == ZERO_TWIST
    assert m.update(7 * MS, None, True) is None


@pytest.mark.parametrize('bad', [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0),
                                 ('a', 0.0, 0.0)])
def test_a_bad_position_is_rejected_and_stops_the_bucket(bad):
    m = _engaged()
    m.update(MS, _at(-0.02, 0.0, 0.0), True)
    with pytest.raises(InputError):
        m.update(2 * MS, bad, True)
    assert not m.engaged
    assert m.release() == ZERO_TWIST   # the stop that was owed
    assert m.release() is None
    idle = BilateralMapping(_cfg())
    with pytest.raises(InputError):
        idle.update(0, bad, True)
    assert idle.release() is None      # nothing was moving: nothing to stop


def test_position_position_by_hand():
    """Scale 20, gain 5/s: 10 mm away from the operator is a target 0.2 m forward; the
    first command is 5 x 0.2 = 1 m/s, the next (after 10 ms of it: 0.01 m done)
    5 x 0.19 = 0.95 m/s, and held there the commands bring the offset to the target."""
    m = _engaged(mode='position', max_speed=5.0)
    p = _at(-0.01, 0.0, 0.0)
    assert m.update(0, p, True).vx == pytest.approx(1.0)
    assert m.update(10 * MS, p, True).vx == pytest.approx(0.95)
    for k in range(2, 300):
        tw = m.update(k * 10 * MS, p, True)
    assert m.offset[0] == pytest.approx(0.2, abs=1e-4) and abs(tw.vx) < 1e-3
    assert tw.vz == 0.0 and m.offset[1] == 0.0
    # saturated: 0.3 m/s at most, and it still arrives
    m = _engaged(mode='position')
    assert m.update(0, p, True).vx == pytest.approx(0.3)
    for k in range(1, 300):
        m.update(k * 10 * MS, p, True)
    assert m.offset[0] == pytest.approx(0.2, abs=1e-4)


def test_position_position_reindexes_at_each_engagement():
    m = _engaged(mode='position')
    for k in range(100):
        m.update(k * 10 * MS, _at(-0.01, 0.0, 0.0), True)
    assert m.update(1010 * MS, _at(-0.01, 0.0, 0.0), False) == ZERO_TWIST
    assert m.offset == (0.0, 0.0)
    assert m.update(1020 * MS, _at(-0.01, 0.0, 0.0), True) == ZERO_TWIST


@pytest.mark.parametrize('changes', [dict(device='generic'),
                                     dict(deadband=0.05, radius=0.05),
                                     dict(gain=0.0), dict(radius=-0.1), dict(mode='both')])
def test_bad_settings_are_refused(changes):
    with pytest.raises(ConfigError):
        _cfg(**changes)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(['rate', 'position']), st.sampled_from(['forcedimension',
                                                               'geomagic_touch']),
       st.lists(st.tuples(*[st.floats(-1e6, 1e6)] * 3), min_size=1, max_size=20),
       st.lists(st.booleans(), min_size=20, max_size=20))
def test_the_twist_is_finite_and_within_the_speed_limit(mode, device, poses, clutch):
    m = BilateralMapping(_cfg(mode=mode, device=device))
    for k, (p, c) in enumerate(zip(poses, clutch)):
        tw = m.update(k * 7 * MS, p, c)
        if tw is not None:
            assert all(np.isfinite(tw)) and math.hypot(tw.vx, tw.vz) <= 0.3 + 1e-12
            assert tw.wy == 0.0 and abs(tw.wz) <= 12.0 * 0.05 + 1e-12  # within the radius
