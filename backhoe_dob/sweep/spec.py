"""The sweep spec: a YAML file that names a base and what to vary, expanded into runs.

Format (``docs/sweeps.md`` documents it with examples)::

    name: mismatch-x-soil           # default: the file's stem
    base:                           # what every run starts from, as simulate's options
      preset: tuned                 #   (or `base: tuned`)
      params: my_machine.yaml       #   ROS parameter file, relative to the spec
      set: {duration: 3.0}          #   overrides
    cases:                          # a list of named override sets
      - {label: paper, preset: paper-cosim}
      - {label: tuned, preset: tuned}
    vary:                           # grid axes, all combinations
      nominal_mass_scale: [0.8, 1.0, 1.2]
      soil.k_p: {low: 0.5, high: 2.0, num: 3, log: true}
      kp[stick]: {values: [400, 900]}
    sample:                         # a sampled design, combined with every grid point
      method: lhs                   #   random | lhs | sobol | saltelli | morris
      n: 32
      seed: 1
      params:
        k0: {low: 10, high: 500, log: true}
        observer_form: {choices: [momentum, paper]}
    repeats: 3                      # noise seeds per design point: seed, seed + 1, ...
    seed: 100                       # first noise seed (default: the base's seed)
    chunk: 16                       # runs per batch a worker steps together (default: auto)
    report: {...}                   # see report.py
    tune: {...}                     # see tuning.py (backhoe-dob tune)

A name is any suite parameter a run reads offline, or ``name[joint]`` / ``name[i]`` for
one joint of a per-joint vector (``kp``, ``kd``, ``k0``, the nominal scales,
``torque_limit``).  Overrides apply in order: the base's preset (or a case's or axis'),
the base's ``set``, the case, the grid axes, the sampled values.  Every run is validated
before anything runs; a bad spec is one :class:`SpecError` naming the field.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from ..core.config import (DEFAULT_PARAMS_FILE, PARAM_BY_NAME, PARAMS, SuiteConfig, config_dir,
                           preset_names, preset_path, read_params_file)
from ..core.config.spec import JOINT, JOINT_OR_EMPTY, not_read
from ..core.errors import ConfigError
from . import sampling
from .worker import SUMMARY, metric_names


class SpecError(ConfigError):
    """A sweep or tune spec is invalid; the message names the field."""


#: per-joint vectors a spec may address one element of (those an offline run reads)
JOINT_VECTORS = tuple(p.name for p in PARAMS if p.length in (JOINT, JOINT_OR_EMPTY)
                      and p.reader == 'offline')
TOP_KEYS = ('name', 'base', 'cases', 'vary', 'sample', 'repeats', 'seed', 'chunk', 'report',
            'tune')
_TARGET = re.compile(r'^([A-Za-z_][\w.]*)(?:\[([^\]]+)\])?$')


def _fail(where: str, message: str) -> SpecError:
    return SpecError(f'{where}: {message}')


@dataclass(frozen=True)
class Target:
    """What a spec name addresses: a parameter, or one joint's element of a vector."""

    text: str
    param: str
    index: int | None = None


def parse_target(where: str, text: Any, joint_names: tuple[str, ...]) -> Target:
    """``kp``, ``soil.k_s``, ``kp[stick]`` or ``kp[1]`` to a :class:`Target`."""
    if not isinstance(text, str):
        raise _fail(where, f'a parameter name must be a string, got {text!r}')
    m = _TARGET.match(text)
    if not m:
        raise _fail(where, f'cannot read parameter name {text!r} (name or name[joint])')
    param, sub = m.group(1), m.group(2)
    if param == 'preset':
        if sub is not None:
            raise _fail(where, 'preset takes no [joint]')
        return Target(text, param)
    spec = PARAM_BY_NAME.get(param)
    if spec is None:
        raise _fail(where, f'unknown parameter {param!r}')
    if spec.no_sweep:
        raise _fail(where, f'{param} cannot be varied: {spec.no_sweep}')
    if spec.reader != 'offline':
        raise _fail(where, f'{param} does not change an offline run: '
                    f'{not_read(spec, {"offline"}, {})}')
    if sub is None:
        return Target(text, param)
    if param not in JOINT_VECTORS:
        raise _fail(where, f'{param} is not a per-joint vector; [joint] works for '
                    f'{", ".join(JOINT_VECTORS)}')
    sub = sub.strip()
    if sub in joint_names:
        return Target(text, param, joint_names.index(sub))
    if re.fullmatch(r'\d+', sub) and int(sub) < len(joint_names):
        return Target(text, param, int(sub))
    raise _fail(where, f'{text}: no joint {sub!r} (joints: {", ".join(joint_names)})')


