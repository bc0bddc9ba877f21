"""Run-time parameter sets with wrong types, lengths, signs and ranges, for each node.

Each one must be refused with a reason, and a refused set must change nothing: the values
read back through ``get_parameters`` are the old ones, and the node did not reconfigure
(its log has no new "gains now" / "dig cycle published" line).  A multi-parameter set with
one bad value is refused as a whole by ``set_parameters_atomically``; through
``set_parameters`` (one result per value, as rclpy defines it) the good values are applied
and only those.  ``test/nodes/test_graph.py`` covers bad parameter files and one bad gain.
"""
from __future__ import annotations

import math

import pytest

from rosproc import ProcessSet  # noqa: I100 - on sys.path via test.faults

from . import FaultClient

pytestmark = pytest.mark.ros

NOT_SET = object()

# node: (good single change, [(name, bad value, expected words of the reason)])
CASES = {
    'controller_node': ({'kp': [400.0, 400.0, 400.0]}, [
        ('kp', 'fast', 'kp must be'),
        ('kp', [1.0, 2.0], 'kp needs 1 or 3'),
        ('kp', [-1.0, 1.0, 1.0], 'kp must be >= 0'),
        ('kd', [math.nan, 1.0, 1.0], 'kd must be finite'),
        ('kd', [True, False, True], 'kd must be'),
        ('torque_limit', [0.0, 100.0, 100.0], 'torque_limit must be > 0'),
        ('estimate_timeout', 0.0, 'out of range'),
        ('estimate_timeout', 0, 'estimate_timeout must be > 0'),  # an int skips the range
        ('estimate_timeout', -1.0, 'out of range'),
        ('estimate_fade_time', math.inf, 'out of range'),
        ('estimate_fade_time', math.nan, 'estimate_fade_time'),
        ('state_timeout', 'soon', 'state_timeout must be a number'),
        ('use_dob', 1, 'use_dob must be true or false'),
        ('dt', 0.002, 'read-only'),
        ('mode', 'lockstep', 'read-only'),
        ('kp', NOT_SET, 'cannot be unset'),
    ]),
    'observer_node': ({'k0': [80.0, 80.0, 80.0]}, [
        ('k0', [1.0, 2.0], 'k0 needs 1 or 3'),
        ('k0', [-5.0], 'k0 must be >= 0'),
        ('k0', [math.inf, 1.0, 1.0], 'k0 must be finite'),
        ('k0', 'high', 'k0 must be'),
        ('observer_form', 'kalman', 'observer_form must be one of'),
        ('observer_form', 3, 'observer_form must be one of'),
        ('nominal_mass_scale', [0.5], 'read-only'),
        ('k0', NOT_SET, 'cannot be unset'),
    ]),
    'plant_node': ({'command_timeout': 0.08}, [
        ('command_timeout', 0.0, 'out of range'),
        ('command_timeout', 0, 'command_timeout must be > 0'),
        ('command_timeout', 'later', 'command_timeout must be a number'),
        ('seed', -1, 'out of range'),
        ('seed', 1.5, 'seed must be a non-negative integer'),
        ('position_noise', -0.1, 'out of range'),
        ('soil.k_p', -5.0, 'soil.k_p must be >= 0'),
        ('soil.beta', 1.0, 'soil.beta must be within'),
        ('soil.ground_x', [1.0], 'soil.ground_x must increase'),
        ('wait_for_subscribers', 1000, 'out of range'),
        ('engine', 'mujoco', 'read-only'),
        ('command_timeout', NOT_SET, 'cannot be unset'),
    ]),
    'trajectory_node': ({'sample_period': 0.02}, [
        ('cycle_times', [0.0, 1.0], 'cycle_waypoints needs 3 values'),
        ('cycle_times', [0.0, 1.5, 1.0, 5.0, 6.5, 8.0], ''),
        ('cycle_waypoints', [9.0] * 18, ''),
        ('sample_period', 0.0, 'out of range'),
        ('sample_period', 'often', 'sample_period must be a'),
        ('trajectory_mode', 'dance', 'trajectory_mode'),
        ('teleop.max_tip_speed', -1.0, 'out of range'),
        ('teleop.workspace', [1.0, 2.0], 'teleop.workspace'),
        ('sample_period', NOT_SET, 'cannot be unset'),
    ]),
}
# a good value of another parameter, for the mixed multi-parameter sets
OTHER_GOOD = {'controller_node': ('kd', [30.0, 30.0, 30.0]),
              'observer_node': ('k0', [60.0, 60.0, 60.0]),
              'plant_node': ('command_timeout', 0.07),
              'trajectory_node': ('sample_period', 0.005)}
