"""Teleoperation of the bucket: command validation, integration into a reference, deadman.

ROS-free.  Symbols (SI units): task coordinates ``s = (x, z, phi)`` — bucket-tip position in
the dig plane [m] (x forward, z up) and absolute bucket angle [rad] (sum of the joint angles,
counted from +x towards +z); ``u`` the commanded rate ``(ẋ, ż, φ̇)`` from a
``teleop/bucket_twist`` (linear.x, linear.z [m/s], angular.y [rad/s]); on a chain with a
swing joint also the swing angle ``psi`` and its commanded rate (angular.z [rad/s]): the dig
plane turns with the swing, so x stays along the arm whatever the swing; times ``t`` integer
nanoseconds (the trajectory node uses sim time).

The deadman is a safety function and runs on the wall clock in the trajectory node: each
command is held until its *deadline* and the node hands the integrator that deadline in sim
time (the wall time left of ``deadman_timeout``, times the measured sim/wall pace), and calls
:meth:`TeleopIntegrator.release` the moment the wall-clock window closes.  Offline, without
a node, a command's deadline is ``deadman_timeout`` of sim time after it is taken up.

:class:`TeleopIntegrator` turns the latest command into a smooth task-space reference; per
substep of length h::

    u   = command, or 0 once its deadline has passed (the deadman)
    u   <- braked towards the workspace bounds
    ṡ   <- ṡ + clip(u - ṡ, a_max h)        tip by its norm, phi on its own   (rate limited)
    ṡ   <- held to the braking curves: |ṡ_i| <= sqrt(2 a_i d_i) of each workspace bound and
           |q̇_j| <= min(sqrt(2 α d_j), v_max,j) of each joint (d: distance to the bound, or
           to the joint limit minus JOINT_MARGIN), by scaling ṡ (or ṡ without one of its
           axes) uniformly: a limit stops the motion that drives into it, never steers it
    s   <- s + (ṡ_old + ṡ) h / 2            (exact for constant acceleration over h)

and the swing on its own axis the same way: its rate follows the command within
``max_swing_accel`` and is held to the braking curve of its joint limits (JOINT_MARGIN
inside them, at ``max_swing_accel``) and to ``max_swing_rate`` (at most VELOCITY_FRACTION of
the URDF's).  So the reference rate is continuous, its acceleration bounded, and it never
leaves the workspace, the reach or the joint limits (a substep that would, short of
rounding, is not taken: the reference stays and its rate drops to zero).  :meth:`TeleopIntegrator.rollout`
predicts the next ``horizon`` seconds as if no further command came: the current command
until its deadline, then the braking to rest.  The trajectory node publishes
that prediction as a short JointTrajectory; a new command takes effect from the next
:meth:`TeleopIntegrator.step` on, so consecutive segments agree where they meet, and if the
node dies the controller still follows a reference that ends at rest.

Commands from outside (the gateway, a joystick driver) are checked and clamped by
:mod:`.commands` first.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from ..config.table import checked, section
from ..errors import InputError, KinematicsError
from ..model.backhoe import BackhoeModel
from .commands import ZERO_TWIST, BucketTwist, clamp_twist

Array = NDArray[np.float64]


#: Joints stop this far inside their URDF limits [rad].
JOINT_MARGIN = 0.03
#: Deceleration assumed when braking a joint towards its limit [rad/s²].
JOINT_BRAKE_ACCEL = 2.0
#: Fraction of each joint's URDF velocity limit the reference may use.
VELOCITY_FRACTION = 0.8
#: Fraction of the task deceleration limit the workspace braking plans with (the rest is
#: margin for the rate-limited follower).
BRAKE_FRACTION = 0.8
#: Names of the task coordinates in :attr:`TeleopIntegrator.limits`.
TASK_AXES = ('tip x', 'tip z', 'bucket angle')
#: Longest integration substep [s].
MAX_SUBSTEP = 0.01
#: Spacing of the knots of a published segment [s].  The controller builds a quintic
#: interpolator over the knots of every segment it receives (about 0.16 ms a knot), so a
#: segment carries few knots; between them the interpolation (exact positions, rates and
#: accelerations at the knots) follows the predicted path to well under a millimetre.
KNOT_PERIOD = 0.05


@dataclass(frozen=True)
class TeleopConfig:
    """Limits of the teleop reference (``teleop.*`` parameters of trajectory_node).

    Attributes
    ----------
    max_tip_speed : float
        Largest tip speed |(ẋ, ż)| [m/s].
    max_curl_rate : float
        Largest |φ̇| [rad/s].
    max_tip_accel : float
        Largest tip acceleration [m/s²].
    max_curl_accel : float
        Largest |φ̈| [rad/s²].
    max_swing_rate, max_swing_accel : float
        Largest swing rate [rad/s] and acceleration [rad/s²] (a chain with a swing joint).
    deadman_timeout : float
        A command older than this is replaced by zero [s].
    workspace : (4,) array
        x_min, x_max, z_min, z_max of the tip [m].
    phi_range : (2,) array
        phi_min, phi_max of the bucket angle [rad].
    publish_period : float
        Wall time between two published segments [s].
    sample_period : float
        Spacing of the samples of a segment [s].
    """

    max_tip_speed: float = 0.3
    max_curl_rate: float = 0.8
    max_tip_accel: float = 1.5
    max_curl_accel: float = 4.0
    max_swing_rate: float = 0.6
    max_swing_accel: float = 1.0
    deadman_timeout: float = 0.15
    workspace: Array = None  # type: ignore[assignment]
    phi_range: Array = None  # type: ignore[assignment]
    publish_period: float = 0.02
    sample_period: float = 0.01

    def __post_init__(self) -> None:
        if self.workspace is None:
            object.__setattr__(self, 'workspace', np.array([0.6, 2.3, -0.4, 1.4]))
        if self.phi_range is None:
            object.__setattr__(self, 'phi_range', np.array([-4.5, -1.0]))

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> TeleopConfig:
        """Validated config from the flat parameter mapping; raises ConfigError."""
        v = checked(values, ('trajectory_mode', 'sample_period', *section('teleop.')))
        return cls(max_tip_speed=v['teleop.max_tip_speed'],
                   max_curl_rate=v['teleop.max_curl_rate'],
                   max_tip_accel=v['teleop.max_tip_accel'],
                   max_curl_accel=v['teleop.max_curl_accel'],
                   max_swing_rate=v['teleop.max_swing_rate'],
                   max_swing_accel=v['teleop.max_swing_accel'],
                   deadman_timeout=v['teleop.deadman_timeout'],
                   workspace=np.array(v['teleop.workspace']),
                   phi_range=np.array(v['teleop.phi_range']),
                   publish_period=v['teleop.publish_period'],
                   sample_period=v['sample_period'])

    @property
    def horizon(self) -> float:
        """Length of a predicted segment [s] on a planar chain: the deadman window, the
        braking, two samples."""
        return self.horizon_of(swing=False)

    def horizon_of(self, swing: bool) -> float:
        """:attr:`horizon`, with the swing's braking when the chain has one."""
        stop = max(self.max_tip_speed / self.max_tip_accel,
                   self.max_curl_rate / self.max_curl_accel,
                   self.max_swing_rate / self.max_swing_accel if swing else 0.0)
        return self.deadman_timeout + stop / BRAKE_FRACTION + 2 * self.sample_period


