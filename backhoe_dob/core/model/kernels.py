"""Compiled dynamics kernels, derived from the Pinocchio model and checked against it.

The core objects (:class:`~backhoe_dob.core.sim.plant.Plant`,
:class:`~backhoe_dob.core.control.observer.DisturbanceObserver`,
:class:`~backhoe_dob.core.control.controller.ComputedTorqueController` and the reference sampler)
run either on Pinocchio from Python (``kernels: pinocchio``, the slow, obvious way) or on
the C kernels of ``_kernels.c`` (``kernels: compiled``, the default): RNEA, CRBA, forward
dynamics by the CRBA's Cholesky factor, the Christoffel-consistent Coriolis matrix,
gravity, the tip frame's placement and Jacobian, the soil load and the whole plant step,
the observer update, the computed-torque law and the quintic reference, plus the fused
closed loop the offline simulator runs (the same functions, in the node graph's order).

Source of truth
---------------
Every number a kernel uses is read from the ``pinocchio.Model`` that
:class:`~backhoe_dob.core.model.backhoe.BackhoeModel` builds from the URDF (joint placements, axes,
link inertias after the nominal scales, armature, the tip frame, gravity; locked joints are
already folded in by Pinocchio's reduced model), and each model compares its kernels with
Pinocchio at a few seeded random states when it first uses them (:func:`check_chain`); the
tests compare thousands.

Building
--------
``_kernels.c`` is a plain CPython extension built at install time (``make`` runs
``setup.py build_ext --inplace``; ``pip install .`` and ``colcon build`` compile it too).
There is no cache and nothing is compiled at run time, so a read-only install starts as
fast as any other.  Where the extension is missing (a source tree nobody built), asking
for ``compiled`` warns once (through Python logging, ``backhoe_dob.kernels``: a node relays
it to its ROS logger) and runs the Pinocchio path instead; the warning says how to build it
for the way the package is installed (:func:`rebuild_hint`).

``BACKHOE_DOB_KERNELS``, when set, names a built extension file to load instead of the one
next to this module: the sanitize tier (``make sanitize``) points it at its ASan/UBSan build
in ``build/sanitize/`` and leaves the in-place build alone.
"""
from __future__ import annotations

import logging
import math
import os
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, InputError

Array = NDArray[np.float64]

def _source_hash() -> str | None:
    """sha256 (16 hex digits) of ``_kernels.c`` next to this file (a source tree), or None
    (an install, which ships the built module only)."""
    import hashlib
    from pathlib import Path

    src = Path(__file__).with_name('_kernels.c')
    return hashlib.sha256(src.read_bytes()).hexdigest()[:16] if src.is_file() else None


def rebuild_hint(module: str | None = None) -> str:
    """How to build the kernels, for the way this copy of the package is installed: a
    source tree (``_kernels.c`` next to `module`, default this file), a colcon install
    (``share/colcon-core/packages/backhoe_dob`` in its prefix) or else pip."""
    from pathlib import Path

    here = Path(module or __file__).resolve()
    if here.with_name('_kernels.c').is_file():
        return 'run `make kernels` in the source tree'
    for prefix in here.parents:
        if (prefix / 'share' / 'colcon-core' / 'packages' / 'backhoe_dob').is_file():
            return ('rebuild the package in its colcon workspace: `colcon build '
                    f'--packages-select backhoe_dob` (it installed into {prefix}; the build '
                    'needs a C compiler and the Python headers)')
    return ('reinstall the package with pip from its source (`pip install --force-reinstall '
            '--no-deps <source>`; the build needs a C compiler and the Python headers)')


#: Environment variable naming an extension file to load instead of ``_kernels`` here.
ENV = 'BACKHOE_DOB_KERNELS'


def _load() -> Any:
    """The extension: the file ``$BACKHOE_DOB_KERNELS`` names, else ``_kernels`` here."""
    path = os.environ.get(ENV)
    if not path:
        from . import _kernels
        return _kernels
    import importlib.machinery
    import importlib.util
    import sys

    name = __name__.rpartition('.')[0] + '._kernels'
    if not os.path.isfile(path):
        raise ImportError(f'{ENV}={path!r} is not a file')
    loader = importlib.machinery.ExtensionFileLoader(name, path)
    spec = importlib.util.spec_from_file_location(name, path, loader=loader)
    assert spec is not None
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    sys.modules[name] = module
    return module


