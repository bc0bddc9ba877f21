"""Weighing the retained soil with the disturbance observer (docs/payload.md).

On the dig-swing-dump cycle the soil in the bucket is a payload the controller's and
observer's model does not contain, so out of the ground the observer's estimate is the
payload's torque (plus what model error adds, the *bias*)::

    tau_hat = m * r + b,        r = what 1 kg of payload does to the estimate

The payload is a body of known shape on the bucket (:class:`.soil.PayloadParams`: a box of
fixed extents and centre in the bucket frame, inertia proportional to its mass), so its
torque is ``m`` times that of a 1 kg body, and ``r`` is exactly the estimate a
:class:`~.observer.DisturbanceObserver` of the *1 kg body alone* (the arm's kinematics, no
other mass; :class:`PayloadBodyModel`) makes with zero applied torque, negated: the two
observers run the same linear filter on the same samples, so ``tau_hat - m r`` carries no
lag, no acceleration and no discretization of its own, during the swing as at rest.

:class:`PayloadEstimator` runs that second observer on every sample, finds each swing by
the swing joint's rate (``|v_swing| > swing_threshold``: a weighing window) and fits ``m``
over the window, ``m = Σ zᵀ y / Σ zᵀ r`` with ``y = tau_hat - b`` and the instrument ``z``
the regressor of a few milliseconds earlier (:class:`_Fit` says why not ``z = r``): the
running value is published during the window, the value when it closes is the weighing of
that bucket.  **Tare**: with ``tare`` the first outward swing of a run is made with the
bucket empty and fits a model of the bias that the later loaded swings subtract sample by
sample, in any pose and timing (``payload.tare_model``): ``links``, ``b = Σ_j eps_j r_j``
with ``r_j`` the estimate of an observer of link ``j`` alone fed zero torque, negated (a
relative error of each link's mass and inertia, :class:`_BiasModel`); ``arm``, one such
error for the whole arm; ``motion``, the tare's estimates replayed against the time since
its window opened (only for swings that move as the tare did).  Swings back (towards the
dig) are empty and not weighed.  :func:`weight_message` is each weighed bucket as the
observer node publishes it (``payload_weight``).

The uncertainty is the least-squares standard error, with the residuals' lag-1
autocorrelation ``rho`` reducing the number of independent samples to
``N (1 - rho) / (1 + rho)``; it covers noise, not a wrong assumed shape or centre.
"""
from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from ..model import kernels as _kern
from ..errors import ConfigError
from ..model.backhoe import TIP_FRAME, BackhoeModel
from .observer import DisturbanceObserver
from ..model.soil import PayloadParams

Array = NDArray[np.float64]

#: A swing window shorter than this is a twitch, not a swing, and is not weighed [ns].
MIN_WINDOW_NS = 250_000_000
#: Age of the instrument: the regressor of a sample at least this much older [ns].
LAG_NS = 5_000_000


class _BodyModel:
    """The arm's kinematics with only some bodies' inertias (the others massless).

    Duck-types what :class:`~.observer.DisturbanceObserver` needs of a
    :class:`~.model.BackhoeModel` (``nv``, ``mass_matrix``, ``gravity``,
    ``coriolis_matrix``, ``nonlinear_effects`` and the compiled ``kernels.chain``).  Its
    mass matrix is singular (only some bodies have mass), which the observer never inverts.
    """

    def __init__(self, model: BackhoeModel, inertias: dict) -> None:
        pm = model.model.copy()
        for j in range(1, pm.njoints):
            pm.inertias[j] = inertias.get(j, pin.Inertia.Zero())
        pm.armature[:] = 0.0
        self.model = pm
        self.data = pm.createData()
        self.nv = pm.nv
        self.joint_names = model.joint_names
        self._kernels = None

    @property
    def kernels(self):
        """The compiled kernels of the body (the observer's terms are checked against
        Pinocchio by the tests; the model's own start-up check needs an invertible M)."""
        if self._kernels is None:
            self._kernels = _kern.ChainKernels(self.model, TIP_FRAME)
        return self._kernels

    def mass_matrix(self, q: Array) -> Array:
        return pin.crba(self.model, self.data, q)

    def gravity(self, q: Array) -> Array:
        return pin.computeGeneralizedGravity(self.model, self.data, q)

    def coriolis_matrix(self, q: Array, v: Array) -> Array:
        return pin.computeCoriolisMatrix(self.model, self.data, q, v)

    def nonlinear_effects(self, q: Array, v: Array) -> Array:
        return pin.nonLinearEffects(self.model, self.data, q, v)


