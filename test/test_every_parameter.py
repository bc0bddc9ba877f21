"""The whole parameter table walked through simulate, run and sweep: every value a user gives
reaches what the command runs, or the command refuses it with one line naming it and saying
why — never accepted and then ignored.

For each parameter a valid value other than its default is given with ``--set`` (or in a
sweep's ``base.set``).  Accepted means: the command's configuration holds it, a node started
on the parameter file ``run`` writes declares it with that value (an rclpy node in this
process reading that file, as the real nodes do), and the recorder's settings reach the
bag writer.  And the outcome must agree with the table: accepted exactly when the command
runs something that reads the parameter (:func:`backhoe_dob.core.config.not_read`).
"""
from __future__ import annotations

import itertools
import os
from pathlib import Path

import pytest

from backhoe_dob.cli import build_parser
from backhoe_dob.commands.run import params_yaml, recorded_topics, run_config
from backhoe_dob.commands.simulate import simulate_config
from backhoe_dob.core.config import PARAM_BY_NAME, PARAMS, ConfigError, config_dir, not_read
from backhoe_dob.core.config.spec import JOINT, JOINT_OR_EMPTY, RELATIONS, check
from backhoe_dob.sweep.spec import SpecError, parse_spec, yaml_value

from .conftest import REPO_ROOT

#: Values a generic rule cannot make up (names, paths, topics, joints).
GIVEN = {
    'preset': 'paper-sim',
    'joint_names': ['swing', 'boom', 'stick', 'bucket'],
    'urdf_path': str(config_dir() / 'backhoe.urdf'),
    'locked_joints': ['swing', 'boom'],
    'cycle_waypoints': [x + 0.001 for x in PARAMS[[p.name for p in PARAMS].index(
        'cycle_waypoints')].default],
    'command_controller': 'my_effort_controller',
    'command_joints': ['bucket', 'stick', 'boom'],
    'joint_commands_topic': 'my_joint_commands',
    'bag_path': '/tmp/backhoe-test-bag-path',
    'record_topics': ['joint_states', 'reference_trajectory', 'disturbance_estimate',
                      'disturbance_true', 'clock'],
    'bag': '/tmp/backhoe-test-bag',
    'replay_topics': ['joint_states'],
    'remap': ['joint_states:=replayed_states'],
    'cpu_affinity': [0],
    'haptic.frame_id': 'device',
    'frontend.host': 'localhost',
    'frontend.port': 9000,
    # bounded by another value (a relation): thinner than the bore, below the relief
    'hydraulics.rod': [0.03, 0.025, 0.025],
    'hydraulics.supply_pressure': 18.0e6,
    'initial_pose': [1.5, 0.6, -2.0],
}
#: What a value needs to be read: the settings the table's `when` names, and those a
#: relation asks for (forward_command needs realtime, bilateral teleop a device preset).
NEEDS = {'command_interface': {'mode': 'realtime'},
         'command_controller': {'mode': 'realtime'}, 'command_joints': {'mode': 'realtime'},
         'joint_commands_topic': {'mode': 'realtime'},
         'haptic.bilateral': {'haptic.device': 'forcedimension'}}


def alternative(spec):
    """A valid value of `spec` other than its default."""
    if spec.name in GIVEN:
        return GIVEN[spec.name]
    d = spec.default
    if spec.choices:
        return next(c for c in spec.choices if c != d)
    if spec.kind == 'bool':
        return not d
    if spec.kind in ('integer', 'double'):
        lo, hi = spec.lo, spec.hi
        cands = [d * 2, d + 1, d / 2, d - 1]
        if lo is not None and hi is not None:
            cands.append((lo + hi) / 2)
        for x in cands:
            x = int(x) if spec.kind == 'integer' else float(x)
            try:
                if x != d and check(spec, x) == x:
                    return x
            except ConfigError:
                pass
        raise AssertionError(f'no alternative for {spec.name}')
    if spec.length in (JOINT, JOINT_OR_EMPTY):
        return [1000.0] if not d else [d[0] * 0.5 + 0.25]
    return [x * 1.1 + 0.05 for x in d]  # fixed length, ordered pairs and increasing keep