try:
    _k = _load()
except ImportError as exc:  # not built: the Pinocchio path still works
    _k = None
    UNAVAILABLE = f'the compiled kernels are not built ({exc}); {rebuild_hint()}'
else:
    UNAVAILABLE = ''
    _src = _source_hash()
    if _src is not None and _src != getattr(_k, 'SOURCE_HASH', ''):
        # built from another version of _kernels.c: its layout may not be this code's
        _k = None
        UNAVAILABLE = ('the compiled kernels are out of date (built from another '
                       f'_kernels.c); {rebuild_hint()}')

KERNELS = ('compiled', 'pinocchio')
#: What the core objects run when they are not told (the tests switch it to run a module's
#: tests on both paths); the nodes and the simulator always pass the configured value.
DEFAULT = 'compiled'
#: Revolute joint types the kernels handle, with their axis in the joint frame.
_AXES = {'JointModelRX': (1.0, 0.0, 0.0), 'JointModelRY': (0.0, 1.0, 0.0),
         'JointModelRZ': (0.0, 0.0, 1.0)}
_log = logging.getLogger('backhoe_dob.kernels')
_warned = False


def available() -> bool:
    """True when the compiled extension is importable."""
    return _k is not None


def resolve(kernels: str | None) -> str:
    """The kernels that will run for a requested ``kernels`` value (None: :data:`DEFAULT`).

    ``'compiled'`` without a built extension gives ``'pinocchio'`` and one warning per
    process.
    """
    global _warned
    if kernels is None:
        kernels = DEFAULT
    if kernels not in KERNELS:
        raise ConfigError(f'kernels must be one of {", ".join(KERNELS)}; got {kernels!r}')
    if kernels == 'compiled' and _k is None:
        if not _warned:
            _log.warning('%s; running the Pinocchio path (slower)', UNAVAILABLE)
            _warned = True
        return 'pinocchio'
    return kernels


def _require() -> Any:
    if _k is None:
        raise ConfigError(UNAVAILABLE)
    return _k


# -- blocks -------------------------------------------------------------------------------
def block(name: str) -> Array:
    """A zeroed parameter or state block of the C struct ``name`` (float64 array)."""
    return np.zeros(_require().LAYOUT[name]['_size'][1])


def field(arr: Array, name: str, key: str, base: int = 0) -> Array:
    """View of field ``key`` of block ``name`` inside ``arr`` (starting at ``base``)."""
    off, size = _require().LAYOUT[name][key]
    return arr[base + off:base + off + size]


def offset(name: str, key: str) -> int:
    """Offset (in float64 items) of field ``key`` in block ``name``."""
    return _require().LAYOUT[name][key][0]


