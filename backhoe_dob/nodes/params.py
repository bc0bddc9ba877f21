"""ROS parameters of a node, declared from the core's parameter table and validated by it.

Every parameter of :data:`backhoe_dob.core.config.PARAMS` that belongs to the node (or to
all nodes) is declared with a ``ParameterDescriptor`` built from its spec (`descriptor`):
description, statically typed, range (shown for arrays too), choices and other constraints
in ``additional_constraints``, read-only where a running node could not apply a change.
Values are checked by the spec's own rules and then by building a :class:`SuiteConfig` from
them, at start-up and for every run-time change, so a node and an offline run accept
exactly the same values.  A name the node is given but does not know (``-p kpp:=3``, a typo
in a parameter file) is warned about once, with the nearest known name; so is a known
parameter in a block of a node that does not read it.

Types: a parameter keeps the type of its spec. Integers are accepted where a double is
meant (``kp: [900, 900, 900]`` in YAML, ``ros2 param set /controller_node kp "[5, 5, 5]"``)
and stored as doubles; one number where a list of numbers is meant is a list of one
(``ros2 param set /controller_node kp 5.0``: ``[5.0]``, as ``kp: 5.0`` in a file); an empty
list (which rcl passes on as "not set") is the spec's empty array. Anything else of the
wrong type stops the node at start-up with one line, or is refused at run time with rclpy's
reason.

Precedence, lowest first: the spec's default, the parameter files and ``-p`` options (in
command-line order, as rclpy merges them), the ``preset`` file, and ``-p`` options again: a
``-p kp:=...`` on the node's command line beats the preset, a parameter file does not.
"""
from __future__ import annotations

import math
import re
import sys
from typing import Any, Callable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..core.config import (PARAM_BY_NAME, ConfigError, ParamSpec, SuiteConfig, node_params,
                           paramfile, preset_path, read_params_file)
from ..core.config.files import ros_own
from ..core.config.spec import check as check_value
from ..core.config.spec import nearest, typed
from ..core.errors import BackhoeError, raise_all
from .logs import relay_core_logs

__all__ = ['NodeParameters', 'check_params_files', 'coerce', 'descriptor', 'ros_args_error',
           'ros_sources', 'use_command_line']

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
_INT_MAX = 2**63 - 1

_command_line: list[str] | None = None


def use_command_line(args: list[str] | None) -> None:
    """The arguments ``rclpy.init`` got (``run_node`` passes its own; default sys.argv)."""
    global _command_line
    _command_line = None if args is None else list(args)


def _argv() -> list[str]:
    return list(sys.argv if _command_line is None else _command_line)


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of a spec: statically typed, range for numbers and arrays.

    rclpy enforces ranges on scalars only (and closed ones); the spec's own check, run on
    every start-up value and every change, enforces the rest (a test keeps every rule of
    the table enforced).
    """
    d = ParameterDescriptor(name=spec.name, type=ROS_TYPE[spec.kind].value,
                            description=spec.description, read_only=spec.read_only,
                            dynamic_typing=False,
                            additional_constraints=spec.constraints_text())
    if spec.lo is not None or spec.hi is not None:
        if spec.kind in ('integer', 'integer_array'):
            lo = -_INT_MAX - 1 if spec.lo is None else int(spec.lo)
            hi = _INT_MAX if spec.hi is None else int(spec.hi)
            d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=0)]
        elif spec.kind in ('double', 'double_array'):
            lo = -math.inf if spec.lo is None else float(spec.lo)
            hi = math.inf if spec.hi is None else float(spec.hi)
            d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi,
                                                         step=0.0)]
    return d


def coerce(spec: ParamSpec, value: Any) -> Any:
    """`value` as the spec's type, integers widened to doubles; ConfigError otherwise."""
    return typed(spec, value)


def _override(node: Node, spec: ParamSpec) -> Any:
    """The value the parameter files and ``-p`` options give `spec` for this node, or None.

    rclpy 7.1 has no public accessor of a node's parameter overrides; declaring the name
    dynamically typed (any type, no descriptor checks) and reading what rclpy set is the
    public way to see it: the probe is undeclared at once, before the real declaration.
    """
    probe = node.declare_parameter(spec.name, None, ParameterDescriptor(dynamic_typing=True))
    value = None if probe.type_ == Parameter.Type.NOT_SET else probe.value
    node.undeclare_parameter(spec.name)
    return value


def _declare(node: Node, spec: ParamSpec, value: Any) -> None:
    d = descriptor(spec)
    if spec.is_array and not value:
        # rclpy 7.1 infers BYTE_ARRAY from an empty list and has no public way to declare
        # a statically typed parameter with an empty array value (a type alone leaves it
        # NOT_SET, a ParameterValue is refused); without it `ros2 param dump` wrote
        # `torque_limit: null`, which the node then refused to load.  The private call is
        # what declare_parameter itself ends in (test/nodes/test_ros_util.py checks it is
        # there in the pinned rclpy).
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


#: rcl's words for a bad ``--ros-args`` item, and what the item needs.
_RCL_REASONS = (
    ("Couldn't parse remap rule", 'a remap rule is FROM:=TO'),
    ("Couldn't parse log level", 'a log level is one of debug, info, warn, error, fatal, '
                                 'or LOGGER:=LEVEL'),
    ("Couldn't parse parameter override rule", 'a parameter is NAME:=VALUE, the value in '
                                               'YAML'),
    ("Couldn't parse params file", 'not a parameter file rcl can read'),
)