def context(spec) -> dict:
    """The settings under which `spec` is read."""
    ctx = dict(NEEDS.get(spec.name, {}))
    if spec.when is not None:
        ctx[spec.when[0]] = spec.when[1]
        ctx.update(NEEDS.get(spec.when[0], {}))
    return ctx


def parse(*argv: str):
    return build_parser().parse_args(list(argv))


def sets(values: dict) -> list[str]:
    return [x for k, v in values.items() for x in ('--set', f'{k}={yaml_value(v)}')]


PARAMETERS = [p for p in PARAMS]


def refusal(exc: ConfigError, spec, given: dict) -> str:
    """The line refusing `spec` among one line per refused value (all of them given)."""
    lines = exc.lines()
    assert all(any(f'{k}' in line for k in given) for line in lines), lines
    mine = [line for line in lines if spec.name in line]
    assert mine, lines
    return mine[0]


@pytest.mark.parametrize('spec', PARAMETERS, ids=lambda s: s.name)
def test_simulate_uses_or_refuses_every_parameter(spec, tmp_path):
    value = alternative(spec)
    for bag, ctx in itertools.product((False, True), ({}, context(spec))):
        argv = ['simulate', *sets(ctx), *sets({spec.name: value})]
        if bag:
            argv += ['--bag', str(tmp_path / 'bag')]
        readers = {'offline', 'recorder'} if bag else {'offline'}
        try:
            cfg = simulate_config(parse(*argv))
        except ConfigError as exc:
            line = refusal(exc, spec, {**ctx, spec.name: value})
            assert spec.name == 'bag_path' or (spec.reader == 'recorder' and not bag) or \
                not_read(spec, readers, {**_defaults(), **ctx}), \
                f'simulate refused {spec.name} it reads: {line}'
            continue
        assert not not_read(spec, readers, cfg.values), f'simulate accepted {spec.name}'
        assert cfg.values[spec.name] == check(spec, value)


def broken_relation(spec, values: dict) -> bool:
    """A rule between `spec` and another parameter that `values` break."""
    typed = {p.name: check(p, values[p.name]) for p in PARAMS}
    return any(spec.name in rel.names and not rel.test(typed) for rel in RELATIONS)


def _defaults() -> dict:
    return {p.name: p.default for p in PARAMS}


@pytest.fixture(scope='module')
def rcl_context():
    """An rclpy context of its own (no traffic: nodes here only declare parameters)."""
    import rclpy
    from rosproc import allocate_domain_id
    os.environ['ROS_DOMAIN_ID'] = str(allocate_domain_id())
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx)
    yield ctx
    rclpy.shutdown(context=ctx)


def declared(ctx, node_name: str, params_file: Path) -> dict:
    """What a node named `node_name` declares from `params_file` (NodeParameters)."""
    from rclpy.node import Node

    from backhoe_dob.nodes.params import NodeParameters
    node = Node(node_name, context=ctx, cli_args=['--ros-args', '--params-file',
                                                  str(params_file)],
                start_parameter_services=False)
    try:
        return dict(NodeParameters(node, node_name).config.values)
    finally:
        node.destroy_node()


NODE_OF_READER = {'offline': 'plant_node', 'nodes': 'plant_node', 'realtime': 'plant_node',
                  'haptic': 'haptic_bridge_node'}


