"""Node parameters the way a ROS user types them: files, overrides, presets, types, dumps.

Real node processes (as ``ros2 run`` starts them) and a client that talks to their
parameter services; ``test_ros2_cli.py`` repeats the essentials with the real CLI.
"""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from backhoe_dob.core.config import config_dir, node_params
from rosproc import REPO_ROOT

pytestmark = pytest.mark.ros

SHIPPED = str(REPO_ROOT / 'config' / 'backhoe_dob.yaml')


def _up(client, name: str, timeout: float = 60.0) -> None:
    """Until one node named `name` is on the test's domain. Two answer parameter requests
    in turn (measured: 10 get_parameters of two recorder_nodes, 3 answered by the other):
    the recorder's dump test, whose bag_path tells its node from any other, failed so when
    another pytest session ran the same tests on the same domain ids (rosproc's blocks now
    keep sessions apart)."""
    assert client.spin_until(lambda: client.node.get_node_names().count(name) == 1, timeout), \
        f'not one {name} on the domain: {client.node.get_node_names()}'


def _controller(ros_procs, ros_client, *args: str, name: str = 'controller_node'):
    proc = ros_procs.start_module('backhoe_dob.nodes.controller_node', '--ros-args', *args,
                                  name=name)
    _up(ros_client, 'controller_node')
    return proc


def test_overrides_after_the_shipped_file_win(ros_procs, ros_client):
    # the README's example, which used to leave use_dob true
    _controller(ros_procs, ros_client, '--params-file', SHIPPED, '-p', 'use_dob:=false',
                '-p', 'kp:=[400.0,400.0,400.0]')
    use_dob, kp, kd = ros_client.get_parameters('/controller_node', ['use_dob', 'kp', 'kd'])
    assert use_dob is False and list(kp) == [400.0] * 3 and list(kd) == [60.0]  # the file's


def test_replay_node_takes_its_bag_from_an_override(ros_procs):
    p = ros_procs.start_module(
        'backhoe_dob.nodes.replay_node', '--ros-args', '--params-file', SHIPPED,
        '-p', f'bag:={REPO_ROOT / "bags" / "sample_dig"}', '-p', 'exit_when_done:=true',
        '-p', 'rate:=20.0', '-p', 'start_delay:=0.0', name='replay')
    assert p.wait(120) == 0, p.output()
    assert 'needs the parameter bag' not in p.stderr()


def test_a_p_override_beats_the_preset_and_the_preset_beats_a_file(ros_procs, ros_client,
                                                                   tmp_path):
    mine = tmp_path / 'mine.yaml'
    mine.write_text('/**:\n  ros__parameters:\n    kp: [7.0, 7.0, 7.0]\n'
                    '    kd: [7.0, 7.0, 7.0]\n')
    _controller(ros_procs, ros_client, '--params-file', SHIPPED, '--params-file', str(mine),
                '-p', 'preset:=paper-sim', '-p', 'kd:=[5.0,5.0,5.0]')
    kp, kd, preset = ros_client.get_parameters('/controller_node', ['kp', 'kd', 'preset'])
    assert preset == 'paper-sim'
    assert list(kp) == [100.0] * 3  # the preset's, over the file's 7
    assert list(kd) == [5.0] * 3    # the -p, over the preset's 20


def test_read_only_preset_values_are_what_the_node_reports(ros_procs, ros_client):
    ros_procs.start_module('backhoe_dob.nodes.plant_node', '--ros-args', '-p',
                           'preset:=tuned-mismatch', name='plant')
    _up(ros_client, 'plant_node')
    noise, mass = ros_client.get_parameters('/plant_node', ['position_noise',
                                                            'nominal_mass_scale'])
    assert noise == 1e-4 and list(mass) == [0.9]


def test_integer_literals_are_doubles_and_other_types_are_refused(ros_procs, ros_client,
                                                                  tmp_path):
    ints = tmp_path / 'ints.yaml'
    ints.write_text('/**:\n  ros__parameters:\n    kp: [900, 900, 900]\n'
                    '    estimate_timeout: 1\n')
    _controller(ros_procs, ros_client, '--params-file', SHIPPED, '--params-file', str(ints))
    kp, timeout, limit = ros_client.get_parameters('/controller_node',
                                                   ['kp', 'estimate_timeout', 'torque_limit'])
    assert list(kp) == [900.0] * 3 and all(isinstance(x, float) for x in kp)
    assert timeout == 1.0 and isinstance(timeout, float)
    assert list(limit) == []  # a typed empty array, not "not set"
    (text,) = ros_client.set_parameters('/controller_node', {'kp': 'fast'})
    assert not text.successful and 'wrong parameter type' in text.reason.lower()
    # one number where one per joint is meant is that number for every joint
    (scalar,) = ros_client.set_parameters('/controller_node', {'kp': 7.0})
    assert scalar.successful, scalar.reason
    (kp,) = ros_client.get_parameters('/controller_node', ['kp'])
    assert list(kp) == [7.0]
    (ints_set,) = ros_client.set_parameters('/controller_node', {'kp': [5, 5, 5]})
    assert ints_set.successful, ints_set.reason
    (empty,) = ros_client.set_parameters('/controller_node', {'torque_limit': []})
    assert empty.successful, empty.reason
    kp, limit = ros_client.get_parameters('/controller_node', ['kp', 'torque_limit'])
    assert list(kp) == [5.0] * 3 and list(limit) == []


