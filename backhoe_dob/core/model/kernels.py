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
    J_ref = np.reshape(J_ref, (3, -1))  # Pinocchio's binding gives a 1-DOF chain's as (3,)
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


# -- hydraulic actuation (docs/hydraulics.md) ----------------------------------------------
def hydraulic_block(hyd: Any) -> Array:
    """C struct HydP of a :class:`~.hydraulics.HydraulicModel`: its :meth:`pack` block as it
    is (``GLOBAL_FIELDS``, then ``ACTUATOR_FIELDS`` per actuator), padded to MAXN actuators.

    Raises
    ------
    ConfigError
        More actuators than the kernels hold.
    """
    k = _require()
    packed = np.asarray(hyd.pack(), dtype=float)
    n = int(packed[0])
    if not 1 <= n <= k.MAXN:
        raise ConfigError(f'compiled kernels drive 1..{k.MAXN} actuators, got {n}; use '
                          'kernels: pinocchio')
    out = block('HydP')
    out[:len(packed)] = packed
    return out


def hydraulic_plant_block(hyd: Any, substeps: int) -> Array:
    """C struct HydPlantP: the circuit, the RK4 substeps per plant step (0: chosen at each
    step, ``HydraulicModel.substeps_at``, on the model's ``inertia_floor``), times
    ``hydraulics.substep_factor``, and the pressure transducers (``hyd.params``; their offsets
    are drawn per run, see :func:`set_sensor_offsets`)."""
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) \
            or not 0 <= substeps <= _require().SUBSTEPS_MAX:
        raise ConfigError(f'hydraulic substeps must be an integer in 0..'
                          f'{_require().SUBSTEPS_MAX}, got {substeps!r}')
    p = hyd.params
    H = block('HydPlantP')
    field(H, 'HydPlantP', 'hyd')[:] = hydraulic_block(hyd)
    field(H, 'HydPlantP', 'substeps')[0] = substeps
    # the model's class carries the rule (hydraulics imports this module: no import back)
    field(H, 'HydPlantP', 'stiffness_step')[0] = hyd.STIFFNESS_STEP
    field(H, 'HydPlantP', 'substep_factor')[0] = p.substep_factor
    if substeps == 0:
        field(H, 'HydPlantP', 'inertia_floor')[:hyd.n] = hyd.inertia_floor
    exact = p.pressure_noise == 0.0 and p.pressure_offset == 0.0 \
        and p.pressure_quantization == 0.0
    field(H, 'HydPlantP', 'sens_exact')[0] = 1.0 if exact else 0.0
    field(H, 'HydPlantP', 'sens_step')[0] = p.pressure_quantization
    field(H, 'HydPlantP', 'sens_full_scale')[0] = p.pressure_full_scale
    return H


def set_sensor_offsets(H: Array, offsets: Array) -> None:
    """Write a run's transducer offsets ((A, B) per actuator) into a HydPlantP block."""
    off = np.asarray(offsets, dtype=float).reshape(-1)
    dst = field(H, 'HydPlantP', 'sens_offset')
    dst[:] = 0.0
    dst[:len(off)] = off


def force_block(hyd: Any, *, force_gain: float, deadband_compensation: bool,
                friction_scale: float) -> Array:
    """C struct ForceP of the inner force loop on ``hyd`` (the controller's model)."""
    F = block('ForceP')
    field(F, 'ForceP', 'hyd')[:] = hydraulic_block(hyd)
    field(F, 'ForceP', 'force_gain')[0] = force_gain
    field(F, 'ForceP', 'deadband_comp')[0] = 1.0 if deadband_compensation else 0.0
    field(F, 'ForceP', 'friction_scale')[0] = friction_scale
    return F


