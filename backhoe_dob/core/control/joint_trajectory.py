"""Any joint trajectory, tracked as ros2_control's ``joint_trajectory_controller`` does.

A :class:`TrajectoryInput` is a ``trajectory_msgs/JointTrajectory`` without ROS: joint names,
``header.stamp``, and per point ``time_from_start``, positions and (optionally) velocities
and accelerations.  :class:`JointTrajectoryTracker` turns each into the reference the
controller samples, with JTC's semantics:

* **Start.** ``header.stamp`` zero = start *now*, the clock of the latest ``joint_states``
  (wall or sim time, whatever the robot stamps); otherwise at the stamp.
* **Joints by name**, in any order; a trajectory naming a subset (or an unknown joint) is
  refused: a joint left out would have to be held, and holding a joint that is moving is
  a step in its reference.
* **Interpolation** per what the points carry: accelerations (and velocities) → quintic
  Hermite (C²); velocities only → cubic Hermite, as JTC; positions only → a clamped cubic
  spline through the points, at rest at both ends (C²; JTC interpolates linearly, whose
  rate steps at every point are torque steps of K_d·Δv on this arm).
* **Replacement.** A new trajectory replaces the running one from its start S: the old
  reference rules before S, the new from S.  At S the reference continues from the running
  reference's own sample (q, q̇, q̈ at S): a first point at ``time_from_start`` 0 is replaced
  by that sample (after the tolerance check below), a later first point is reached from it
  by a quintic lead-in.  So a trajectory starting now or later takes over without a step in
  the reference.  With no running reference the lead-in starts from the measured state at
  rest; a first point at 0 is used as given.  A trajectory whose start is already past when
  it arrives (S < now: a late joiner of a transient-local plan, a restarted controller)
  rules from S on, i.e. from now as its own values say.
* **Refusals**, each with its reason (:class:`TrajectoryRefused`): joints that do not
  match, no points, mismatched array lengths, non-finite values, ``time_from_start``
  negative or not strictly increasing, a last point that does not come to rest (the
  reference holds it), a first point at 0 farther than ``start_tolerance`` from the sample
  it replaces (or from the measured state with no running reference), a past start whose
  reference *now* is that far from the running one's (a step), a reference outside the
  joint position or velocity limits of the model (at the points and between them).

The reference is one :class:`~.trajectory.PiecewiseQuintic` (built from its pieces), so the
controller evaluates it with the same compiled kernel as before; a trajectory with every
field given and no running one (the dig cycle) is sampled exactly as its
:class:`~.trajectory.ReferenceTable` is.  Pieces of the old reference that ended before
"now" are dropped at each replacement (stamps only move forward), so a teleop session's
segment every 20 ms does not grow the reference.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from .trajectory import (PiecewiseQuintic, clamped_cubic_derivatives, quintic_coefficients,
                         segment_matrices)

Array = NDArray[np.float64]
#: Slack on the limit checks (rounding of a reference planned right at a limit).
LIMIT_SLACK = 1e-9
#: Samples between two points for the limit check (and the points themselves).
CHECK_SUBSAMPLES = 4


#: ``header.stamp`` [ns] of a trajectory that starts at t = 0 of the states' clock: a zero
#: stamp means "now", so t = 0 is written 1 ns earlier and every ``time_from_start`` 1 ns
#: later (the trajectory node's ``cycle_start: at_zero`` cycle; a bag's reader undoes it).
ZERO_START_NS = -1


def wire_start(start_ns: int) -> tuple[int, int]:
    """(header stamp, shift of every time_from_start) [ns] of a trajectory that starts at
    ``start_ns`` of the states' clock (0 included: :data:`ZERO_START_NS`)."""
    return (ZERO_START_NS, -ZERO_START_NS) if int(start_ns) == 0 else (int(start_ns), 0)


def from_wire(stamp_ns: int, times_ns):
    """The start [ns] and sample times of a trajectory as :func:`wire_start` wrote them
    (a stamp of :data:`ZERO_START_NS` is t = 0)."""
    if int(stamp_ns) == ZERO_START_NS:
        return 0, np.asarray(times_ns, dtype=np.int64) + ZERO_START_NS
    return int(stamp_ns), np.asarray(times_ns, dtype=np.int64)


class TrajectoryRefused(InputError):
    """A joint trajectory the controller does not take; the message says why."""


