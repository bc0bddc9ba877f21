"""Force-feedback shaping: deadband, map, low-pass, saturation, rate limit, stale ramp."""
from __future__ import annotations

from dataclasses import replace
import math

import numpy as np
import pytest

from backhoe_dob.core.config import PARAMS
from backhoe_dob.core.errors import ConfigError, InputError
from backhoe_dob.core.haptic import (ForceShaper, HapticConfig, JointFeedbackShaper,
                                     validate_params)

MS = 1_000_000
IDENTITY = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]


def _cfg(**changes) -> HapticConfig:
    values = {p.name: p.default for p in PARAMS}
    values.update({f'haptic.{k}': v for k, v in changes.items()})
    return HapticConfig.from_values(values, n_joints=3)


def _plain(**changes) -> HapticConfig:
    """Identity map, unit scale, nothing but what the test switches on."""
    base = dict(axis_map=IDENTITY, scale=1.0, deadband=0.0, cutoff_hz=0.0, rate_limit=0.0,
                max_force=1e3, stale_timeout=0.1, stale_ramp_time=0.2)
    base.update(changes)
    return _cfg(**base)


def _run(shaper, force, t0_ms=0, ms=100, every_ms=1):
    out = []
    for k in range(0, ms + 1, every_ms):
        out.append(shaper.update((t0_ms + k) * MS, force))
    return np.array(out)


def test_defaults_are_valid_and_inside_a_touch_rendering_range():
    cfg = _cfg()
    assert 0 < cfg.max_force < 3.0
    np.testing.assert_array_equal(cfg.axis_map @ [1.0, 0.0, 0.0], [0.0, 0.0, -1.0])
    np.testing.assert_array_equal(cfg.axis_map @ [0.0, 0.0, 1.0], [0.0, 1.0, 0.0])


def test_axis_map_and_scale_map_the_dig_plane_into_the_device_frame():
    shaper = ForceShaper(_plain(scale=0.01, axis_map=[0, 0, 1, 1, 0, 0, 0, 1, 0]))
    f = _run(shaper, (100.0, 0.0, -50.0), ms=2)[-1]
    np.testing.assert_allclose(f, [-0.5, 1.0, 0.0], atol=1e-12)


def test_deadband_renders_nothing_below_and_is_continuous_above():
    shaper = ForceShaper(_plain(deadband=10.0))
    assert np.all(_run(shaper, (6.0, 0.0, 8.0), ms=2)[-1] == 0.0)  # |F| = 10
    shaper = ForceShaper(_plain(deadband=10.0))
    np.testing.assert_allclose(_run(shaper, (0.0, 0.0, 10.5), ms=2)[-1], [0, 0, 0.5],
                               atol=1e-12)


def test_low_pass_step_response_is_first_order_with_the_cutoff():
    fc = 10.0
    shaper = ForceShaper(_plain(cutoff_hz=fc))
    shaper.update(0, (0.0, 0.0, 0.0))
    f = np.array([shaper.update(k * MS, (1.0, 0.0, 0.0))[0] for k in range(1, 101)])
    t = np.arange(1, 101) * 1e-3
    # a sample counts from the previous one on (no added delay): y(t) = 1 - exp(-2π fc t)
    expected = 1.0 - np.exp(-2 * math.pi * fc * t)
    np.testing.assert_allclose(f, expected, atol=1e-12)


def test_low_pass_is_exact_for_uneven_sample_spacing():
    fc = 5.0
    shaper = ForceShaper(_plain(cutoff_hz=fc))
    shaper.update(0, (2.0, 0.0, 0.0))
    times = [3, 4, 11, 30, 31, 70]
    for t in times:
        f = shaper.update(t * MS, (2.0, 0.0, 0.0))
    assert f[0] == pytest.approx(2.0 * (1 - math.exp(-2 * math.pi * fc * 0.070)), abs=1e-12)


def test_saturation_keeps_the_direction():
    shaper = ForceShaper(_plain(max_force=2.0))
    f = _run(shaper, (30.0, 0.0, 40.0), ms=2)[-1]
    np.testing.assert_allclose(f, [1.2, 0.0, 1.6], atol=1e-12)
    assert np.linalg.norm(f) == pytest.approx(2.0)