# -- packing a chain from Pinocchio -------------------------------------------------------
def pack_chain(model: Any, tip_frame: str) -> Array:
    """The kernels' description of a Pinocchio model: a float64 block (C struct Chain).

    Raises
    ------
    ConfigError
        The model is not a serial chain of 1-DOF revolute joints (what the kernels
        implement), or has more joints than they hold.
    """
    k = _require()
    n = model.nv
    if n < 1 or n > k.MAXN or model.nq != n or model.njoints != n + 1:
        raise ConfigError(f'compiled kernels need 1..{k.MAXN} revolute joints, the model has '
                          f'nq = {model.nq}, nv = {model.nv}; use kernels: pinocchio')
    chain = block('Chain')
    put = {key: field(chain, 'Chain', key) for key in k.LAYOUT['Chain'] if key != '_size'}
    put['n'][0] = n
    for j in range(1, n + 1):
        if model.parents[j] != j - 1:
            raise ConfigError('compiled kernels need a serial chain (each joint the child of '
                              'the one before); use kernels: pinocchio')
        jm = model.joints[j]
        kind = jm.shortname()
        if kind in _AXES:
            axis = np.array(_AXES[kind])
        elif kind == 'JointModelRevoluteUnaligned':
            axis = np.array(jm.extract().axis, dtype=float)
        else:
            raise ConfigError(f'compiled kernels do not handle joint {model.names[j]!r} '
                              f'({kind}); use kernels: pinocchio')
        i = j - 1
        M = model.jointPlacements[j]
        put['Rp'][9 * i:9 * i + 9] = np.asarray(M.rotation).ravel()
        put['pp'][3 * i:3 * i + 3] = M.translation
        put['u'][3 * i:3 * i + 3] = axis
        inertia = model.inertias[j]
        put['mass'][i] = inertia.mass
        put['lever'][3 * i:3 * i + 3] = inertia.lever
        put['Icom'][9 * i:9 * i + 9] = np.asarray(inertia.inertia).ravel()
        put['armature'][i] = model.armature[i]
    if not model.existFrame(tip_frame):
        raise ConfigError(f'model has no frame {tip_frame!r}')
    frame = model.frames[model.getFrameId(tip_frame)]
    parent = frame.parentJoint if hasattr(frame, 'parentJoint') else frame.parent
    if parent < 1:
        raise ConfigError(f'frame {tip_frame!r} is not on a moving joint')
    put['tip_parent'][0] = parent - 1
    put['tipR'][:] = np.asarray(frame.placement.rotation).ravel()
    put['tipp'][:] = frame.placement.translation
    put['g'][:] = model.gravity.linear
    return chain


class ChainKernels:
    """The compiled counterparts of :class:`~backhoe_dob.core.model.backhoe.BackhoeModel`'s methods.

    Parameters
    ----------
    model : pinocchio.Model
        The (reduced, scaled) model to derive the kernels from.
    tip_frame : str
        Frame whose placement and Jacobian :meth:`tip_kinematics` returns.
    """

    def __init__(self, model: Any, tip_frame: str) -> None:
        self.chain = pack_chain(model, tip_frame)
        self.nv = model.nv

    def _in(self, x: Any) -> Array:
        return np.ascontiguousarray(x, dtype=float)

    def mass_matrix(self, q: Array) -> Array:
        """M(q), (n, n)."""
        out = np.empty((self.nv, self.nv))
        _k.crba(self.chain, self._in(q), out)
        return out

    def inverse_dynamics(self, q: Array, v: Array, a: Array) -> Array:
        """RNEA: M a + C v + G."""
        out = np.empty(self.nv)
        _k.rnea(self.chain, self._in(q), self._in(v), self._in(a), out)
        return out

    def nonlinear_effects(self, q: Array, v: Array) -> Array:
        """N = C v + G."""
        out = np.empty(self.nv)
        _k.nle(self.chain, self._in(q), self._in(v), out)
        return out

    def gravity(self, q: Array) -> Array:
        """G(q)."""
        out = np.empty(self.nv)
        _k.gravity(self.chain, self._in(q), out)
        return out

    def forward_dynamics(self, q: Array, v: Array, tau: Array) -> Array:
        """M⁻¹ (tau − N), by the Cholesky factor of the CRBA's M."""
        out = np.empty(self.nv)
        _k.aba(self.chain, self._in(q), self._in(v), self._in(tau), out)
        return out

    def coriolis_matrix(self, q: Array, v: Array) -> Array:
        """Christoffel-consistent C(q, v), Ṁ = C + Cᵀ (Pinocchio's computeCoriolisMatrix)."""
        out = np.empty((self.nv, self.nv))
        _k.coriolis(self.chain, self._in(q), self._in(v), out)
        return out

    def momentum_terms(self, q: Array, v: Array) -> tuple[Array, Array, Array]:
        """(M v, Cᵀ v, G) as the observer uses them, in O(n) without forming C."""
        p, ctv, g = np.empty(self.nv), np.empty(self.nv), np.empty(self.nv)
        _k.momentum(self.chain, self._in(q), self._in(v), p, ctv, g)
        return p, ctv, g

    def tip_placement(self, q: Array) -> tuple[Array, Array]:
        """Tip rotation (3, 3) and position (3,) in the base frame."""
        pos, J, R = np.empty(3), np.empty((3, self.nv)), np.empty((3, 3))
        _k.tip(self.chain, self._in(q), pos, J, R)
        return R, pos

    def tip_kinematics(self, q: Array) -> tuple[Array, Array]:
        """Tip position (3,) and linear Jacobian (3, n), base-aligned axes."""
        pos, J, R = np.empty(3), np.empty((3, self.nv)), np.empty((3, 3))
        _k.tip(self.chain, self._in(q), pos, J, R)
        return pos, J


