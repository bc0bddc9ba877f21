"""A bounded, seeded fuzz of every entry point of the compiled kernels, one process per case.

Valid arguments come from a *world* (an ``.npz`` of real blocks that
``test_fuzz_kernels.build_world`` makes through the Python layer: ``pack_chain``,
``plant_block``, the objects' own blocks, mid-dig, on three chains and on hydraulic
actuation, with the hydraulic blocks); each case copies them,
corrupts them one way (an index or count field set to -1, n, MAXN, NaN, inf, 1e300, ...;
a buffer too short, of another dtype, strided, read-only, unaligned, ...; a time near
INT64_MAX, dt_ns 0 or negative, steps 2**61; knots with NaN; a list emptied by an
``__index__``; a thread changing the blocks while ``run`` has released the GIL), or a few
ways at random, and calls the entry point in a forked child (``forkcase.run_forked``).

Each case says what it expects: ``ok`` (returns), ``refuse`` (raises KernelInputError),
``raise`` (raises something, e.g. TypeError for a str where an int goes), or ``any``; every
case must end normally, with no signal and no sanitizer report on stderr.

Run as a script (the sanitize tier's test runs it, see test_fuzz_kernels.py) it imports
only numpy and the kernels, so a fork is cheap, and writes one JSON line per case::

    python test/sanitize/fuzz_kernels.py WORLD.npz --cases 8000 --seed 20 [--shard 0/2]
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
import json
import math
from pathlib import Path
import random
import sys
import threading
import time
from typing import Any, Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # test/: forkcase
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository

from backhoe_dob.core.model import kernels
from forkcase import run_forked, sanitizer_report

K = kernels._k
MAXN, MAXG = (K.MAXN, K.MAXG) if K is not None else (8, 64)
#: what ``run`` allows for steps + offset, and for times (see _kernels.c)
ROWS_LIMIT = (2 ** 63 - 1) // 8
TIME_LIMIT = 2 ** 62 - 1
#: 'hydraulic': the planar dig on hydraulic actuation, whose run dicts carry the hydraulic
#: blocks (every variant has hydraulic blocks for the hydraulic entry points)
VARIANTS = ('planar', 'full', 'payload', 'hydraulic')
#: rows of the run records in the world (steps + offset of a valid run call stay below)
ROWS = 64
#: Every entry point, as _kernels.c's PyMethodDef lists them (a test checks the list).
ENTRIES = ('crba', 'rnea', 'nle', 'gravity', 'aba', 'coriolis', 'tip', 'momentum',
           'plant_step', 'plant_step_n', 'plant_hold', 'plant_update_load', 'plant_load',
           'plant_accel', 'payload_torque', 'obs_update', 'ctrl_update', 'quintic', 'run',
           'hyd_rates', 'hyd_torque', 'hyd_plant_step', 'hyd_plant_measure', 'force_update',
           'force_applied')
CHAIN_FNS = ENTRIES[:8]
PLANT_FNS = ENTRIES[8:15]
HYD_FNS = ENTRIES[19:]
#: the parameter block kinds of each hydraulic entry point
HYD_KINDS = {'hyd_rates': ['hyd_p'], 'hyd_torque': ['hyd_p'],
             'hyd_plant_step': ['plant_p', 'hyd_plant_p'],
             'hyd_plant_measure': ['plant_p', 'hyd_plant_p'], 'force_update': ['force_p'],
             'force_applied': ['force_p']}
#: the hydraulic keys of a run dict (only the 'hydraulic' variant's dicts have them)
HYD_RUN_KEYS = ('hyd_plant_p', 'hyd_s', 'force_p', 'force_s', 'pnoise', 'pressure',
                'pressure_true', 'valve', 'spool', 'tau_applied', 'tau_measured')
NAN, INF = math.nan, math.inf
#: values an index or count field is set to (each checked against the field's range)
INDEX_VALUES = (-1.0, 'n', 'n+1', 7.0, 8.0, 9.0, 64.0, 65.0, 1000.0, 2.0 ** 31, -2.0 ** 31,
                2.0 ** 63, 1e300, -1e300, NAN, INF, -INF, 0.5, 'n-0.5', -0.0)


# -- the world -----------------------------------------------------------------------------
class World:
    """The blocks of ``build_world``'s ``.npz``; every access returns a fresh copy."""

    def __init__(self, path: str | Path) -> None:
        with np.load(path) as z:
            self._a = {k: z[k] for k in z.files}
        self.copies = True

    def a(self, v: str, key: str) -> np.ndarray:
        a = self._a[f'{v}.{key}']
        return a.copy() if self.copies else a

    def i(self, v: str, key: str) -> int:
        return int(self._a[f'{v}.{key}'])

    def n(self, v: str) -> int:
        return self.i(v, 'n')


def _field_offsets() -> dict[str, dict[str, int]]:
    """Offsets of the index fields in each parameter block."""
    o = kernels.offset
    chain = {'n': o('Chain', 'n'), 'tip_parent': o('Chain', 'tip_parent')}
    plant = {k: o('PlantP', 'chain') + v for k, v in chain.items()}
    plant.update(swing=o('PlantP', 'swing'),
                 link=o('PlantP', 'payload') + o('Payload', 'link'),
                 ng=o('PlantP', 'soil') + o('Soil', 'ng'))
    act = o('HydP', 'act')
    size = K.LAYOUT['HydAct']['_size'][1] if K is not None else 19
    hyd = {'n_act': o('HydP', 'n_act'), 'load_sensing': o('HydP', 'load_sensing'),
           'spool_order': o('HydP', 'spool_order')}
    for i in (0, 1):
        hyd[f'kind{i}'] = act + i * size + o('HydAct', 'kind')
        hyd[f'joint{i}'] = act + i * size + o('HydAct', 'joint')
    hyd_plant = {k: o('HydPlantP', 'hyd') + v for k, v in hyd.items()}
    hyd_plant.update(substeps=o('HydPlantP', 'substeps'),
                     substep_factor=o('HydPlantP', 'substep_factor'),
                     sens_exact=o('HydPlantP', 'sens_exact'))
    force = {k: o('ForceP', 'hyd') + v for k, v in hyd.items()}
    force.update(deadband_comp=o('ForceP', 'deadband_comp'))
    return {'chain': chain, 'plant_p': plant,
            'obs_p': {k: o('ObsP', 'chain') + v for k, v in chain.items()},
            'ctrl_p': {k: o('CtrlP', 'chain') + v for k, v in chain.items()},
            'hyd_p': hyd, 'hyd_plant_p': hyd_plant, 'force_p': force}


def _index_positions(kind: str) -> set[int]:
    """Where a block of ``kind`` holds an index or count: its fields, and the kind and joint
    of every actuator (the fuzz sets only actuators 0 and 1's, see _field_offsets)."""
    fields = _field_offsets()[kind]
    idx = set(fields.values())
    if 'kind0' in fields and K is not None:
        size = K.LAYOUT['HydAct']['_size'][1]
        for i in range(MAXN):
            idx.update({fields['kind0'] + i * size, fields['joint0'] + i * size})
    return idx


