"""Force-feedback shaping: deadband, map, low-pass, saturation, rate limit, stale ramp."""
from __future__ import annotations

from dataclasses import replace
import math

from hypothesis import HealthCheck, given, settings, strategies as st
import numpy as np
import pytest

from backhoe_dob.core.config import PARAMS, SuiteConfig, load_config
from backhoe_dob.core.errors import ConfigError, InputError
from backhoe_dob.core.operator.haptic import (SHIPPED_AXIS_MAPS, TOUCH_AXIS_MAP, ForceShaper,
                                              HapticConfig, JointFeedbackShaper,
                                              bucket_velocity_from_hand)
from backhoe_dob.core.sim.teleop_dig import teleop_dig
from backhoe_dob.core.model.soil import SoilModel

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
    # the reaction, -s A F: A F = (-50, 100, 0)
    np.testing.assert_allclose(f, [0.5, -1.0, 0.0], atol=1e-12)


def test_deadband_renders_nothing_below_and_is_continuous_above():
    shaper = ForceShaper(_plain(deadband=10.0))
    assert np.all(_run(shaper, (6.0, 0.0, 8.0), ms=2)[-1] == 0.0)  # |F| = 10
    shaper = ForceShaper(_plain(deadband=10.0))
    np.testing.assert_allclose(_run(shaper, (0.0, 0.0, 10.5), ms=2)[-1], [0, 0, -0.5],
                               atol=1e-12)


def test_low_pass_step_response_is_first_order_with_the_cutoff():
    fc = 10.0
    shaper = ForceShaper(_plain(cutoff_hz=fc))
    shaper.update(0, (0.0, 0.0, 0.0))
    # the rendered reaction of +1 N is -1 N: follow its magnitude
    f = -np.array([shaper.update(k * MS, (1.0, 0.0, 0.0))[0] for k in range(1, 101)])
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
    assert f[0] == pytest.approx(-2.0 * (1 - math.exp(-2 * math.pi * fc * 0.070)), abs=1e-12)


def test_saturation_keeps_the_direction():
    shaper = ForceShaper(_plain(max_force=2.0))
    f = _run(shaper, (30.0, 0.0, 40.0), ms=2)[-1]
    np.testing.assert_allclose(f, [-1.2, 0.0, -1.6], atol=1e-12)
    assert np.linalg.norm(f) == pytest.approx(2.0)


def test_rate_limit_bounds_every_change():
    shaper = ForceShaper(_plain(rate_limit=40.0, max_force=2.0))
    f = _run(shaper, (0.0, 0.0, 100.0), ms=100)
    steps = np.linalg.norm(np.diff(f, axis=0), axis=1)
    assert steps.max() <= 40.0 * 1e-3 + 1e-12
    # 2 N at 40 N/s: 50 ms, then it holds
    assert f[49][2] == pytest.approx(-1.96) and f[60][2] == pytest.approx(-2.0)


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


def test_joint_feedback_is_the_normalized_reaction_clipped_per_joint():
    shaper = JointFeedbackShaper(_plain(joint_scale=[100.0, 50.0, 10.0], max_force=2.0))
    g = _run(shaper, (50.0, -100.0, 5.0), ms=2)[-1]
    np.testing.assert_allclose(g, [-0.5, 1.0, -0.5], atol=1e-12)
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
        HapticConfig.from_values(values, n_joints=3)
    with pytest.raises(ConfigError, match='haptic'):  # the table's own rules, everywhere
        SuiteConfig.from_values({f'haptic.{name}': value})


# -- passivity: the rendered force resists the hand that drives the dig ---------------------
#: Soil loads over the documented ranges (and well beyond the defaults).
SOILS = st.fixed_dictionaries({
    'soil.k_p': st.floats(0.5, 2.0), 'soil.k_s': st.floats(50.0, 5000.0),
    'soil.eps': st.floats(50.0, 5000.0), 'soil.mu': st.floats(0.0, 0.5),
    'soil.pressure_force': st.floats(0.0, 50.0), 'soil.beta': st.floats(0.1, 0.45)})
