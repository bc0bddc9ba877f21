"""ROS parameters of a node, declared from the core's parameter table and validated by it.

Every parameter of :data:`backhoe_dob.core.config.PARAMS` that belongs to the node (or to
all nodes) is declared with a ``ParameterDescriptor`` built from its spec (`descriptor`):
description, statically typed, range (shown for arrays too), choices and other constraints
in ``additional_constraints``, read-only where a running node could not apply a change.
Values are validated by building a :class:`SuiteConfig` from them, at start-up and for
every run-time change, so a node and an offline run accept exactly the same values.

Types: a parameter keeps the type of its spec. Integers are accepted where a double is
meant (``kp: [900, 900, 900]`` in YAML, ``ros2 param set /controller_node kp "[5, 5, 5]"``)
and stored as doubles; an empty list (which rcl passes on as "not set") is the spec's empty
array. Anything else of the wrong type stops the node at start-up with one line, or is
refused at run time with rclpy's reason.

Precedence, lowest first: the spec's default, the parameter files and ``-p`` options (in
command-line order, as rclpy merges them), the ``preset`` file, and ``-p`` options again: a
``-p kp:=...`` on the node's command line beats the preset, a parameter file does not.
"""
from __future__ import annotations

import math
import sys
from typing import Any, Callable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..core.config import paramfile
from ..core.config import (PARAM_BY_NAME, ConfigError, ParamSpec, SuiteConfig, node_params,
                           preset_path, read_params_file)
from ..core.errors import BackhoeError

__all__ = ['NodeParameters', 'check_params_files', 'coerce', 'descriptor', 'ros_sources',
           'use_command_line']

#: ROS parameter type of each kind of the table.
ROS_TYPE = {
    'bool': Parameter.Type.BOOL,
    'integer': Parameter.Type.INTEGER,
    'double': Parameter.Type.DOUBLE,
    'string': Parameter.Type.STRING,
    'integer_array': Parameter.Type.INTEGER_ARRAY,
    'double_array': Parameter.Type.DOUBLE_ARRAY,
    'string_array': Parameter.Type.STRING_ARRAY,
}
_WHAT = {
    'bool': 'true or false',
    'integer': 'an integer',
    'double': 'a number',
    'string': 'a string',
    'integer_array': 'a list of integers',
    'double_array': 'a list of numbers',
    'string_array': 'a list of strings',
}
_INT_MAX = 2**63 - 1

_command_line: list[str] | None = None


def use_command_line(args: list[str] | None) -> None:
    """The arguments ``rclpy.init`` got (``run_node`` passes its own; default sys.argv)."""
    global _command_line
    _command_line = None if args is None else list(args)


def _argv() -> list[str]:
    return list(sys.argv if _command_line is None else _command_line)


def constraints_text(spec: ParamSpec) -> str:
    """What ``additional_constraints`` says: choices, and what else is checked."""
    parts = []
    if spec.choices:
        parts.append('one of ' + ', '.join(repr(c) if c == '' else c for c in spec.choices))
    if spec.constraints:
        parts.append(spec.constraints)
    return '; '.join(parts)


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of a spec: statically typed, range for numbers and arrays.

    rclpy enforces ranges on scalars only; :class:`SuiteConfig` checks the arrays' (a test
    keeps every range of the table enforced).
    """
    d = ParameterDescriptor(name=spec.name, type=ROS_TYPE[spec.kind].value,
                            description=spec.description, read_only=spec.read_only,
                            dynamic_typing=False,
                            additional_constraints=constraints_text(spec))
    if spec.min_value is not None or spec.max_value is not None:
        if spec.kind in ('integer', 'integer_array'):
            lo = -_INT_MAX - 1 if spec.min_value is None else int(spec.min_value)
            hi = _INT_MAX if spec.max_value is None else int(spec.max_value)
            d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=0)]
        elif spec.kind in ('double', 'double_array'):
            lo = -math.inf if spec.min_value is None else float(spec.min_value)
            hi = math.inf if spec.max_value is None else float(spec.max_value)
            d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi,
                                                         step=0.0)]
    return d


def coerce(spec: ParamSpec, value: Any) -> Any:
    """`value` as the spec's type, integers widened to doubles; ConfigError otherwise."""
    if hasattr(value, 'tolist'):  # array.array from a message, numpy
        value = value.tolist()
    if isinstance(value, tuple):
        value = list(value)
    kind = spec.kind
    if value is None and spec.is_array:
        return []  # rcl reads an empty YAML list as "not set"
    ok = False
    if kind == 'bool':
        ok = isinstance(value, bool)
    elif kind == 'integer':
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind == 'double':
        if isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        ok = isinstance(value, float)
    elif kind == 'string':
        ok = isinstance(value, str)
    elif kind == 'double_array':
        ok = isinstance(value, list) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
        if ok:
            value = [float(x) for x in value]
    elif kind == 'integer_array':
        ok = isinstance(value, list) and all(
            isinstance(x, int) and not isinstance(x, bool) for x in value)
    elif kind == 'string_array':
        ok = isinstance(value, list) and all(isinstance(x, str) for x in value)
    if not ok:
        raise ConfigError(f'{spec.name} must be {_WHAT[kind]}, got {value!r}')
    return value