@pytest.mark.ros
@pytest.mark.parametrize('spec', PARAMETERS, ids=lambda s: s.name)
def test_run_hands_every_parameter_to_its_node_or_refuses_it(spec, tmp_path, rcl_context):
    value = alternative(spec)
    for haptic, ctx in itertools.product((False, True), ({}, context(spec))):
        argv = ['run', *sets(ctx), *sets({spec.name: value})] + ['--haptic'] * haptic
        try:
            cfg = run_config(parse(*argv))
        except ConfigError as exc:
            line = refusal(exc, spec, {**ctx, spec.name: value})
            readers = {'offline', 'nodes', 'recorder', *(['haptic'] * haptic),
                       *(['realtime'] if {**_defaults(), **ctx}['mode'] == 'realtime'
                         else [])}
            values = {**_defaults(), **ctx, spec.name: value}
            assert spec.name in ('bag_path', 'exit_when_done', 'start_gate',
                                 'wait_for_subscribers') or not_read(spec, readers, values) \
                or broken_relation(spec, values), f'run refused {spec.name} it reads: {line}'
            continue
        target, typed = spec, check(spec, value)
        if spec.name == 'preset':  # applied: the nodes get the preset's values
            target, typed = PARAM_BY_NAME['kp'], [100.0] * 3  # paper-sim's
            assert cfg.preset == value
        assert cfg.values[target.name] == typed
        if target.reader == 'recorder':
            from backhoe_dob.bag.options import bag_options
            got = {**bag_options(cfg.values), 'record_topics': recorded_topics(
                parse(*argv), cfg)}
            key = {'flush_period': 'flush_period_s'}.get(target.name, target.name)
            assert got[key] == typed
            continue
        node = target.node if target.node != '/**' else NODE_OF_READER[target.reader]
        import yaml
        params = tmp_path / f'params-{haptic}-{len(ctx)}.yaml'
        params.write_text(yaml.safe_dump(params_yaml(cfg), sort_keys=False))
        assert declared(rcl_context, node, params)[target.name] == typed, \
            f'{node} did not get {target.name}'


@pytest.mark.parametrize('spec', PARAMETERS, ids=lambda s: s.name)
def test_a_sweep_varies_or_refuses_every_parameter(spec, tmp_path):
    value = alternative(spec)
    if spec.name == 'preset':
        return  # a sweep's preset is base.preset (tested in test/sweep)
    ctx = context(spec)
    for extra in ({}, ctx):
        raw = {'base': {'set': {**extra, spec.name: value}}}
        try:
            sweep = parse_spec(raw, path=tmp_path / 'spec.yaml')
            runs = sweep.runs()
        except SpecError as exc:
            assert '\n' not in str(exc), str(exc)
            named = [k for k in (spec.name, *extra) if k in str(exc)]
            assert named, str(exc)
            assert spec.no_sweep or not_read(spec, {'offline'}, {**_defaults(), **extra}) \
                or named[0] in extra, f'sweep refused {spec.name}: {exc}'
            continue
        assert not spec.no_sweep and spec.reader == 'offline', f'sweep took {spec.name}'
        assert runs[0].values[spec.name] == check(spec, value) or \
            check(spec, runs[0].values[spec.name]) == check(spec, value)


def test_run_writes_the_bag_the_recorder_settings_ask_for(tmp_path):
    """The issue's case: ``--set compression=zstd`` and a split by duration and by size
    reach the bag run records (they were ignored: the --compression default won)."""
    import subprocess
    import sys

    from mcap.reader import make_reader

    from rosproc import allocate_domain_id, ros_env
    bag = tmp_path / 'bag'
    r = subprocess.run([sys.executable, '-m', 'backhoe_dob.cli', 'run', '--duration', '0.6',
                        '--bag', str(bag), '--json', '--set', 'compression=zstd',
                        '--set', 'max_bag_size=200000', '--set', 'max_bag_duration=0.4'],
                       env=ros_env(allocate_domain_id()), cwd=REPO_ROOT, capture_output=True,
                       text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    files = sorted(bag.glob('*.mcap'))
    assert len(files) >= 2, files
    for f in files:
        with open(f, 'rb') as fh:
            summary = make_reader(fh).get_summary()
        assert {c.compression for c in summary.chunk_indexes} == {'zstd'}, f