def _count_field(kind: str) -> str:
    """The field of a block of ``kind`` that counts its joints (or actuators)."""
    return 'n_act' if 'n_act' in _field_offsets()[kind] else 'n'


def _field_range(field: str, n: int) -> tuple[int, int]:
    return {'n': (1, MAXN), 'tip_parent': (0, n - 1), 'swing': (-1, n - 1),
            'link': (0, n - 1), 'ng': (1, MAXG), 'n_act': (n, n), 'load_sensing': (0, 1),
            'spool_order': (1, 2), 'kind0': (0, 1), 'kind1': (0, 1), 'joint0': (0, 0),
            'joint1': (1, 1), 'substeps': (0, 10000), 'substep_factor': (1, 100),
            'sens_exact': (0, 1), 'deadband_comp': (0, 1)}[field]


def _index_value(value: Any, n: int) -> float:
    if isinstance(value, str):
        return {'n': float(n), 'n+1': n + 1.0, 'n-0.5': n - 0.5}[value]
    return float(value)


def _valid_index(x: float, lo: int, hi: int) -> bool:
    return lo <= x <= hi and x == math.floor(x)


# -- valid arguments of each entry point -----------------------------------------------------
@dataclass
class Arg:
    """One argument: its role decides the corruptions that apply."""

    role: str          # 'block' (parameter), 'state', 'in', 'out', 'scalar', 'list'
    kind: str = ''     # block: chain/plant_p/obs_p/ctrl_p; scalar: vd/dt/count/t/steps/...
    optional: bool = False  # None is accepted
    at_least: bool = False  # a longer buffer is accepted (knots, p_first, records)


def _records(n: int, rows: int = ROWS, hydraulic: bool = False) -> dict[str, np.ndarray]:
    rec = {k: np.zeros((rows, n)) for k in ('q', 'v', 'q_d', 'v_d', 'a_d', 'tau', 'tau_dis',
                                            'tau_dis_hat', 'q_true')}
    rec.update(t=np.zeros(rows), force=np.zeros((rows, 3)), payload=np.zeros(rows))
    if hydraulic:
        rec.update({k: np.zeros((rows, 2 * n)) for k in ('pressure', 'pressure_true')})
        rec.update({k: np.zeros((rows, n)) for k in ('valve', 'spool', 'tau_applied',
                                                     'tau_measured')})
    return rec


def run_blocks(d: dict) -> list[tuple[np.ndarray, str]]:
    """The parameter blocks of a run dict, with their kinds."""
    return [(d[k], k) for k in ('plant_p', 'obs_p', 'ctrl_p', 'hyd_plant_p', 'force_p')
            if k in d]


def run_states(d: dict) -> list[np.ndarray]:
    """The state blocks of a run dict."""
    return [d[k] for k in ('plant_s', 'obs_s', 'hyd_s', 'force_s') if k in d]


def loop_dict(w: World, v: str, records: bool = True) -> dict:
    """A valid simulation dict of ``run`` on variant ``v`` (records of ROWS rows); the
    'hydraulic' variant's with its hydraulic blocks, transducer noise and records."""
    d = {key: w.a(v, key) for key in ('plant_p', 'plant_s', 'obs_p', 'obs_s', 'ctrl_p',
                                       'knots', 'K', 'p_first', 'p_last')}
    d.update(t_ns=w.i(v, 't_ns'), dt_ns=w.i(v, 'dt_ns'), obs_t_ns=w.i(v, 'obs_t_ns'),
             ref_start_ns=0, sums=np.zeros(K.LAYOUT['Sums']['_size'][1]) if K else None)
    hydraulic = v == 'hydraulic'
    if hydraulic:
        d.update({key: w.a(v, key) for key in ('hyd_plant_p', 'hyd_s', 'force_p', 'force_s')})
    if records:
        if hydraulic:
            d['pnoise'] = np.full((ROWS, 2 * w.n(v)), 1e3)
        d.update(_records(w.n(v), hydraulic=hydraulic))
    return d