# -- kinematics helpers ---------------------------------------------------------------------
class PlanarArm:
    """The boom-stick-bucket chain of a model in plain floats (the integrator's inner loop).

    ``ik`` and ``jacobian`` are the model's ``planar_inverse`` (elbow-up branch) and
    ``planar_jacobian`` without building arrays; ``lower``/``upper`` are the planar joints'
    limits and ``vmax`` their usable velocity limits (VELOCITY_FRACTION of the URDF's).
    ``swing`` is the swing joint's index (None on a chain without one), ``swing_limits`` its
    limits and ``swing_vmax`` its usable velocity limit.
    """

    def __init__(self, model: BackhoeModel) -> None:
        g = model.geometry
        if g is None:
            raise KinematicsError('teleop needs a boom-stick-bucket chain')
        self.model = model
        self.idx = list(model.planar_indices)
        self.px, self.pz = (float(x) for x in g.pivot)
        self.a = tuple(float(x) for x in g.lengths)
        self.lower = tuple(float(x) for x in model.lower[self.idx])
        self.upper = tuple(float(x) for x in model.upper[self.idx])
        vl = model.velocity_limit[self.idx]
        self.vmax = tuple(_usable(v) for v in vl)
        self.swing = model.swing_index
        if self.swing is not None:
            i = self.swing
            self.swing_limits = (float(model.lower[i]), float(model.upper[i]))
            self.swing_vmax = _usable(model.velocity_limit[i])

    def ik(self, x: float, z: float, phi: float) -> tuple[float, float, float] | None:
        """Planar joint angles of the pose, or None when out of reach (limits unchecked)."""
        a2, a3, a4 = self.a
        wx = x - a4 * math.cos(phi) - self.px
        wz = z - a4 * math.sin(phi) - self.pz
        c3 = (wx * wx + wz * wz - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
        if not -1.0 <= c3 <= 1.0:
            return None
        q3 = -math.acos(c3)
        q2 = math.atan2(wz, wx) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
        return q2, q3, phi - q2 - q3

    def violation(self, q: tuple[float, float, float] | None, margin: float = 0.0) -> float:
        """How far q is outside the limits (minus margin) [rad]; inf for None."""
        if q is None:
            return math.inf
        return sum(max(0.0, lo + margin - x, x - hi + margin)
                   for x, lo, hi in zip(q, self.lower, self.upper))

    def jacobian(self, q) -> tuple[list[list[float]], list[float]]:
        """d(x, z, phi)/dq (3 rows of 3) and the absolute link angles."""
        a2, a3, a4 = self.a
        p2 = q[0]
        p3 = p2 + q[1]
        p4 = p3 + q[2]
        s2, s3, s4 = a2 * math.sin(p2), a3 * math.sin(p3), a4 * math.sin(p4)
        c2, c3, c4 = a2 * math.cos(p2), a3 * math.cos(p3), a4 * math.cos(p4)
        return ([[-(s2 + s3 + s4), -(s3 + s4), -s4],
                 [c2 + c3 + c4, c3 + c4, c4],
                 [1.0, 1.0, 1.0]], [p2, p3, p4])

    def joint_rates_per_task_rate(self, q) -> list[list[float]] | None:
        """J⁻¹ (rows: joints), None at a singularity."""
        J, _ = self.jacobian(q)
        return _inv3(J)


def _usable(v) -> float:
    """VELOCITY_FRACTION of a URDF velocity limit (inf where it has none)."""
    v = float(v)
    return VELOCITY_FRACTION * v if math.isfinite(v) and v > 0 else math.inf


def _inv3(m: list[list[float]]) -> list[list[float]] | None:
    (a, b, c), (d, e, f), (g, h, i) = m
    A, B, C = e * i - f * h, -(d * i - f * g), d * h - e * g
    det = a * A + b * B + c * C
    if abs(det) < 1e-12:
        return None
    r = 1.0 / det
    return [[A * r, -(b * i - c * h) * r, (b * f - c * e) * r],
            [B * r, (a * i - c * g) * r, -(a * f - c * d) * r],
            [C * r, -(a * h - b * g) * r, (a * e - b * d) * r]]


def _dot(r, u) -> float:
    return r[0] * u[0] + r[1] * u[1] + r[2] * u[2]


def _joint_scale(R, sd, ups, downs) -> float:
    """Largest k in [0, 1] with -downs_j <= k (J⁻¹ ṡ)_j <= ups_j for every joint j."""
    k = 1.0
    for j in range(3):
        rate = _dot(R[j], sd)
        if rate > 1e-15:
            k = min(k, ups[j] / rate)
        elif rate < -1e-15:
            k = min(k, downs[j] / -rate)
    return max(0.0, k)


def joint_state_of(model: BackhoeModel, s, sd, sdd=None, arm: PlanarArm | None = None,
                   swing=None) -> tuple[Array, Array, Array]:
    """Joint angles, rates and accelerations (full vectors of ``model``) of a task state.

    ``q = IK(s)``, ``v = J⁻¹ ṡ``, ``a = J⁻¹ (s̈ - J̇ v)``; the swing joint (if the chain has
    one) takes ``swing`` = (psi, psi rate, psi acceleration) as it is (the planar chain sits
    in the swing plane, so its IK does not depend on the swing); joints outside the dig
    plane are otherwise 0.

    Raises
    ------
    KinematicsError
        ``s`` out of reach or at a singularity (the joint limits are not checked here).
    """
    arm = arm or PlanarArm(model)
    qp = arm.ik(float(s[0]), float(s[1]), float(s[2]))
    R = None if qp is None else arm.joint_rates_per_task_rate(qp)
    if R is None:
        raise KinematicsError(f'bucket pose {np.round(np.asarray(s, float), 3).tolist()} is '
                              'out of reach')
    vp = [_dot(r, sd) for r in R]
    q, v, a = np.zeros(model.nv), np.zeros(model.nv), np.zeros(model.nv)
    q[arm.idx] = qp
    v[arm.idx] = vp
    if swing is not None and arm.swing is not None:
        q[arm.swing], v[arm.swing] = swing[0], swing[1]
        a[arm.swing] = swing[2] if sdd is not None else 0.0
    if sdd is not None:
        _, phi = arm.jacobian(qp)
        w = (vp[0], vp[0] + vp[1], vp[0] + vp[1] + vp[2])
        bx = -sum(ak * wk * wk * math.cos(pk) for ak, wk, pk in zip(arm.a, w, phi))
        bz = -sum(ak * wk * wk * math.sin(pk) for ak, wk, pk in zip(arm.a, w, phi))
        rhs = (float(sdd[0]) - bx, float(sdd[1]) - bz, float(sdd[2]))
        a[arm.idx] = [_dot(r, rhs) for r in R]
    return q, v, a


def task_state_of(model: BackhoeModel, q: Array, v: Array) -> tuple[Array, Array]:
    """Task coordinates s and rates ṡ = J v of joint angles/rates (full vectors)."""
    s = model.planar_forward(q)
    J, _ = model.planar_jacobian(q)
    return s, J @ np.array([v[i] for i in model.planar_indices])


def swing_state_of(model: BackhoeModel, q: Array, v: Array) -> tuple[float, float]:
    """The swing angle and rate of joint angles/rates (full vectors); (0, 0) on a chain
    without a swing joint."""
    i = model.swing_index
    if i is None:
        return 0.0, 0.0
    return float(q[i]), float(v[i])


# -- the integrator -------------------------------------------------------------------------
@dataclass(frozen=True)
class TaskSample:
    """One point of a predicted segment: time from its start [ns], s, ṡ, s̈ (3,) each, and
    the swing (angle, rate, acceleration; zeros on a chain without one)."""

    t_ns: int
    s: Array
    sd: Array
    sdd: Array
    swing: tuple[float, float, float] = (0.0, 0.0, 0.0)


class TeleopIntegrator:
    """Integrates teleop commands into a bounded, rate-limited task reference.

    Parameters
    ----------
    model : BackhoeModel
        Nominal model: reach, joint limits and velocity limits.
    cfg : TeleopConfig

    Notes
    -----
    Call :meth:`reset` with the pose to start from, :meth:`command` on every received
    command (it applies from the next :meth:`step`), :meth:`step` to advance to a time, and
    :meth:`rollout` / :meth:`segment` for the reference to publish.

    Each substep of length h: the desired rate ``u`` (command or zero) is braked towards
    the workspace bounds; the rate follows it within the acceleration limits; then the rate
    is held to the braking curves ``|ṡ_i| <= min(sqrt(2 a_i d_i), d_i / h)`` of the workspace
    (``d_i`` distance to the bound) and ``|q̇_j| <= min(sqrt(2 α d_j), d_j / h, v_max,j)`` of
    each joint (``d_j`` distance to its limit minus JOINT_MARGIN, ``α`` JOINT_BRAKE_ACCEL),
    so the rate is continuous and brakes with a bounded deceleration into any limit.
    """

    def __init__(self, model: BackhoeModel, cfg: TeleopConfig) -> None:
        self.model = model
        self.arm = PlanarArm(model)
        self.cfg = cfg
        self.t_ns: int | None = None
        self.s = [0.0, 0.0, 0.0]
        self.sd = [0.0, 0.0, 0.0]
        self.sdd = [0.0, 0.0, 0.0]
        #: the swing's angle, rate and acceleration (all zero on a chain without one)
        self.psi = [0.0, 0.0, 0.0]
        self.cmd = ZERO_TWIST
        self.cmd_ns: int | None = None        # when the command was taken up (sim time)
        self.deadline_ns: int | None = None   # when it lapses (sim time)
        self._pending: BucketTwist | None = None
        self._pending_deadline: int | None = None
        self.blocked = 0
        #: Bounds that held back the command in the last substep: 'tip x max', 'tip z min',
        #: 'bucket angle min', ... of the workspace, '<joint> lower'/'upper' of the joints
        #: (JOINT_MARGIN inside the URDF limit); empty while nothing does.
        self.limits: tuple[str, ...] = ()
        self.joint_names = [model.joint_names[i] for i in self.arm.idx]  # substeps not taken because they would leave the limits

    # -- state --------------------------------------------------------------------------
    def configure(self, cfg: TeleopConfig) -> None:
        """New limits from the next step on."""
        self.cfg = cfg

    def reset(self, t_ns: int, s, sd=None, swing=None) -> None:
        """Start at pose ``s`` (clamped into the workspace) with rate ``sd`` (default rest),
        and the swing at ``swing`` = (angle, rate) (default (0, 0); ignored on a chain
        without a swing joint).

        Raises
        ------
        KinematicsError
            ``s`` (after clamping) out of reach or outside the joint limits.
        """
        s = self.clamp_pose([float(x) for x in s])
        if self.arm.violation(self.arm.ik(*s)) > 0.0:
            raise KinematicsError(f'teleop cannot start at ({s[0]:.3f}, {s[1]:.3f}, '
                                  f'{s[2]:.3f}): out of reach or outside the joint limits')
        self.t_ns = int(t_ns)
        self.s = s
        sd = [0.0, 0.0, 0.0] if sd is None else [float(x) for x in sd]
        self.sd = sd if all(math.isfinite(x) for x in sd) else [0.0, 0.0, 0.0]
        self.sdd = [0.0, 0.0, 0.0]
        psi, rate = (0.0, 0.0) if swing is None or self.arm.swing is None else \
            (float(swing[0]), float(swing[1]))
        if not math.isfinite(psi):
            raise KinematicsError(f'teleop cannot start at swing {psi}')
        self.psi = [psi, rate if math.isfinite(rate) else 0.0, 0.0]
        self.release()

    def clamp_pose(self, s) -> list[float]:
        """``s`` clamped into the workspace box and phi range."""
        ws, pr = self.cfg.workspace, self.cfg.phi_range
        return [min(max(s[0], float(ws[0])), float(ws[1])),
                min(max(s[1], float(ws[2])), float(ws[3])),
                min(max(s[2], float(pr[0])), float(pr[1]))]

    def command(self, twist: BucketTwist) -> None:
        """A new command (clamped to the limits); applies from the next :meth:`step`, which
        also sets its deadline.  Its swing rate moves nothing on a chain without a swing."""
        self._pending = clamp_twist(*twist, max_tip_speed=self.cfg.max_tip_speed,
                                    max_curl_rate=self.cfg.max_curl_rate,
                                    max_swing_rate=self.cfg.max_swing_rate)

    def release(self) -> None:
        """The deadman: drop the current and any pending command now; the rate brakes to
        rest from the next substep on."""
        self.cmd, self.cmd_ns, self.deadline_ns = ZERO_TWIST, None, None
        self._pending = self._pending_deadline = None

    def deadman_expired(self, t_ns: int | None = None) -> bool:
        """No command, or the deadline of the last one has passed at ``t_ns``."""
        t = self.t_ns if t_ns is None else t_ns
        return self.deadline_ns is None or t is None or t > self.deadline_ns

    @property
    def pending(self) -> bool:
        """A command arrived that the next :meth:`step` takes up."""
        return self._pending is not None

    @property
    def pending_command(self) -> BucketTwist | None:
        """The command the next :meth:`step` takes up (clamped), if one arrived."""
        return self._pending

    @property
    def at_rest(self) -> bool:
        """The reference rate is zero (the swing's too)."""
        return all(abs(x) < 1e-12 for x in self.sd) and abs(self.psi[1]) < 1e-12

    @property
    def pose(self) -> Array:
        """Current s = (x, z, phi) as an array."""
        return np.array(self.s)

    @property
    def swing(self) -> float:
        """Current swing angle [rad] (0 on a chain without a swing joint)."""
        return self.psi[0]

    # -- integration --------------------------------------------------------------------
    def step(self, t_ns: int, deadline_ns: int | None = None) -> None:
        """Advance to ``t_ns`` (earlier times are ignored), then take up a pending command.

        Its deadline is ``deadline_ns`` (sim time, from the node's wall-clock deadman), or
        ``deadman_timeout`` after now when not given.
        """
        if self.t_ns is None:
            raise InputError('teleop integrator used before reset')
        t_ns = int(t_ns)
        if t_ns > self.t_ns:
            self._advance(t_ns)
        if self._pending is not None:
            self.cmd, self.cmd_ns, self._pending = self._pending, self.t_ns, None
            self.deadline_ns = (self.t_ns + int(self.cfg.deadman_timeout * 1e9)
                                if deadline_ns is None else int(deadline_ns))

    def _advance(self, t_end: int) -> None:
        h_max = int(MAX_SUBSTEP * 1e9)
        while self.t_ns < t_end:
            self._substep(min(h_max, t_end - self.t_ns))

    def _bounds(self):
        cfg = self.cfg
        ws, pr = cfg.workspace, cfg.phi_range
        return ((float(ws[0]), float(ws[1]), cfg.max_tip_accel),
                (float(ws[2]), float(ws[3]), cfg.max_tip_accel),
                (float(pr[0]), float(pr[1]), cfg.max_curl_accel))

    def _substep(self, h_ns: int) -> None:
        cfg, arm = self.cfg, self.arm
        h = h_ns * 1e-9
        s, sd0 = self.s, self.sd
        bounds = self._bounds()
        # desired rate, braked towards the workspace bounds
        if self.deadman_expired():
            u = [0.0, 0.0, 0.0]
        else:
            u = [self.cmd.vx, self.cmd.vz, self.cmd.wy]
        limits = []  # the bounds that hold back the operator's command, this substep
        for i, (lo, hi, acc) in enumerate(bounds):
            a = BRAKE_FRACTION * acc
            want = u[i]
            u[i] = min(max(want, -math.sqrt(2.0 * a * max(0.0, s[i] - lo))),
                       math.sqrt(2.0 * a * max(0.0, hi - s[i])))
            if u[i] != want:
                limits.append(f'{TASK_AXES[i]} {"max" if want > 0 else "min"}')
        # rate follows within the acceleration limits
        d0, d1, d2 = u[0] - sd0[0], u[1] - sd0[1], u[2] - sd0[2]
        dtip = math.hypot(d0, d1)
        lim = cfg.max_tip_accel * h
        if dtip > lim:
            d0, d1 = d0 * lim / dtip, d1 * lim / dtip
        limc = cfg.max_curl_accel * h
        d2 = min(max(d2, -limc), limc)
        sd = [sd0[0] + d0, sd0[1] + d1, sd0[2] + d2]
        # held to the braking curves of the workspace ...
        for i, (lo, hi, acc) in enumerate(bounds):
            up = max(0.0, hi - s[i])
            down = max(0.0, s[i] - lo)
            sd[i] = min(max(sd[i], -min(math.sqrt(2.0 * acc * down), down / h)),
                        min(math.sqrt(2.0 * acc * up), up / h))
        # ... and of the joints
        qp = arm.ik(*s)
        R = None if qp is None else arm.joint_rates_per_task_rate(qp)
        if R is not None:
            ups, downs = [], []
            for j in range(3):
                du = max(0.0, arm.upper[j] - JOINT_MARGIN - qp[j])
                dd = max(0.0, qp[j] - arm.lower[j] - JOINT_MARGIN)
                vm = arm.vmax[j]
                ups.append(min(math.sqrt(2.0 * JOINT_BRAKE_ACCEL * du), du / h, vm))
                downs.append(min(math.sqrt(2.0 * JOINT_BRAKE_ACCEL * dd), dd / h, vm))
            # largest uniform scale of the rate (or of the rate without one of its axes)
            # that keeps every joint on its curve: a limit stops the motion that drives into
            # it and lets the operator's other axes go on, never steering elsewhere
            best_k, best = _joint_scale(R, sd, ups, downs), sd
            if best_k < 1.0:
                for j in range(3):
                    rate = _dot(R[j], sd)
                    if rate > ups[j] or rate < -downs[j]:
                        limits.append(f'{self.joint_names[j]} '
                                      f'{"upper" if rate > 0 else "lower"}')
                norm = (cfg.max_tip_speed, cfg.max_tip_speed, cfg.max_curl_rate)
                progress = best_k * sum(abs(x) / n for x, n in zip(sd, norm))
                for i in range(3):
                    if sd[i] != 0.0:
                        cand = [0.0 if m == i else sd[m] for m in range(3)]
                        k = _joint_scale(R, cand, ups, downs)
                        p = k * sum(abs(x) / n for x, n in zip(cand, norm))
                        if p > progress + 1e-12:
                            best_k, best, progress = k, cand, p
            sd = [best_k * x for x in best]
        s_new = self.clamp_pose([s[i] + (sd0[i] + sd[i]) * 0.5 * h for i in range(3)])
        q_new = arm.ik(*s_new)
        if arm.violation(q_new) > 0.0 and arm.violation(q_new) >= arm.violation(qp):
            self.blocked += 1  # would leave the limits: stay (cannot happen short of rounding)
            self.sd, self.sdd = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        else:
            self.sdd = [(sd[i] - sd0[i]) / h for i in range(3)]
            self.s, self.sd = s_new, sd
        if arm.swing is not None:
            self._swing_substep(h, limits)
        self.t_ns += h_ns
        self.limits = tuple(limits)

    def _swing_substep(self, h: float, limits: list[str]) -> None:
        """The swing over one substep: its own axis, braked into its joint limits."""
        arm, cfg = self.arm, self.cfg
        psi, w0 = self.psi[0], self.psi[1]
        lo, hi = arm.swing_limits[0] + JOINT_MARGIN, arm.swing_limits[1] - JOINT_MARGIN
        acc = cfg.max_swing_accel
        up, down = max(0.0, hi - psi), max(0.0, psi - lo)
        want = 0.0 if self.deadman_expired() else self.cmd.wz
        a = BRAKE_FRACTION * acc
        u = min(max(want, -math.sqrt(2.0 * a * down)), math.sqrt(2.0 * a * up))
        if u != want:
            limits.append(f'swing {"upper" if want > 0 else "lower"}')
        d = min(max(u - w0, -acc * h), acc * h)
        vm = min(arm.swing_vmax, cfg.max_swing_rate)
        w = min(max(w0 + d, -min(math.sqrt(2.0 * acc * down), down / h, vm)),
                min(math.sqrt(2.0 * acc * up), up / h, vm))
        new = psi + (w0 + w) * 0.5 * h
        # never further out than the margin, nor than where it started (a start outside it)
        new = min(max(new, min(psi, lo)), max(psi, hi))
        self.psi = [new, w, (w - w0) / h]

    # -- prediction ---------------------------------------------------------------------
    def rollout(self, horizon: float | None = None, period: float | None = None
                ) -> list[TaskSample]:
        """The reference from now for ``horizon`` seconds if no new command came.

        Samples every ``period`` (default ``cfg.sample_period``), times relative to now; the
        first is the current state.  With the default horizon (what is left until the
        command's deadline, then :attr:`TeleopConfig.horizon` less the deadman window) the
        last samples are at rest (with a shorter one the last sample is set to rest).  The
        integrator is not changed; a pending command counts as taken up now, with the
        offline deadline.
        """
        cfg = self.cfg
        period = cfg.sample_period if period is None else period
        step_ns = max(1, int(round(period * 1e9)))
        sim = self._copy()
        sim.step(sim.t_ns)  # take up a pending command
        t0 = sim.t_ns
        if horizon is None:
            hold = 0.0 if sim.deadline_ns is None else max(0, sim.deadline_ns - t0) * 1e-9
            horizon = hold + cfg.horizon_of(self.arm.swing is not None) - cfg.deadman_timeout
        n = max(2, int(math.ceil(horizon * 1e9 / step_ns)) + 1)
        out = [TaskSample(0, np.array(sim.s), np.array(sim.sd), np.array(sim.sdd),
                          tuple(sim.psi))]
        for k in range(1, n):
            if sim.at_rest and sim.deadman_expired(t0 + k * step_ns):
                rest = np.array(sim.s)  # nothing moves any more: no need to integrate
                swing = (sim.psi[0], 0.0, 0.0)
                out.extend(TaskSample(i * step_ns, rest, np.zeros(3), np.zeros(3), swing)
                           for i in range(k, n))
                break
            sim._advance(t0 + k * step_ns)
            out.append(TaskSample(k * step_ns, np.array(sim.s), np.array(sim.sd),
                                  np.array(sim.sdd), tuple(sim.psi)))
        last = out[-1]
        # the last sample at rest (a shorter horizon than the braking's is cut there)
        out[-1] = replace(last, sd=np.zeros(3), sdd=np.zeros(3),
                          swing=(last.swing[0], 0.0, 0.0))
        return out

    def _copy(self) -> TeleopIntegrator:
        other = TeleopIntegrator.__new__(TeleopIntegrator)
        other.__dict__.update(self.__dict__)
        other.s, other.sd, other.sdd = list(self.s), list(self.sd), list(self.sdd)
        other.psi = list(self.psi)
        return other

    def segment(self, horizon: float | None = None, period: float | None = None,
                knot_period: float = KNOT_PERIOD
                ) -> tuple[NDArray[np.int64], Array, Array, Array]:
        """:meth:`rollout` in joint space at knots ``knot_period`` apart (and the last one):
        ``t_ns`` (m,), ``q``, ``v``, ``a`` (m, nv)."""
        samples = self.rollout(horizon, period)
        step = samples[1].t_ns if len(samples) > 1 else 1
        every = max(1, int(round(knot_period * 1e9 / step)))
        keep = list(range(0, len(samples), every))
        if keep[-1] != len(samples) - 1:
            keep.append(len(samples) - 1)
        samples = [samples[i] for i in keep]
        m, nv = len(samples), self.model.nv
        t = np.array([p.t_ns for p in samples], dtype=np.int64)
        q, v, a = np.zeros((m, nv)), np.zeros((m, nv)), np.zeros((m, nv))
        for i, p in enumerate(samples):
            q[i], v[i], a[i] = joint_state_of(self.model, p.s, p.sd, p.sdd, self.arm,
                                              p.swing)
        return t, q, v, a