def ros_args_error(argv: list[str]) -> str:
    """What rcl would refuse in the ``--ros-args`` of `argv`, in one line ('' if nothing).

    ``rclpy.init`` raises ``RCLError`` (after rcl logged "Failed to parse global
    arguments") or ``UnknownROSArgsError``, with a traceback; rcl's own parser, run here
    first, logs nothing.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    try:
        _rclpy.rclpy_remove_ros_args(list(argv))
    except _rclpy.UnknownROSArgsError as exc:
        unknown = re.findall(r"'([^']*)'", str(exc)) or [str(exc)]
        return (f'unknown ROS argument{"s" if len(unknown) > 1 else ""} '
                f'{", ".join(unknown)} (after --ros-args: -p NAME:=VALUE, --params-file '
                'FILE, -r FROM:=TO, --log-level LEVEL, -e ENCLAVE, ...)')
    except _rclpy.RCLError as exc:
        text = str(exc).removeprefix('Failed to parse ROS arguments: ')
        text = text.split(', at /')[0].split('. Error:')[0].strip()
        if text.startswith("Couldn't parse trailing"):
            flag = re.search(r'(--?[A-Za-z][\w-]*)', text)
            return f'{flag.group(1) if flag else text} needs a value; none follows it'
        for start, need in _RCL_REASONS:
            if text.startswith(start):
                given = text.partition(': ')[2].strip("'")
                return f'{given}: {need}'
        return text
    return ''


def check_params_files(argv: list[str] | None) -> None:
    """Fail fast, in one line (exit 2), on a command line rcl would refuse and on
    parameters it would refuse or silently ignore.

    A missing or unparsable ``--params-file`` (with the line and column of a YAML error), a
    malformed ``-p``, a bad ``-r``, ``--log-level`` or other ``--ros-args`` item make
    ``rclpy.init`` raise with a traceback; a value whose type differs from an earlier one of
    the same parameter (a second file's ``use_dob: "yes"`` after ``use_dob: true``,
    ``-p dt:=0.5`` after ``dt: 1``) is kept by rcl but never used by rclpy. Each is
    reported here, before ``rclpy.init``; every node's ``main`` calls this first.
    """
    argv = list(sys.argv if argv is None else argv)
    try:
        _, ignored = paramfile.merge(ros_sources(argv))
        if ignored:
            raise ConfigError(ignored[0])
        bad = ros_args_error(argv)
        if bad:
            print(f'bad --ros-args: {bad}', file=sys.stderr, flush=True)
            raise SystemExit(2)
    except ConfigError as exc:
        for line in exc.lines():
            print(f'configuration error: {line}', file=sys.stderr, flush=True)
        raise SystemExit(2) from None


def ignored_names(argv: list[str], fqn: str, node_name: str) -> list[str]:
    """One line for each parameter the command line gives the node `fqn` that it will not
    read: a name no node knows (with the nearest known one), or one of another node's given
    in a block for this node by name (a ``/**`` block may hold every node's)."""
    lines, seen = [], set()
    try:
        blocks, _ = paramfile.merge(ros_sources(argv))
    except ConfigError:
        return lines  # reported before rclpy.init (check_params_files)
    for pattern, params in blocks.items():
        if not paramfile.node_matches(pattern, fqn):
            continue
        for name in params:
            if name in seen or ros_own(name):
                continue
            seen.add(name)
            spec = PARAM_BY_NAME.get(name)
            if spec is None:
                lines.append(f'unknown parameter {name!r} ignored'
                             + nearest(name, list(PARAM_BY_NAME)))
            elif '*' not in pattern and spec.node not in ('/**', node_name):
                lines.append(f'parameter {name!r} is read by {spec.node}, not {node_name}: '
                             'ignored here')
    return lines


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
        relay_core_logs(node)  # before the node builds its core objects, which may warn
        self.specs = node_params(node_name)
        given = {spec.name: _override(node, spec) for spec in self.specs}

        def value_of(spec: ParamSpec, overlay: dict) -> Any:
            if spec.name in overlay and spec.name not in explicit:
                return check_value(spec, overlay[spec.name])
            return check_value(spec, spec.default if given[spec.name] is None
                               else given[spec.name])

        explicit: set[str] = set()
        preset = value_of(PARAM_BY_NAME['preset'], {})
        overlay = read_params_file(preset_path(preset)) if preset else {}
        argv, fqn = _argv(), node.get_fully_qualified_name()
        if overlay:
            explicit = explicit_names(argv, fqn)
        values: dict[str, Any] = {}
        errors = []
        for spec in self.specs:
            try:
                values[spec.name] = value_of(spec, overlay)
                _declare(node, spec, values[spec.name])
            except ConfigError as exc:
                errors.append(exc)
        raise_all(errors)  # a line for each bad value
        for line in ignored_names(argv, fqn, node_name):
            node.get_logger().warning(line)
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
        """Integers where a double is meant become doubles, a number where a list of them is
        meant a list of one, an empty list the spec's type (the spec's `typed`)."""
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