#: Teleop twists: tip velocity in the dig plane [m/s], curl rate [rad/s].
TWISTS = st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.8, 0.8)).filter(
    lambda tw: math.hypot(tw[0], tw[1]) > 0.02)


def _hand_velocity(A, vx: float, vz: float) -> np.ndarray:
    """The hand velocity whose teleop mapping is the twist's tip velocity (A a rotation)."""
    v_hand = np.asarray(A, dtype=float).reshape(3, 3) @ [vx, 0.0, vz]
    np.testing.assert_allclose(bucket_velocity_from_hand(A, v_hand), [vx, 0.0, vz],
                               atol=1e-12)  # the bucket goes where the hand goes
    return v_hand


def test_dragging_towards_the_machine_pushes_the_hand_back_not_along():
    """The issue's case: a drag towards the machine (F̂x = -67 N, the bucket's force on the
    soil) with the Touch map.  The hand moves towards the operator (+z) to drag; the device
    must push it away (-z), by 0.02 (67 - 5) = 1.24 N."""
    shaper = ForceShaper(_cfg(cutoff_hz=0.0, rate_limit=0.0))
    f = _run(shaper, (-67.0, 0.0, 0.0), ms=2)[-1]
    v_hand = _hand_velocity(TOUCH_AXIS_MAP, -0.2, 0.0)
    assert v_hand[2] > 0  # towards the operator
    np.testing.assert_allclose(f, [0.0, 0.0, -0.02 * (67.0 - 5.0)], atol=1e-12)
    assert f @ v_hand < 0


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(sorted(SHIPPED_AXIS_MAPS)), twist=TWISTS, soil=SOILS,
       loads=st.lists(st.tuples(st.floats(0.0, 0.5), st.floats(0.0, 0.1),
                                st.integers(1, 20)), min_size=1, max_size=40))
def test_rendered_force_never_pushes_the_hand_for_any_shipped_axis_map(name, twist, soil,
                                                                        loads):
    """Open loop, every stage of the shaping: the tip moves as the hand commands, through
    soil of any depth, fill and parameters; every output sample takes power from the hand."""
    A = SHIPPED_AXIS_MAPS[name]
    v_hand = _hand_velocity(A, twist[0], twist[1])
    soil_model = SoilModel(load_config(overrides=soil).soil)
    shaper = ForceShaper(_cfg(axis_map=list(A)))
    t_ms = 0
    for depth, fill, gap_ms in loads:
        Fx, Fz, _, _ = soil_model.load_at_depth(max(depth, 1e-6), twist[0], twist[1], fill)
        t_ms += gap_ms
        f = shaper.update(t_ms * MS, (Fx, 0.0, Fz))
        assert f @ v_hand <= 1e-12, (f, v_hand)


@settings(max_examples=200, deadline=None)
@given(A=st.lists(st.floats(-2.0, 2.0), min_size=9, max_size=9).filter(any),
       v_hand=st.tuples(*[st.floats(-0.5, 0.5)] * 3), soil=SOILS,
       depth=st.floats(0.001, 0.5), fill=st.floats(0.0, 0.1))
def test_the_transpose_mapping_makes_any_axis_map_passive(A, v_hand, soil, depth, fill):
    """The convention does not depend on A being a rotation: v_b = Aᵀ v_hand, f = -s A F."""
    v_b = bucket_velocity_from_hand(A, v_hand)
    Fx, Fz, _, _ = SoilModel(load_config(overrides=soil).soil).load_at_depth(
        depth, v_b[0], v_b[2], fill)
    shaper = ForceShaper(_cfg(axis_map=A, max_force=1e3))
    f = _run(shaper, (Fx, 0.0, Fz), ms=200, every_ms=5)
    assert np.all(f @ np.asarray(v_hand) <= 1e-9 * max(1.0, np.abs(f).max()))


#: A drag pose in the soil (tip 15 cm deep), clear of the teleop workspace and joint limits
#: for half a second at full speed.
DIG_START = (1.5, -0.15, -2.618)