def bucket_joint(model: BackhoeModel) -> int:
    """Pinocchio joint index of the link that carries the tip (the bucket)."""
    frame = model.model.frames[model.model.getFrameId(TIP_FRAME)]
    return frame.parentJoint if hasattr(frame, 'parentJoint') else frame.parent


class PayloadBodyModel(_BodyModel):
    """The arm's kinematics carrying only a 1 kg payload on the bucket link.

    Parameters
    ----------
    model : BackhoeModel
        The model whose kinematics (joint placements, axes, tip frame) the body rides on.
    params : PayloadParams
        Centre and shape of the payload.
    """

    def __init__(self, model: BackhoeModel, params: PayloadParams) -> None:
        self.link = bucket_joint(model)
        super().__init__(model, {self.link: pin.Inertia(
            1.0, np.array(params.com, dtype=float), params.unit_inertia())})


class LinkBodyModel(_BodyModel):
    """The arm's kinematics with only link ``joint``'s own (nominal) inertia: what a
    relative error of that link's mass and inertia puts into the estimate, per unit."""

    def __init__(self, model: BackhoeModel, joint: int) -> None:
        self.link = joint
        super().__init__(model, {joint: model.model.inertias[joint]})


@dataclass(frozen=True)
class Weighing:
    """One weighing window.

    Attributes
    ----------
    kind : {'tare', 'loaded'}
        The empty tare swing, or a loaded swing (a bucket weighed).
    cycle : int
        0 for the tare, 1, 2, ... for the loaded swings in order.
    start_ns, end_ns : int
        Stamps of the window's first sample and of the sample that closed it.
    mass, std : float
        The fitted mass [kg] and its standard error; for the tare, the mass the bias alone
        reads as (what an untared weighing would be off by).
    samples : int
    """

    kind: str
    cycle: int
    start_ns: int
    end_ns: int
    mass: float
    std: float
    samples: int


@dataclass(frozen=True)
class PayloadReading:
    """What the estimator has to publish at ``t_ns``: the running (or, with ``final``, the
    closing) estimate of a loaded swing, mass and standard error [kg]."""

    t_ns: int
    mass: float
    std: float
    cycle: int
    final: bool