def valid_call(w: World, entry: str, v: str, rng: random.Random) -> tuple[list, list[Arg]]:
    """Arguments of a call of ``entry`` that succeeds, with their roles."""
    n = w.n(v)
    S = w.a(v, 'plant_s')
    q = S[kernels.offset('PlantS', 'q'):][:n].copy()
    vel = S[kernels.offset('PlantS', 'v'):][:n].copy()
    def x(scale: float = 1.0) -> np.ndarray:
        return np.array([rng.gauss(0.0, scale) for _ in range(n)])

    def e(size: int = n) -> np.ndarray:
        return np.empty(size)
    chain, P = w.a(v, 'chain'), w.a(v, 'plant_p')
    blk, st = Arg('block', 'chain'), Arg('state')
    IN, OUT = Arg('in'), Arg('out')
    if entry in CHAIN_FNS:
        args, roles = {
            'crba': ([chain, q, e(n * n)], [blk, IN, OUT]),
            'rnea': ([chain, q, vel, x(2.0), e()], [blk, IN, IN, IN, OUT]),
            'nle': ([chain, q, vel, e()], [blk, IN, IN, OUT]),
            'gravity': ([chain, q, e()], [blk, IN, OUT]),
            'aba': ([chain, q, vel, x(100.0), e()], [blk, IN, IN, IN, OUT]),
            'coriolis': ([chain, q, vel, e(n * n)], [blk, IN, IN, OUT]),
            'tip': ([chain, q, e(3), e(3 * n), e(9)], [blk, IN, OUT, OUT, OUT]),
            'momentum': ([chain, q, vel, e(), e(), e()], [blk, IN, IN, OUT, OUT, OUT]),
        }[entry]
        return args, roles
    pb = Arg('block', 'plant_p')
    vd = float(S[kernels.offset('PlantS', 'v_d')])
    if entry in PLANT_FNS:
        return {
            'plant_step': ([P, S, x(100.0)], [pb, st, IN]),
            'plant_step_n': ([P, S, x(100.0), 3], [pb, st, IN, Arg('scalar', 'count')]),
            'plant_hold': ([P, S], [pb, st]),
            'plant_update_load': ([P, S], [pb, st]),
            'plant_load': ([P, q, vel, vd, e(), e(3)],
                           [pb, IN, IN, Arg('scalar', 'vd'), OUT, OUT]),
            'plant_accel': ([P, q, vel, vd, x(100.0), e()],
                            [pb, IN, IN, Arg('scalar', 'vd'), IN, OUT]),
            'payload_torque': ([P, q, vel, vd, x(2.0), e()],
                               [pb, IN, IN, Arg('scalar', 'vd'), IN, OUT]),
        }[entry]
    if entry == 'obs_update':
        return ([w.a(v, 'obs_p'), w.a(v, 'obs_s'), w.i(v, 'dt_ns'), q, vel, x(100.0), e()],
                [Arg('block', 'obs_p'), st, Arg('scalar', 'dt'), IN, IN, IN, OUT])
    if entry == 'ctrl_update':
        return ([w.a(v, 'ctrl_p'), q, vel, q + 0.01, x(), x(), x(10.0), e(), e()],
                [Arg('block', 'ctrl_p'), IN, IN, IN, IN, IN, Arg('in', optional=True), OUT,
                 OUT])
    if entry == 'quintic':
        knots = w.a(v, 'knots')
        t = rng.uniform(float(knots[0]) - 1.0, float(knots[-1]) + 1.0)
        return ([knots, w.a(v, 'K'), w.a(v, 'p_first'), w.a(v, 'p_last'), t, e(3 * n)],
                [Arg('in', 'knots', at_least=True), Arg('in', 'K'),
                 Arg('in', 'p_first', at_least=True), IN, Arg('scalar', 't'), OUT])
    if entry == 'run':
        return ([[loop_dict(w, v)], 32, 16],
                [Arg('list'), Arg('scalar', 'steps'), Arg('scalar', 'offset')])
    if entry in HYD_FNS:
        X = w.a(v, 'hyd_s')
        pr = np.array([rng.uniform(0.5e6, 15e6) for _ in range(2 * n)])
        x4 = np.concatenate([pr[0::2], pr[1::2], x(0.5), x(20.0)])
        u = x(0.7)
        hb, hp, fb = Arg('block', 'hyd_p'), Arg('block', 'hyd_plant_p'), Arg('block', 'force_p')
        F, FS = w.a(v, 'force_p'), w.a(v, 'force_s')
        return {
            'hyd_rates': ([w.a(v, 'hyd_p'), q, vel, x4, u, e(), e(4 * n), e(2 * n)],
                          [hb, IN, IN, IN, IN, OUT, OUT, OUT]),
            'hyd_torque': ([w.a(v, 'hyd_p'), q, vel, pr, 0.9, e()],
                           [hb, IN, IN, IN, Arg('scalar', 'scale'), OUT]),
            'hyd_plant_step': ([P, w.a(v, 'hyd_plant_p'), S, X, u], [pb, hp, st, st, IN]),
            'hyd_plant_measure': ([P, w.a(v, 'hyd_plant_p'), S, X, x(2e4)[:n].repeat(2),
                                   e(2 * n)], [pb, hp, st, st, Arg('in', optional=True),
                                               OUT]),
            'force_update': ([F, FS, q, vel, pr, x(100.0), x(), x(2.0), e()],
                             [fb, st, IN, IN, IN, IN, IN, IN, OUT]),
            'force_applied': ([F, FS, q, vel, pr, e()], [fb, st, IN, IN, IN, OUT]),
        }[entry]
    raise KeyError(entry)


#: the dict entries of a run simulation: (key, role)
RUN_KEYS = {'plant_p': Arg('block', 'plant_p'), 'plant_s': Arg('state'),
            'obs_p': Arg('block', 'obs_p'), 'obs_s': Arg('state'),
            'ctrl_p': Arg('block', 'ctrl_p'), 'knots': Arg('in', 'knots', at_least=True),
            'K': Arg('in', 'K'), 'p_first': Arg('in'), 'p_last': Arg('in'),
            'qnoise': Arg('in', optional=True, at_least=True),
            'vnoise': Arg('in', optional=True, at_least=True),
            'sums': Arg('state', optional=True)}
RUN_KEYS.update({k: Arg('out', optional=True, at_least=True) for k in (
    't', 'q', 'v', 'q_d', 'v_d', 'a_d', 'tau', 'tau_dis', 'tau_dis_hat', 'force', 'q_true',
    'payload')})
RUN_KEYS.update({'hyd_plant_p': Arg('block', 'hyd_plant_p'), 'hyd_s': Arg('state'),
                 'force_p': Arg('block', 'force_p'), 'force_s': Arg('state'),
                 'pnoise': Arg('in', optional=True, at_least=True)})
RUN_KEYS.update({k: Arg('out', optional=True, at_least=True) for k in HYD_RUN_KEYS[5:]})


# -- corruptions ---------------------------------------------------------------------------
#: buffer corruptions: name -> (make(a), refused?) where refused is True, False (accepted)
#: or None (depends: size for at-least buffers, writability, ...)
def _unaligned(a: np.ndarray) -> np.ndarray:
    raw = bytearray(a.size * 8 + 8)
    u = np.frombuffer(raw, dtype=np.float64, count=a.size, offset=1 if
                      np.frombuffer(raw, np.uint8).ctypes.data % 8 == 0 else 0)
    u[...] = a.ravel()
    return u


def _readonly(a: np.ndarray) -> np.ndarray:
    b = a.copy()
    b.flags.writeable = False
    return b


def _flat(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).ravel()


def _fortran(a: np.ndarray) -> np.ndarray:
    """The same values in a (2, size/2) Fortran-ordered array (not C-contiguous)."""
    f = _flat(a)
    if f.size >= 4 and f.size % 2 == 0:
        return np.asfortranarray(f.reshape(2, -1))
    return np.repeat(f, 2)[::2]


BUFFER = {
    'short': (lambda a: _flat(a)[:-1].copy(), True),
    'long': (lambda a: np.append(_flat(a), 0.0), None),
    'empty': (lambda a: np.empty(0), True),
    'float32': (lambda a: a.astype(np.float32), True),
    'int64': (lambda a: a.astype(np.int64), True),
    'big-endian': (lambda a: a.astype('>f8'), True),
    'strided': (lambda a: np.repeat(_flat(a), 2)[::2], None),
    'readonly': (_readonly, None),
    'unaligned': (_unaligned, True),
    '2d': (lambda a: _flat(a).reshape(1, -1), False),
    'fortran': (lambda a: _fortran(a), None),
    'memoryview': (lambda a: memoryview(bytearray(_flat(a).tobytes())).cast('d'), False),
    'bytes': (lambda a: _flat(a).tobytes(), True),
    'list': (lambda a: _flat(a).tolist(), True),
    'none': (lambda a: None, None),
    'str': (lambda a: 'abc', True),
    'int': (lambda a: 7, True),
    'object': (lambda a: np.array(_flat(a), dtype=object), True),
    'complex': (lambda a: a.astype(complex), True),
    'structured': (lambda a: np.zeros(max(1, a.size), dtype=[('x', '<f8')]), True),
}


def _buffer_expect(name: str, a: np.ndarray, role: Arg) -> str:
    refused = BUFFER[name][1]
    if name == 'none':
        refused = not role.optional
    elif name == 'readonly':
        refused = role.role in ('out', 'state')
    elif name == 'strided':
        refused = a.size > 1
    elif name == 'fortran':
        refused = a.size > 1
    elif name == 'long':
        refused = not role.at_least
    if role.at_least and name in ('short', 'long', 'empty'):
        return 'any'  # a longer/shorter knot table or p_first changes what the rest needs
    if role.kind in ('knots', 'p_first', 'K') and refused is False:
        return 'any'
    if refused is True:
        return 'refuse'
    return 'any'


