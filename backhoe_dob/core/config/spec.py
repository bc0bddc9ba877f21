"""What a parameter is: its type, bounds, shape, who reads it, whether it may change at run
time — the one place each rule is written.

:class:`ParamSpec` carries every rule of one parameter, :func:`check` applies them to a
value, and :data:`RELATIONS` are the rules between parameters.  The validated
configuration (:mod:`.suite`), the nodes' parameter declarations (``nodes/params.py``), the
``--set`` checks of every command, the sweep's refusals and ``docs/parameters.md`` are all
built from these; nothing else restates a bound.
"""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ..errors import ConfigError
from ..operator.devices import device_preset

#: ROS parameter types (rcl_interfaces/ParameterType names, lower case).
KINDS = ('bool', 'integer', 'double', 'string', 'integer_array', 'double_array',
         'string_array')
#: The block of values every node declares.
SHARED = '/**'
#: The four nodes of the control loop (the offline simulator's objects).
NODES = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')
#: Who reads a parameter (:attr:`ParamSpec.reader`): the offline run (and the loop nodes),
#: the loop nodes only, the loop nodes in realtime mode only, or one of the other nodes.
READERS = ('offline', 'nodes', 'realtime', 'recorder', 'replay', 'haptic', 'frontend')
_READER_OF_NODE = {'recorder_node': 'recorder', 'replay_node': 'replay',
                   'haptic_bridge_node': 'haptic', 'frontend_node': 'frontend'}
#: ``length`` of a per-joint vector: 1 value (for every joint) or one per joint.
JOINT = 'joint'
#: ... the same, or empty (a default taken from elsewhere).
JOINT_OR_EMPTY = 'joint?'


def kind_of(value: Any) -> str:
    """The parameter type a default value implies (an empty list implies none)."""
    if isinstance(value, bool):
        return 'bool'
    if isinstance(value, int):
        return 'integer'
    if isinstance(value, float):
        return 'double'
    if isinstance(value, str):
        return 'string'
    if isinstance(value, (list, tuple)) and value:
        if all(isinstance(x, str) for x in value):
            return 'string_array'
        if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
            return 'double_array'
    raise ValueError(f'no parameter type for default {value!r}: give kind=')


@dataclass(frozen=True)
class Rule:
    """A check of one value beyond type, bounds and length: ``test(value)`` true when good,
    ``text`` says what it wants (in the docs, ``ros2 param describe`` and the error)."""

    text: str
    test: Callable[[Any], bool]