def _number(where: str, value: Any, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(where, f'must be a number, got {value!r}')
    x = float(value)
    if not math.isfinite(x):
        raise _fail(where, f'must be finite, got {value!r}')
    if positive and x <= 0:
        raise _fail(where, f'must be > 0, got {value!r}')
    return x


def _integer(where: str, value: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo \
            or (hi is not None and value > hi):
        bound = f'an integer >= {lo}' + (f' and <= {hi}' if hi is not None else '')
        raise _fail(where, f'must be {bound}, got {value!r}')
    return value


def _mapping(where: str, value: Any, keys: tuple[str, ...]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise _fail(where, f'must be a mapping, got {value!r}')
    for key in value:
        if key not in keys:
            raise _fail(where, f'unknown key {key!r} (known: {", ".join(keys)})')
    return value


def _range(where: str, raw: Mapping[str, Any]) -> tuple[float, float, bool]:
    for key in ('low', 'high'):
        if key not in raw:
            raise _fail(where, f'a range needs low and high (missing {key})')
    log = raw.get('log', False)
    if not isinstance(log, bool):
        raise _fail(f'{where}.log', f'must be true or false, got {log!r}')
    low = _number(f'{where}.low', raw['low'], positive=log)
    high = _number(f'{where}.high', raw['high'], positive=log)
    if not low < high:
        raise _fail(where, f'low must be < high, got low {low:g}, high {high:g}')
    return low, high, log


def axis_values(where: str, raw: Any) -> tuple[Any, ...]:
    """A grid axis: a list of values, ``{values: [...]}``, or ``{low, high, num, log}``."""
    if isinstance(raw, list):
        values = raw
    elif isinstance(raw, Mapping) and 'values' in raw:
        _mapping(where, raw, ('values',))
        values = raw['values']
        if not isinstance(values, list):
            raise _fail(f'{where}.values', f'must be a list, got {values!r}')
    elif isinstance(raw, Mapping):
        _mapping(where, raw, ('low', 'high', 'num', 'log'))
        low, high, log = _range(where, raw)
        if 'num' not in raw:
            raise _fail(where, 'a grid range needs num (the number of values)')
        num = _integer(f'{where}.num', raw['num'], 2, 10000)
        values = (np.geomspace if log else np.linspace)(low, high, num).tolist()
    else:
        raise _fail(where, f'must be a list of values or a range {{low, high, num}}, '
                    f'got {raw!r}')
    if not values:
        raise _fail(where, 'has no values')
    return tuple(values)


def dimension(where: str, name: str, raw: Any) -> sampling.Dimension:
    """A sampled input: ``{low, high, log}`` or ``{choices: [...]}``."""
    if isinstance(raw, Mapping) and 'choices' in raw:
        _mapping(where, raw, ('choices',))
        choices = raw['choices']
        if not isinstance(choices, list) or len(choices) < 2:
            raise _fail(f'{where}.choices', f'must be a list of two or more values, got '
                        f'{choices!r}')
        return sampling.Dimension(name, choices=tuple(choices))
    if not isinstance(raw, Mapping):
        raise _fail(where, f'must be a range {{low, high, log}} or {{choices: [...]}}, '
                    f'got {raw!r}')
    _mapping(where, raw, ('low', 'high', 'log'))
    low, high, log = _range(where, raw)
    return sampling.Dimension(name, low, high, log)


@dataclass(frozen=True)
class Base:
    """Where every run starts: a parameter file, a preset and overrides."""

    preset: str | None = None
    params: Path | None = None
    set: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class Sample:
    method: str
    n: int
    seed: int
    dims: tuple[sampling.Dimension, ...]
    targets: tuple[Target, ...]
    levels: int = 4

    @property
    def size(self) -> int:
        return sampling.size(self.method, self.n, len(self.dims))

    def points(self) -> list[tuple[Any, ...]]:
        return sampling.points(self.method, self.n, self.seed, self.dims, levels=self.levels)

    def design(self) -> np.ndarray:
        return sampling.design(self.method, self.n, self.seed, self.dims, levels=self.levels)


@dataclass(frozen=True)
class Run:
    """One run of a sweep, fully resolved.

    ``inputs`` are the spec's varied names and this run's values; ``preset``, ``params``
    and ``overrides`` reproduce it (``load_config(params, preset, overrides)`` gives
    ``values``), which is what :meth:`command` prints.
    """

    index: int
    point: int
    repeat: int
    seed: int
    case: str
    inputs: dict[str, Any]
    preset: str | None
    params: str | None
    overrides: dict[str, Any]
    values: dict[str, Any] = field(repr=False)
    key: str = ''

    def command(self) -> str:
        """The ``backhoe-dob simulate`` command line that runs this row alone."""
        args = ['backhoe-dob', 'simulate']
        if self.params:
            args += ['--params', self.params]
            if self.preset:
                args += ['--set', f'preset={self.preset}']
        elif self.preset:
            args += ['--preset', self.preset]
        for name, value in self.overrides.items():
            args += ['--set', f'{name}={yaml_value(value)}']
        return shlex.join(args + ['--json'])


def yaml_value(value: Any) -> str:
    """A value as YAML flow text that reads back to the same value (``--set``).

    PyYAML reads ``1e-05`` as a string (its floats need a dot), so exponents get one.
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        text = repr(value)
        if 'e' in text and '.' not in text.split('e')[0]:
            mant, exp = text.split('e')
            text = f'{mant}.0e{exp}'
        return text
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(yaml_value(v) for v in value) + ']'
    if isinstance(value, str):
        return json.dumps(value)
    return str(value)


class Resolver:
    """Resolves override sets on a base exactly as :func:`load_config` does, with the
    files read once."""

    def __init__(self, base: Base) -> None:
        self.base = base
        self.file_values = read_params_file(base.params or config_dir() / DEFAULT_PARAMS_FILE)
        self._presets: dict[str, dict[str, Any]] = {}

    def preset_values(self, name: str) -> dict[str, Any]:
        if name not in self._presets:
            self._presets[name] = read_params_file(preset_path(name))
        return self._presets[name]

    def resolve(self, items: list[tuple[Target, Any]], seed: int | None
                ) -> tuple[str | None, dict[str, Any], dict[str, Any]]:
        """(preset, overrides, values) of the base with ``items`` applied in order.

        Raises ConfigError from the parameter files, presets or vector sizes (not from
        validation: call :meth:`SuiteConfig.from_values` on ``values``).
        """
        base_items = [(Target(k, k), v) for k, v in self.base.set]
        items = base_items + list(items)
        preset = self.base.preset
        for t, v in items:
            if t.param == 'preset':
                preset = v
        in_file = self.file_values.get('preset') or None
        if preset and in_file and preset != in_file:
            # load_config (and so the row's simulate command) lets the file's preset win
            raise ConfigError(f'the parameter file sets preset {in_file!r}; a spec cannot '
                              f'give another ({preset!r}): remove it from the file')
        preset = preset or in_file
        values = dict(self.file_values)
        if preset:
            if not isinstance(preset, str) or preset not in preset_names():
                raise ConfigError(f'unknown preset {preset!r}; known: '
                                  f'{", ".join(preset_names())}')
            values.update(self.preset_values(preset))
            values['preset'] = preset
        overrides: dict[str, Any] = {}
        for t, v in items:
            if t.param == 'preset':
                continue
            if t.index is None:
                values[t.param] = v
            else:
                values[t.param] = _set_element(t, values.get(
                    t.param, PARAM_BY_NAME[t.param].default), v, _joints(values))
            overrides[t.param] = values[t.param]
        if seed is not None:
            values['seed'] = overrides['seed'] = seed
        return preset, overrides, values


def _joints(values: Mapping[str, Any]) -> int:
    names = values.get('joint_names', PARAM_BY_NAME['joint_names'].default)
    return len(names) if isinstance(names, (list, tuple)) else 0


def _set_element(t: Target, current: Any, value: Any, n: int) -> list[Any]:
    vec = list(current) if isinstance(current, (list, tuple)) else [current]
    if len(vec) == 0:
        raise ConfigError(f'{t.text}: the base has no {t.param} to change one joint of '
                          f'(set all {n} values in base.set)')
    if len(vec) == 1:
        vec = vec * n
    if len(vec) != n or t.index >= n:
        raise ConfigError(f'{t.text}: the base {t.param} has {len(vec)} values for {n} '
                          'joints')
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f'{t.text} must be a number, got {value!r}')
    vec[t.index] = value
    return vec


@dataclass
class SweepSpec:
    """A parsed spec (see the module's docstring); :meth:`runs` expands it."""

    path: Path
    name: str
    text: str
    base: Base
    joint_names: tuple[str, ...]
    cases: list[tuple[str, list[tuple[Target, Any]]]]
    axes: list[tuple[Target, tuple[Any, ...]]]
    sample: Sample | None
    repeats: int
    seed: int
    chunk: int | None
    report: dict[str, Any]
    tune: dict[str, Any] | None
    raw: dict[str, Any] = field(repr=False, default_factory=dict)

    @property
    def points(self) -> int:
        """Design points: cases x grid combinations x sampled points."""
        n = max(1, len(self.cases))
        for _, vals in self.axes:
            n *= len(vals)
        return n * (self.sample.size if self.sample else 1)

    @property
    def size(self) -> int:
        return self.points * self.repeats

    @property
    def inputs(self) -> list[str]:
        """Names of the input columns, in spec order (plus ``case`` when there are cases)."""
        names = [t.text for t, _ in self.axes]
        if self.sample:
            names += [t.text for t in self.sample.targets]
        return (['case'] if self.cases else []) + names

    def runs(self, extra: list[tuple[Target, Any]] | None = None,
             validate: bool = True) -> list[Run]:
        """Every run, in order (case, grid, sample point, repeat), validated.

        ``extra`` is applied after everything (tune's trial gains).
        """
        resolver = Resolver(self.base)
        cases = self.cases or [('', [])]
        grid = list(itertools.product(*[[(t, v) for v in vals] for t, vals in self.axes]))
        samples = ([list(zip(self.sample.targets, p)) for p in self.sample.points()]
                   if self.sample else [[]])
        base_file = ''
        if self.base.params:
            base_file = hashlib.sha1(self.base.params.read_bytes()).hexdigest()
        out: list[Run] = []
        point = 0
        for label, case_items in cases:
            for combo in grid:
                for sampled in samples:
                    items = list(case_items) + list(combo) + list(sampled) + list(extra or [])
                    inputs = {t.text: v for t, v in list(combo) + list(sampled)}
                    if self.cases:
                        inputs = {'case': label, **inputs}
                    try:
                        # validated once per point: the repeats differ in the seed only
                        preset, overrides, values = resolver.resolve(items, self.seed)
                        if validate:
                            SuiteConfig.from_values(values)
                        for t, _ in items:  # a value read only under another setting
                            unread = t.param != 'preset' and not_read(
                                PARAM_BY_NAME[t.param], {'offline'}, values)
                            if unread:
                                raise ConfigError(f'{t.param} is {unread}')
                    except ConfigError as exc:
                        raise _fail(_where(label, combo, sampled, self.cases),
                                    str(exc)) from None
                    params = str(self.base.params) if self.base.params else None
                    for r in range(self.repeats):
                        seed = self.seed + r
                        ov = {**overrides, 'seed': seed}
                        key = hashlib.sha1(json.dumps(
                            [preset, params, base_file, ov], sort_keys=True,
                            default=str).encode()).hexdigest()[:16]
                        out.append(Run(len(out), point, r, seed, label, inputs, preset,
                                       params, ov, {**values, 'seed': seed}, key))
                    point += 1
        return out


def _where(label: str, combo, sampled, has_cases: bool) -> str:
    parts = ([f'case {label}'] if has_cases else []) + \
        [f'{t.text}={v!r}' for t, v in list(combo) + list(sampled)]
    return 'run (' + ', '.join(parts) + ')' if parts else 'base'


def load_spec(path: str | Path, *, tune: bool = False) -> SweepSpec:
    """Read and check a spec file; every run is validated by :meth:`SweepSpec.runs` (call
    it before running anything)."""
    path = Path(path)
    if not path.is_file():
        raise SpecError(f'spec file not found: {path}')
    text = path.read_text()
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise SpecError(f'cannot parse spec {path}: {first}') from None
    return parse_spec(raw, path=path, text=text, tune=tune)


def parse_spec(raw: Any, *, path: Path, text: str = '', tune: bool = False) -> SweepSpec:
    """Check a spec's mapping (see :func:`load_spec`)."""
    if not isinstance(raw, Mapping):
        raise SpecError(f'spec {path} must be a mapping (base, vary, sample, ...)')
    for key in raw:
        if key not in TOP_KEYS:
            raise _fail(str(key), f'unknown key (known: {", ".join(TOP_KEYS)})')
    name = raw.get('name', path.stem)
    if not isinstance(name, str) or not re.fullmatch(r'[\w.-]+', name):
        raise _fail('name', f'must be a simple name (letters, digits, ._-), got {name!r}')
    base = _parse_base(raw.get('base'), path.parent)
    try:
        resolver = Resolver(base)
        _, _, base_values = resolver.resolve([], None)
        base_cfg = SuiteConfig.from_values(base_values)
    except ConfigError as exc:
        raise _fail('base', str(exc)) from None
    joints = base_cfg.joint_names

    def check_value(where: str, t: Target | None, value: Any) -> None:
        """One value on the base (or, with t None, a case's items together)."""
        try:
            _, _, values = resolver.resolve([(t, value)] if t else value, None)
            SuiteConfig.from_values(values)
        except ConfigError as exc:
            raise _fail(where, f'{t.text} = {value!r}: {exc}' if t else str(exc)) from None

    cases = []
    raw_cases = raw.get('cases') or []
    if not isinstance(raw_cases, list):
        raise _fail('cases', f'must be a list of mappings, got {raw_cases!r}')
    for i, case in enumerate(raw_cases):
        where = f'cases[{i}]'
        if not isinstance(case, Mapping) or not case:
            raise _fail(where, f'must be a mapping of parameters, got {case!r}')
        label = case.get('label', None)
        items = []
        for key, value in case.items():
            if key == 'label':
                continue
            items.append((parse_target(f'{where}.{key}', key, joints), value))
        check_value(where, None, items)  # a case is one set of values: checked together
        if label is None:
            label = ','.join(f'{t.text}={v}' for t, v in items)
        if not isinstance(label, str) or not label:
            raise _fail(f'{where}.label', f'must be a non-empty string, got {label!r}')
        if label in [c[0] for c in cases]:
            raise _fail(f'{where}.label', f'{label!r} is used twice')
        cases.append((label, items))

    axes = []
    raw_vary = raw.get('vary') or {}
    if not isinstance(raw_vary, Mapping):
        raise _fail('vary', f'must map parameter names to values, got {raw_vary!r}')
    seen: set[str] = set()
    for key, value in raw_vary.items():
        where = f'vary.{key}'
        t = parse_target(where, key, joints)
        vals = axis_values(where, value)
        for v in vals:
            check_value(where, t, v)
        axes.append((t, vals))
        seen.add(t.text)

    sample = None
    if raw.get('sample') is not None:
        sample = _parse_sample(raw['sample'], joints, check_value, seen)

    repeats = _integer('repeats', raw.get('repeats', 1), 1, 100000)
    seed = _integer('seed', raw.get('seed', base_cfg.seed), 0)
    chunk = raw.get('chunk')
    if chunk is not None:
        chunk = _integer('chunk', chunk, 1, 4096)
    report = _parse_report(raw.get('report') or {}, joints)
    tune_raw = raw.get('tune')
    if tune and tune_raw is None:
        raise _fail('tune', 'a tune spec needs a tune section (params, objective, ...)')
    if tune_raw is not None and not isinstance(tune_raw, Mapping):
        raise _fail('tune', f'must be a mapping, got {tune_raw!r}')
    spec = SweepSpec(path=path, name=name, text=text, base=base, joint_names=joints,
                     cases=cases, axes=axes, sample=sample, repeats=repeats, seed=seed,
                     chunk=chunk, report=report, tune=dict(tune_raw) if tune_raw else None,
                     raw=dict(raw))
    check_inputs(spec)
    return spec


def _parse_base(raw: Any, root: Path) -> Base:
    if raw is None:
        return Base()
    if isinstance(raw, str):
        raw = {'preset': raw}
    _mapping('base', raw, ('preset', 'params', 'set'))
    preset = raw.get('preset')
    if preset is not None and (not isinstance(preset, str) or preset not in preset_names()):
        raise _fail('base.preset', f'unknown preset {preset!r}; known: '
                    f'{", ".join(preset_names())}')
    params = raw.get('params')
    if params is not None:
        if not isinstance(params, str) or not params:
            raise _fail('base.params', f'must be a path, got {params!r}')
        p = Path(params)
        params = (p if p.is_absolute() else root / p).resolve()
        if not params.is_file():
            raise _fail('base.params', f'file not found: {params}')
    sets = raw.get('set') or {}
    if not isinstance(sets, Mapping):
        raise _fail('base.set', f'must map parameter names to values, got {sets!r}')
    items = []
    for key, value in sets.items():
        if key == 'preset':
            raise _fail('base.set.preset', 'give the preset as base.preset')
        t = parse_target(f'base.set.{key}', key, tuple(PARAM_BY_NAME['joint_names'].default))
        if t.index is not None:
            raise _fail(f'base.set.{key}', 'base.set takes whole parameters, not [joint]')
        items.append((key, value))
    return Base(preset, params, tuple(items))


def _parse_sample(raw: Any, joints, check_value, seen: set[str]) -> Sample:
    _mapping('sample', raw, ('method', 'n', 'seed', 'params', 'levels'))
    method = raw.get('method', 'lhs')
    if method not in sampling.METHODS:
        raise _fail('sample.method', f'must be one of {", ".join(sampling.METHODS)}; got '
                    f'{method!r}')
    if 'n' not in raw:
        raise _fail('sample.n', 'is required (points, or the base size of saltelli/morris)')
    n = _integer('sample.n', raw['n'], 1, 1_000_000)
    if method in ('sobol', 'saltelli') and n & (n - 1):
        raise _fail('sample.n', f'must be a power of two for {method} (its balance '
                    f'properties need it), got {n}')
    if method == 'morris' and n < 2:
        raise _fail('sample.n', 'morris needs at least 2 trajectories')
    seed = _integer('sample.seed', raw.get('seed', 0), 0)
    levels = _integer('sample.levels', raw.get('levels', 4), 2, 64)
    if 'levels' in raw and method != 'morris':
        raise _fail('sample.levels', 'only morris takes levels')
    params = raw.get('params')
    if not isinstance(params, Mapping) or not params:
        raise _fail('sample.params', 'must map one or more parameter names to ranges')
    dims, targets = [], []
    for key, value in params.items():
        where = f'sample.params.{key}'
        t = parse_target(where, key, joints)
        if t.text in seen:
            raise _fail(where, f'{t.text} is also a grid axis in vary')
        dim = dimension(where, t.text, value)
        for v in (dim.choices if dim.choices is not None else (dim.low, dim.high)):
            check_value(where, t, v)
        dims.append(dim)
        targets.append(t)
    if method in ('saltelli', 'morris') and len(dims) < 2:
        raise _fail('sample.params', f'{method} needs two or more parameters')
    return Sample(method, n, seed, tuple(dims), tuple(targets), levels)


REPORT_KEYS = ('metrics', 'heatmaps', 'pareto', 'sensitivity', 'top')


def _metric(where: str, name: Any, joints) -> str:
    if name not in metric_names(joints):
        raise _fail(where, f'unknown measure {name!r} (e.g. {", ".join(SUMMARY)}, or '
                    f'pos_rms_{joints[0]} ...)')
    return name


def _parse_report(raw: Any, joints) -> dict[str, Any]:
    """``report``: which measures and plots the summary and report show."""
    _mapping('report', raw, REPORT_KEYS)
    out: dict[str, Any] = {}
    metrics = raw.get('metrics', ['pos_rms_max', 'dis_rms_max', 'tau_rms_max', 'lag_max'])
    if not isinstance(metrics, list) or not metrics:
        raise _fail('report.metrics', 'must be a list of measures')
    out['metrics'] = [_metric(f'report.metrics[{i}]', m, joints) for i, m in enumerate(metrics)]
    heat = raw.get('heatmaps')
    if heat is not None:
        if not isinstance(heat, list):
            raise _fail('report.heatmaps', 'must be a list of {x, y, metric}')
        out['heatmaps'] = []
        for i, h in enumerate(heat):
            where = f'report.heatmaps[{i}]'
            _mapping(where, h, ('x', 'y', 'metric'))
            if 'x' not in h or 'y' not in h:
                raise _fail(where, 'needs x and y (input names)')
            out['heatmaps'].append({'x': str(h['x']), 'y': str(h['y']), 'metric': _metric(
                f'{where}.metric', h.get('metric', 'pos_rms_max'), joints)})
    pareto = raw.get('pareto', {})
    _mapping('report.pareto', pareto, ('x', 'y'))
    out['pareto'] = {'x': _metric('report.pareto.x', pareto.get('x', 'pos_rms_max'), joints),
                     'y': _metric('report.pareto.y', pareto.get('y', 'tau_rms_max'), joints)}
    sens = raw.get('sensitivity', {})
    _mapping('report.sensitivity', sens, ('metrics', 'log'))
    sm = sens.get('metrics', ['pos_rms_max', 'dis_rms_max', 'tau_rms_max'])
    if not isinstance(sm, list) or not sm:
        raise _fail('report.sensitivity.metrics', 'must be a list of measures')
    log = sens.get('log', True)
    if not isinstance(log, bool):
        raise _fail('report.sensitivity.log', f'must be true or false, got {log!r}')
    out['sensitivity'] = {'metrics': [_metric(f'report.sensitivity.metrics[{i}]', m, joints)
                                      for i, m in enumerate(sm)], 'log': log}
    out['top'] = _integer('report.top', raw.get('top', 5), 0, 1000)
    return out


def check_inputs(spec: SweepSpec) -> None:
    """The report's heat maps name inputs of the spec."""
    names = set(spec.inputs)
    for i, h in enumerate(spec.report.get('heatmaps') or []):
        for axis in ('x', 'y'):
            if h[axis] not in names:
                raise _fail(f'report.heatmaps[{i}].{axis}', f'{h[axis]!r} is not an input '
                            f'of this sweep (inputs: {", ".join(spec.inputs) or "none"})')