class EvilIndex:
    """An int whose ``__index__`` first does something to the caller's arguments."""

    def __init__(self, value: int, action: Callable[[], None]) -> None:
        self.value, self.action = value, action

    def __index__(self) -> int:
        self.action()
        return self.value

    __int__ = __index__


class EvilFloat:
    """A float whose ``__float__`` first does something to the caller's arguments."""

    def __init__(self, value: float, action: Callable[[], None]) -> None:
        self.value, self.action = value, action

    def __float__(self) -> float:
        self.action()
        return self.value


#: knot-table corruptions: name -> f(knots, middle index), filled in by Cases.knots
KNOTS: dict[str, Callable[[np.ndarray, int], None]] = {}


def _set_field(block: np.ndarray, kind: str, field: str, value: float) -> None:
    block[_field_offsets()[kind][field]] = value


def _corrupt_all(block: np.ndarray, kind: str) -> None:
    """Every index field of a parameter block out of range."""
    for field in _field_offsets()[kind]:
        _set_field(block, kind, field, 100.0)


@dataclass
class Case:
    id: int
    entry: str
    variant: str
    label: str
    expect: str                 # 'ok', 'refuse', 'raise' or 'any'
    make: Callable[[], Callable[[], Any]]  # built in the child: returns the call


def _call(entry: str, args: list) -> Callable[[], Any]:
    fn = getattr(K, entry)
    return lambda: fn(*args)