@dataclass(frozen=True)
class ParamSpec:
    """One parameter and every rule it obeys.

    Attributes
    ----------
    name, node
        ``node`` is the node that declares it, ``'/**'`` (:data:`SHARED`) for every node.
    default, description
    kind
        ROS type, from the default unless given.
    lo, hi, lo_open, hi_open
        Bounds of a number, or of every element of an array (open: the bound itself is
        refused).
    choices
        The values a string may take.
    length
        Arrays: an exact length, :data:`JOINT` (1, or one per joint), :data:`JOINT_OR_EMPTY`,
        or None (any); `min_length` bounds it from below.
    rules
        Further checks of the value alone (:class:`Rule`).
    runtime
        May change while the node runs (else read-only).
    reads
        For the loop's parameters: ``'offline'`` (the offline run and the nodes read it),
        ``'nodes'`` (only the ROS nodes) or ``'realtime'`` (only the nodes in realtime mode).
    when
        ``(parameter, value)``: only read while that parameter has that value.
    requires
        Further ``(parameter, value)`` conditions, for a ``when`` parameter that is itself
        read only under another setting (``hydraulics.valve_frequency``: with
        ``hydraulics.valve_model: second_order``, which is read with ``actuation:
        hydraulic``).
    no_sweep
        Why a sweep may not vary it ('' = it may, if the offline run reads it).
    """

    name: str
    node: str
    default: Any
    description: str
    kind: str = ''
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()
    length: int | str | None = None
    min_length: int = 0
    rules: tuple[Rule, ...] = ()
    runtime: bool = False
    reads: str = 'offline'
    when: tuple[str, Any] | None = None
    no_sweep: str = ''
    requires: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if not self.kind:
            object.__setattr__(self, 'kind', kind_of(self.default))
        if self.kind not in KINDS:
            raise ValueError(f'{self.name}: unknown kind {self.kind!r}')

    @property
    def is_array(self) -> bool:
        return self.kind.endswith('_array')

    @property
    def read_only(self) -> bool:
        """What a running node could not apply: declared read-only."""
        return not self.runtime

    @property
    def reader(self) -> str:
        """Who reads it, one of :data:`READERS`."""
        return _READER_OF_NODE.get(self.node, self.reads)

    def bounds_text(self, plain: bool = False) -> str:
        """The bounds in words: ``> 0``, ``≥ 0`` (``>= 0`` when `plain`), ``[1e-05, 0.1]``,
        ``(0, 5]`` (``within`` before an interval when `plain`)."""
        lo, hi = self.lo, self.hi
        if lo is not None and hi is not None:
            text = f'{"(" if self.lo_open else "["}{lo:g}, {hi:g}{")" if self.hi_open else "]"}'
            return f'within {text}' if plain else text
        if lo is not None:
            return f'{">" if self.lo_open else (">=" if plain else "≥")} {lo:g}'
        if hi is not None:
            return f'{"<" if self.hi_open else ("<=" if plain else "≤")} {hi:g}'
        return ''

    def constraints_text(self) -> str:
        """Everything checked beyond the type, in words (docs and the descriptor)."""
        parts = []
        bounds = self.bounds_text()
        if bounds:
            parts.append(('each ' if self.is_array else '') + bounds)
        if self.choices:
            parts.append('one of ' + ', '.join(repr(c) if c == '' else c for c in self.choices))
        if self.length == JOINT:
            parts.append('1 or one per joint')
        elif self.length == JOINT_OR_EMPTY:
            parts.append('empty, 1 or one per joint')
        elif isinstance(self.length, int):
            parts.append(f'{self.length} values')
        elif self.min_length:
            parts.append(f'at least {self.min_length}')
        parts.extend(r.text for r in self.rules)
        parts.extend(rel.text for rel in RELATIONS if self.name == rel.names[0])
        return '; '.join(parts)


# -- checking one value ---------------------------------------------------------------------
_WHAT = {'bool': 'true or false', 'integer': 'an integer', 'double': 'a number',
         'string': 'a string', 'integer_array': 'a list of integers',
         'double_array': 'a list of numbers', 'string_array': 'a list of strings'}


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_num(x: Any) -> bool:
    return (isinstance(x, (int, float)) and not isinstance(x, bool)) or (
        hasattr(x, 'dtype') and getattr(x, 'ndim', 1) == 0 and x.dtype.kind in 'iuf')


#: The words YAML 1.1 reads as booleans, by the value it gives them: ``-p
#: haptic.passivity:=off``, ``ros2 param set … off`` and ``key: off`` in a parameter file all
#: reach the node as ``False`` (rcl parses values as YAML), so a string parameter that has
#: one of these words among its choices takes the bool as that word.
YAML_BOOL_WORDS = {False: ('off', 'no', 'false', 'n'), True: ('on', 'yes', 'true', 'y')}