def _in_range(spec: ParamSpec, value: Any) -> None:
    """The range of a number, in our words (rclpy would refuse it at length)."""
    if spec.kind not in ('integer', 'double'):
        return
    lo, hi = spec.min_value, spec.max_value
    if (lo is not None and not value >= lo) or (hi is not None and not value <= hi):
        lo_text = '-inf' if lo is None else f'{lo:g}'
        hi_text = 'inf' if hi is None else f'{hi:g}'
        raise ConfigError(f'{spec.name} must be within [{lo_text}, {hi_text}], got {value!r}')


def _declare(node: Node, spec: ParamSpec, value: Any) -> None:
    _in_range(spec, value)
    d = descriptor(spec)
    if spec.is_array and not value:
        # rclpy 7.1 infers BYTE_ARRAY from an empty list and has no public way to declare
        # a typed empty array; without it `ros2 param dump` wrote `torque_limit: null`,
        # which the node then refused to load
        node._declare_parameter_common([Parameter(spec.name, ROS_TYPE[spec.kind], [])],
                                       {spec.name: d})
        return
    try:
        node.declare_parameter(spec.name, value, d, ignore_override=True)
    except ParameterException as exc:
        raise ConfigError(f'parameter {spec.name}: {exc}') from None


def ros_sources(argv: list[str]) -> list[tuple[str, dict[str, dict[str, Any]]]]:
    """The ``--params-file`` files and ``-p`` values of ``--ros-args`` sections, in order.

    Each as ``(label, {node name: {parameter: value}})`` (see
    :func:`backhoe_dob.core.config.paramfile.merge`). Raises ConfigError for a missing or unreadable
    file or a malformed ``-p``.
    """
    sources = []
    inside = False
    takes_value = {'-r', '--remap', '--log-level', '-e', '--enclave', '--log-config-file'}
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == '--ros-args':
            inside = True
        elif arg == '--':
            inside = False
        elif inside and arg == '--params-file' and i + 1 < len(argv):
            i += 1
            sources.append((argv[i], paramfile.load(argv[i])))
        elif inside and arg in ('-p', '--param') and i + 1 < len(argv):
            i += 1
            node, name, value = paramfile.param_argument(argv[i])
            sources.append((f'-p {argv[i]}', {node: {name: value}}))
        elif inside and arg in takes_value:
            i += 1
        i += 1
    return sources


def explicit_names(argv: list[str], fqn: str) -> set[str]:
    """Parameters a ``-p`` on the command line sets for the node `fqn`."""
    names = set()
    for label, blocks in ros_sources(argv):
        if label.startswith('-p '):
            for node, params in blocks.items():
                if paramfile.node_matches(node, fqn):
                    names.update(params)
    return names