def test_rate_limit_bounds_every_change():
    shaper = ForceShaper(_plain(rate_limit=40.0, max_force=2.0))
    f = _run(shaper, (0.0, 0.0, 100.0), ms=100)
    steps = np.linalg.norm(np.diff(f, axis=0), axis=1)
    assert steps.max() <= 40.0 * 1e-3 + 1e-12
    # 2 N at 40 N/s: 50 ms, then it holds
    assert f[49][2] == pytest.approx(1.96) and f[60][2] == pytest.approx(2.0)


def test_stale_estimate_ramps_to_zero_within_the_ramp_time_without_a_jump():
    cfg = _plain(stale_timeout=0.05, stale_ramp_time=0.2, rate_limit=1e-6)
    cfg = replace(cfg, rate_limit=0.0)
    shaper = ForceShaper(cfg)
    _run(shaper, (0.0, 0.0, 1.5), ms=20)
    out = [shaper.update(t * MS) for t in range(21, 400)]
    mags = np.linalg.norm(out, axis=1)
    assert np.all(np.abs(np.diff(mags)) <= 1.5 / 0.2 * 1e-3 + 1e-12)  # never a jump
    t_zero = 21 + int(np.argmax(mags == 0.0))
    assert mags[0] == pytest.approx(1.5)  # held while fresh
    assert t_zero <= 20 + 50 + 200 + 1   # stale after 50 ms, zero 200 ms later
    assert np.all(mags[t_zero - 21:] == 0.0)
    assert shaper.stale


def test_force_returns_through_the_rate_limit_after_stale():
    shaper = ForceShaper(_plain(rate_limit=40.0, max_force=2.0, stale_ramp_time=0.0))
    _run(shaper, (0.0, 0.0, 5.0), ms=100)
    for t in range(101, 300):
        shaper.update(t * MS)
    assert np.all(shaper.output == 0.0)
    f = _run(shaper, (0.0, 0.0, 5.0), t0_ms=300, ms=10)
    assert np.linalg.norm(np.diff(f, axis=0), axis=1).max() <= 0.04 + 1e-12
    assert not shaper.stale


@pytest.mark.parametrize('bad', [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (1.0, 2.0),
                                 (2e5, 0.0, 0.0)])
def test_bad_input_is_rejected_and_changes_nothing(bad):
    shaper = ForceShaper(_cfg())
    _run(shaper, (100.0, 0.0, 50.0), ms=20)
    before = shaper.output.copy()
    with pytest.raises(InputError):
        shaper.update(21 * MS, bad)
    np.testing.assert_array_equal(shaper.output, before)
    f = shaper.update(22 * MS)
    assert np.all(np.isfinite(f))


def test_output_is_finite_and_saturated_for_any_finite_input():
    rng = np.random.default_rng(7)
    shaper = ForceShaper(_cfg())
    for k in range(2000):
        F = rng.normal(scale=10 ** rng.uniform(-3, 4.4), size=3) if k % 7 else None
        f = shaper.update(k * MS // 2 + int(rng.integers(0, 3)) * MS, F)
        assert np.all(np.isfinite(f)) and np.linalg.norm(f) <= 2.0 + 1e-12


def test_joint_feedback_is_normalized_and_clipped_per_joint():
    shaper = JointFeedbackShaper(_plain(joint_scale=[100.0, 50.0, 10.0], max_force=2.0))
    g = _run(shaper, (50.0, -100.0, 5.0), ms=2)[-1]
    np.testing.assert_allclose(g, [0.5, -1.0, 0.5], atol=1e-12)
    with pytest.raises(InputError):
        shaper.update(3 * MS, (math.nan, 0.0, 0.0))


@pytest.mark.parametrize('name,value', [('scale', 0.0), ('max_force', -1.0),
                                        ('axis_map', [1.0, 0.0]), ('joint_scale', [1.0, 0.0]),
                                        ('stale_timeout', 0.0), ('cutoff_hz', math.nan),
                                        ('deadband', 2e5)])
def test_invalid_haptic_parameters_raise_config_error(name, value):
    values = {p.name: p.default for p in PARAMS}
    values[f'haptic.{name}'] = value
    with pytest.raises(ConfigError, match='haptic'):
        validate_params(values)