def _rel(a: Array, b: Array) -> float:
    """max |a − b| relative to max |b| (absolute below 1)."""
    return float(np.max(np.abs(np.asarray(a) - b)) / max(1.0, float(np.max(np.abs(b)))))


def compare_with_pinocchio(kern: ChainKernels, ref: Any, q: Array, v: Array, a: Array
                           ) -> dict[str, float]:
    """Relative errors of every kernel against ``ref`` (a BackhoeModel) at one state."""
    tau = ref.inverse_dynamics(q, v, a)
    p_ref, J_ref = ref.tip_kinematics(q)
    C_ref = ref.coriolis_matrix(q, v).copy()
    M_ref = ref.mass_matrix(q).copy()
    p, ctv, g = kern.momentum_terms(q, v)
    pose = ref.tip_pose(q)
    R, pos = kern.tip_placement(q)
    p_tip, J = kern.tip_kinematics(q)
    return {
        'M': _rel(kern.mass_matrix(q), M_ref),
        'C': _rel(kern.coriolis_matrix(q, v), C_ref),
        'g': _rel(kern.gravity(q), ref.gravity(q).copy()),
        'N': _rel(kern.nonlinear_effects(q, v), ref.nonlinear_effects(q, v).copy()),
        'tau': _rel(kern.inverse_dynamics(q, v, a), tau.copy()),
        'qdd': _rel(kern.forward_dynamics(q, v, tau), a),
        'aba': _rel(kern.forward_dynamics(q, v, tau), ref.forward_dynamics(q, v, tau).copy()),
        'p': _rel(p, M_ref @ v),
        'CTv': _rel(ctv, C_ref.T @ v),
        'J': _rel(J, J_ref),
        'tip': _rel(p_tip, p_ref),
        'R': _rel(R, np.asarray(pose.rotation)),
        'pos': _rel(pos, np.asarray(pose.translation)),
    }


def random_state(lower: Array, upper: Array, rng: np.random.Generator
                 ) -> tuple[Array, Array, Array]:
    """q uniform within the limits (±π where unlimited), v ~ N(0, 1), a ~ N(0, 2²)."""
    lo = np.where(np.isfinite(lower), lower, -math.pi)
    hi = np.where(np.isfinite(upper), upper, math.pi)
    n = len(lo)
    return rng.uniform(lo, hi), rng.normal(0.0, 1.0, n), rng.normal(0.0, 2.0, n)


def check_chain(kern: ChainKernels, ref: Any, *, samples: int = 4, seed: int = 20261216,
                tol: float = 1e-9) -> float:
    """Compare the kernels with Pinocchio at ``samples`` seeded random states.

    Returns the largest relative error; raises :class:`ConfigError` beyond ``tol`` (the
    tests hold them to 1e-12; this is the build-time safety net).
    """
    rng = np.random.default_rng(seed)
    worst, what = 0.0, ''
    for _ in range(samples):
        q, v, a = random_state(ref.lower, ref.upper, rng)
        for key, err in compare_with_pinocchio(kern, ref, q, v, a).items():
            if not err <= worst:
                worst, what = err, key
    if not worst <= tol:
        raise ConfigError(f'compiled kernels disagree with Pinocchio ({what}: relative error '
                          f'{worst:.1e}); use kernels: pinocchio and report this')
    return worst


