"""core/config/paramfile.py reads parameter files and -p values as rcl does, and predicts what
rclpy makes of several of them, including the values rcl keeps but rclpy never uses.

Each case is checked against the real rcl/rclpy: a node in a private context, started
with the same ``--ros-args``, and the parameter overrides it was given.
"""
from __future__ import annotations

import itertools
import math

import pytest

from backhoe_dob.core.config import paramfile
from backhoe_dob.core.errors import ConfigError
from rosproc import allocate_domain_id

pytestmark = pytest.mark.ros


def rclpy_overrides(args: list[str], name: str = 'probe', namespace: str = '/') -> dict:
    """What rclpy gives a node started with `args` (after ``--ros-args``)."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(args=['probe', '--ros-args', *args], context=ctx, domain_id=allocate_domain_id())
    try:
        node = rclpy.create_node(name, namespace=namespace, context=ctx,
                                 start_parameter_services=False,
                                 automatically_declare_parameters_from_overrides=False)
        try:
            return {k: p.value for k, p in node._parameter_overrides.items()}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def _plain(value):
    if hasattr(value, 'tolist'):
        value = value.tolist()
    return list(value) if isinstance(value, tuple) else value


def _same(a, b) -> bool:
    a, b = _plain(a), _plain(b)
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


SCALARS = ['true', 'yes', 'Off', 'y', 'N', '1', '-7', '+3', '0x1F', '010', '08', '1_000',
           '1e3', '1.5', '.5', '5.', '-2.5e-3', '.inf', '-.Inf', '.nan', 'inf', 'abc', '~',
           'null', "'1'", '"true"', '1e999', '0.0', '9223372036854775807',
           '9223372036854775808', '[1, 2]', '[1.0, 2.5]', '[a, b]', '[true, false]', '[]']


@pytest.mark.parametrize('text', SCALARS)
def test_a_value_in_a_file_is_typed_as_rcl_types_it(text, tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text(f'/**:\n  ros__parameters:\n    x: {text}\n')
    ours = paramfile.load(path)['/**']['x']
    theirs = rclpy_overrides(['--params-file', str(path)]).get('x')
    if ours == []:
        assert theirs is None  # rcl: an empty list sets nothing
    else:
        assert _same(ours, theirs), (text, ours, theirs)


@pytest.mark.parametrize('text', ['true', '1', '0.5', 'abc', '[1, 2]', '[0.5, 1.5]', '[a, b]',
                                  '1e-3', '0x10'])
def test_a_p_value_is_typed_as_rcl_types_it(text):
    node, name, ours = paramfile.param_argument(f'x:={text}')
    assert (node, name) == ('/**', 'x')
    assert _same(ours, rclpy_overrides(['-p', f'x:={text}'])['x']), text


KINDS = {'bool': 'true', 'int': '1', 'double': '0.5', 'string': 'abc',
         'int_array': '[1, 2]', 'double_array': '[0.5, 1.5]', 'string_array': '[a, b]',
         'empty': '[]'}


@pytest.mark.parametrize('first, second', list(itertools.permutations(KINDS, 2)))
@pytest.mark.parametrize('how', ['file', '-p'])
def test_merge_predicts_what_rclpy_uses_and_reports_what_it_ignores(first, second, how,
                                                                     tmp_path):
    a = tmp_path / 'a.yaml'
    a.write_text(f'/**:\n  ros__parameters:\n    x: {KINDS[first]}\n')
    args = ['--params-file', str(a)]
    sources = [('a.yaml', paramfile.load(a))]
    if how == 'file':
        b = tmp_path / 'b.yaml'
        b.write_text(f'/**:\n  ros__parameters:\n    x: {KINDS[second]}\n')
        args += ['--params-file', str(b)]
        sources.append(('b.yaml', paramfile.load(b)))
    else:
        args += ['-p', f'x:={KINDS[second]}']
        node, name, value = paramfile.param_argument(f'x:={KINDS[second]}')
        sources.append(('-p', {node: {name: value}}))
    merged, ignored = paramfile.merge(sources)
    theirs = rclpy_overrides(args).get('x')
    ours = merged['/**'].get('x')
    assert _same(ours, theirs) or (ours is None and theirs is None), (ours, theirs)
    wanted = rclpy_overrides(args[len(args) - 2:]).get('x')  # the last source alone
    assert bool(ignored) == (not _same(theirs, wanted)), (ignored, theirs, wanted)


def test_blocks_apply_in_the_order_their_node_names_first_appear(tmp_path):
    # the case: the file's controller_node block beat a later -p (a /** value)
    f = tmp_path / 'f.yaml'
    f.write_text('/**:\n  ros__parameters:\n    a: 1\n'
                 'controller_node:\n  ros__parameters:\n    use_dob: true\n')
    args = ['--params-file', str(f), '-p', 'use_dob:=false']
    assert rclpy_overrides(args, 'controller_node')['use_dob'] is True
    merged, _ = paramfile.merge([('f', paramfile.load(f)),
                                 ('-p', {'/**': {'use_dob': False}})])
    assert list(merged) == ['/**', '/controller_node']
    # with every value under /**, the later -p wins: the layout of config/backhoe_dob.yaml
    g = tmp_path / 'g.yaml'
    g.write_text('/**:\n  ros__parameters:\n    use_dob: true\n')
    assert rclpy_overrides(['--params-file', str(g), '-p', 'use_dob:=false'],
                           'controller_node')['use_dob'] is False


@pytest.mark.parametrize('pattern, fqn, match', [
    ('/**', '/controller_node', True), ('/**', '/rig2/controller_node', True),
    ('/*', '/controller_node', True), ('/*', '/rig2/controller_node', False),
    ('/*/controller_node', '/rig2/controller_node', True),
    ('controller_node', '/controller_node', True),
    ('/controller_node', '/rig2/controller_node', False)])
def test_node_names_match_as_rclpy_matches_them(pattern, fqn, match, tmp_path):
    assert paramfile.node_matches(pattern, fqn) is match
    f = tmp_path / 'f.yaml'
    f.write_text(f'{pattern}:\n  ros__parameters:\n    x: 1\n')
    ns, _, name = fqn.rpartition('/')
    got = rclpy_overrides(['--params-file', str(f)], name, ns or '/')
    assert ('x' in got) is match


@pytest.mark.parametrize('text, words', [
    ('/**:\n  ros__parameters:\n    x: [1, 2.5]\n', 'one type'),
    ('/**:\n  ros__parameters:\n    x:\n', 'no value'),
    ('just text\n', 'must map node names'),
    ('/**:\n  x: 1\n', 'no ros__parameters'),
    ('/**:\n  ros__parameters: [1, 2]\n', 'must be a mapping'),
    ('/**: {ros__parameters: {x: [[1]]}}\n', 'only plain values'),
])
def test_files_rcl_refuses_are_refused_in_one_line(text, words, tmp_path):
    f = tmp_path / 'bad.yaml'
    f.write_text(text)
    with pytest.raises(ConfigError, match=words) as info:
        paramfile.load(f)
    assert '\n' not in str(info.value)