@dataclass(frozen=True)
class TrajectoryInput:
    """A JointTrajectory's content.  ``velocities`` / ``accelerations`` hold one sequence
    per point, each empty (not given) or one value per joint."""

    joint_names: Sequence[str]
    stamp_ns: int
    times_ns: Sequence[int]
    positions: Sequence[Sequence[float]]
    velocities: Sequence[Sequence[float]]
    accelerations: Sequence[Sequence[float]]


@dataclass
class Plan:
    """The reference in force: pieces on absolute knot times [ns]."""

    knots_ns: NDArray[np.int64]  # (segments + 1,)
    K: Array                     # (segments, 6, 3n), see segment_matrices
    first: Array
    last: Array
    kernels: str | None = None

    def __post_init__(self) -> None:
        self.base_ns = int(self.knots_ns[0])
        t = (self.knots_ns - self.base_ns).astype(float) * 1e-9
        self.sampler = PiecewiseQuintic.from_segments(t, self.K, self.first, self.last,
                                                      kernels=self.kernels)

    @property
    def end_ns(self) -> int:
        return int(self.knots_ns[-1])

    def evaluate(self, stamp_ns: int) -> tuple[Array, Array, Array]:
        return self.sampler.evaluate((stamp_ns - self.base_ns) * 1e-9)

    def evaluate_many(self, stamps_ns: NDArray[np.int64]) -> tuple[Array, Array, Array]:
        return self.sampler.evaluate_many((np.asarray(stamps_ns) - self.base_ns) * 1e-9)

    def before(self, at_ns: int, keep_from_ns: int) -> tuple[list[int], list[Array]]:
        """Knots and pieces of this plan in [keep_from_ns, at_ns): the last one cut at
        at_ns (its polynomial is unchanged: coefficients are in the piece's own time)."""
        knots = self.knots_ns.tolist()
        out_t: list[int] = []
        out_k: list[Array] = []
        for i in range(len(knots) - 1):
            t0, t1 = knots[i], knots[i + 1]
            if t0 >= at_ns:
                break
            if t1 < keep_from_ns:
                continue
            if not out_t:
                out_t.append(t0)
            out_t.append(min(t1, at_ns))
            out_k.append(self.K[i])
        return out_t, out_k


def _cubic_segments(t: Array, p: Array, v: Array) -> Array:
    """Coefficients (segments, 6, n) of cubic Hermite pieces through (p, v) at times t."""
    T = np.diff(t)[:, None]
    p0, p1, v0, v1 = p[:-1], p[1:], v[:-1], v[1:]
    c = np.zeros((len(T), 6, p.shape[1]))
    c[:, 0], c[:, 1] = p0, v0
    c[:, 2] = (3.0 * (p1 - p0) / T - 2.0 * v0 - v1) / T
    c[:, 3] = (2.0 * (p0 - p1) / T + v0 + v1) / (T * T)
    return c


def _quintic_segments(t: Array, p: Array, v: Array, a: Array) -> Array:
    c = quintic_coefficients(p[:-1], v[:-1], a[:-1], p[1:], v[1:], a[1:], np.diff(t)[:, None])
    return np.moveaxis(c, 1, 0)