def typed(spec: ParamSpec, value: Any) -> Any:
    """`value` as the spec's type (integers widened where a double is meant, a number where
    a list of numbers is meant as a list of one, tuples and arrays as lists, a YAML boolean
    as the choice it was written as: :data:`YAML_BOOL_WORDS`), or a ConfigError saying what
    type it must be."""
    if spec.kind == 'string' and isinstance(value, bool) and spec.choices:
        word = next((w for w in YAML_BOOL_WORDS[value] if w in spec.choices), None)
        if word is not None:
            return word
    if hasattr(value, 'tolist'):  # numpy, array.array from a message
        value = value.tolist()
    if isinstance(value, tuple):
        value = list(value)
    kind, ok = spec.kind, False
    if value is None and spec.is_array:
        return []  # rcl reads an empty YAML list as "not set"
    if kind in ('double_array', 'integer_array') and _is_num(value):
        value = [value]  # one number where a list of them is meant: `k0: 30.0`
    if kind == 'bool':
        ok = isinstance(value, bool)
    elif kind == 'integer':
        ok = _is_int(value)
    elif kind == 'double':
        ok = _is_num(value)
        value = float(value) if ok else value
    elif kind == 'string':
        ok = isinstance(value, str)
    elif kind == 'integer_array':
        ok = isinstance(value, list) and all(_is_int(x) for x in value)
    elif kind == 'double_array':
        ok = isinstance(value, list) and all(_is_num(x) for x in value)
        value = [float(x) for x in value] if ok else value
    elif kind == 'string_array':
        ok = isinstance(value, list) and all(isinstance(x, str) for x in value)
    if not ok:
        raise ConfigError(f'{spec.name} must be {_WHAT[kind]}, got {value!r}')
    return value


def _in_bounds(spec: ParamSpec, x: float) -> bool:
    lo, hi = spec.lo, spec.hi
    if not math.isfinite(x):
        return False
    if lo is not None and (x <= lo if spec.lo_open else x < lo):
        return False
    return hi is None or (x < hi if spec.hi_open else x <= hi)


def check(spec: ParamSpec, value: Any, n_joints: int | None = None) -> Any:
    """`value` checked against every rule of `spec` and returned typed (see :func:`typed`).

    A per-joint vector keeps its length here (1 or n: :func:`per_joint` expands it); with
    `n_joints` its length is checked too.  Raises one ConfigError naming the parameter and
    quoting the value as given.
    """
    given = value
    value = typed(spec, value)
    if spec.kind in ('integer', 'double', 'integer_array', 'double_array'):
        items = value if spec.is_array else [value]
        if not all(math.isfinite(x) for x in items):
            raise ConfigError(f'{spec.name} must be finite, got {given!r}')
        if not all(_in_bounds(spec, x) for x in items):
            each = ' (each value)' if spec.is_array else ''
            raise ConfigError(f'{spec.name} must be {spec.bounds_text(plain=True)}{each}, '
                              f'got {given!r}')
    if spec.choices and value not in spec.choices:
        raise ConfigError(f'{spec.name} must be one of '
                          f'{", ".join(repr(c) if c == "" else c for c in spec.choices)}; '
                          f'got {value!r}')
    if spec.is_array:
        m = len(value)
        if isinstance(spec.length, int) and m != spec.length:
            raise ConfigError(f'{spec.name} needs {spec.length} values, got {m}: {given!r}')
        if spec.length in (JOINT, JOINT_OR_EMPTY):
            allowed = {1} | ({n_joints} if n_joints else set())
            if spec.length == JOINT_OR_EMPTY:
                allowed.add(0)
            if n_joints is not None and m not in allowed:
                want = ('empty, 1' if spec.length == JOINT_OR_EMPTY else '1') + \
                    f' or {n_joints} values (one per joint)'
                raise ConfigError(f'{spec.name} needs {want}, got {m}: {given!r}')
            if m == 0 and spec.length == JOINT:
                raise ConfigError(f'{spec.name} needs 1 value or one per joint, got none')
        if m < spec.min_length:
            raise ConfigError(f'{spec.name} needs at least {spec.min_length} values, got '
                              f'{given!r}')
    for rule in spec.rules:
        if not rule.test(value):
            raise ConfigError(f'{spec.name} must be {rule.text}, got {given!r}')
    return value


def per_joint(value: list[float], n: int) -> list[float]:
    """A checked per-joint value (1 or n values) as n values."""
    return list(value) * n if len(value) == 1 else list(value)


# -- rules of one value ---------------------------------------------------------------------
def _increasing(x: Sequence[float]) -> bool:
    return all(b > a for a, b in zip(x, x[1:]))