def check_params_files(argv: list[str] | None) -> None:
    """Fail fast, in one line (exit 2), on parameters rcl would refuse or silently ignore.

    A missing or unparsable ``--params-file`` makes ``rclpy.init`` raise with a traceback;
    a value whose type differs from an earlier one of the same parameter (a second file's
    ``use_dob: "yes"`` after ``use_dob: true``, ``-p dt:=0.5`` after ``dt: 1``) is kept by
    rcl but never used by rclpy. Both are reported here, before ``rclpy.init``.
    """
    try:
        _, ignored = paramfile.merge(ros_sources(list(sys.argv if argv is None else argv)))
        if ignored:
            raise ConfigError(ignored[0])
    except ConfigError as exc:
        print(f'configuration error: {exc}', file=sys.stderr, flush=True)
        raise SystemExit(2) from None


class NodeParameters:
    """Declare, validate and watch one node's parameters.

    Parameters
    ----------
    node : rclpy.node.Node
    node_name : str
        Block of the parameter table (``'plant_node'`` ...).
    on_change : callable, optional
        Called with the new :class:`SuiteConfig` after an accepted run-time change.
    check : callable, optional
        Further validation of a candidate configuration (raise ``BackhoeError``), run at
        start-up and for every run-time change, e.g. that the dig cycle is reachable.

    Raises
    ------
    ConfigError
        An invalid start-up value (the node should exit with one line).
    """

    def __init__(self, node: Node, node_name: str,
                 on_change: Callable[[SuiteConfig], None] | None = None,
                 check: Callable[[SuiteConfig], None] | None = None) -> None:
        self.node = node
        self.specs = node_params(node_name)
        # what rclpy merged from the files and -p options for this node (no public API in
        # rclpy 7.1; read here so values can be typed before they are declared)
        overrides = {name: p.value for name, p in node._parameter_overrides.items()}

        def given(spec: ParamSpec) -> Any:
            return coerce(spec, overrides[spec.name] if spec.name in overrides
                          else spec.default)

        preset = given(PARAM_BY_NAME['preset'])
        overlay = read_params_file(preset_path(preset)) if preset else {}
        explicit = explicit_names(_argv(), node.get_fully_qualified_name()) if overlay \
            else set()
        values: dict[str, Any] = {}
        for spec in self.specs:
            if spec.name in overlay and spec.name not in explicit:
                value = coerce(spec, overlay[spec.name])
            else:
                value = given(spec)
            _declare(node, spec, value)
            values[spec.name] = value
        self.config = SuiteConfig.from_values(values)
        self._check = check
        if check is not None:
            check(self.config)
        self._on_change = on_change
        self._pending: SuiteConfig | None = None
        node.add_pre_set_parameters_callback(self._widen)
        node.add_on_set_parameters_callback(self._validate)
        if on_change is not None:
            node.add_post_set_parameters_callback(self._applied)

    def _widen(self, params: list[Parameter]) -> list[Parameter]:
        """Integers where a double is meant become doubles; an empty list the spec's type."""
        out = []
        for p in params:
            spec = PARAM_BY_NAME.get(p.name)
            if spec is not None and spec in self.specs and p.type_ != Parameter.Type.NOT_SET:
                try:
                    value = coerce(spec, p.value)
                except ConfigError:
                    pass  # rclpy refuses the type with its reason
                else:
                    p = Parameter(p.name, ROS_TYPE[spec.kind], value)
            out.append(p)
        return out

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        changes = {}
        for p in params:
            spec = PARAM_BY_NAME.get(p.name)
            if spec is None or spec not in self.specs:
                continue  # e.g. use_sim_time: not ours
            try:
                changes[p.name] = coerce(spec, p.value)
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if not changes:
            return SetParametersResult(successful=True)
        try:
            candidate = self.config.replace(**changes)
            if self._check is not None:
                self._check(candidate)
            self._pending = candidate
        except BackhoeError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _applied(self, params: list[Parameter]) -> None:
        pending = self._pending
        if pending is not None:
            self.config = pending
            self._pending = None
            self._on_change(pending)
