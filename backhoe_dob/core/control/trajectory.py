"""Dig-cycle reference: a C² bucket-tip path in the dig plane mapped to joint space.

The desired cycle (paper Fig. 5) is given as waypoints of the task coordinates
``s = (x, z, phi)`` — bucket-tip position in the dig plane [m] and absolute bucket angle
[rad] — with times.  Between waypoints each coordinate follows a quintic Hermite segment
whose end values, rates and accelerations come from a clamped cubic spline through the
waypoints (rest at both ends), so ``s(t)`` is C² and starts and ends at rest.  Joint
references follow from the analytic inverse kinematics of the model::

    q_d = IK(s),    v_d = J⁻¹ ṡ,    a_d = J⁻¹ (s̈ - J̇ v_d)

and are sampled into a :class:`ReferenceTable` (what the trajectory node publishes as a
``JointTrajectory``); the controller evaluates the table with the same quintic Hermite
interpolation, so an offline run and a ROS run see the very same reference.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, InputError, KinematicsError
from ..model import kernels as _kern
from ..model.backhoe import BackhoeModel

Array = NDArray[np.float64]


def quintic_coefficients(p0: Array, v0: Array, a0: Array, p1: Array, v1: Array, a1: Array,
                         T: float) -> Array:
    """Coefficients c (6, d) of p(τ) = Σ c_k τ^k, τ ∈ [0, T], matching p, ṗ, p̈ at both ends."""
    T2, T3, T4, T5 = T * T, T ** 3, T ** 4, T ** 5
    c3 = (20 * (p1 - p0) - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T2) / (2 * T3)
    c4 = (30 * (p0 - p1) + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T2) / (2 * T4)
    c5 = (12 * (p1 - p0) - 6 * (v1 + v0) * T - (a0 - a1) * T2) / (2 * T5)
    return np.stack([p0, v0, a0 / 2.0, c3, c4, c5])


def segment_matrices(c: Array) -> Array:
    """Per segment one (6, 3d) matrix K with [1, s, ..., s⁵] @ K = [p, ṗ, p̈] from the
    coefficients c (segments, 6, d) of p(s) = Σ c_k s^k: a single small matmul per
    evaluation instead of three Horner loops over arrays."""
    d = c.shape[2]
    k = np.arange(6, dtype=float)
    K = np.zeros((len(c), 6, 3 * d))
    K[:, :, :d] = c
    K[:, :5, d:2 * d] = c[:, 1:] * k[1:, None]
    K[:, :4, 2 * d:] = c[:, 2:] * (k[2:] * (k[2:] - 1))[:, None]
    return K


class PiecewiseQuintic:
    """C² interpolation through knots with given values, rates and accelerations.

    Parameters
    ----------
    t : (m,) array
        Finite, strictly increasing knot times [s].
    p, v, a : (m, d) arrays
        Values, first and second derivatives at the knots.

    kernels : {'compiled', 'pinocchio'}
        Evaluate in the compiled kernels or with numpy (same formula).

    Outside ``[t[0], t[-1]]`` the first/last value is held with zero rate and acceleration.
    A non-finite time is refused (:class:`InputError`) on both kernels, with one message.
    """

    def __init__(self, t: Array, p: Array, v: Array, a: Array, *,
                 kernels: str | None = None) -> None:
        t = np.asarray(t, dtype=float)
        # NaN compares False, so `diff <= 0` alone let [0, 1, nan] through
        if (t.ndim != 1 or len(t) < 2 or not np.all(np.isfinite(t))
                or not np.all(np.diff(t) > 0)):
            raise ConfigError('knot times must be finite and strictly increasing (at least '
                              'two)')
        self.t = t
        self.p = np.asarray(p, dtype=float)
        self.v = np.asarray(v, dtype=float)
        self.a = np.asarray(a, dtype=float)
        dt = np.diff(t)[:, None]
        # All segments at once (a dig cycle has ~850; a loop over them cost 32 ms).
        c = quintic_coefficients(self.p[:-1], self.v[:-1], self.a[:-1], self.p[1:],
                                 self.v[1:], self.a[1:], dt)  # (6, segments, d)
        self._setup(t, segment_matrices(np.moveaxis(c, 1, 0)), kernels)

    @classmethod
    def from_segments(cls, t: Array, K: Array, first: Array, last: Array, *,
                      kernels: str | None = None) -> 'PiecewiseQuintic':
        """Pieces given as their :func:`segment_matrices` ``K`` (segments, 6, 3d) on knots
        ``t`` (checked by the caller: finite, strictly increasing), holding ``first`` before
        ``t[0]`` and ``last`` after ``t[-1]`` (what a spliced joint trajectory evaluates)."""
        self = cls.__new__(cls)
        self.p = np.stack([np.asarray(first, float), np.asarray(last, float)])
        self._setup(np.asarray(t, dtype=float), np.asarray(K, dtype=float), kernels)
        return self

    def _setup(self, t: Array, K: Array, kernels: str | None) -> None:
        self.t = t
        self._t_list = t.tolist()
        d = K.shape[2] // 3
        self._K = list(K)
        self._Kflat = np.ascontiguousarray(K)
        self._d = d
        self._zero = np.zeros(d)
        self.kernels = _kern.resolve(kernels)
        if self.kernels == 'compiled':
            self._first = np.ascontiguousarray(self.p[0])
            self._last = np.ascontiguousarray(self.p[-1])
            self._bad_input = _kern.kernel_input_error()
            self.evaluate = self._evaluate_compiled  # type: ignore[method-assign]

    def _evaluate_compiled(self, t: float) -> tuple[Array, Array, Array]:
        out = np.empty(3 * self._d)
        try:
            _kern._k.quintic(self.t, self._Kflat, self._first, self._last, float(t), out)
        except self._bad_input as exc:  # a non-finite time (the knots were checked)
            raise InputError(str(exc)) from None
        d = self._d
        return out[:d], out[d:2 * d], out[2 * d:]

    @property
    def start(self) -> float:
        return self._t_list[0]

    @property
    def end(self) -> float:
        return self._t_list[-1]

    def evaluate(self, t: float) -> tuple[Array, Array, Array]:
        """Value, rate and acceleration at time t [s]."""
        if not math.isfinite(t):  # the compiled kernel's message, word for word
            raise InputError(f'reference time must be finite, got {float(t)!r}')
        tl = self._t_list
        if t <= tl[0]:
            return self.p[0].copy(), self._zero.copy(), self._zero.copy()
        if t >= tl[-1]:
            return self.p[-1].copy(), self._zero.copy(), self._zero.copy()
        i = bisect.bisect_right(tl, t) - 1
        s = t - tl[i]
        s2 = s * s
        out = np.array((1.0, s, s2, s2 * s, s2 * s2, s2 * s2 * s)).dot(self._K[i])
        d = self._d
        return out[:d], out[d:2 * d], out[2 * d:]


    def evaluate_many(self, t: Array) -> tuple[Array, Array, Array]:
        """:meth:`evaluate` at many times at once: (m, d) values, rates, accelerations.

        Vectorized per segment (the analysis samples a one-hour bag's 3.6 M stamps with it).
        """
        t = np.asarray(t, dtype=float)
        d = self._d
        out = np.zeros((len(t), 3 * d))
        order = np.argsort(t, kind='stable')
        ts = t[order]
        bounds = np.searchsorted(ts, self.t, side='right')
        tl = self._t_list
        for i, K in enumerate(self._K):
            lo, hi = bounds[i], bounds[i + 1]
            if i == 0:
                lo = np.searchsorted(ts, tl[0], side='right')
            if hi > lo:
                s = ts[lo:hi] - tl[i]
                s2 = s * s
                S = np.stack((np.ones_like(s), s, s2, s2 * s, s2 * s2, s2 * s2 * s), axis=1)
                out[order[lo:hi]] = S @ K
        before = t <= tl[0]
        after = t >= tl[-1]
        out[before, :d] = self.p[0]
        out[after, :d] = self.p[-1]
        out[before | after, d:] = 0.0
        return out[:, :d], out[:, d:2 * d], out[:, 2 * d:]


def clamped_cubic_derivatives(t: Array, p: Array) -> tuple[Array, Array]:
    """Rates and accelerations at the knots of the clamped cubic spline (zero end rates)."""
    m = len(t)
    h = np.diff(t)
    # Solve for the second derivatives (moments) of the clamped spline.
    A = np.zeros((m, m))
    r = np.zeros((m, p.shape[1]))
    A[0, 0], A[0, 1] = 2 * h[0], h[0]
    r[0] = 6 * ((p[1] - p[0]) / h[0])
    A[-1, -2], A[-1, -1] = h[-1], 2 * h[-1]
    r[-1] = -6 * ((p[-1] - p[-2]) / h[-1])
    for i in range(1, m - 1):
        A[i, i - 1], A[i, i], A[i, i + 1] = h[i - 1], 2 * (h[i - 1] + h[i]), h[i]
        r[i] = 6 * ((p[i + 1] - p[i]) / h[i] - (p[i] - p[i - 1]) / h[i - 1])
    acc = np.linalg.solve(A, r)
    vel = np.zeros_like(p)
    for i in range(1, m - 1):
        vel[i] = (p[i + 1] - p[i]) / h[i] - h[i] * (2 * acc[i] + acc[i + 1]) / 6
    return vel, acc


@dataclass(frozen=True)
class ReferenceTable:
    """Joint-space reference sampled on a time grid: what ``reference_trajectory`` carries.

    Attributes
    ----------
    t_ns : (m,) int array
        Sample times from the start of the cycle [ns] (``time_from_start``).
    q, v, a : (m, n) arrays
        Desired positions [rad], rates [rad/s] and accelerations [rad/s²].
    joint_names : tuple of str
    """

    t_ns: NDArray[np.int64]
    q: Array
    v: Array
    a: Array
    joint_names: tuple[str, ...]

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        m = len(self.t_ns)
        for name in ('q', 'v', 'a'):
            arr = getattr(self, name)
            if arr.shape != (m, n):
                raise ConfigError(f'reference {name} has shape {arr.shape}, expected {(m, n)}')
            if not np.all(np.isfinite(arr)):
                raise ConfigError(f'reference {name} has non-finite values')
        if m < 2 or np.any(np.diff(self.t_ns) <= 0):
            raise ConfigError('reference times must be strictly increasing (at least two)')

    @property
    def duration(self) -> float:
        """Time of the last sample [s]."""
        return float(self.t_ns[-1]) * 1e-9

    def sampler(self, kernels: str | None = None) -> PiecewiseQuintic:
        """Interpolator of the table (exact at the samples, C² between)."""
        return PiecewiseQuintic(self.t_ns.astype(float) * 1e-9, self.q, self.v, self.a,
                                kernels=kernels)


def joined(first: ReferenceTable, then: ReferenceTable) -> ReferenceTable:
    """``first``, then ``then`` shifted to start at ``first``'s last sample (which
    ``then``'s first sample replaces: the two must meet there, at the same state)."""
    shift = int(first.t_ns[-1])
    return ReferenceTable(t_ns=np.concatenate([first.t_ns, then.t_ns[1:] + shift]),
                          q=np.vstack([first.q, then.q[1:]]),
                          v=np.vstack([first.v, then.v[1:]]),
                          a=np.vstack([first.a, then.a[1:]]), joint_names=then.joint_names)


def with_rest_to_rest(table: ReferenceTable, joint: int, start: float, end: float
                      ) -> ReferenceTable:
    """``table`` with joint ``joint`` moved rest to rest from ``start`` to ``end`` over the
    table's whole duration (the quintic ``10τ³ − 15τ⁴ + 6τ⁵``: no rate or acceleration at
    either end; its peak rate is 1.875 (end − start) / duration)."""
    T = table.duration
    tau = table.t_ns.astype(float) * 1e-9 / T
    d = end - start
    q, v, a = table.q.copy(), table.v.copy(), table.a.copy()
    q[:, joint] = start + d * tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    v[:, joint] = d / T * 30 * tau ** 2 * (1 - tau) ** 2
    a[:, joint] = d / T ** 2 * 60 * tau * (1 - tau) * (1 - 2 * tau)
    return ReferenceTable(t_ns=table.t_ns, q=q, v=v, a=a, joint_names=table.joint_names)


def sample_times(duration: float, period: float) -> NDArray[np.int64]:
    """Sample times [ns] every ``period`` from 0, the last one at ``duration``."""
    if not period > 0:
        raise ConfigError('reference sample period must be > 0')
    end_ns = int(round(duration * 1e9))
    step_ns = int(round(period * 1e9))
    return np.append(np.arange(0, end_ns, step_ns, dtype=np.int64), end_ns)


def planar_joint_reference(model: BackhoeModel, t_ns: NDArray[np.int64], s: Array, sd: Array,
                           sdd: Array) -> tuple[Array, Array, Array]:
    """Boom, stick and bucket q_d, v_d, a_d (m, 3) of task samples (x, z, phi) (m, >= 3).

    The analytic inverse kinematics of :meth:`BackhoeModel.planar_inverse`, ``v = J⁻¹ ṡ`` and
    ``a = J⁻¹ (s̈ - J̇ v)``, for all samples at once.  ``t_ns`` only names a bad sample.

    Raises
    ------
    KinematicsError
        A sample out of reach or outside the joint limits.
    """
    m = model
    g = m.geometry
    if g is None:
        raise ConfigError('the dig cycle needs a boom-stick-bucket chain')
    a2, a3, a4 = (float(x) for x in g.lengths)
    wx = s[:, 0] - a4 * np.cos(s[:, 2]) - g.pivot[0]
    wz = s[:, 1] - a4 * np.sin(s[:, 2]) - g.pivot[1]
    c3 = (wx * wx + wz * wz - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
    bad = np.nonzero(~((c3 >= -1.0) & (c3 <= 1.0)))[0]
    if len(bad):
        k = bad[0]
        raise KinematicsError(f'bucket tip ({s[k, 0]:.3f}, {s[k, 1]:.3f}) m is out of '
                              f'reach at t = {t_ns[k] * 1e-9:.3f} s')
    q3 = -np.arccos(c3)
    q2 = np.arctan2(wz, wx) - np.arctan2(a3 * np.sin(q3), a2 + a3 * np.cos(q3))
    qp = np.stack([q2, q3, s[:, 2] - q2 - q3], axis=1)
    idx = list(m.planar_indices)
    lo, hi = m.lower[idx], m.upper[idx]
    out = np.nonzero(np.any((qp < lo) | (qp > hi), axis=1))[0]
    if len(out):
        k = out[0]
        raise KinematicsError(
            f'bucket pose ({s[k, 0]:.3f}, {s[k, 1]:.3f}, {s[k, 2]:.3f}) at t = '
            f'{t_ns[k] * 1e-9:.3f} s needs joints outside their limits '
            f'(q = {np.round(qp[k], 3).tolist()})')
    # d(x, z, phi)/dq: column j collects the links k >= j (as planar_jacobian)
    phi = np.cumsum(qp, axis=1)
    lengths = np.array([a2, a3, a4])
    dx, dz = -lengths * np.sin(phi), lengths * np.cos(phi)
    J = np.empty((len(t_ns), 3, 3))
    J[:, 0] = np.cumsum(dx[:, ::-1], axis=1)[:, ::-1]
    J[:, 1] = np.cumsum(dz[:, ::-1], axis=1)[:, ::-1]
    J[:, 2] = 1.0
    vp = np.linalg.solve(J, sd[:, :3, None])[:, :, 0]
    w = np.cumsum(vp, axis=1)
    bias = np.stack([-np.sum(lengths * w * w * np.cos(phi), axis=1),
                     -np.sum(lengths * w * w * np.sin(phi), axis=1),
                     np.zeros(len(t_ns))], axis=1)
    ap = np.linalg.solve(J, (sdd[:, :3] - bias)[:, :, None])[:, :, 0]
    return qp, vp, ap


class DigCycle:
    """The planned dig cycle from task-space waypoints.

    Parameters
    ----------
    model : BackhoeModel
        Model whose inverse kinematics maps the tip path to joints.
    times : sequence of float
        Waypoint times [s], strictly increasing, starting at 0.
    waypoints : sequence of (x, z, phi)
        Bucket-tip position [m] and absolute bucket angle [rad] at each time.
    """

    def __init__(self, model: BackhoeModel, times, waypoints) -> None:
        t = np.asarray(times, dtype=float)
        s = np.asarray(waypoints, dtype=float)
        if s.ndim != 2 or s.shape[1] != 3 or len(s) != len(t) or len(t) < 2:
            raise ConfigError('dig cycle needs as many (x, z, phi) waypoints as times (>= 2)')
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(s))):
            raise ConfigError('dig cycle waypoints and times must be finite')
        if t[0] != 0.0 or np.any(np.diff(t) <= 0):
            raise ConfigError('dig cycle times must start at 0 and increase strictly')
        self.model = model
        vel, acc = clamped_cubic_derivatives(t, s)
        acc[0] = acc[-1] = 0.0
        self.task = PiecewiseQuintic(t, s, vel, acc)
        for k, w in enumerate(s):
            try:
                model.planar_inverse(*w)
            except KinematicsError as exc:
                raise ConfigError(f'dig cycle waypoint {k}: {exc}') from None

    @property
    def duration(self) -> float:
        """End of the cycle [s]."""
        return self.task.end

    def joint_reference(self, t: float) -> tuple[Array, Array, Array]:
        """q_d, v_d, a_d of the planar joints at time t [s]."""
        s, sd, sdd = self.task.evaluate(t)
        m = self.model
        q = m.planar_inverse(s[0], s[1], s[2])
        # The model's planar helpers take full joint vectors (a 4-DOF model has the swing
        # in front); joints outside the dig plane sit at zero.
        idx = list(m.planar_indices)
        q_full = np.zeros(m.nv)
        q_full[idx] = q
        J, _ = m.planar_jacobian(q_full)
        v = np.linalg.solve(J, sd)
        v_full = np.zeros(m.nv)
        v_full[idx] = v
        a = np.linalg.solve(J, sdd - m.planar_bias_acceleration(q_full, v_full))
        return q, v, a

    def table(self, period: float) -> ReferenceTable:
        """Sample the cycle every ``period`` seconds (the last sample at the cycle's end).

        The samples are :meth:`joint_reference` at every time, computed for all times at
        once (the same formulas, vectorized: 851 samples took 64 ms one by one).
        """
        t_ns = sample_times(self.duration, period)
        s, sd, sdd = self.task.evaluate_many(t_ns * 1e-9)
        qp, vp, ap = planar_joint_reference(self.model, t_ns, s, sd, sdd)
        m = self.model
        idx = list(m.planar_indices)
        # Joints outside the dig plane (the swing of a 4-DOF model) are held at zero.
        q = np.zeros((len(t_ns), m.nv))
        v = np.zeros_like(q)
        a = np.zeros_like(q)
        q[:, idx], v[:, idx], a[:, idx] = qp, vp, ap
        return ReferenceTable(t_ns=t_ns, q=q, v=v, a=a, joint_names=m.joint_names)