class JointTrajectoryTracker:
    """The reference of a controller fed joint trajectories (module docstring).

    Parameters
    ----------
    joint_names
        The controller's joints (the reference's column order).
    lower, upper, velocity_limit
        The model's joint limits (infinite = none).
    start_tolerance
        Largest distance [rad] of a trajectory's start from the reference (or state) it
        takes over from.
    """

    def __init__(self, joint_names: Sequence[str], lower, upper, velocity_limit,
                 start_tolerance: float, kernels: str | None = None) -> None:
        self.names = list(joint_names)
        self.lower = np.asarray(lower, float)
        self.upper = np.asarray(upper, float)
        self.velocity_limit = np.asarray(velocity_limit, float)
        self.start_tolerance = float(start_tolerance)
        self.kernels = kernels
        self.plan: Plan | None = None

    def sample(self, stamp_ns: int) -> tuple[Array, Array, Array]:
        """q_d, v_d, a_d at ``stamp_ns`` (a plan must be in force)."""
        return self.plan.evaluate(stamp_ns)

    # -- checks ------------------------------------------------------------------------
    def _columns(self, traj: TrajectoryInput) -> list[int]:
        names = [str(n) for n in traj.joint_names]
        if len(set(names)) != len(names):
            raise TrajectoryRefused(f'joint names repeat: {names}')
        unknown = [n for n in names if n not in self.names]
        if unknown:
            raise TrajectoryRefused(f'unknown joints {unknown} (the controller has '
                                    f'{self.names})')
        missing = [n for n in self.names if n not in names]
        if missing:
            raise TrajectoryRefused(f'joints {missing} missing: a trajectory names every '
                                    f'joint of {self.names} (a subset is refused)')
        return [names.index(n) for n in self.names]

    def _arrays(self, traj: TrajectoryInput, cols: list[int]):
        m, n = len(traj.positions), len(self.names)
        if m == 0:
            raise TrajectoryRefused('no points')
        if not (len(traj.times_ns) == len(traj.velocities) == len(traj.accelerations) == m):
            raise TrajectoryRefused('points and their fields differ in number')
        out = []
        for field, rows in (('positions', traj.positions), ('velocities', traj.velocities),
                            ('accelerations', traj.accelerations)):
            lengths = {len(r) for r in rows}
            if field != 'positions' and lengths == {0}:
                out.append(None)
                continue
            if lengths != {n}:
                bad = next(i for i, r in enumerate(rows) if len(r) != n)
                raise TrajectoryRefused(
                    f'point {bad} has {len(rows[bad])} {field}, expected {n}'
                    + ('' if field == 'positions' else ' (or none at every point)'))
            arr = np.asarray(rows, dtype=float)[:, cols]
            if not np.all(np.isfinite(arr)):
                bad = int(np.nonzero(~np.all(np.isfinite(arr), axis=1))[0][0])
                raise TrajectoryRefused(f'point {bad} has non-finite {field}')
            out.append(arr)
        q, v, a = out
        if a is not None and v is None:
            raise TrajectoryRefused('accelerations without velocities')
        t = np.asarray([int(x) for x in traj.times_ns], dtype=np.int64)
        if t[0] < 0:
            raise TrajectoryRefused(f'time_from_start of point 0 is negative '
                                    f'({t[0] * 1e-9:g} s)')
        if np.any(np.diff(t) <= 0):
            bad = int(np.nonzero(np.diff(t) <= 0)[0][0]) + 1
            raise TrajectoryRefused(f'time_from_start does not increase at point {bad}')
        return t, q, v, a

    def _far(self, q: Array, ref: Array, what: str) -> None:
        d = np.abs(q - ref)
        j = int(np.argmax(d))
        if d[j] > self.start_tolerance:
            raise TrajectoryRefused(
                f'starts {d[j]:.3f} rad from {what} at {self.names[j]} (start_tolerance '
                f'{self.start_tolerance:g} rad)')

    def _check_limits(self, plan: Plan, from_ns: int, check=None) -> None:
        knots = plan.knots_ns[plan.knots_ns >= from_ns]
        grid = [np.array([from_ns, plan.end_ns], dtype=np.int64), knots]
        if len(knots) > 1:
            step = np.diff(knots)
            for k in range(1, CHECK_SUBSAMPLES + 1):
                grid.append(knots[:-1] + step * k // (CHECK_SUBSAMPLES + 1))
        times = np.unique(np.concatenate(grid))
        times = times[times >= from_ns]
        q, v, _ = plan.evaluate_many(times)
        if check is not None:
            check(q)
        for name, bad in (('below its lower limit', q < self.lower[None] - LIMIT_SLACK),
                          ('above its upper limit', q > self.upper[None] + LIMIT_SLACK),
                          ('faster than its velocity limit',
                           np.abs(v) > self.velocity_limit[None] * (1 + LIMIT_SLACK))):
            if bad.any():
                i, j = (int(x[0]) for x in np.nonzero(bad))
                what = (f'{v[i, j]:.3f} rad/s (limit {self.velocity_limit[j]:g})'
                        if 'velocity' in name else f'{q[i, j]:.3f} rad (limits '
                        f'[{self.lower[j]:g}, {self.upper[j]:g}])')
                raise TrajectoryRefused(
                    f'{self.names[j]} {name} at {(times[i] - from_ns) * 1e-9:.3f} s after '
                    f'the start: {what}')

    # -- taking one --------------------------------------------------------------------
    def receive(self, traj: TrajectoryInput, now_ns: int, q_now: Array,
                check=None) -> dict:
        """Take ``traj`` (now = the latest state's stamp, q_now its positions) as the
        reference from its start; :class:`TrajectoryRefused` with the reason if not.
        ``check(q)``, if given, sees the reference's positions (m, n) where the limits are
        checked and may refuse by raising.

        Returns what was taken: start [ns], points, interpolation, lead-in or not.
        """
        cols = self._columns(traj)
        t, q, v, a = self._arrays(traj, cols)
        start = int(now_ns) if int(traj.stamp_ns) == 0 else int(traj.stamp_ns)
        m, n = q.shape
        if v is not None and np.any(np.abs(v[-1]) > 1e-9):
            raise TrajectoryRefused('the last point does not come to rest (velocities '
                                    f'{np.round(v[-1], 4).tolist()}): the reference holds it')
        ts = t.astype(float) * 1e-9
        cubic = np.zeros(max(m - 1, 0), bool)  # which pieces between the points are cubic
        if a is not None:
            kind = 'quintic'
        elif v is not None:
            kind = 'cubic'
            cubic[:] = True
            c = _cubic_segments(ts, q, v)
            # a lead-in ends with the acceleration its next piece starts with (C² there)
            a = np.vstack([2.0 * c[:, 2], np.zeros((1, n))])
        else:
            kind = 'spline'
            v, a = (clamped_cubic_derivatives(ts, q) if m > 1 else
                    (np.zeros((1, n)), np.zeros((1, n))))
        old = self.plan
        past = start < now_ns
        if old is not None:
            take = old.evaluate(start)
            what = 'the running reference'
        elif not past:
            take = (np.asarray(q_now, float), np.zeros(n), np.zeros(n))
            what = 'the measured state'
        else:
            take = None  # a late joiner: as the trajectory says
        lead_in = False
        knots = start + t
        if take is not None and t[0] == 0:
            self._far(q[0], take[0], what)
            if old is not None:  # point 0 is the running reference's sample: no step
                if m == 1:
                    raise TrajectoryRefused('one point at time_from_start 0: nothing to move'
                                            ' to (give it a time)')
                q, v, a = q.copy(), v.copy(), a.copy()
                q[0], v[0], a[0] = take
                cubic[0] = False
                lead_in = True
        elif take is not None:  # reached from the running reference (or the state)
            lead_in = True
            knots = np.concatenate([[start], knots])
            q, v, a = (np.vstack([x, y]) for x, y in zip(take, (q, v, a)))
            cubic = np.concatenate([[False], cubic])
        if len(knots) == 1:  # a single point at its time: held from there
            knots = np.append(knots, knots[0] + 1)
            q, v, a = (np.vstack([x, x]) for x in (q, np.zeros_like(v), np.zeros_like(a)))
            cubic = np.zeros(1, bool)
        keep_t: list[int] = []
        keep_k: list[Array] = []
        if old is not None:
            keep_t, keep_k = old.before(int(knots[0]), keep_from_ns=min(int(now_ns),
                                                                        int(knots[0])))
            if keep_t and keep_t[-1] != knots[0]:  # the old ended before: it only held
                keep_t, keep_k = [], []
        base = keep_t[0] if keep_t else int(knots[0])
        tf = (knots - base).astype(float) * 1e-9  # as the sampler's knots (exact for a plan
        pieces = _quintic_segments(tf, q, v, a)   # that starts at its first knot)
        if cubic.any():
            pieces[cubic] = _cubic_segments(tf, q, v)[cubic]
        new_k = segment_matrices(pieces)
        all_t = keep_t[:-1] + knots.tolist()
        K = np.concatenate([np.stack(keep_k), new_k]) if keep_k else new_k
        plan = Plan(np.asarray(all_t, dtype=np.int64), K, K[0, 0, :n].copy(), q[-1].copy(),
                    kernels=self.kernels)
        check_from = max(start, int(now_ns))
        if old is not None and past:
            self._far(plan.evaluate(now_ns)[0], old.evaluate(now_ns)[0],
                      'the running reference now')
        self._check_limits(plan, check_from, check)
        self.plan = plan
        return {'start_ns': start, 'points': m, 'interpolation': kind, 'lead_in': lead_in,
                'duration': (int(knots[-1]) - start) * 1e-9}