class _Fit:
    """Running sums of the fit ``y = m r`` over one window, by instrumental variables.

    The instrument ``z`` is the regressor of a sample at least :data:`LAG_NS` earlier.
    Velocity noise enters the estimate and the regressor of the same sample through the
    same momentum term (``-K0 M v``), which biases ordinary least squares low (-0.3 % with
    the tuned-mismatch noise, measured); a sample a few milliseconds earlier carries the
    same signal but almost none of that noise.  Without noise ``z = r`` would give the
    least-squares fit; on smooth swings the two agree to rounding.
    """

    __slots__ = ('n', 'zy', 'zr', 'zz', 'ry', 'rr', 'yy', 'yy1', 'ry1', 'rr1', 'prev')

    def __init__(self) -> None:
        self.n = 0
        self.zy = self.zr = self.zz = self.ry = self.rr = self.yy = 0.0
        self.yy1 = self.ry1 = self.rr1 = 0.0  # lag-1 products, for the autocorrelation
        self.prev: tuple[list[float], list[float]] | None = None

    def add(self, z: list[float], r: list[float], y: list[float]) -> None:
        self.n += 1
        self.zy += sum(a * b for a, b in zip(z, y))
        self.zr += sum(a * b for a, b in zip(z, r))
        self.zz += sum(a * a for a in z)
        self.ry += sum(a * b for a, b in zip(r, y))
        self.rr += sum(a * a for a in r)
        self.yy += sum(b * b for b in y)
        if self.prev is not None:
            pr, py = self.prev
            self.yy1 += sum(a * b for a, b in zip(y, py))
            self.ry1 += sum(a * b + c * d for a, b, c, d in zip(y, pr, r, py))
            self.rr1 += sum(a * b for a, b in zip(r, pr))
        self.prev = (r, y)

    def mass(self) -> float:
        return self.zy / self.zr if self.zr > 0.0 else 0.0

    def std(self, joints: int) -> float:
        """Standard error of :meth:`mass`, with the residuals' lag-1 autocorrelation."""
        if self.n < 3 or not self.zr > 0.0:
            return math.inf
        m = self.mass()
        rss = max(0.0, self.yy - 2.0 * m * self.ry + m * m * self.rr)
        lag = self.yy1 - m * self.ry1 + m * m * self.rr1
        rho = min(0.99, max(0.0, lag / rss)) if rss > 0.0 else 0.0
        n_eff = max(1.0, self.n * (1.0 - rho) / (1.0 + rho))
        var = rss / max(1, joints * self.n - 1) * self.zz / (self.zr * self.zr)
        return math.sqrt(var * self.n / n_eff)


#: How the tare's bias carries over to a loaded swing (``payload.tare_model``).
TARE_MODELS = ('links', 'arm', 'motion')


class _BiasModel:
    """What model error puts into the estimate, as ``b = Σ_j eps_j r_j``: ``r_j`` the
    estimate of an observer of one body alone fed zero torque, negated (as the payload's
    ``r``), ``eps_j`` that body's relative error, fitted on the tare swing.

    ``links``: one body per moving link, its nominal inertia (exact for any relative error
    of each link's mass and inertia together); ``arm``: the nominal arm as one body (exact
    for one error common to all links).
    """

    def __init__(self, model: BackhoeModel, kind: str, k0: Array, form: str,
                 kernels: str | None) -> None:
        if kind == 'arm':
            self.bodies = [model]
        else:
            pm = model.model
            self.bodies = [LinkBodyModel(model, j) for j in range(1, pm.njoints)
                           if pm.inertias[j].mass > 0.0]
        self._zero = np.zeros(model.nv)
        self.make(k0, form, kernels)

    def make(self, k0: Array, form: str, kernels: str | None) -> None:
        old = getattr(self, 'observers', None)
        self.observers = [DisturbanceObserver(b, k0=k0, form=form, kernels=kernels)
                          for b in self.bodies]
        for o, prev in zip(self.observers, old or ()):
            o.reset(prev.tau_dis_hat)

    def restart(self) -> None:
        for o in self.observers:
            o.reset(o.tau_dis_hat)

    def update(self, t_ns: int, q: Array, v: Array) -> Array:
        """The regressors of this sample, (bodies, n)."""
        out = np.empty((len(self.observers), len(self._zero)))
        for i, o in enumerate(self.observers):
            out[i] = o.update(t_ns, q, v, self._zero)
        return np.negative(out, out=out)


