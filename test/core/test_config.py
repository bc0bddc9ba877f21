"""Configuration: the shipped YAML is the code's defaults, presets load, bad input is named."""
from __future__ import annotations

import numpy as np
import pytest

from backhoe_dob.core.config import (PARAM_BY_NAME, PARAMS, SuiteConfig, config_dir,
                                     load_config, preset_names, read_params_file)
from backhoe_dob.core.errors import ConfigError

PRESETS = ('paper-sim', 'paper-cosim', 'tuned', 'tuned-mismatch')


def test_shipped_parameter_file_equals_the_code_defaults():
    values = read_params_file(config_dir() / 'backhoe_dob.yaml')
    defaults = {p.name: p.default for p in PARAMS}
    assert sorted(set(defaults) - set(values)) == [], 'missing from backhoe_dob.yaml'
    assert sorted(set(values) - set(defaults)) == [], 'not declared in PARAMS'
    differ = {k: (values[k], defaults[k]) for k in defaults if values[k] != defaults[k]}
    assert differ == {}


def test_every_parameter_lives_in_a_known_block_and_is_described():
    nodes = {p.node for p in PARAMS}
    assert '/**' in nodes
    for p in PARAMS:
        assert p.description, p.name
        assert PARAM_BY_NAME[p.name] is p, f'{p.name} declared twice'


def test_shipped_presets_are_the_four_of_the_readme():
    assert set(PRESETS) <= set(preset_names())


@pytest.mark.parametrize('preset, kp, kd, k0', [
    ('paper-sim', 100.0, 20.0, 2.0), ('paper-cosim', 2.0, 0.5, 5.0),
    ('tuned', 900.0, 60.0, 150.0), ('tuned-mismatch', 900.0, 60.0, 150.0)])
def test_each_preset_loads_with_its_gains(preset, kp, kd, k0):
    cfg = load_config(preset=preset)
    assert cfg.kp.tolist() == [kp] * 3 and cfg.kd.tolist() == [kd] * 3
    assert cfg.k0.tolist() == [k0] * 3


def test_mismatch_preset_scales_the_nominal_model_and_adds_noise():
    cfg = load_config(preset='tuned-mismatch')
    assert cfg.nominal_mass_scale.tolist() == [0.9] * 3
    assert cfg.nominal_inertia_scale.tolist() == [0.9] * 3
    assert cfg.position_noise > 0 and cfg.velocity_noise > 0
    assert load_config(preset='tuned').position_noise == 0.0


def test_overrides_apply_after_the_preset():
    cfg = load_config(preset='paper-sim', overrides={'kp': [5.0, 6.0, 7.0]})
    assert cfg.kp.tolist() == [5.0, 6.0, 7.0]
    assert cfg.kd.tolist() == [20.0] * 3


def test_single_value_is_broadcast_to_every_joint():
    assert SuiteConfig.from_values({'kd': 7.0}).kd.tolist() == [7.0] * 3


def test_replace_validates_again():
    cfg = load_config()
    assert cfg.replace(k0=[10.0, 20.0, 30.0]).k0.tolist() == [10.0, 20.0, 30.0]
    with pytest.raises(ConfigError, match='k0'):
        cfg.replace(k0=[-1.0])


@pytest.mark.parametrize('name, value', [
    ('kp', [-1.0, 1.0, 1.0]),
    ('kd', -0.5),
    ('k0', [1.0, 2.0]),
    ('k0', 'fast'),
    ('kp', [1.0, float('nan'), 1.0]),
    ('torque_limit', [0.0, 100.0, 100.0]),
    ('nominal_mass_scale', [0.0]),
    ('nominal_inertia_scale', [1.0, 1.0]),
    ('dt', 0.0),
    ('dt', 1.0),
    ('position_noise', -1e-3),
    ('seed', -1),
    ('seed', 1.5),
    ('use_dob', 'yes'),
    ('integrator', 'euler'),
    ('observer_form', 'eta'),
    ('engine', 'bullet'),
    ('joint_names', ['boom', 'boom', 'bucket']),
    ('locked_joints', 'swing'),
    ('urdf_path', '/nonexistent/backhoe.urdf'),
    ('cycle_waypoints', [1.0, 2.0]),
    ('cycle_times', [0.0, -1.0]),
    ('sample_period', 0.0),
    ('soil.beta', 1.0),
    ('soil.width', 0.0),
    ('soil.k_s', -5.0),
    ('soil.ground_x', [1.0, 0.0]),
])
def test_bad_value_raises_config_error_naming_the_parameter(name, value):
    with pytest.raises(ConfigError) as info:
        SuiteConfig.from_values({name: value})
    assert name in str(info.value)
    assert '\n' not in str(info.value)