READY = {'controller_node': 'controller ready', 'recorder_node': 'recording',
         'plant_node': 'plant ready'}


def _dump(client, fqn: str, names: list[str]) -> str:
    """What ``ros2 param dump`` writes: ``{node: {ros__parameters: {...}}}`` (its code:
    ros2param/verb/dump.py), values as plain lists."""
    values = client.get_parameters(fqn, names)
    params = {n: (list(v) if hasattr(v, '__len__') and not isinstance(v, str) else v)
              for n, v in zip(names, values)}
    return yaml.dump({fqn: {'ros__parameters': params}}, default_flow_style=False)


@pytest.mark.parametrize('node', ['controller_node', 'recorder_node', 'plant_node'])
def test_a_dump_loads_back_with_the_same_values(node, ros_procs, ros_client, tmp_path):
    names = [s.name for s in node_params(node)]
    extra = ['-p', f'bag_path:={tmp_path / "bag"}'] if node == 'recorder_node' else []
    p = ros_procs.start_module(f'backhoe_dob.nodes.{node}', '--ros-args', *extra, name=node)
    _up(ros_client, node)
    text = _dump(ros_client, f'/{node}', names)
    assert 'null' not in text  # torque_limit: null used to make the dump unloadable
    before = ros_client.get_parameters(f'/{node}', names)
    p.stop()
    dump = tmp_path / 'dump.yaml'
    dump.write_text(text.replace(str(tmp_path / 'bag'), str(tmp_path / 'bag2')))
    again = ros_procs.start_module(f'backhoe_dob.nodes.{node}', '--ros-args', '--params-file',
                                   SHIPPED, '--params-file', str(dump), name=f'{node}-again')
    again.wait_for_line(READY[node], timeout=60, stream='any')
    _up(ros_client, node)  # the stopped one gone, the new one there
    after = ros_client.get_parameters(f'/{node}', names)
    for name, a, b in zip(names, before, after):
        if name == 'bag_path':
            assert b == str(tmp_path / 'bag2')
            continue
        assert (list(a) if hasattr(a, '__len__') and not isinstance(a, str) else a) == \
            (list(b) if hasattr(b, '__len__') and not isinstance(b, str) else b), name
    assert again.returncode is None


def test_a_wrongly_typed_value_in_a_second_file_stops_the_node(ros_procs, tmp_path):
    second = tmp_path / 'second.yaml'
    second.write_text('/**:\n  ros__parameters:\n    use_dob: "yes"\n')
    p = ros_procs.start_module('backhoe_dob.nodes.controller_node', '--ros-args',
                               '--params-file', SHIPPED, '--params-file', str(second))
    assert p.wait(60) == 2, p.output()
    lines = [ln for ln in p.stderr().splitlines() if ln.strip()]
    assert len(lines) == 1 and 'use_dob' in lines[0] and 'second.yaml' in lines[0] \
        and 'backhoe_dob.yaml' in lines[0], p.output()


def test_descriptors_carry_type_range_constraints_and_read_only(ros_procs, ros_client):
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import DescribeParameters

    ros_procs.start_module('backhoe_dob.nodes.plant_node', name='plant')
    _up(ros_client, 'plant_node')
    names = [s.name for s in node_params('plant_node')]
    response = ros_client.call(DescribeParameters, '/plant_node/describe_parameters',
                               DescribeParameters.Request(names=names))
    got = {d.name: d for d in response.descriptors}
    assert set(got) == set(names)
    for spec in node_params('plant_node'):
        d = got[spec.name]
        assert d.read_only == spec.read_only and not d.dynamic_typing, spec.name
        assert d.description == spec.description
    assert got['soil.k_s'].read_only and not got['command_timeout'].read_only
    assert got['soil.ground_x'].type == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert got['soil.beta'].floating_point_range[0].to_value == 0.5
    assert 'lockstep' in got['mode'].additional_constraints
    assert 'strictly increasing' in got['soil.ground_x'].additional_constraints


def test_the_shipped_file_keeps_every_value_under_one_wildcard_block():
    doc = yaml.safe_load(Path(config_dir() / 'backhoe_dob.yaml').read_text())
    assert list(doc) == ['/**']
    for preset in (config_dir() / 'presets').glob('*.yaml'):
        assert list(yaml.safe_load(preset.read_text())) == ['/**'], preset.name