class PayloadEstimator:
    """Weigh each loaded swing from the observer's estimate (see the module docstring).

    Parameters
    ----------
    model : BackhoeModel
        The observer's (nominal) model, with a ``swing`` joint.
    params : PayloadParams
        Assumed payload shape, the swing threshold, the publishing period and the tare model
        (``tare_model``: ``links``, ``arm`` or ``motion``, :data:`TARE_MODELS`).
    k0 : (n,) array
        The observer's gains (the 1 kg body's observer runs with the same ones).
    form : {'momentum', 'paper'}
        The observer's form.
    swing_angle : float
        Signed swing of the cycle [rad]: its sign tells outward swings from swings back.
    tare : bool
        The first outward swing is the empty tare swing.
    kernels : {'compiled', 'pinocchio'}, optional
    """

    def __init__(self, model: BackhoeModel, params: PayloadParams, *, k0: Array,
                 form: str = 'momentum', swing_angle: float = 1.0, tare: bool = True,
                 kernels: str | None = None) -> None:
        if 'swing' not in model.joint_names:
            raise ConfigError('payload estimation needs the swing joint (the 4-DOF chain)')
        if params.tare_model not in TARE_MODELS:
            raise ConfigError(f'payload.tare_model must be one of {list(TARE_MODELS)}, got '
                              f'{params.tare_model!r}')
        self.params = params
        self.body = PayloadBodyModel(model, params)
        self._kernels = kernels
        self._unit = DisturbanceObserver(self.body, k0=k0, form=form, kernels=kernels)
        self._zero = np.zeros(model.nv)
        self._swing = model.joint_names.index('swing')
        self._direction = 1.0 if swing_angle > 0 else -1.0
        self._threshold = params.swing_threshold
        self._period_ns = max(1, int(round(params.publish_period * 1e9)))
        self.tare_enabled = tare
        self.tare_model = params.tare_model
        self._bias_model = (None if params.tare_model == 'motion' or not tare else
                            _BiasModel(model, params.tare_model, k0, form, kernels))
        #: the bias model's fitted relative errors (one per body; zero before the tare)
        self.tare_coefficients = (np.zeros(len(self._bias_model.bodies))
                                  if self._bias_model is not None else np.zeros(0))
        self._ab: tuple[Array, Array] | None = None  # the tare's normal equations
        self.weighings: list[Weighing] = []
        self._tare_t: list[int] = []            # motion tare: time since its window opened
        self._tare_y: list[list[float]] = []    # ... and the estimate then
        self._window: str | None = None         # 'tare' | 'loaded' | 'back' | None
        self._start_ns = 0
        self._fit = _Fit()
        self._loaded = 0
        #: the outward window that closed last, while no swing back has begun since: a
        #: swing that paused (a hold, an operator's stop) and goes on is the same bucket
        self._paused: tuple[str, int, _Fit] | None = None
        self._past: deque[tuple[int, list[float], Array | None]] = deque()
        self.regressor = self._zero

    @property
    def tared(self) -> bool:
        """The tare swing is done (or not asked for)."""
        return not self.tare_enabled or self.tare is not None

    @property
    def tare(self) -> Weighing | None:
        """The tare swing's weighing (what the bias alone read as), once it is done."""
        return next((w for w in self.weighings if w.kind == 'tare'), None)

    @property
    def state(self) -> str:
        """``idle``, or the window in progress: ``tare``, ``loaded`` or ``back``."""
        return self._window or 'idle'

    def reconfigure(self, k0: Array, form: str) -> None:
        """New observer gains: the 1 kg body's observer follows, as the node's observer
        does (new gains, the estimate carried over)."""
        hat = self._unit.tau_dis_hat
        self._unit = DisturbanceObserver(self.body, k0=k0, form=form, kernels=self._kernels)
        self._unit.reset(hat)
        if self._bias_model is not None:
            self._bias_model.make(k0, form, self._kernels)

    def restart(self) -> None:
        """The sample stream restarted: continue from the current estimate, as the
        observer's :meth:`~.observer.DisturbanceObserver.reset` to its estimate does."""
        self._unit.reset(self._unit.tau_dis_hat)
        if self._bias_model is not None:
            self._bias_model.restart()

    def _bias(self, dt_ns: int, rb: Array | None) -> list[float]:
        """The bias of this sample: the bias model's (``rb`` its regressors), or the motion
        tare's estimate at the same time into its window (linear between samples, held
        beyond its ends); zero without a tare."""
        if rb is not None:
            return (self.tare_coefficients @ rb).tolist()
        ts, ys = self._tare_t, self._tare_y
        if not ts:
            return [0.0] * len(self._zero)
        i = bisect.bisect_right(ts, dt_ns)
        if i <= 0:
            return ys[0]
        if i >= len(ts):
            return ys[-1]
        t0, t1 = ts[i - 1], ts[i]
        w = (dt_ns - t0) / (t1 - t0)
        return [a + w * (b - a) for a, b in zip(ys[i - 1], ys[i])]

    def _open(self, t_ns: int, rate: float) -> None:
        outward = rate * self._direction > 0.0
        if outward and self._paused is not None:
            # the paused swing goes on: the same window, its fit and its start (the tare's
            # normal equations and samples too); its weighing is revised when it closes
            self._window, self._start_ns, self._fit = self._paused
            self._paused = None
            return
        self._paused = None
        if not outward:
            self._window = 'back'
        elif self.tare_enabled and not self.tared:
            self._window = 'tare'
            self._tare_t, self._tare_y = [], []
            k = len(self.tare_coefficients)
            self._ab = (np.zeros((k, k)), np.zeros(k))
        else:
            self._window = 'loaded'
            self._loaded += 1
        self._start_ns = t_ns
        self._fit = _Fit()

    def _close(self, t_ns: int) -> PayloadReading | None:
        kind, fit = self._window, self._fit
        self._window = None
        if kind == 'back' or fit.n == 0:
            return None
        if t_ns - self._start_ns < MIN_WINDOW_NS:
            # a twitch of the swing, not a swing: forget it
            if kind == 'loaded':
                self._loaded -= 1
            return None
        n = len(self._zero)
        w = Weighing(kind=kind, cycle=0 if kind == 'tare' else self._loaded,
                     start_ns=self._start_ns, end_ns=t_ns, mass=fit.mass(),
                     std=fit.std(n), samples=fit.n)
        if self.weighings and (self.weighings[-1].kind, self.weighings[-1].start_ns) == \
                (kind, self._start_ns):
            self.weighings[-1] = w  # a paused swing's: revised
        else:
            self.weighings.append(w)
        self._paused = (kind, self._start_ns, fit)
        if kind == 'tare':
            if self._ab is not None and len(self.tare_coefficients):
                a, b = self._ab
                self.tare_coefficients = np.linalg.lstsq(a, b, rcond=None)[0]
            return None
        return PayloadReading(t_ns, w.mass, w.std, w.cycle, True)

    def update(self, t_ns: int, q: Array, v: Array, tau_hat: Array) -> PayloadReading | None:
        """Take one sample (the observer's input and its estimate there).

        Returns
        -------
        PayloadReading or None
            A reading to publish: during a loaded swing at every ``publish_period`` of
            sim time, and when its window closes (``final``).

        Raises
        ------
        InputError
            As :meth:`DisturbanceObserver.update` for a sample it refuses.
        """
        r = [-x for x in self._unit.update(t_ns, q, v, self._zero).tolist()]
        rb = self._bias_model.update(t_ns, q, v) if self._bias_model is not None else None
        self.regressor = r
        past = self._past
        past.append((t_ns, r, rb))
        while len(past) > 1 and past[1][0] <= t_ns - LAG_NS:
            past.popleft()
        _, z, zb = past[0]  # the newest regressors at least LAG_NS old (or the oldest kept)
        rate = float(v[self._swing])
        if self._window is None:
            if not abs(rate) > self._threshold:
                return None
            self._open(t_ns, rate)
        elif not abs(rate) > 0.5 * self._threshold:  # hysteresis: noise does not chatter
            return self._close(t_ns)
        kind = self._window
        y = np.asarray(tau_hat, dtype=float).tolist()
        dt_ns = t_ns - self._start_ns
        if kind == 'tare':
            if rb is not None:
                a, b = self._ab
                a += zb @ rb.T
                b += zb @ np.asarray(y)
            else:
                self._tare_t.append(dt_ns)
                self._tare_y.append(y)
            self._fit.add(z, r, y)
            return None
        if kind == 'back':
            return None
        b = self._bias(dt_ns, rb)
        self._fit.add(z, r, [a - c for a, c in zip(y, b)])
        if t_ns % self._period_ns == 0 and self._fit.n >= 3:
            fit = self._fit
            return PayloadReading(t_ns, fit.mass(), fit.std(len(y)), self._loaded, False)
        return None

    def run(self, t_ns, q: Array, v: Array, tau_hat: Array) -> list[PayloadReading]:
        """:meth:`update` over aligned samples (rows); the readings in order."""
        out = []
        for k in range(len(t_ns)):
            got = self.update(int(t_ns[k]), q[k], v[k], tau_hat[k])
            if got is not None:
                out.append(got)
        return out