INCREASING = Rule('strictly increasing', _increasing)
DISTINCT = Rule('distinct', lambda x: len(set(x)) == len(x))
NAMES = Rule('non-empty names without spaces',
             lambda x: all(s and not any(c.isspace() for c in s) for s in x))
NAME = Rule('a non-empty name without spaces',
            lambda s: bool(s) and not any(c.isspace() for c in s))
NONZERO = Rule('non-zero', lambda x: x != 0)
FILE = Rule('empty or an existing file', lambda s: not s or Path(s).is_file())
NOT_ALL_ZERO = Rule('not all zeros', lambda x: any(v != 0 for v in x))
MIN_BELOW_MAX = Rule('pairs of min < max',
                     lambda x: all(x[i] < x[i + 1] for i in range(0, len(x) - 1, 2)))
REMAPS = Rule('FROM:=TO pairs', lambda x: all(len(r.split(':=')) == 2 and all(r.split(':='))
                                              for r in x))


# -- rules between parameters -----------------------------------------------------------------
@dataclass(frozen=True)
class Relation:
    """A rule between parameters: ``test(values)`` true when they agree."""

    names: tuple[str, ...]
    text: str
    test: Callable[[Mapping[str, Any]], bool]

    def check(self, values: Mapping[str, Any]) -> None:
        if not self.test(values):
            got = ', '.join(f'{n} = {values[n]!r}' for n in self.names)
            raise ConfigError(f'{self.text} (got {got})')


RELATIONS: tuple[Relation, ...] = (
    Relation(('soil.ground_x', 'soil.ground_z'), 'soil.ground_x and soil.ground_z need as '
             'many points', lambda v: len(v['soil.ground_x']) == len(v['soil.ground_z'])),
    Relation(('cycle_times', 'cycle_waypoints'), 'cycle_waypoints needs 3 values (x, z, '
             'angle) per cycle_times entry',
             lambda v: len(v['cycle_waypoints']) == 3 * len(v['cycle_times'])),
    Relation(('command_interface', 'mode'), 'command_interface forward_command or '
             'topic_based needs mode realtime (a ros2_control robot does not wait for each '
             'command)',
             lambda v: v['command_interface'] == 'joint_state' or v['mode'] == 'realtime'),
    Relation(('command_interface', 'actuation'), 'command_interface topic_based needs '
             'actuation ideal (its joints take position, velocity or effort commands, no '
             'spools)',
             lambda v: v['command_interface'] != 'topic_based' or v['actuation'] == 'ideal'),
    Relation(('command_joints', 'joint_names'), 'command_joints must be empty or the '
             'joint_names in some order',
             lambda v: not v['command_joints'] or sorted(v['command_joints'])
             == sorted(v['joint_names'])),
    Relation(('payload.empty_elevation', 'payload.hold_elevation'), 'payload.empty_elevation '
             'must be below payload.hold_elevation',
             lambda v: v['payload.empty_elevation'] < v['payload.hold_elevation']),
    Relation(('haptic.max_input_force', 'haptic.deadband'), 'haptic.max_input_force must '
             'exceed haptic.deadband',
             lambda v: v['haptic.max_input_force'] > v['haptic.deadband']),
    Relation(('haptic.bilateral', 'haptic.device'), 'haptic.bilateral needs haptic.device '
             'forcedimension or geomagic_touch (generic gives no pose)',
             lambda v: v['haptic.bilateral'] == 'off' or v['haptic.device'] != 'generic'),
    Relation(('haptic.tdpa_observer', 'haptic.device'), 'haptic.tdpa_observer device needs '
             'a haptic.device whose state reports the force it applies (forcedimension)',
             lambda v: v['haptic.tdpa_observer'] != 'device'
             or device_preset(v['haptic.device']).reports_force),
    Relation(('haptic.bilateral_deadband', 'haptic.bilateral_radius'),
             'haptic.bilateral_deadband must be below haptic.bilateral_radius',
             lambda v: v['haptic.bilateral_deadband'] < v['haptic.bilateral_radius']),
    Relation(('frontend.http_port', 'frontend.port'), 'frontend.http_port must differ from '
             'frontend.port',
             lambda v: v['frontend.http_port'] <= 0 or v['frontend.http_port']
             != v['frontend.port']),
    # hydraulic actuation (docs/hydraulics.md)
    Relation(('hydraulics.rod', 'hydraulics.bore'), 'hydraulics.rod must be thinner than '
             'hydraulics.bore, cylinder by cylinder',
             lambda v: all(r < b for r, b in zip(v['hydraulics.rod'], v['hydraulics.bore']))),
    Relation(('hydraulics.relief_pressure', 'hydraulics.supply_pressure'),
             'hydraulics.relief_pressure must exceed hydraulics.supply_pressure (the reliefs '
             'would open at the supply)',
             lambda v: v['hydraulics.relief_pressure'] > v['hydraulics.supply_pressure']),
    Relation(('hydraulics.tank_pressure', 'hydraulics.supply_pressure'),
             'hydraulics.tank_pressure must be below hydraulics.supply_pressure',
             lambda v: v['hydraulics.tank_pressure'] < v['hydraulics.supply_pressure']),
    Relation(('hydraulics.static_friction', 'hydraulics.coulomb_friction'),
             'hydraulics.static_friction must be at least hydraulics.coulomb_friction, '
             'cylinder by cylinder',
             lambda v: all(s >= c for s, c in zip(v['hydraulics.static_friction'],
                                                   v['hydraulics.coulomb_friction']))),
    *(Relation((f'hydraulics.{j}_pins', 'urdf_path'), f'hydraulics.{j}_pins must keep the '
               f'{j} cylinder\'s pins apart (a length of at least 1 cm) over the {j} joint '
               'range of the URDF', lambda v, j=j: _pins_ok(v, j))
      for j in ('boom', 'stick', 'bucket')),
)