def test_unknown_parameter_name_is_named():
    with pytest.raises(ConfigError, match="'kq'"):
        SuiteConfig.from_values({'kq': [1.0]})


def test_unknown_preset_is_named_with_the_known_ones():
    with pytest.raises(ConfigError, match="'paper-real'.*paper-sim"):
        load_config(preset='paper-real')


def test_missing_parameter_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match='not found'):
        load_config(tmp_path / 'absent.yaml')


def write(tmp_path, text: str):
    path = tmp_path / 'params.yaml'
    path.write_text(text)
    return path


def test_unparsable_parameter_file_is_a_config_error(tmp_path):
    path = write(tmp_path, 'controller_node:\n  ros__parameters: [kp: 1\n')
    with pytest.raises(ConfigError, match='cannot parse'):
        load_config(path)


def test_parameter_in_another_nodes_block_is_named(tmp_path):
    path = write(tmp_path, 'controller_node:\n  ros__parameters:\n    k0: [1.0, 1.0, 1.0]\n')
    with pytest.raises(ConfigError, match="'k0' belongs to observer_node"):
        load_config(path)


def test_unknown_parameter_in_a_file_is_named(tmp_path):
    path = write(tmp_path, 'observer_node:\n  ros__parameters:\n    k00: 1.0\n')
    with pytest.raises(ConfigError, match="'k00'"):
        load_config(path)


@pytest.mark.parametrize('text', ['observer_node:\n  k0: [1.0]\n', '- a\n- b\n',
                                  'observer_node:\n  ros__parameters: 5\n'])
def test_block_without_ros_parameters_is_a_config_error(tmp_path, text):
    with pytest.raises(ConfigError):
        load_config(write(tmp_path, text))


def test_parameter_file_values_are_used(tmp_path):
    path = write(tmp_path, '/**:\n  ros__parameters:\n    dt: 0.002\n'
                           'observer_node:\n  ros__parameters:\n    k0: [30.0]\n'
                           'plant_node:\n  ros__parameters:\n    soil:\n      beta: 0.3\n')
    cfg = load_config(path)
    assert cfg.dt == 0.002 and cfg.k0.tolist() == [30.0] * 3 and cfg.soil.beta == 0.3
    assert np.array_equal(cfg.kp, load_config().kp)  # the rest are the defaults


def test_a_yaml_boolean_is_the_choice_it_was_written_as(tmp_path):
    """YAML 1.1 reads `off` as false (and rcl reads every value as YAML, `-p x:=off` and
    `ros2 param set` too): a choice parameter with `off` among its choices takes it as that
    word; one without refuses it, naming the parameter."""
    path = write(tmp_path, 'haptic_bridge_node:\n  ros__parameters:\n'
                           '    haptic.passivity: off\n    haptic.bilateral: off\n')
    cfg = load_config(path)
    assert cfg.values['haptic.passivity'] == 'off' and cfg.values['haptic.bilateral'] == 'off'
    assert SuiteConfig.from_values({'haptic.passivity': False}).values['haptic.passivity'] \
        == 'off'
    with pytest.raises(ConfigError, match='haptic.passivity'):
        SuiteConfig.from_values({'haptic.passivity': True})   # no `on` among its choices
    with pytest.raises(ConfigError, match='integrator'):
        SuiteConfig.from_values({'integrator': False})


def test_run_duration_defaults_to_the_cycle_plus_settle_time():
    cfg = load_config()
    assert cfg.run_duration == pytest.approx(cfg.cycle_times[-1] + cfg.settle_time)
    assert cfg.replace(duration=1.25).run_duration == 1.25