# the log line a node writes when it applies a change (counted, to see nothing was applied)
APPLIED = {'controller_node': 'gains now', 'observer_node': 'observer gains now',
           'plant_node': None, 'trajectory_node': 'dig cycle published'}


def _param(name, value):
    from rclpy.parameter import Parameter

    if value is NOT_SET:
        return Parameter(name, Parameter.Type.NOT_SET)
    return Parameter(name, value=value)


def _same(a, b) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    """The four nodes and a recorder, each in its own namespace (so they do not run a loop
    together), all parameter services up; and a client on their domain."""
    tmp = tmp_path_factory.mktemp('params')
    procs = ProcessSet(tmp / 'ros_logs')
    client = None
    try:
        nodes = {}
        for node in CASES:
            nodes[node] = procs.start_module(f'backhoe_dob.nodes.{node}', '--ros-args', '-r',
                                             f'__ns:=/iso_{node}', name=node)
        nodes['recorder_node'] = procs.start_module(
            'backhoe_dob.nodes.recorder_node', '--ros-args', '-r', '__ns:=/iso_recorder',
            '-p', f'bag_path:={tmp / "bag"}', name='recorder_node')
        client = FaultClient(procs.domain_id)
        for node in nodes:
            client.wait_for_node(node)
        yield nodes, client
    finally:
        if client is not None:
            client.close()
        procs.close()


def _fqn(node):
    return f'/iso_{node}/{node}'


def _applied_lines(proc, node) -> int:
    text = APPLIED[node]
    return proc.stderr().count(text) if text else 0


@pytest.mark.parametrize('node', list(CASES))
def test_bad_values_are_refused_with_a_reason_and_nothing_changes(graph, node):
    nodes, client = graph
    proc = nodes[node]
    good, bad = CASES[node]
    names = sorted({b[0] for b in bad} | set(good) | {OTHER_GOOD[node][0]})
    before = client.get_parameters(_fqn(node), names)
    applied = _applied_lines(proc, node)

    for name, value, words in bad:
        (result,) = client.set_parameters(_fqn(node), {name: _param(name, value)})
        assert not result.successful, (name, value)
        assert result.reason and '\n' not in result.reason, (name, value, result.reason)
        assert words.lower() in result.reason.lower(), (name, value, result.reason)
    assert client.get_parameters(_fqn(node), names) == before
    # mixed sets: atomically, nothing of it is applied ...
    other, other_value = OTHER_GOOD[node]
    for name, value, _ in bad:
        if name == other:
            continue
        result = client.set_parameters(_fqn(node), {other: other_value,
                                                    name: _param(name, value)},
                                       atomically=True)
        assert not result.successful, (name, value)
    assert client.get_parameters(_fqn(node), names) == before
    client.spin_for(0.2)
    assert _applied_lines(proc, node) == applied, 'a refused set reconfigured the node'
    assert proc.returncode is None

    # ... one result per value otherwise: the good one is applied, the bad one is not
    name, value, _ = next(b for b in bad if b[0] != other)
    results = client.set_parameters(_fqn(node), {other: other_value, name: _param(name, value)})
    assert [r.successful for r in results] == [True, False]
    now = client.get_parameters(_fqn(node), names)
    assert _same(now[other], other_value)
    assert {k: v for k, v in now.items() if k != other} == \
        {k: v for k, v in before.items() if k != other}
    # and a good single change still goes through, is read back and is applied once
    (result,) = client.set_parameters(_fqn(node), good)
    assert result.successful, result.reason
    got = client.get_parameters(_fqn(node), list(good))
    assert all(_same(got[k], v) for k, v in good.items())
    if APPLIED[node]:
        assert client.spin_until(lambda: _applied_lines(proc, node) >= applied + 2, 60), \
            proc.stderr()[-2000:]
    client.spin_for(0.2)
    assert proc.returncode is None


def test_recorder_parameters_are_fixed_once_it_records(graph):
    nodes, fault_client = graph
    for name, value in (('bag_path', '/tmp/elsewhere'), ('record_topics', ['clock']),
                        ('flush_period', 0.5), ('flush_period', 'soon')):
        (result,) = fault_client.set_parameters('/iso_recorder/recorder_node', {name: value})
        assert not result.successful and result.reason, (name, value)
    assert nodes['recorder_node'].returncode is None