def payload_frame(model) -> str:
    """Name of the link that carries the payload (the bucket's), for message frames."""
    pm = model.model
    joint = bucket_joint(model)
    for f in pm.frames:
        parent = f.parentJoint if hasattr(f, 'parentJoint') else f.parent
        if parent == joint and f.type == pin.FrameType.BODY:
            return f.name
    return pm.names[joint]


def make_payload_estimator(cfg, model: BackhoeModel) -> PayloadEstimator | None:
    """The estimator of a configuration (None unless the cycle carries a payload)."""
    if cfg.cycle != 'dig-swing-dump':
        return None
    return PayloadEstimator(model, cfg.payload, k0=cfg.k0, form=cfg.observer_form,
                            swing_angle=cfg.swing_dump.swing_angle,
                            tare=cfg.swing_dump.tare, kernels=cfg.kernels)


def weigh_run(cfg, model: BackhoeModel, t, q: Array, v: Array, tau_hat: Array
              ) -> tuple[PayloadEstimator, list[PayloadReading]]:
    """Weigh a recorded or simulated run as the observer node does, sample by sample.

    ``t`` are the sample times [s] (rounded to ns, as the stamps are) or ints [ns].
    """
    est = make_payload_estimator(cfg, model)
    if est is None:
        raise ConfigError('only the dig-swing-dump cycle carries a payload to weigh')
    t = np.asarray(t)
    t_ns = t if t.dtype.kind in 'iu' else np.round(t * 1e9).astype(np.int64)
    return est, est.run(t_ns, q, v, tau_hat)


