"""ROS 2 parameter files and ``-p`` values, typed and merged the way rcl and rclpy do it.

PyYAML and rcl's own parser (``rcl_yaml_param_parser``) disagree on scalars: rcl reads
``1e-3`` as a double and ``~`` or ``1_000`` as strings, PyYAML the other way round. A node
sees rcl's reading, so the offline simulator and the checks before ``rclpy.init`` use this
module's, which follows rcl's rules: an unquoted scalar is a bool if it is one of ``y``,
``yes``, ``true``, ``on`` / ``n``, ``no``, ``false``, ``off`` (lower, capitalized or upper
case), else an integer if C's ``strtol`` (base 0: ``0x10``, ``010`` octal) reads all of it,
else a double if ``strtod`` does (or ``.inf``, ``.nan``), else a string; a quoted one is
always a string; a sequence takes the type of its first element and refuses others; an
empty sequence gives no value at all.

How values from several files and ``-p`` options combine (measured on rclpy 7.1.6, see
``test/roscli/test_paramfile.py``): each node name (``/**``, ``controller_node`` ...) is
one block, and blocks apply in the order their names *first* appear on the command line,
the later block replacing a value of the earlier one. Within one block, a later value of
the same type replaces an earlier one; a later value of another type is kept beside it and
rclpy reads the first it finds in the order bool, integer, double, string, bool array,
integer array, double array, string array. So ``use_dob: yes_please`` after
``use_dob: true`` is silently ignored, and so is ``-p dt:=0.5`` after ``dt: 1``, and an
empty list cannot clear an earlier one. :func:`merge` reports each such case.
"""
from __future__ import annotations

import copy
import functools
import math
import re
from pathlib import Path
from typing import Any, Iterable

import yaml

from ..errors import ConfigError
from .spec import kind_of

__all__ = ['RCL_TYPES', 'load', 'merge', 'node_matches', 'param_argument', 'rcl_scalar',
           'rcl_type']

#: rcl's variant slots, in the order rclpy reads them (the first one set wins).
RCL_TYPES = ('bool', 'integer', 'double', 'string', 'bool_array', 'integer_array',
             'double_array', 'string_array')