def _teleop_dig(twist, soil, seconds=0.5, guard=True, preset=None):
    """:func:`teleop_dig` from DIG_START: (tip reference rate, rendered f, true load F)."""
    cfg = load_config(preset=preset, overrides=soil)
    for step in teleop_dig(cfg, twist, DIG_START, seconds, guard=guard):
        yield step.tip_rate, step.f, step.F


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(twist=TWISTS, soil=SOILS, preset=st.sampled_from([None, 'tuned-mismatch']))
def test_while_digging_under_teleop_the_device_takes_power_from_the_hand(twist, soil, preset):
    """Closed loop, the estimate (not the true load) rendered, with an exact model or one
    10 % light with encoder noise: F_device · v_hand <= 0 at every step of a teleop dig, for
    every shipped axis map."""
    u = np.array(twist[:2])
    steps = list(_teleop_dig(twist, soil, preset=preset))
    for name, A in SHIPPED_AXIS_MAPS.items():
        v_hand = _hand_velocity(A, *u)
        for sd, f, _ in steps:
            # precondition: no limit turned the motion away from the command
            assert abs(sd[0] * u[1] - sd[1] * u[0]) <= 1e-9 * np.linalg.norm(u), (sd, u)
            assert f @ v_hand <= 1e-12, (name, f, v_hand)


def test_a_teleop_drag_is_felt_as_resistance():
    """Not vacuous: a drag towards the machine through the default soil renders a force
    that the hand feels, against its motion."""
    u = (-0.3, -0.05, 0.0)
    steps = list(_teleop_dig(u, {}, seconds=0.6))
    v_hand = _hand_velocity(TOUCH_AXIS_MAP, u[0], u[1])
    power = np.array([f @ v_hand for _, f, _ in steps])
    f_end = steps[-1][1]
    assert np.linalg.norm(steps[-1][2]) > 30.0      # the soil loads the bucket
    assert np.linalg.norm(f_end) > 0.3 and power.max() <= 0.0 and power[-1] < -0.05


def test_the_guard_drops_only_the_part_that_would_push_along_the_commanded_motion():
    cfg = _plain(axis_map=list(TOUCH_AXIS_MAP))
    F = (-40.0, 0.0, 30.0)  # back and up: opposes a command that goes forward
    free = _run(ForceShaper(cfg), F, ms=2)[-1]
    shaper = ForceShaper(cfg)
    for k in range(3):
        guarded = shaper.update(k * MS, F, motion=(0.2, 0.0, 0.0))
    np.testing.assert_allclose(free, [0.0, -30.0, -40.0], atol=1e-12)     # -A F
    np.testing.assert_allclose(guarded, [0.0, -30.0, 0.0], atol=1e-12)    # x part dropped
    for motion in ((-0.2, 0.0, 0.0), (0.0, 0.0, 0.0)):  # resisting, or no motion: as it is
        shaper = ForceShaper(cfg)
        f = [shaper.update(k * MS, F, motion=motion) for k in range(3)][-1]
        np.testing.assert_allclose(f, free, atol=1e-12)
    with pytest.raises(InputError):
        shaper.update(4 * MS, F, motion=(math.nan, 0.0, 0.0))


#: Measured with the test below: a hard cut (k_p k_s = 7600 N/m²) started back and down.
HARD_CUT = ((-0.112, -0.112, 0.123),
            {'soil.k_p': 1.96, 'soil.k_s': 3885.0, 'soil.eps': 3966.0, 'soil.mu': 0.38,
             'soil.pressure_force': 29.8, 'soil.beta': 0.42})


def test_without_the_guard_the_start_of_a_hard_cut_pushes_the_hand():
    """Why the guard is there: the load step deflects the bucket off its command for a few
    milliseconds, the estimate follows the deflection, and its reaction pushes the hand
    (more than a third of the force along the hand's motion).  Guarded, never."""
    twist, soil = HARD_CUT
    v_hand = _hand_velocity(TOUCH_AXIS_MAP, twist[0], twist[1])
    for guard in (False, True):
        ratios = [f @ v_hand / (np.linalg.norm(f) * np.linalg.norm(v_hand))
                  for _, f, _ in _teleop_dig(twist, soil, seconds=0.1, guard=guard)
                  if np.linalg.norm(f) > 0]
        assert (max(ratios) > 0.3) if not guard else (max(ratios) <= 0.0), (guard, max(ratios))