#: ``status[0].name`` of a ``payload_weight`` message (docs/payload.md, "Published").
WEIGHT_STATUS = 'backhoe_dob/bucket_weight'


def weight_message(w: Weighing, tare: Weighing | None, tare_model: str, coefficients,
                   frame: str) -> dict:
    """The ``payload_weight`` message of one weighed bucket, as a plain dict of a
    ``diagnostic_msgs/DiagnosticArray`` (the node and ``simulate --bag`` fill it alike):
    stamp = the sample that closed the swing, one status whose ``values`` are the keys of
    docs/payload.md; numbers in ``repr``, so they read back bit for bit."""
    ok = math.isfinite(w.mass) and math.isfinite(w.std)
    none = 'none'
    values = {'cycle': str(w.cycle), 'mass_kg': repr(w.mass), 'std_kg': repr(w.std),
              'tare_kg': repr(tare.mass) if tare else none,
              'tare_model': tare_model if tare else none,
              'tare_coefficients': ' '.join(repr(float(c)) for c in coefficients)
              if tare else none,
              'tare_end_ns': str(tare.end_ns) if tare else none,
              'start_ns': str(w.start_ns), 'samples': str(w.samples)}
    return {'header': {'stamp': {'sec': w.end_ns // 1_000_000_000,
                                 'nanosec': w.end_ns % 1_000_000_000}, 'frame_id': frame},
            'status': [{'level': 0 if ok else 2, 'name': WEIGHT_STATUS,
                        'message': f'bucket {w.cycle}: {w.mass:.1f} ± {w.std:.1f} kg'
                        if ok else f'bucket {w.cycle}: not weighed',
                        'hardware_id': frame,
                        'values': [{'key': k, 'value': v} for k, v in values.items()]}]}