class HydraulicKernels:
    """The compiled counterparts of :class:`~.hydraulics.HydraulicModel`'s ``rates`` and
    ``torque`` (what the plant's RK4 stages and the observer's applied torque use)."""

    def __init__(self, hyd: Any) -> None:
        self.block = hydraulic_block(hyd)
        self.n = hyd.n

    def rates(self, q: Array, v: Array, p_a: Array, p_b: Array, x_v: Array, xd_v: Array,
              u: Array) -> tuple[Array, Array, Array, Array, Array, Array]:
        """``(tau, dp_a, dp_b, dx_v, dxd_v, flow)``: as ``HydraulicModel.rates``, and the
        net port flows ``flow`` (n, 2): (Q_A, Q_B) per actuator (valve, relief, make-up)."""
        n = self.n
        x = np.ascontiguousarray(np.concatenate([p_a, p_b, x_v, xd_v]), dtype=float)
        tau, r, flow = np.empty(n), np.empty(4 * n), np.empty(2 * n)
        _k.hyd_rates(self.block, np.ascontiguousarray(q, dtype=float),
                     np.ascontiguousarray(v, dtype=float), x,
                     np.ascontiguousarray(u, dtype=float), tau, r, flow)
        return tau, r[:n], r[n:2 * n], r[2 * n:3 * n], r[3 * n:], flow.reshape(n, 2)

    def torque(self, q: Array, v: Array, pressure: Array, friction_scale: float = 1.0
               ) -> Array:
        """Joint torques from chamber pressures ((A, B) per joint), as
        ``HydraulicModel.torque``."""
        out = np.empty(self.n)
        _k.hyd_torque(self.block, np.ascontiguousarray(q, dtype=float),
                      np.ascontiguousarray(v, dtype=float),
                      np.ascontiguousarray(pressure, dtype=float), float(friction_scale), out)
        return out


def rel_own(a: Array, b: Array) -> float:
    """max |a − b| over max |b|: the error on the quantity's own scale (absolute where b
    is all zero)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    diff = float(np.max(np.abs(a - b))) if a.size else 0.0
    scale = float(np.max(np.abs(b))) if b.size else 0.0
    return diff / scale if scale > 0.0 else diff


def random_hydraulic_state(hyd: Any, lower: Array, upper: Array, rng: np.random.Generator
                           ) -> tuple[Array, ...]:
    """``(q, v, p_a, p_b, x_v, xd_v, u)``: q within the limits, v ~ N(0, 1), pressures
    uniform over -0.5..22 MPa (make-up valves and reliefs included), spools and commands
    beyond ±1 (saturation), spool rates ~ N(0, 50)."""
    n = hyd.n
    q, v, _ = random_state(lower, upper, rng)
    return (q, v, rng.uniform(-0.5e6, 22e6, n), rng.uniform(-0.5e6, 22e6, n),
            rng.uniform(-1.2, 1.2, n), rng.normal(0.0, 50.0, n), rng.uniform(-1.5, 1.5, n))


def compare_hydraulics(kern: HydraulicKernels, hyd: Any, state: tuple[Array, ...]
                       ) -> dict[str, float]:
    """Errors of the compiled actuators against ``hyd`` (the Python model) at one state,
    each on its own scale: torques, pressure rates, spool rates, port flows, the torque
    from pressures."""
    q, v, pa, pb, xv, xd, u = state
    lists = [np.asarray(x, dtype=float).tolist() for x in state]
    tau, dpa, dpb, dx, dxd = hyd.rates(*lists)
    c_tau, c_dpa, c_dpb, c_dx, c_dxd, c_flow = kern.rates(q, v, pa, pb, xv, xd, u)
    fl = hyd.flows(q, v, pa, pb, xv)
    flow = np.stack([fl['supply_a'] - fl['tank_a'] - fl['relief_a'] + fl['makeup_a'],
                     fl['supply_b'] - fl['tank_b'] - fl['relief_b'] + fl['makeup_b']], axis=1)
    p = np.empty(2 * hyd.n)
    p[0::2], p[1::2] = pa, pb
    return {'tau': rel_own(c_tau, tau), 'dp_a': rel_own(c_dpa, dpa),
            'dp_b': rel_own(c_dpb, dpb), 'dx_v': rel_own(c_dx, dx),
            'dxd_v': rel_own(c_dxd, dxd), 'flow': rel_own(c_flow, flow),
            'torque': rel_own(kern.torque(q, v, p, 0.8), hyd.torque(q, v, pa, pb, 0.8))}


def check_hydraulics(kern: HydraulicKernels, hyd: Any, lower: Array, upper: Array, *,
                     samples: int = 4, seed: int = 20260722, tol: float = 1e-9) -> float:
    """Compare the compiled actuators with the Python model at ``samples`` seeded random
    states (as :func:`check_chain`; the tests hold them to 1e-12 at 1,000).

    Returns the largest error; raises :class:`ConfigError` beyond ``tol``.
    """
    rng = np.random.default_rng(seed)
    worst, what = 0.0, ''
    for _ in range(samples):
        state = random_hydraulic_state(hyd, lower, upper, rng)
        for key, err in compare_hydraulics(kern, hyd, state).items():
            if not err <= worst:
                worst, what = err, key
    if not worst <= tol:
        raise ConfigError(f'compiled hydraulics disagree with the Python model ({what}: '
                          f'relative error {worst:.1e}); use kernels: pinocchio and report '
                          'this')
    return worst