class Cases:
    """Every case of a fuzz run, in a seeded order."""

    def __init__(self, world: World, seed: int) -> None:
        self.w = world
        self.seed = seed
        self.out: list[Case] = []

    def add(self, entry: str, v: str, label: str, expect: str,
            prepare: Callable[[list, list[Arg], random.Random], Callable[[], Any] | None]
            ) -> None:
        """A case: ``prepare(args, roles, rng)`` corrupts valid arguments in place (in the
        child) and may return the call to make instead of ``entry(*args)``."""
        cid = len(self.out)
        seed, w = self.seed * 1_000_003 + cid, self.w

        def make() -> Callable[[], Any]:
            rng = random.Random(seed)
            args, roles = valid_call(w, entry, v, rng)
            call = prepare(args, roles, rng)
            return call if call is not None else _call(entry, args)
        self.out.append(Case(cid, entry, v, label, expect, make))

    # -- systematic families ---------------------------------------------------------------
    def baseline(self) -> None:
        for entry in ENTRIES:
            for v in VARIANTS:
                self.add(entry, v, 'valid', 'ok', lambda a, r, g: None)

    def index_fields(self) -> None:
        """Each index or count field of each parameter block set to each INDEX_VALUE."""
        k = 0
        for entry in ENTRIES:
            kinds = (['plant_p', 'obs_p', 'ctrl_p', 'hyd_plant_p', 'force_p'] if entry == 'run'
                     else ['chain'] if entry in CHAIN_FNS else ['plant_p'] if entry in PLANT_FNS
                     else ['obs_p'] if entry == 'obs_update'
                     else ['ctrl_p'] if entry == 'ctrl_update'
                     else HYD_KINDS.get(entry, []))
            for kind in kinds:
                for field in _field_offsets()[kind]:
                    for raw in INDEX_VALUES:
                        v = VARIANTS[k % len(VARIANTS)]
                        k += 1
                        if entry == 'run' and kind in HYD_RUN_KEYS:
                            v = 'hydraulic'  # the blocks of a hydraulic run's dict
                        n = self.w.n(v)
                        value = _index_value(raw, n)
                        lo, hi = _field_range(field, n)
                        expect = 'any' if _valid_index(value, lo, hi) else 'refuse'
                        self.add(entry, v, f'{kind}.{field} = {value!r}', expect,
                                 self._set_index(entry, kind, field, value))

    @staticmethod
    def _set_index(entry: str, kind: str, field: str, value: float):
        def prepare(args, roles, rng):
            if entry == 'run':
                _set_field(args[0][0][kind], kind, field, value)
            else:  # the block of that kind (an entry point may take two)
                i = next(i for i, r in enumerate(roles) if r.role == 'block' and r.kind == kind)
                _set_field(args[i], kind, field, value)
        return prepare

    def buffers(self) -> None:
        """Each array argument (and each array of a run dict) corrupted each way."""
        k = 0
        for entry in ENTRIES:
            # the sizes of the valid arguments, once per variant (the parent stays small:
            # what it allocates, every forked child copies)
            sizes = {}
            for v in VARIANTS:
                self.w.copies = False
                try:
                    args, roles = valid_call(self.w, entry, v, random.Random(0))
                finally:
                    self.w.copies = True
                items = args[0][0].items() if entry == 'run' else enumerate(args)
                sizes[v] = {i: np.asarray(a).size for i, a in items
                            if isinstance(a, np.ndarray)}
                del args
            if entry == 'run':
                slots = [(key, role) for key, role in RUN_KEYS.items()]
            else:
                slots = [(i, role) for i, role in enumerate(roles)
                         if role.role in ('block', 'state', 'in', 'out')]
            for slot, role in slots:
                for name in BUFFER:
                    v = VARIANTS[k % len(VARIANTS)]
                    k += 1
                    if entry == 'run' and slot in HYD_RUN_KEYS:
                        v = 'hydraulic'  # an ideal dict refuses any hydraulic key
                    # an optional run array the valid dict leaves out: ROWS x n
                    size = sizes[v].get(slot, ROWS * self.w.n(v))
                    expect = _buffer_expect(name, np.empty(size), role)
                    if entry == 'run' and role.optional and name in ('long',):
                        expect = 'any'
                    self.add(entry, v, f'{slot} {name}', expect,
                             self._buffer(entry, slot, name))

    @staticmethod
    def _buffer(entry: str, slot: Any, name: str):
        def prepare(args, roles, rng):
            make = BUFFER[name][0]
            if entry == 'run':
                d = args[0][0]
                a = d.get(slot)
                if a is None:
                    a = np.zeros(ROWS * d['p_first'].size)
                d[slot] = make(np.asarray(a))
            else:
                args[slot] = make(np.asarray(args[slot]))
        return prepare

    def aliases(self) -> None:
        """Outputs that are views of the inputs or of the state or parameter blocks."""
        def alias(target: str):
            def prepare(args, roles, rng):
                outs = [i for i, r in enumerate(roles) if r.role == 'out']
                ins = [i for i, r in enumerate(roles) if r.role in ('in', 'state', 'block')
                       and isinstance(args[i], np.ndarray)]
                for i in outs:
                    size = np.asarray(args[i]).size
                    src = [j for j in ins if args[j].size >= size]
                    if target == 'first' and src:
                        args[i] = args[src[0]][:size]
                    elif target == 'last' and src:
                        args[i] = args[src[-1]][-size:]
                    elif target == 'same' and outs:
                        args[i] = np.asarray(args[outs[0]]).ravel()[:size] if \
                            np.asarray(args[outs[0]]).size >= size else args[i]
            return prepare
        for entry in ENTRIES:
            if entry == 'run':
                continue
            for v in VARIANTS:
                for target in ('first', 'last', 'same'):
                    self.add(entry, v, f'outputs alias {target}', 'any', alias(target))
        # obs_update's out a view of the state's estimate (memcpy with overlap before)
        for v in VARIANTS:
            hat = kernels.offset('ObsS', 'hat')
            def obs_alias(args, roles, rng, hat=hat):
                S = args[1]
                S[kernels.offset('ObsS', 'started')] = 0.0
                args[6] = S[hat:hat + args[6].size]
            self.add('obs_update', v, 'out is the state estimate, first sample', 'any',
                     obs_alias)
        # run: a record that is the plant state, two simulations on one dict
        for v in VARIANTS:
            def run_alias(args, roles, rng):
                d = args[0][0]
                d['v'] = d['tau'] = d['q_true'] = d['q']
                d['payload'] = d['t']
                args[0].append(d)
            self.add('run', v, 'same dict twice, records alias', 'any', run_alias)

    def scalars(self) -> None:
        """Scalar arguments: v_d, obs dt_ns, step counts, times, run's ints."""
        too_big = 2 ** 1100
        vd_values = [(NAN, 'any'), (INF, 'any'), (-INF, 'any'), (1e300, 'any'),
                     (-1.0, 'any'), (0.0, 'any'), ('x', 'raise'), (None, 'raise'),
                     (too_big, 'raise'), (True, 'any')]
        for entry in ('plant_load', 'plant_accel', 'payload_torque'):
            for k, (value, expect) in enumerate(vd_values):
                v = VARIANTS[k % 3]
                self.add(entry, v, f'v_d = {value!r:.40}', expect, self._scalar(3, value))
        for k, (value, expect) in enumerate(vd_values):  # the torque's friction scale
            self.add('hyd_torque', VARIANTS[k % 4], f'scale = {value!r:.40}', expect,
                     self._scalar(4, value))
        for k, value in enumerate((None, np.zeros(1), 'x')):  # the reading's noise
            self.add('hyd_plant_measure', VARIANTS[k % 4], f'noise = {value!r:.20}',
                     'ok' if value is None else 'raise', self._scalar(4, value))
        dt_values = [(0, 'refuse'), (-1, 'refuse'), (1, 'any'), (2 ** 62, 'refuse'),
                     (TIME_LIMIT, 'any'), (2 ** 63 - 1, 'refuse'), (2 ** 63, 'refuse'),
                     (-2 ** 63, 'refuse'), (2 ** 64, 'refuse'), (-2 ** 64, 'refuse'),
                     (1.5, 'raise'), (NAN, 'raise'), ('x', 'raise'), (None, 'raise'),
                     (True, 'any')]
        for k, (value, expect) in enumerate(dt_values):
            for v in VARIANTS:
                self.add('obs_update', v, f'dt_ns = {value!r}', expect, self._scalar(2, value))
        # the first sample: dt_ns is not used, >= 0 accepted
        for value, expect in ((0, 'ok'), (1, 'ok'), (-1, 'refuse'), (-2 ** 62, 'refuse')):
            def first(args, roles, rng, value=value):
                args[1][:] = 0.0
                args[2] = value
            self.add('obs_update', 'planar', f'first sample, dt_ns = {value}', expect, first)
        count_values = [(-1, 'refuse'), (0, 'ok'), (1, 'ok'), (2 ** 63, 'refuse'),
                        (-2 ** 63, 'refuse'), (2 ** 70, 'refuse'), (1.0, 'raise'),
                        ('x', 'raise'), (None, 'raise')]
        for k, (value, expect) in enumerate(count_values):
            self.add('plant_step_n', VARIANTS[k % 3], f'count = {value!r}', expect,
                     self._scalar(3, value))
        t_values = [(NAN, 'refuse'), (INF, 'refuse'), (-INF, 'refuse'), (1e300, 'ok'),
                    (-1e300, 'ok'), (0.0, 'ok'), ('x', 'raise'), (None, 'raise'),
                    (too_big, 'raise'), (-0.0, 'ok')]
        for k, (value, expect) in enumerate(t_values):
            for v in VARIANTS:
                self.add('quintic', v, f't = {value!r:.40}', expect, self._scalar(4, value))
        for v in VARIANTS:  # the knots themselves as t
            for which in (0, 1, -2, -1):
                def at_knot(args, roles, rng, which=which):
                    args[4] = float(args[0][which])
                self.add('quintic', v, f't = knots[{which}]', 'ok', at_knot)
        steps_values = [(-1, 'refuse'), (2 ** 60, 'refuse'), (2 ** 61, 'refuse'),
                        (2 ** 62, 'refuse'), (2 ** 63 - 1, 'refuse'), (2 ** 63, 'refuse'),
                        (-2 ** 63, 'refuse'), (2 ** 64, 'refuse'), (ROWS_LIMIT, 'refuse'),
                        (2 ** 31, 'refuse'), (0, 'ok'), (1, 'ok'), (ROWS - 16, 'ok'),
                        (ROWS - 15, 'refuse'), (1.5, 'raise'), ('x', 'raise'),
                        (None, 'raise')]
        for k, (value, expect) in enumerate(steps_values):
            self.add('run', VARIANTS[k % len(VARIANTS)], f'steps = {value!r}', expect,
                     self._scalar(1, value))
        offset_values = [(-1, 'refuse'), (2 ** 61, 'refuse'), (2 ** 63, 'refuse'),
                         (ROWS - 32, 'ok'), (ROWS - 31, 'refuse'), (2 ** 40, 'refuse'),
                         (ROWS_LIMIT - 31, 'refuse'), (ROWS_LIMIT - 32, 'refuse'),
                         ('x', 'raise')]
        for k, (value, expect) in enumerate(offset_values):
            self.add('run', VARIANTS[k % len(VARIANTS)], f'offset = {value!r}', expect,
                     self._scalar(2, value))
        # without records a huge offset is harmless; steps stay small
        for v in VARIANTS:
            def no_records(args, roles, rng, v=v):
                d = loop_dict(self.w, v, records=False)
                args[0][0] = d
                args[2] = 2 ** 40
            self.add('run', v, 'offset 2**40 without records', 'ok', no_records)
        # times of a run dict
        t_cases = [('t_ns', 2 ** 63 - 1, 'refuse'), ('t_ns', 2 ** 62, 'refuse'),
                   ('t_ns', -2 ** 63, 'refuse'), ('t_ns', TIME_LIMIT, 'refuse'),
                   ('t_ns', 'end-ok', 'any'), ('t_ns', -TIME_LIMIT, 'any'),
                   ('t_ns', 1.5, 'raise'), ('t_ns', None, 'refuse'), ('t_ns', 'x', 'raise'),
                   ('t_ns', 2 ** 64, 'refuse'),
                   ('dt_ns', 0, 'refuse'), ('dt_ns', -1, 'refuse'), ('dt_ns', -2 ** 63, 'refuse'),
                   ('dt_ns', 2 ** 62, 'refuse'), ('dt_ns', 2 ** 63, 'refuse'), ('dt_ns', 1, 'any'),
                   ('dt_ns', TIME_LIMIT // 16, 'refuse'),
                   ('obs_t_ns', None, 'any'), ('obs_t_ns', 'same', 'any'),
                   ('obs_t_ns', 'later', 'any'), ('obs_t_ns', -2 ** 63, 'refuse'),
                   ('obs_t_ns', 2 ** 63 - 1, 'refuse'), ('obs_t_ns', TIME_LIMIT, 'any'),
                   ('obs_t_ns', -TIME_LIMIT, 'any'), ('obs_t_ns', 'x', 'raise'),
                   ('ref_start_ns', -2 ** 63, 'refuse'), ('ref_start_ns', 2 ** 63 - 1, 'refuse'),
                   ('ref_start_ns', -TIME_LIMIT, 'any'), ('ref_start_ns', TIME_LIMIT, 'any'),
                   ('ref_start_ns', None, 'refuse')]
        for k, (key, value, expect) in enumerate(t_cases):
            for v in VARIANTS:
                self.add('run', v, f'{key} = {value!r}', expect, self._run_int(key, value))
        for v in VARIANTS:
            for key in ('plant_p', 'plant_s', 'obs_p', 'obs_s', 'ctrl_p', 'knots', 'K',
                        'p_first', 'p_last', 't_ns', 'dt_ns', 'ref_start_ns'):
                def missing(args, roles, rng, key=key):
                    del args[0][0][key]
                self.add('run', v, f'no {key}', 'refuse', missing)
        for key in HYD_RUN_KEYS[:5]:
            def no_hyd(args, roles, rng, key=key):
                del args[0][0][key]
            self.add('run', 'hydraulic', f'no {key}', 'ok' if key == 'pnoise' else 'refuse',
                     no_hyd)

    @staticmethod
    def _scalar(i: int, value: Any):
        def prepare(args, roles, rng):
            args[i] = value
        return prepare

    @staticmethod
    def _run_int(key: str, value: Any):
        def prepare(args, roles, rng):
            d = args[0][0]
            if value == 'end-ok':
                d['t_ns'] = TIME_LIMIT - 32 * d['dt_ns']
                d['obs_t_ns'] = None
            elif value == 'same':
                d['obs_t_ns'] = d['t_ns']
            elif value == 'later':
                d['obs_t_ns'] = d['t_ns'] + 1
            else:
                d[key] = value
        return prepare

    def knots(self) -> None:
        """Knot tables with NaN, inf, out of order; K of the wrong size."""
        def swap(kn, mid):
            kn[mid], kn[mid + 1] = kn[mid + 1], kn[mid]
        KNOTS.update({
            'nan0': lambda kn, mid: kn.__setitem__(0, NAN),
            'nan-mid': lambda kn, mid: kn.__setitem__(mid, NAN),
            'nan-last': lambda kn, mid: kn.__setitem__(-1, NAN),
            'inf-last': lambda kn, mid: kn.__setitem__(-1, INF),
            '-inf0': lambda kn, mid: kn.__setitem__(0, -INF),
            'inf-mid': lambda kn, mid: kn.__setitem__(mid, INF),
            'swap': swap,
            'equal': lambda kn, mid: kn.__setitem__(slice(None), 1.0),
            'reversed': lambda kn, mid: kn.__setitem__(slice(None), kn[::-1].copy()),
            'all-nan': lambda kn, mid: kn.__setitem__(slice(None), NAN),
            'nan-everywhere-but-ends': lambda kn, mid: kn.__setitem__(slice(1, -1), NAN),
        })
        def bad(where: str):
            def prepare(args, roles, rng):
                kn = args[0][0]['knots'] if isinstance(args[0], list) else args[0]
                mid = kn.size // 2
                KNOTS[where](kn, mid)
                if not isinstance(args[0], list):
                    args[4] = float(np.nan_to_num(kn[mid], nan=0.5, posinf=1.0))
            return prepare
        for v in VARIANTS:
            for where in KNOTS:
                self.add('quintic', v, f'knots {where}', 'any', bad(where))
                self.add('run', v, f'knots {where}', 'refuse', bad(where))
        for v in VARIANTS:
            for m in (0, 1):
                def few(args, roles, rng, m=m):
                    args[0] = args[0][:m].copy()
                self.add('quintic', v, f'{m} knots', 'refuse', few)
            def nan_t_bad_knots(args, roles, rng):  # the case, on a short table
                args[0] = np.array([0.0, 1.0, NAN])
                args[1] = np.zeros(2 * 18 * args[2].size)
                args[3] = args[2].copy()
                args[4] = NAN
            self.add('quintic', v, 'knots [0, 1, nan], t nan', 'refuse', nan_t_bad_knots)
            def p_first_wide(args, roles, rng):  # d from p_first: K no longer fits
                args[2] = np.zeros(args[2].size * 1000)
            self.add('quintic', v, 'p_first 1000 n wide', 'refuse', p_first_wide)

    def hostile_code(self) -> None:
        """__index__ / __float__ that change the arguments; threads during run."""
        def plant_n(P):
            return lambda: _set_field(P, 'plant_p', 'n', 100.0)

        for v in VARIANTS:
            # run: __index__ of t_ns empties the caller's list, deletes dict entries, ...
            def clear_list(args, roles, rng):
                sims = args[0]
                sims[0]['t_ns'] = EvilIndex(sims[0]['t_ns'], sims.clear)
            self.add('run', v, 't_ns.__index__ clears the list', 'ok', clear_list)

            def clear_dict(args, roles, rng):
                d = args[0][0]
                t = d['t_ns']
                d['t_ns'] = EvilIndex(t, d.clear)
            self.add('run', v, 't_ns.__index__ clears the dict', 'refuse', clear_dict)

            def swap_blocks(args, roles, rng):
                d = args[0][0]
                def act():
                    d['plant_p'] = np.zeros(3)
                    d['q'] = np.zeros(2)
                d['ref_start_ns'] = EvilIndex(0, act)
            self.add('run', v, 'ref_start_ns.__index__ replaces blocks', 'refuse', swap_blocks)

            def corrupt_n(args, roles, rng):
                d = args[0][0]
                d['obs_t_ns'] = EvilIndex(d['obs_t_ns'], plant_n(d['plant_p']))
            self.add('run', v, 'obs_t_ns.__index__ sets plant n = 100', 'refuse', corrupt_n)

            def corrupt_first(args, roles, rng, v=v):
                first = args[0][0]
                second = loop_dict(self.w, v)
                def act():
                    for block, kind in run_blocks(first):
                        _corrupt_all(block, kind)
                    first['knots'][:] = NAN
                    first.clear()
                    args[0].clear()
                second['t_ns'] = EvilIndex(second['t_ns'], act)
                args[0].append(second)
            self.add('run', v, 'second dict corrupts the first after its copy', 'ok',
                     corrupt_first)

            def steps_clears(args, roles, rng):
                sims = args[0]
                args[1] = EvilIndex(8, sims.clear)
            self.add('run', v, 'steps.__index__ clears the list', 'ok', steps_clears)

            def offset_resizes(args, roles, rng):
                d = args[0][0]
                def act():
                    d['q'].resize(0)  # numpy refuses: the array is referenced
                args[2] = EvilIndex(16, act)
            self.add('run', v, 'offset.__index__ resizes a record', 'raise', offset_resizes)

            # the object functions: conversions run before the blocks are copied
            def count_n(args, roles, rng):
                args[3] = EvilIndex(2, plant_n(args[0]))
            self.add('plant_step_n', v, 'count.__index__ sets n = 100', 'refuse', count_n)

            for entry in ('plant_load', 'plant_accel', 'payload_torque'):
                def vd_swing(args, roles, rng):
                    P = args[0]
                    args[3] = EvilFloat(0.0, lambda: _corrupt_all(P, 'plant_p'))
                self.add(entry, v, 'v_d.__float__ corrupts every index', 'refuse', vd_swing)

            def dt_obs(args, roles, rng):
                P = args[0]
                args[2] = EvilIndex(args[2], lambda: _corrupt_all(P, 'obs_p'))
            self.add('obs_update', v, 'dt_ns.__index__ corrupts the chain', 'refuse', dt_obs)

            def t_knots(args, roles, rng):
                kn = args[0]
                args[4] = EvilFloat(float(kn[len(kn) // 2]) + 1e-3,
                                    lambda: kn.__setitem__(slice(None), NAN))
            self.add('quintic', v, 't.__float__ sets the knots to NaN', 'refuse', t_knots)

            # threads changing everything while run has released the GIL
            for what in ('indices', 'knots', 'list', 'sizes'):
                self.add('run', v, f'thread changes {what} during run', 'any',
                         self._thread(what, v))

            # the hydraulic entry points: conversions run before the blocks are copied
            def scale_corrupts(args, roles, rng):
                H = args[0]
                args[4] = EvilFloat(0.9, lambda: _corrupt_all(H, 'hyd_p'))
            self.add('hyd_torque', v, 'scale.__float__ corrupts every index', 'refuse',
                     scale_corrupts)

    def _thread(self, what: str, v: str):
        w = self.w

        def prepare(args, roles, rng):
            sims = [loop_dict(w, v, records=False) for _ in range(2)]
            for d in sims:
                d['obs_t_ns'] = d['t_ns'] - d['dt_ns']
            stop = threading.Event()

            def mutate():
                while not stop.is_set():
                    for d in list(sims):
                        if what == 'indices':
                            for block, kind in run_blocks(d):
                                _corrupt_all(block, kind)
                        elif what == 'knots' and 'knots' in d:
                            d['knots'][1:-1] = NAN
                        elif what == 'list':
                            d.clear()
                        elif what == 'sizes':
                            d['plant_p'] = np.zeros(1)
                            d['sums'] = None
                    if what == 'list':
                        sims.clear()
                    time.sleep(0)

            def call():
                t = threading.Thread(target=mutate, daemon=True)
                t.start()
                try:
                    K.run(sims, 4000, 0)
                finally:
                    stop.set()
                    t.join()
            return call
        return prepare

    def states(self) -> None:
        """State blocks full of garbage: the kernels must not care (no index in them)."""
        for entry in ENTRIES:
            for v in VARIANTS:
                for fill in (NAN, INF, 1e300, -1.0):
                    def prepare(args, roles, rng, fill=fill, entry=entry):
                        targets = (run_states(args[0][0]) if entry == 'run' else
                                   [a for a, r in zip(args, roles) if r.role == 'state'])
                        for a in targets:
                            a[:] = fill
                        if entry in ('run', 'obs_update'):
                            for a in targets:
                                if a.size == K.LAYOUT['ObsS']['_size'][1]:
                                    a[kernels.offset('ObsS', 'started')] = 1.0
                    if entry in ('run', 'obs_update') or entry in PLANT_FNS \
                            or entry in HYD_FNS[2:]:  # those with a state block
                        self.add(entry, v, f'state full of {fill!r}', 'any', prepare)
                for fill in (NAN, INF, 1e300):
                    def params(args, roles, rng, fill=fill, entry=entry):
                        blocks = (run_blocks(args[0][0]) if entry == 'run' else
                                  [(a, r.kind) for a, r in zip(args, roles)
                                   if r.role == 'block'])
                        for a, kind in blocks:
                            keep = {i: a[i] for i in _index_positions(kind)}
                            a[:] = fill
                            for i, x in keep.items():
                                a[i] = x
                    self.add(entry, v, f'every float parameter {fill!r}', 'any', params)

    @staticmethod
    def _block_size(kind: str) -> int:
        name = {'chain': 'Chain', 'plant_p': 'PlantP', 'obs_p': 'ObsP', 'ctrl_p': 'CtrlP',
                'hyd_p': 'HydP', 'hyd_plant_p': 'HydPlantP', 'force_p': 'ForceP'}
        return K.LAYOUT[name[kind]]['_size'][1]

    def structure(self) -> None:
        """run's list itself: non-dicts, tuples, empty, mixed chains."""
        for v in VARIANTS:
            self.add('run', v, 'a non-dict in the list', 'raise',
                     lambda a, r, g: a[0].append(3))
            self.add('run', v, 'a tuple for the list', 'raise',
                     lambda a, r, g: a.__setitem__(0, tuple(a[0])))
            def empty(args, roles, rng):
                args[0].clear()
                args[1] = 2 ** 59
            self.add('run', v, 'empty list, steps 2**59', 'ok', empty)
            other = {'planar': 'full', 'full': 'payload', 'payload': 'hydraulic',
                     'hydraulic': 'planar'}[v]
            def mixed(args, roles, rng, other=other):
                d = loop_dict(self.w, other)
                args[0].append(d)
            self.add('run', v, f'with a {other} simulation', 'ok', mixed)
            def mismatch(args, roles, rng, other=other):
                d = args[0][0]
                d['obs_p'] = loop_dict(self.w, other)['obs_p']
            expect = 'any' if self.w.n(v) == self.w.n(other) else 'refuse'
            self.add('run', v, f'observer of the {other} chain', expect, mismatch)
            self.add('run', v, 'too few arguments', 'raise',
                     lambda a, r, g: (lambda: K.run(a[0], 1)))
            # the hydraulic blocks of another chain's actuators
            expect = 'any' if self.w.n(v) == self.w.n(other) else 'refuse'
            for entry in ('hyd_plant_step', 'hyd_plant_measure'):
                def other_hyd(args, roles, rng, other=other):
                    args[1] = self.w.a(other, 'hyd_plant_p')
                self.add(entry, v, f'hydraulic plant of the {other} chain', expect, other_hyd)
            for key in ('hyd_plant_p', 'force_p'):  # in a hydraulic run, v's blocks
                def other_run(args, roles, rng, v=v, key=key):
                    args[0][0][key] = self.w.a(v, key)
                self.add('run', 'hydraulic', f'{key} of the {v} chain',
                         'any' if self.w.n(v) == self.w.n('hydraulic') else 'refuse',
                         other_run)
        for entry in ENTRIES:
            self.add(entry, 'planar', 'one argument too many', 'raise',
                     lambda a, r, g, e=entry: (lambda: getattr(K, e)(*a, None)))
            self.add(entry, 'planar', 'no arguments', 'raise',
                     lambda a, r, g, e=entry: (lambda: getattr(K, e)()))

    def random(self, count: int) -> None:
        """``count`` cases of 1-3 corruptions drawn at random from all of the above."""
        picker = random.Random(self.seed)
        values = list(INDEX_VALUES) + [picker.uniform(-20, 20) for _ in range(8)]
        for _ in range(count):
            entry = picker.choice(ENTRIES)
            v = picker.choice(VARIANTS)
            steps = []
            for _ in range(picker.randint(1, 3)):
                steps.append((picker.random(), picker.choice(values), picker.choice(
                    list(BUFFER)), picker.randrange(1 << 30)))
            self.add(entry, v, f'random {len(steps)} corruptions', 'any',
                     self._random(entry, steps))

    @staticmethod
    def _random(entry: str, steps):
        def prepare(args, roles, rng):
            for u, value, buf, r in steps:
                d = args[0][0] if entry == 'run' else None
                if u < 0.4:  # an index field
                    blocks = (run_blocks(d) if d else
                              [(a, r_.kind) for a, r_ in zip(args, roles) if r_.role == 'block'])
                    if blocks:
                        a, kind = blocks[r % len(blocks)]
                        fields = list(_field_offsets()[kind])
                        at = _field_offsets()[kind][_count_field(kind)]
                        n = int(a[at]) if _valid_index(float(a[at]), 1, MAXN) else 3
                        _set_field(a, kind, fields[r % len(fields)], _index_value(value, n))
                elif u < 0.8:  # a buffer
                    if d is not None:
                        key = list(RUN_KEYS)[r % len(RUN_KEYS)]
                        a = d.get(key)
                        d[key] = BUFFER[buf][0](np.asarray(a if a is not None else np.zeros(8)))
                    else:
                        slots = [i for i, r_ in enumerate(roles)
                                 if r_.role in ('block', 'state', 'in', 'out')]
                        if slots:
                            i = slots[r % len(slots)]
                            args[i] = BUFFER[buf][0](np.asarray(args[i]))
                else:  # a scalar or a state value
                    scal = [i for i, r_ in enumerate(roles) if r_.role == 'scalar']
                    pool = [NAN, INF, -1, 0, 2 ** 61, 2 ** 63 - 1, -2 ** 63, 1e300, 3]
                    pick = pool[r % len(pool)]
                    if scal:
                        i = scal[r % len(scal)]
                        kind = roles[i].kind
                        if kind == 'count' and isinstance(pick, int) and pick > 64:
                            pick = 64  # a valid count runs that many steps
                        args[i] = pick if kind not in ('dt', 'count', 'steps', 'offset') \
                            or not isinstance(pick, float) else int(r % 5)
                    elif d is not None:
                        d[('t_ns', 'dt_ns', 'obs_t_ns', 'ref_start_ns')[r % 4]] = \
                            [2 ** 62, -1, 0, 2 ** 63 - 1, None][r % 5]
        return prepare

    def build(self, total: int) -> list[Case]:
        self.baseline()
        self.index_fields()
        self.scalars()
        self.knots()
        self.hostile_code()
        self.structure()
        self.aliases()
        self.states()
        self.buffers()
        systematic = len(self.out)
        self.random(max(200, total - systematic))
        return self.out


def cases(world: World, total: int, seed: int) -> list[Case]:
    """The fuzz's cases: every systematic one, then random ones up to ``total``."""
    return Cases(world, seed).build(total)


def check(outcome_status: str, exc_type: str, expect: str) -> bool:
    """Did a clean outcome meet its expectation?"""
    if expect == 'ok':
        return outcome_status == 'returned'
    if expect == 'refuse':
        return outcome_status == 'raised' and exc_type == 'KernelInputError'
    if expect == 'raise':
        return outcome_status == 'raised'
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('world')
    ap.add_argument('--cases', type=int, default=8000)
    ap.add_argument('--seed', type=int, default=20)
    ap.add_argument('--shard', default='0/1', help='i/k: every k-th case from the i-th')
    ap.add_argument('--timeout', type=float, default=60.0)
    ap.add_argument('--out', help='write the JSON lines here (default: stdout)')
    args = ap.parse_args(argv)
    if K is None:
        print(json.dumps({'error': kernels.UNAVAILABLE}))
        return 2
    i, k = (int(x) for x in args.shard.split('/'))
    out_file = open(args.out, 'w') if args.out else sys.stdout

    def emit(rec: dict) -> None:
        print(json.dumps(rec), file=out_file, flush=True)
    maps = Path('/proc/self/maps').read_text()
    emit({'module': K.__file__, 'asan': 'libasan' in maps, 'ubsan': 'libubsan' in maps})
    world = World(args.world)
    todo = cases(world, args.cases, args.seed)
    start = time.perf_counter()
    for case in todo[i::k]:
        def call(case=case):
            return case.make()()
        t0 = time.perf_counter()
        out = run_forked(call, args.timeout)
        ms = (time.perf_counter() - t0) * 1e3
        rec = {'id': case.id, 'entry': case.entry, 'variant': case.variant,
               'label': case.label, 'expect': case.expect, 'status': out.status,
               'exc_type': out.exc_type, 'message': out.message[:300],
               'clean': out.clean, 'met': out.clean and check(out.status, out.exc_type,
                                                              case.expect),
               'report': sanitizer_report(out.stderr), 'ms': round(ms, 1)}
        if not rec['met']:
            rec['stderr'] = out.stderr[-3000:]
        emit(rec)
    emit({'done': len(todo[i::k]), 'total': len(todo), 'seconds': time.perf_counter() - start})
    return 0


if __name__ == '__main__':
    sys.exit(main())