def plant_block(chain: Array, soil: Any, *, dt: float, rk4: bool, swing: int,
                payload: dict | None = None) -> Array:
    """Parameter block (C struct PlantP) of a plant on ``chain`` with ``soil`` (SoilModel).

    ``payload`` (C struct Payload: ``density``, ``link``, ``lever``, ``Iunit``, ``phi_w``,
    ``s_hold``, ``s_empty``) puts the retained soil on the bucket; None: no payload.
    """
    k = _require()
    n = _joints(chain)
    if isinstance(swing, bool) or not isinstance(swing, (int, np.integer)) \
            or not -1 <= swing < n:
        raise ConfigError(f'swing must be a joint index in -1..{n - 1} (-1: none), got '
                          f'{swing!r}')
    P = block('PlantP')
    field(P, 'PlantP', 'chain')[:] = chain
    base = offset('PlantP', 'soil')
    put = {key: field(P, 'Soil', key, base) for key in k.LAYOUT['Soil'] if key != '_size'}
    p = soil.params
    gx, gz = list(soil._gx), list(soil._gz)
    if len(gx) > k.MAXG:
        raise ConfigError(f'compiled kernels take at most {k.MAXG} ground points, got '
                          f'{len(gx)}; use kernels: pinocchio')
    if len(gx) < 1 or len(gz) != len(gx):
        raise ConfigError(f'ground profile needs as many heights as points (at least one), '
                          f'got {len(gx)} points and {len(gz)} heights')
    put['c0'][0], put['c_cut'][0], put['c_fill'][0] = soil._c0, soil._c_cut, soil._c_fill
    put['cb'][0], put['sb'][0] = soil._cb, soil._sb
    put['fade_depth'][0], put['v_eps'][0] = p.fade_depth, p.v_eps
    put['width'][0], put['bucket_volume'][0] = p.width, p.bucket_volume
    put['ng'][0] = len(gx)
    put['gx'][:len(gx)] = gx
    put['gz'][:len(gz)] = gz
    put['slope'][:len(gx) - 1] = soil._slope
    field(P, 'PlantP', 'dt')[0] = dt
    field(P, 'PlantP', 'rk4')[0] = 1.0 if rk4 else 0.0
    field(P, 'PlantP', 'swing')[0] = swing
    if payload is not None:
        base = offset('PlantP', 'payload')
        for key, value in payload.items():
            if key not in k.LAYOUT['Payload'] or key == '_size':
                raise ConfigError(f'payload has no field {key!r}')
            dst = field(P, 'Payload', key, base)
            vals = np.ravel(np.asarray(value, dtype=float))
            if len(vals) > len(dst):
                raise ConfigError(f'payload {key} takes at most {len(dst)} values, got '
                                  f'{len(vals)}')
            dst[:len(vals)] = vals
        link = field(P, 'Payload', 'link', base)[0]
        if not (0 <= link < n and link == int(link)):
            raise ConfigError(f'payload link must be a joint index in 0..{n - 1}, got '
                              f'{link!r}')
    return P


def _joints(chain: Array) -> int:
    """The joint count of a chain block (ConfigError unless a whole number in 1..MAXN)."""
    k = _require()
    arr = np.asarray(chain, dtype=float)
    if arr.shape != (k.LAYOUT['Chain']['_size'][1],):
        raise ConfigError(f'a chain block has {k.LAYOUT["Chain"]["_size"][1]} values, got '
                          f'shape {arr.shape}')
    n = float(arr[offset('Chain', 'n')])
    if not (1 <= n <= k.MAXN and n == int(n)):
        raise ConfigError(f'a chain has 1..{k.MAXN} joints, this one {n!r}')
    return int(n)


def kernel_input_error() -> type[Exception]:
    """The extension's exception for bad input (a ValueError), or a placeholder."""
    return _k.KernelInputError if _k is not None else _NeverRaised


class _NeverRaised(Exception):
    pass


def run(sims: list[dict], steps: int, offset: int = 0) -> None:
    """Step each simulation dict (see :mod:`backhoe_dob.core.sim.simulator`) ``steps`` times.

    Raises :class:`InputError` for what the loop refuses before it starts (a bad block,
    size or time); a step it refuses stops that simulation with ``error`` set instead.
    """
    k = _require()
    try:
        k.run(sims, int(steps), int(offset))
    except k.KernelInputError as exc:
        raise InputError(f'closed loop not started: {exc}') from None