_TRUE = {'Y', 'y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON'}
_FALSE = {'N', 'n', 'no', 'No', 'NO', 'false', 'False', 'FALSE', 'off', 'Off', 'OFF'}
_SPECIAL_FLOATS = {'.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan}
for _sign, _factor in (('', 1.0), ('+', 1.0), ('-', -1.0)):
    for _inf in ('.inf', '.Inf', '.INF'):
        _SPECIAL_FLOATS[_sign + _inf] = _factor * math.inf
_C_INT = re.compile(r'\s*([+-]?)(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)')
_C_FLOAT = re.compile(r'\s*[+-]?((\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|inf(inity)?|nan(\(\w*\))?'
                      r'|0[xX]([0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)([pP][+-]?\d+)?)',
                      re.IGNORECASE)
_INT64 = (-2**63, 2**63 - 1)


def _c_strtol(text: str) -> int | None:
    """C's ``strtol(text, &end, 0)`` when it reads all of `text` without overflow."""
    match = _C_INT.fullmatch(text)
    if not match:
        return None
    sign, digits = match.groups()
    if digits[:2].lower() == '0x':
        value = int(digits[2:], 16)
    elif digits[0] == '0' and len(digits) > 1:
        value = int(digits[1:], 8)
    else:
        value = int(digits)
    value = -value if sign == '-' else value
    return value if _INT64[0] <= value <= _INT64[1] else None


def _c_strtod(text: str) -> float | None:
    """C's ``strtod`` when it reads all of `text` without overflow or underflow."""
    if not _C_FLOAT.fullmatch(text):
        return None
    body = text.strip().lstrip('+-').lower()
    if body.startswith('nan'):
        return math.nan
    value = float.fromhex(text.strip()) if 'x' in body else float(text)
    if math.isinf(value) and not body.startswith('inf'):
        return None  # ERANGE
    if value == 0.0 and re.search(r'[1-9a-f]', body.split('e')[0].split('p')[0].replace('x', '')):
        return None  # ERANGE (underflow)
    return value


def rcl_scalar(text: str, quoted: bool = False) -> Any:
    """One scalar as rcl types it: bool, int, float or str (see the module docstring)."""
    if quoted:
        return text
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    as_int = _c_strtol(text)
    if as_int is not None:
        return as_int
    if text in _SPECIAL_FLOATS:
        return _SPECIAL_FLOATS[text]
    as_float = _c_strtod(text)
    return text if as_float is None else as_float


def rcl_type(value: Any) -> str | None:
    """The rcl slot `value` goes into (:data:`RCL_TYPES`); ``None`` for an empty list."""
    if isinstance(value, list):
        return f'{rcl_type(value[0])}_array' if value else None
    return kind_of(value) if isinstance(value, (bool, int, float)) else 'string'


def _node_value(node: yaml.Node, where: str) -> Any:
    if isinstance(node, yaml.ScalarNode):
        if node.style is None and node.value == '':
            raise ConfigError(f'{where}: no value')
        return rcl_scalar(node.value, quoted=node.style in ("'", '"'))
    if isinstance(node, yaml.SequenceNode):
        items = []
        for item in node.value:
            if not isinstance(item, yaml.ScalarNode):
                raise ConfigError(f'{where}: a list may hold only plain values')
            items.append(_node_value(item, where))
        types = {rcl_type(x) for x in items}
        if len(types) > 1:
            raise ConfigError(f'{where}: a list must hold values of one type (rcl refuses '
                              f'{", ".join(sorted(types))} together); write 1.0, not 1')
        return items
    raise ConfigError(f'{where}: unexpected mapping')


def _params(node: yaml.Node, prefix: str, where: str, out: dict[str, Any]) -> None:
    if not isinstance(node, yaml.MappingNode):
        raise ConfigError(f'{where}: ros__parameters must be a mapping')
    for key, value in node.value:
        name = f'{prefix}{key.value}'
        if isinstance(value, yaml.MappingNode):
            _params(value, name + '.', where, out)
        else:
            out[name] = _node_value(value, f'{where}: {name} (line '
                                           f'{value.start_mark.line + 1})')


def _blocks(node: yaml.Node, path: str, where: str, out: dict[str, dict[str, Any]]) -> None:
    if not isinstance(node, yaml.MappingNode):
        raise ConfigError(f'{where} must map node names to ros__parameters')
    for key, value in node.value:
        name = str(key.value)
        if name == 'ros__parameters':
            if not path:
                raise ConfigError(f'{where}: ros__parameters needs a node name above it')
            block = out.setdefault(path, {})
            _params(value, '', f'{where}: {path}', block)
        else:
            full = f'{path}/{name.strip("/")}' if path else '/' + name.strip('/')
            if not isinstance(value, yaml.MappingNode):
                raise ConfigError(f'{where}: block {name!r} has no ros__parameters')
            _blocks(value, full, where, out)


def load(path: str | Path) -> dict[str, dict[str, Any]]:
    """A parameter file as ``{node name: {parameter name: value}}``, typed as rcl types it.

    Node names get a leading ``/`` (``/**``, ``/controller_node``, ``/rig2/plant_node``);
    nested parameter mappings become dotted names. Raises `ConfigError` with one line for
    a missing or unreadable file, bad YAML (with its line and column), or a layout rcl would
    refuse (with the line).  A file read before and unchanged since is not parsed again.
    """
    path = Path(path)
    try:
        stat = path.stat()
    except OSError:
        stat = None
    if stat is None or not path.is_file():
        raise ConfigError(f'parameter file not found: {path}')
    return copy.deepcopy(_load(str(path.resolve()), stat.st_mtime_ns, stat.st_size))


@functools.lru_cache(maxsize=64)
def _load(path: str, _mtime_ns: int, _size: int) -> dict[str, dict[str, Any]]:
    try:
        root = yaml.compose(Path(path).read_text())
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f' (line {mark.line + 1}, column {mark.column + 1})' if mark else ''
        what = exc.problem or exc.context or 'not YAML'
        raise ConfigError(f'cannot parse parameter file {path}{where}: {what}') from None
    except (yaml.YAMLError, UnicodeDecodeError, OSError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f'cannot parse parameter file {path}: {first}') from None
    out: dict[str, dict[str, Any]] = {}
    if root is None:
        return out
    _blocks(root, '', f'parameter file {path}', out)
    return out


def param_argument(text: str) -> tuple[str, str, Any]:
    """``-p`` argument ``[node:]name:=value`` as ``(node name, parameter name, value)``."""
    head, sep, raw = text.partition(':=')
    if not sep or not head:
        raise ConfigError(f'-p {text}: expected NAME:=VALUE')
    node, _, name = head.rpartition(':')
    try:
        root = yaml.compose(raw) if raw.strip() else None
    except yaml.YAMLError:
        root = None
    if root is None:
        value: Any = rcl_scalar(raw)
    else:
        value = _node_value(root, f'-p {text}')
    return ('/' + node.strip('/')) if node else '/**', name, value


def merge(sources: Iterable[tuple[str, dict[str, dict[str, Any]]]]
          ) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """Combine parameter sources in command-line order as rcl and rclpy do.

    Parameters
    ----------
    sources : iterable of (label, {node name: {parameter name: value}})
        Each ``--params-file`` (from `load`) and each ``-p`` (from `param_argument`), in
        order; the label names it in messages.

    Returns
    -------
    blocks : dict
        ``{node name: {parameter name: value}}``, node names in first-appearance order,
        each value the one the node will see.
    ignored : list of str
        One line for each value rcl keeps but rclpy will not use (see the module
        docstring), naming both sources.
    """
    slots: dict[str, dict[str, dict[str, tuple[Any, str]]]] = {}
    last: dict[tuple[str, str], tuple[Any, str]] = {}
    for label, blocks in sources:
        for node, params in blocks.items():
            block = slots.setdefault(node, {})
            for name, value in params.items():
                kind = rcl_type(value)
                last[(node, name)] = (value, label)
                if kind is not None:
                    block.setdefault(name, {})[kind] = (value, label)
    merged: dict[str, dict[str, Any]] = {}
    ignored = []
    for node, block in slots.items():
        merged[node] = {}
        for name, kinds in block.items():
            seen = next(k for k in RCL_TYPES if k in kinds)
            value, label = kinds[seen]
            merged[node][name] = value
            want, want_label = last[(node, name)]
            if rcl_type(want) != seen:
                what = 'an empty list' if not rcl_type(want) else \
                    f'{rcl_type(want).replace("_", " ")} {want!r}'
                ignored.append(
                    f'{want_label}: {name} = {what} would be ignored for {node}: '
                    f'{label} gave it as {seen.replace("_", " ")} {value!r} first, and rcl '
                    f'keeps that; give both the same type')
    return merged, ignored


def node_matches(pattern: str, fqn: str) -> bool:
    """Whether a block's node name (``/**``, ``/*/plant_node``, ``/controller_node``) applies
    to the node `fqn`, as rclpy decides it (``/*`` is one name, ``/**`` any number)."""
    pattern = '/' + pattern.lstrip('/')
    regex = re.escape(pattern).replace(re.escape('/*'), r'(/\w+)').replace(r'\*', '*')
    return re.fullmatch(regex, fqn) is not None
