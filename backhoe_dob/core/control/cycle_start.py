"""Start the cycle now, from wherever the arm is, and stop it: the reference on request.

With ``cycle_start: at_zero`` the trajectory node publishes the cycle once, timed from
t = 0 of the ``joint_states`` stamps, and the arm must already sit at its first waypoint.
On a machine neither holds: its stamps are wall-clock time (the epoch) and the arm is
wherever the operator left it.  :class:`CyclePlanner` plans, from the measured state
``(q, v)`` and a request time ``t0`` in the clock of those stamps [ns]:

1. a **transit**: a rest-to-rest quintic in joint space from ``q`` to the cycle's first
   sample, ``q(s) = q + L (10 s³ - 15 s⁴ + 6 s⁵)`` with ``s = (t - t0) / T``, whose peak
   rate ``1.875 L / T`` and peak acceleration ``(10/√3) L / T²`` stay within the cycle's
   own largest rate and acceleration of each joint (T rounded up to whole sample periods);
   a straight line in joint space never leaves the joint limits' box.  With the arm's
   model (the node's), the transit moves the **bucket tip on a straight line** instead,
   the bucket angle and the swing in proportion, ``lam(t)`` the same quintic, T from the
   path's own ``dq/dlam`` and ``d²q/dlam²``: so the tip never goes lower than the lower of
   where it starts and where the cycle starts.  The joint-space line from a bucket left
   low (2.1, 0.2) m to the swing-dump cycle's carry pose took the teeth 0.28 m down
   through the soil, and the empty tare swing after it weighed 32.5 kg of soil; a start
   whose tip line leaves the reach or the joint limits is refused;
2. the configured cycle, shifted to start where the transit ends.

:meth:`CyclePlanner.stop` replaces a running plan by one that keeps the running reference's
own samples up to a sample ``STOP_LEAD`` ahead of now (so the switch is no step in the
reference even if the new plan arrives late by that much), then decelerates from that
sample's ``(q, v, a)`` to rest with the quartic whose rate is the cubic Hermite
``v(s) = v₀ (2s³ - 3s² + 1) + T a₀ (s³ - 2s² + s)`` (C² at the join, at rest at its end,
``q_f = q₀ + T v₀ / 2 + T² a₀ / 12``), T the shortest that keeps every joint within the
cycle's rate and acceleration limits; the reference holds ``q_f`` afterwards.

A start is refused (:class:`StartRefused`, one line) when the state is older than
``start.state_timeout`` at the request, when a joint moves faster than ``start.max_speed``,
or when a joint is outside its limits.  No clocks, no I/O: the node passes the times in.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from ..errors import BackhoeError
from .trajectory import ReferenceTable, joined, sample_times

Array = NDArray[np.float64]

IDLE, TRANSIT, CYCLE, STOPPING, HOLDING = 'idle', 'transit', 'cycle', 'stopping', 'holding'
#: The states a plan reports (``cycle_status``).
STATES = (IDLE, TRANSIT, CYCLE, STOPPING, HOLDING)
#: How far ahead of the request the deceleration of a stop begins [s]: the reference up
#: to there is the running one, sample for sample.
STOP_LEAD = 0.05
#: The refusal of a start before any state: worth asking again (``backhoe-dob run`` does).
NO_STATE_YET = 'no joint_states received yet'
_V_PEAK = 1.875               # peak rate of the rest-to-rest quintic, in L / T
_A_PEAK = 10.0 / math.sqrt(3.0)  # its peak acceleration, in L / T²
_S = np.linspace(0.0, 1.0, 401)  # where a stop's rate and acceleration are checked


class StartRefused(BackhoeError):
    """A start (or a stop) that cannot be planned; the message is the reason."""


@dataclass(frozen=True)
class StartSettings:
    """``start.*`` of the configuration: when a start is refused.

    Attributes
    ----------
    max_speed : float
        Largest joint rate at which the arm counts as at rest [rad/s].
    state_timeout : float
        Largest age of the newest state at the request [s].
    sample_period : float
        Spacing of the planned reference's samples [s] (``sample_period``).
    """

    max_speed: float
    state_timeout: float
    sample_period: float

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> StartSettings:
        return cls(max_speed=values['start.max_speed'],
                   state_timeout=values['start.state_timeout'],
                   sample_period=values['sample_period'])


@dataclass(frozen=True)
class Plan:
    """A planned reference: ``table`` timed from ``start_ns`` (``header.stamp``).

    ``moving_from_ns`` .. ``phase_ns`` is the transit of a start or the running reference
    kept by a stop; ``phase_ns`` .. ``end_ns`` the cycle or the deceleration; after
    ``end_ns`` the reference holds at rest.  Times in the clock of the states [ns].
    """

    kind: str  # 'start' or 'stop'
    table: ReferenceTable
    start_ns: int
    phase_ns: int
    end_ns: int

    def state_at(self, t_ns: int) -> str:
        """What the reference is doing at ``t_ns``: one of :data:`STATES` (not idle)."""
        if t_ns >= self.end_ns:
            return HOLDING
        if self.kind == 'stop':
            return STOPPING
        return TRANSIT if t_ns < self.phase_ns else CYCLE

    def progress(self, t_ns: int) -> float:
        """Share of the plan done at ``t_ns``, 0..1."""
        span = self.end_ns - self.start_ns
        return min(1.0, max(0.0, (t_ns - self.start_ns) / span)) if span > 0 else 1.0


def _joint_peaks(table: ReferenceTable) -> tuple[Array, Array]:
    return np.max(np.abs(table.v), axis=0), np.max(np.abs(table.a), axis=0)


class CyclePlanner:
    """Plans a start of ``cycle`` from the measured state, and a stop of a plan.

    Parameters
    ----------
    cycle : ReferenceTable
        The configured cycle, from t = 0, at rest at both ends (``make_reference``).
    lower, upper : (n,) arrays
        Joint limits [rad].
    settings : StartSettings
    model : BackhoeModel, optional
        The arm: with it a transit moves the bucket tip on a straight line; without it, on
        a straight line in joint space.
    """

    def __init__(self, cycle: ReferenceTable, lower: Array, upper: Array,
                 settings: StartSettings, model=None) -> None:
        self.cycle = cycle
        self.model = model
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.settings = settings
        #: the cycle's own largest rate [rad/s] and acceleration [rad/s²] of each joint
        self.v_max, self.a_max = _joint_peaks(cycle)
        self.names = cycle.joint_names
        self._period_ns = int(round(settings.sample_period * 1e9))

    # -- start ---------------------------------------------------------------------------
    def check_state(self, q: Array, v: Array, stamp_ns: int, t0_ns: int) -> None:
        """Raise :class:`StartRefused` when the state does not allow a start."""
        s = self.settings
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise StartRefused('the newest joint_states is not finite')
        age = (t0_ns - stamp_ns) * 1e-9
        if age > s.state_timeout:
            raise StartRefused(f'the newest joint_states is stale: {age:.3f} s old '
                               f'(start.state_timeout {s.state_timeout:g} s)')
        j = int(np.argmax(np.abs(v)))
        if abs(v[j]) > s.max_speed:
            raise StartRefused(f'the arm is moving: {self.names[j]} at {abs(v[j]):.3f} rad/s '
                               f'(start.max_speed {s.max_speed:g} rad/s)')
        out = np.nonzero((q < self.lower) | (q > self.upper))[0]
        if len(out):
            j = int(out[0])
            raise StartRefused(f'{self.names[j]} at {q[j]:.3f} rad is outside its limits '
                               f'[{self.lower[j]:.3f}, {self.upper[j]:.3f}]')

    def transit_time(self, q: Array) -> float:
        """Shortest whole number of sample periods for the rest-to-rest move from ``q`` to
        the cycle's first sample within the cycle's rates and accelerations [s]."""
        L = np.abs(self.cycle.q[0] - q)
        moving = L > 0.0
        if np.any(moving & ((self.v_max <= 0.0) | (self.a_max <= 0.0))):
            j = int(np.nonzero(moving & ((self.v_max <= 0.0) | (self.a_max <= 0.0)))[0][0])
            raise StartRefused(f'{self.names[j]} is {L[j]:.3f} rad from the cycle\'s start '
                               'but the cycle never moves it')
        with np.errstate(divide='ignore', invalid='ignore'):
            t_v = np.where(moving, _V_PEAK * L / self.v_max, 0.0)
            t_a = np.where(moving, np.sqrt(_A_PEAK * L / self.a_max), 0.0)
        T = float(max(np.max(t_v), np.max(t_a)))
        periods = max(1, math.ceil(T / self.settings.sample_period - 1e-9))
        return periods * self.settings.sample_period

    def _tip_pose(self, q: Array) -> tuple[float, float, float]:
        m = self.model
        x, z, *_ = m.planar_tip_state(q.tolist(), [0.0] * len(q))
        return x, z, float(np.sum(q[list(m.planar_indices)]))

    def _task_path(self, q0: Array, goal: Array):
        """``q(lam)`` for lam in [0, 1]: the tip (x, z) and the bucket angle on the straight
        line from ``q0``'s to ``goal``'s, the other joints (the swing) on theirs in joint
        space; StartRefused where the line leaves the reach or the joint limits."""
        m = self.model
        idx = list(m.planar_indices)
        p0, p1 = np.array(self._tip_pose(q0)), np.array(self._tip_pose(goal))

        def q_at(lam: float) -> Array:
            out = q0 + (goal - q0) * lam
            x, z, phi = p0 + (p1 - p0) * lam
            try:
                out[idx] = m.planar_inverse(x, z, phi)
            except BackhoeError as exc:
                raise StartRefused(f'the straight bucket-tip path from ({p0[0]:.2f}, '
                                   f'{p0[1]:.2f}) m to the cycle\'s start ({p1[0]:.2f}, '
                                   f'{p1[1]:.2f}) m leaves the arm\'s reach or limits '
                                   f'({exc}): move the bucket nearer, then start') from None
            return out
        return q_at

    def _task_leg(self, q0: Array, goal: Array) -> ReferenceTable:
        """The rest-to-rest move along :meth:`_task_path`, lam(t) the quintic of the joint
        legs: its duration from the path's own dq/dlam and d²q/dlam² (on a fine grid) so
        that every joint stays within the cycle's rates and accelerations."""
        q_at = self._task_path(q0, goal)
        lam = np.linspace(0.0, 1.0, 401)
        path = np.array([q_at(x) for x in lam])
        d1 = np.gradient(path, lam, axis=0)
        d2 = np.gradient(d1, lam, axis=0)
        with np.errstate(divide='ignore', invalid='ignore'):
            # a joint that neither moves is 0/0: no time (nan would hide another's inf)
            t_v = np.max(np.nan_to_num(_V_PEAK * np.max(np.abs(d1), axis=0) / self.v_max,
                                       nan=0.0, posinf=np.inf))
            # |a| <= |q'| lam'' + |q''| lam'^2, each at its own peak
            t_a = np.max(np.nan_to_num(np.sqrt((_A_PEAK * np.max(np.abs(d1), axis=0)
                                                + _V_PEAK ** 2 * np.max(np.abs(d2), axis=0))
                                               / self.a_max), nan=0.0, posinf=np.inf))
        T = float(max(t_v, t_a, self.settings.sample_period))
        if not math.isfinite(T):
            raise StartRefused('the cycle never moves a joint the transit must move')
        n = max(1, math.ceil(T / self.settings.sample_period - 1e-9))
        T = n * self.settings.sample_period
        t_ns = np.arange(n + 1, dtype=np.int64) * self._period_ns
        s = t_ns * 1e-9 / T
        lm = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        ld = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T
        ldd = (60 * s - 180 * s ** 2 + 120 * s ** 3) / T ** 2
        h = 1e-4  # central differences of the path in lam (v, a are 0 at the ends)
        qs, vs, acc = (np.empty((n + 1, len(q0))) for _ in range(3))
        for k, x in enumerate(lm):
            c = min(max(float(x), h), 1.0 - h)
            q_lo, q_c, q_hi = q_at(c - h), q_at(c), q_at(c + h)
            dq, ddq = (q_hi - q_lo) / (2 * h), (q_hi - 2 * q_c + q_lo) / h ** 2
            qs[k] = q_c if c == x else q_at(float(x))
            vs[k], acc[k] = dq * ld[k], dq * ldd[k] + ddq * ld[k] ** 2
        qs[0], vs[0], acc[0] = q0, 0.0, 0.0
        qs[-1], vs[-1], acc[-1] = goal, 0.0, 0.0  # exactly the cycle's start, at rest
        return ReferenceTable(t_ns=t_ns, q=qs, v=vs, a=acc, joint_names=self.names)

    def _joint_leg(self, q0: Array) -> ReferenceTable:
        """The rest-to-rest quintic in joint space to the cycle's first sample."""
        goal = self.cycle.q[0]
        T = self.transit_time(q0)
        n = int(round(T / self.settings.sample_period))
        t_ns = np.arange(n + 1, dtype=np.int64) * self._period_ns
        s = (t_ns * 1e-9 / T)[:, None]
        L = goal - q0
        qs = q0 + L * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
        vs = L / T * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4)
        acc = L / T ** 2 * (60 * s - 180 * s ** 2 + 120 * s ** 3)
        qs[-1], vs[-1], acc[-1] = goal, 0.0, 0.0  # exactly the goal, at rest
        vs[0] = acc[0] = 0.0
        return ReferenceTable(t_ns=t_ns, q=qs, v=vs, a=acc, joint_names=self.names)

    def transit(self, q: Array) -> ReferenceTable:
        """The rest-to-rest move from ``q`` to the cycle's first sample, from t = 0: the
        bucket tip on a straight line with the arm's model, else a straight line in joint
        space."""
        q0 = np.asarray(q, dtype=float)
        if self.model is None:
            return self._joint_leg(q0)
        return self._task_leg(q0, self.cycle.q[0])

    def start(self, q: Array, v: Array, stamp_ns: int, t0_ns: int) -> Plan:
        """The transit from the measured ``(q, v)`` (stamped ``stamp_ns``) and the cycle,
        timed from the request time ``t0_ns``; :class:`StartRefused` with the reason."""
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        self.check_state(q, v, stamp_ns, t0_ns)
        lead = self.transit(q)
        table = joined(lead, self.cycle)
        shift = int(lead.t_ns[-1])
        t0 = int(t0_ns)
        return Plan('start', table, t0, t0 + shift, t0 + int(table.t_ns[-1]))

    # -- stop ----------------------------------------------------------------------------
    def stop_time(self, v0: Array, a0: Array) -> float:
        """Shortest duration of the deceleration from ``(v0, a0)`` to rest that keeps every
        joint within the cycle's rates and accelerations [s] (searched in 2 % steps)."""
        f, g = 6 * _S ** 2 - 6 * _S, 3 * _S ** 2 - 4 * _S + 1          # a(s) = v0/T f + a0 g
        h00, h10 = 2 * _S ** 3 - 3 * _S ** 2 + 1, _S ** 3 - 2 * _S ** 2 + _S  # v = v0 h00 + T a0 h10
        v_lim = np.maximum(self.v_max, np.abs(v0))
        a_lim = np.maximum(self.a_max, np.abs(a0))
        T = max(self.settings.sample_period, 1e-3)
        best, worst_best = T, math.inf
        for _ in range(400):
            a = np.outer(f, v0 / T) + np.outer(g, a0)
            v = np.outer(h00, v0) + np.outer(h10, T * a0)
            with np.errstate(divide='ignore', invalid='ignore'):
                worst = max(np.max(np.where(a_lim > 0, np.abs(a) / a_lim, 0.0)),
                            np.max(np.where(v_lim > 0, np.abs(v) / v_lim, 0.0)))
            if worst <= 1.0 + 1e-9:
                return T
            if worst < worst_best:
                best, worst_best = T, worst
            T *= 1.02
        return best  # no duration meets both (not met by a cycle's own samples)

    def stop(self, plan: Plan, t_ns: int) -> Plan:
        """A plan that follows ``plan`` up to ``STOP_LEAD`` after ``t_ns`` and then brings
        the reference to rest and holds it (``plan`` itself when it is at rest by then)."""
        tab = plan.table
        rel = int(t_ns) - plan.start_ns
        t_stop = rel + int(STOP_LEAD * 1e9)
        k1 = int(np.searchsorted(tab.t_ns, t_stop, side='left'))
        if k1 >= len(tab.t_ns) - 1:
            return plan  # it ends at rest before the deceleration would begin
        k0 = max(0, int(np.searchsorted(tab.t_ns, rel, side='right')) - 2)
        q0, v0, a0 = tab.q[k1], tab.v[k1], tab.a[k1]
        T = self.stop_time(v0, a0)
        qf = q0 + T * v0 / 2 + T * T * a0 / 12
        dec_ns = sample_times(T, self.settings.sample_period)
        s = (dec_ns * 1e-9 / T)[:, None]
        qs = q0 + T * (v0 * (s ** 4 / 2 - s ** 3 + s)
                       + T * a0 * (s ** 4 / 4 - 2 * s ** 3 / 3 + s ** 2 / 2))
        vs = v0 * (2 * s ** 3 - 3 * s ** 2 + 1) + T * a0 * (s ** 3 - 2 * s ** 2 + s)
        acc = v0 / T * (6 * s ** 2 - 6 * s) + a0 * (3 * s ** 2 - 4 * s + 1)
        qs[-1], vs[-1], acc[-1] = qf, 0.0, 0.0
        base = int(tab.t_ns[k0])
        keep = slice(k0, k1 + 1)
        at = int(tab.t_ns[k1]) - base
        table = ReferenceTable(
            t_ns=np.concatenate([tab.t_ns[keep] - base, dec_ns[1:] + at]),
            q=np.vstack([tab.q[keep], qs[1:]]), v=np.vstack([tab.v[keep], vs[1:]]),
            a=np.vstack([tab.a[keep], acc[1:]]), joint_names=tab.joint_names)
        start = plan.start_ns + base
        return Plan('stop', table, start, start + at, start + int(table.t_ns[-1]))