@dataclass(frozen=True)
class Phase:
    """One phase of the dig-swing-dump cycle: ``name`` from ``start`` to ``end`` [s].

    Names: ``tare-out``, ``tare-back`` (cycle 0, empty bucket), then per cycle 1, 2, ...:
    ``transit``, ``dig``, ``swing-out`` (loaded), ``dump``, ``dump-hold``, ``return``,
    ``swing-back``.
    """

    name: str
    cycle: int
    start: float
    end: float


class SwingDumpCycle:
    """The whole cycle: dig, swing with the loaded bucket, dump, swing back (4-DOF arm).

    The reference is a C² path of the task coordinates ``s = (x, z, phi, psi)``: the
    bucket tip and bucket angle in the arm's plane and the swing angle ``psi``.  Every
    phase starts and ends at rest and is a quintic (rest to rest) or, for the dig, the
    clamped spline of :class:`DigCycle` through its waypoints; joined at rest the whole path
    is one :class:`PiecewiseQuintic` (C²).  The arm's joints follow by the planar inverse
    kinematics of :func:`planar_joint_reference` and ``q_swing = psi`` (the planar chain
    sits in the swing plane).

    Parameters
    ----------
    model : BackhoeModel
        A model with a ``swing`` joint in front of the boom-stick-bucket chain.
    times, waypoints
        The dig, as for :class:`DigCycle`; its last waypoint is the carry pose (lifted,
        bucket curled) in which the run starts, swings and carries the soil.
    params : SwingDump
        Swing angle and phase times (``swing_dump.*`` of the configuration); with
        ``carry_poses`` a loaded cycle moves from the dig's end to its own carry pose
        (``lift``, ``transit_time``) and swings, dumps and returns there, each cycle with
        its own swing angle and time when ``swing_angles`` / ``swing_times`` are given.
    """

    def __init__(self, model: BackhoeModel, times, waypoints, params) -> None:
        if 'swing' not in model.joint_names:
            raise ConfigError('the dig-swing-dump cycle needs a model with the swing joint '
                              '(locked_joints: [])')
        self.model = model
        self.params = params
        self.dig = dig = DigCycle(model, times, waypoints)
        w = np.asarray(waypoints, dtype=float)
        approach, carry = w[0], w[-1]
        dump = np.asarray(params.dump_pose, dtype=float)
        try:
            model.planar_inverse(*dump)
        except KinematicsError as exc:
            raise ConfigError(f'swing_dump.dump_pose: {exc}') from None
        swing = model.joint_names.index('swing')
        lo, hi = model.lower[swing], model.upper[swing]
        for name, angle in (('swing_angle', params.swing_angle),
                            *(('swing_angles', a) for a in params.swing_angles)):
            if not lo <= angle <= hi:
                raise ConfigError(f'swing_dump.{name} {angle} rad is outside the swing '
                                  f'limits [{lo}, {hi}]')
        for c in range(1, params.cycles + 1):
            pose = params.carry(c)
            if pose is None:
                break
            try:
                model.planar_inverse(*pose)
            except KinematicsError as exc:
                raise ConfigError(f'swing_dump.carry_poses {list(pose)}: {exc}') from None
        psi = params.swing_angle
        zero = np.zeros(4)
        knots_t, knots_p, knots_v, knots_a = [0.0], [np.append(carry, 0.0)], [zero], [zero]
        self.phases: list[Phase] = []

        def rest_to(duration: float, pose, swing_angle: float, name: str, cycle: int):
            if duration <= 0.0:
                return
            start = knots_t[-1]
            knots_t.append(start + duration)
            knots_p.append(np.append(np.asarray(pose, dtype=float), swing_angle))
            knots_v.append(zero)
            knots_a.append(zero)
            self.phases.append(Phase(name, cycle, start, knots_t[-1]))

        if params.tare:
            rest_to(params.swing_time, carry, psi, 'tare-out', 0)
            rest_to(params.swing_time, carry, 0.0, 'tare-back', 0)
        dig_t = dig.task.t
        for c in range(1, params.cycles + 1):
            rest_to(params.transit_time, approach, 0.0, 'transit', c)
            start = knots_t[-1]
            for k in range(1, len(dig_t)):  # the dig's own knots, rates and accelerations
                knots_t.append(start + float(dig_t[k]))
                knots_p.append(np.append(dig.task.p[k], 0.0))
                knots_v.append(np.append(dig.task.v[k], 0.0))
                knots_a.append(np.append(dig.task.a[k], 0.0))
            self.phases.append(Phase('dig', c, start, knots_t[-1]))
            pose, angle, swing_time = params.carry(c), params.angle(c), params.time(c)
            if pose is None:
                pose = carry
            else:  # this cycle carries in its own pose
                rest_to(params.transit_time, pose, 0.0, 'lift', c)
            rest_to(swing_time, pose, angle, 'swing-out', c)
            rest_to(params.dump_time, dump, angle, 'dump', c)
            rest_to(params.dump_hold, dump, angle, 'dump-hold', c)
            rest_to(params.dump_time, pose, angle, 'return', c)
            rest_to(swing_time, pose, 0.0, 'swing-back', c)
        self.task = PiecewiseQuintic(np.array(knots_t), np.array(knots_p), np.array(knots_v),
                                     np.array(knots_a))

    @property
    def duration(self) -> float:
        """End of the whole reference [s]."""
        return self.task.end

    def phase_at(self, t: float) -> Phase | None:
        """The phase running at time ``t`` [s] (None before 0 and after the end)."""
        for ph in self.phases:
            if ph.start <= t < ph.end:
                return ph
        return None

    def table(self, period: float) -> ReferenceTable:
        """Sample the reference every ``period`` seconds (the last sample at its end)."""
        t_ns = sample_times(self.duration, period)
        s, sd, sdd = self.task.evaluate_many(t_ns * 1e-9)
        qp, vp, ap = planar_joint_reference(self.model, t_ns, s, sd, sdd)
        m = self.model
        idx = list(m.planar_indices)
        sw = m.joint_names.index('swing')
        q = np.zeros((len(t_ns), m.nv))
        v = np.zeros_like(q)
        a = np.zeros_like(q)
        q[:, idx], v[:, idx], a[:, idx] = qp, vp, ap
        q[:, sw], v[:, sw], a[:, sw] = s[:, 3], sd[:, 3], sdd[:, 3]
        return ReferenceTable(t_ns=t_ns, q=q, v=v, a=a, joint_names=m.joint_names)