def _pins_ok(values: Mapping[str, Any], joint: str) -> bool:
    """The relation of a cylinder's pins and the URDF (checked only when it is read)."""
    if values.get('actuation', 'hydraulic') != 'hydraulic':
        return True
    from ..model.cylinder_pins import check_pins
    from .paths import config_dir
    urdf = values['urdf_path'] or str(config_dir() / 'backhoe.urdf')
    return check_pins(urdf, joint, values[f'hydraulics.{joint}_pins'])


# -- who reads what -----------------------------------------------------------------------------
def not_read(spec: ParamSpec, readers: set[str] | frozenset[str],
             values: Mapping[str, Any]) -> str:
    """Why a value given for `spec` would not take effect for a command whose run reads what
    `readers` (:data:`READERS`) names, with the configuration `values` ('' when it would),
    in words that follow the parameter's name: ``read by the ROS nodes only, ...``."""
    reader = spec.reader
    if reader not in readers:
        if reader == 'realtime' and 'nodes' in readers:
            return f'acts in realtime mode only (mode is {values["mode"]})'
        if reader in ('nodes', 'realtime'):
            return ('read by the ROS nodes only'
                    + (' in realtime mode' if reader == 'realtime' else '')
                    + ', not by an offline run')
        return f'read by {spec.node}, which this command does not start'
    if spec.when is not None:
        key, want = spec.when
        if values.get(key) != want:
            return f'read only with {key} {want!r} ({key} is {values.get(key)!r})'
    for key, want in spec.requires:
        if values.get(key) != want:
            return f'read only with {key} {want!r} ({key} is {values.get(key)!r})'
    return ''


def nearest(name: str, known: Sequence[str]) -> str:
    """``" (did you mean 'kp'?)"`` for the known name closest to `name`, or ''."""
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    if not close and '.' in name:  # a misspelt section: haptic.scal -> haptic.scale
        close = difflib.get_close_matches(name, known, n=1, cutoff=0.5)
    return f' (did you mean {close[0]!r}?)' if close else ''