def read_weight(stamp_ns: int, values: dict[str, str]) -> dict:
    """A ``payload_weight`` message's values back as a row of :func:`weighing_table`
    (without ``true_kg``/``error_pct``)."""
    def num(key):
        v = values.get(key, 'none')
        return None if v == 'none' else float(v)
    return {'cycle': int(values['cycle']), 'end_s': stamp_ns * 1e-9,
            'estimated_kg': float(values['mass_kg']), 'std_kg': float(values['std_kg']),
            'tare_kg': num('tare_kg'), 'tare_model': values.get('tare_model', 'none'),
            'samples': int(values.get('samples', 0)), 'end_ns': int(stamp_ns)}


def weighing_table(weighings: list[Weighing], true_mass, tare_model: str | None = None
                   ) -> list[dict]:
    """Per loaded swing: estimated vs true payload at the window's end.

    ``true_mass(t_ns)`` gives the true payload [kg] at a stamp.
    """
    tare = next((w for w in weighings if w.kind == 'tare'), None)
    rows = []
    for w in weighings:
        if w.kind != 'loaded':
            continue
        true = float(true_mass(w.end_ns))
        rows.append({'cycle': w.cycle, 'end_s': w.end_ns * 1e-9, 'estimated_kg': w.mass,
                     'std_kg': w.std, 'true_kg': true,
                     'error_pct': 100.0 * (w.mass - true) / true if true > 0 else None,
                     'tare_kg': tare.mass if tare else None, 'samples': w.samples,
                     **({'tare_model': tare_model} if tare and tare_model else {})})
    return rows


#: Two payload readings further apart than this belong to different swings [ns].
WINDOW_GAP_NS = 500_000_000


def cycles_from_readings(t_ns, mass, std, true_t_ns, true_mass) -> list[dict]:
    """Per loaded swing, from published readings (a bag): the last reading of each swing
    (readings come only during loaded swings, so a gap > WINDOW_GAP_NS starts the next)
    against the true payload at or before it.

    Returns rows as :func:`weighing_table` (without ``tare_kg``: the tare is not published).
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    true_t_ns = np.asarray(true_t_ns, dtype=np.int64)
    if len(t_ns) == 0:
        return []
    ends = np.append(np.nonzero(np.diff(t_ns) > WINDOW_GAP_NS)[0], len(t_ns) - 1)
    rows = []
    for c, k in enumerate(ends, start=1):
        i = int(np.searchsorted(true_t_ns, t_ns[k], side='right')) - 1
        true = float(true_mass[i]) if i >= 0 else float('nan')
        rows.append({'cycle': c, 'end_s': float(t_ns[k]) * 1e-9,
                     'estimated_kg': float(mass[k]), 'std_kg': float(std[k]),
                     'true_kg': true,
                     'error_pct': 100.0 * (float(mass[k]) - true) / true if true > 0 else None})
    return rows


def format_cycles(rows: list[dict]) -> str:
    """The per-cycle payload table of simulate and analyze."""
    lines = ['Payload per loaded swing (end of the swing)',
             f'{"cycle":>5} {"end (s)":>9} {"estimated (kg)":>15} {"± 1σ":>8} '
             f'{"true (kg)":>10} {"error %":>9}']
    for r in rows:
        err = '–' if r['error_pct'] is None else f'{r["error_pct"]:+.4f}'
        lines.append(f'{r["cycle"]:>5} {r["end_s"]:>9.3f} {r["estimated_kg"]:>15.3f} '
                     f'{r["std_kg"]:>8.3f} {r["true_kg"]:>10.3f} {err:>9}')
    tare = next((r.get('tare_kg') for r in rows if r.get('tare_kg') is not None), None)
    model = next((r.get('tare_model') for r in rows if r.get('tare_model')), None)
    if tare is not None:
        lines.append(f'tare: the empty swing read {tare:+.3f} kg (subtracted'
                     + (f', tare model {model})' if model else ')'))
    return '\n'.join(lines)
