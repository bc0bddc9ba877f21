"""Rigid-body model of the backhoe on Pinocchio: the one place that calls Pinocchio.

Symbols (SI units throughout)
-----------------------------
q : joint angles [rad], v : joint rates q̇ [rad/s], a : joint accelerations q̈ [rad/s²],
tau : joint torques [N m].  Equation of motion (paper eq. 1, our sign convention)::

    M(q) a + N(q, v) = tau - tau_dis,        N(q, v) = C(q, v) v + G(q)

where ``tau_dis`` is the loading torque the soil puts on the joints (what the actuators must
supply on top of the rigid-body torque).  ``C`` is Pinocchio's Coriolis matrix, for which
``Ṁ = C + Cᵀ`` and ``Ṁ - 2C`` is skew-symmetric.

Geometry of the planar dig chain: the boom, stick and bucket frames sit on their joints with
x along the link and turn about -y, so angle ``phi`` of a link in the vertical x-z plane is
the sum of the joint angles up to it, counted from +x towards +z.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from ..errors import ConfigError, KinematicsError

Array = NDArray[np.float64]

PLANAR_JOINTS = ('boom', 'stick', 'bucket')
TIP_FRAME = 'bucket_tip'


@dataclass(frozen=True)
class PlanarGeometry:
    """Lengths of the planar chain read off the model.

    Attributes
    ----------
    pivot : (2,) array
        Boom pivot (x, z) in the base frame [m] (swing at zero).
    lengths : (3,) array
        Boom, stick and bucket lengths a2, a3, a4 [m]: pivot-to-pivot and pivot-to-tip.
    """

    pivot: Array
    lengths: Array


@functools.lru_cache(maxsize=16)
def _reduced_model(path: str, _mtime_ns: int, locked_joints: tuple[str, ...]) -> pin.Model:
    """The Pinocchio model of a URDF with joints locked at zero (never modified: callers
    copy it)."""
    try:
        full = pin.buildModelFromUrdf(path)
    except Exception as exc:  # Pinocchio raises bare RuntimeError/ValueError
        raise ConfigError(f'cannot parse URDF {path}: {exc}') from None
    lock_ids = []
    for name in locked_joints:
        if not full.existJointName(name):
            raise ConfigError(f'locked joint {name!r} is not in {Path(path).name}')
        lock_ids.append(full.getJointId(name))
    model = pin.buildReducedModel(full, lock_ids, pin.neutral(full)) if lock_ids else full
    if not model.existFrame(TIP_FRAME):
        raise ConfigError(f'URDF {Path(path).name} has no frame {TIP_FRAME!r}')
    return model


#: (URDF, mtime, locks) whose planar kinematics were checked, and the outcome
_PLANAR_EXACT: dict[tuple, bool] = {}
#: (URDF, mtime, locks) whose compiled kernels agreed with Pinocchio
_KERNELS_CHECKED: set[tuple] = set()


class BackhoeModel:
    """Pinocchio model of the backhoe, full (4 joints) or reduced to the dig plane (3 joints).

    Parameters
    ----------
    urdf : path
        URDF file (``config/backhoe.urdf``).
    locked_joints : sequence of str
        Joints locked at zero by Pinocchio's reduced model; ``('swing',)`` gives the planar
        3-DOF dig model of the paper's section 4.1, ``()`` the full 4-DOF arm.
    mass_scale, inertia_scale : float or sequence of float
        Factors applied to each moving joint's link mass and rotational inertia (one value for
        all, or one per joint of the reduced model).  The plant uses 1 (true parameters); the
        controller and observer may use others (estimated parameters, model mismatch).
    """

    def __init__(
        self,
        urdf: str | Path,
        *,
        locked_joints: Sequence[str] = ('swing',),
        mass_scale: float | Sequence[float] = 1.0,
        inertia_scale: float | Sequence[float] = 1.0,
    ) -> None:
        path = Path(urdf)
        if not path.is_file():
            raise ConfigError(f'URDF file not found: {path}')
        self._key = (str(path.resolve()), path.stat().st_mtime_ns, tuple(locked_joints))
        # a copy of the model this URDF and these locks give (parsed once: a sweep over the
        # nominal scales builds hundreds of models of one URDF)
        self.model = pin.Model(_reduced_model(*self._key))
        self.urdf = path
        self.nv = self.model.nv
        self.joint_names: tuple[str, ...] = tuple(self.model.names[1:])
        self._scale_inertias(mass_scale, inertia_scale)
        self.data = self.model.createData()
        self.tip_frame_id = self.model.getFrameId(TIP_FRAME)
        self.lower = np.array(self.model.lowerPositionLimit, dtype=float)
        self.upper = np.array(self.model.upperPositionLimit, dtype=float)
        self.effort_limit = np.array(self.model.effortLimit, dtype=float)
        self.velocity_limit = np.array(self.model.velocityLimit, dtype=float)
        self._planar_idx = tuple(self.joint_names.index(j) for j in PLANAR_JOINTS
                                 if j in self.joint_names)
        self.geometry = self._planar_geometry() if len(self._planar_idx) == 3 else None
        if self.geometry is not None:  # plain floats for planar_tip_state
            self._pivot_x, self._pivot_z = (float(x) for x in self.geometry.pivot)
            self._a2, self._a3, self._a4 = (float(x) for x in self.geometry.lengths)
        self._swing_idx = (self.joint_names.index('swing') if 'swing' in self.joint_names
                           else None)
        #: True when :meth:`planar_tip_state` reproduces Pinocchio's tip kinematics (checked
        #: at construction): a boom-stick-bucket chain in one plane, at most a swing about
        #: the vertical through the base origin in front of it, nothing else.
        # (kinematics only: one check per URDF and locks, whatever the inertia scales)
        if self._key not in _PLANAR_EXACT:
            _PLANAR_EXACT[self._key] = self._check_planar_exact()
        self.planar_exact = _PLANAR_EXACT[self._key]
        self._kernels = None

    @property
    def kernels(self):
        """The compiled kernels of this model (:class:`.kernels.ChainKernels`).

        Built from :attr:`model` on first use and checked against Pinocchio at a few seeded
        random states (a :class:`ConfigError` if they disagree beyond 1e-9).
        """
        if self._kernels is None:
            from .kernels import ChainKernels, check_chain
            kern = ChainKernels(self.model, TIP_FRAME)
            # the packing is one code path for every model of a URDF and its locks (the
            # scales change the numbers it reads from Pinocchio, not how): checked against
            # Pinocchio for the first model of each, then trusted for its rescaled copies
            if self._key not in _KERNELS_CHECKED:
                check_chain(kern, self)
                _KERNELS_CHECKED.add(self._key)
            self._kernels = kern
        return self._kernels

    # -- construction helpers ------------------------------------------------------------
    def _scale_inertias(self, mass_scale, inertia_scale) -> None:
        n = self.nv
        ms = np.broadcast_to(np.asarray(mass_scale, dtype=float), (n,)) if np.ndim(
            mass_scale) == 0 or len(mass_scale) == n else None
        js = np.broadcast_to(np.asarray(inertia_scale, dtype=float), (n,)) if np.ndim(
            inertia_scale) == 0 or len(inertia_scale) == n else None
        if ms is None or js is None:
            raise ConfigError(f'mass_scale and inertia_scale need 1 or {n} values')
        if not (np.all(np.isfinite(ms)) and np.all(ms > 0)
                and np.all(np.isfinite(js)) and np.all(js > 0)):
            raise ConfigError('mass_scale and inertia_scale must be finite and > 0')
        for j in range(1, self.model.njoints):
            old = self.model.inertias[j]
            self.model.inertias[j] = pin.Inertia(
                old.mass * ms[j - 1], old.lever.copy(), old.inertia * js[j - 1])

    def _planar_geometry(self) -> PlanarGeometry:
        """Pivot and link lengths of the boom-stick-bucket chain (swing at zero)."""
        m = self.model
        ids = [m.getJointId(j) for j in PLANAR_JOINTS]
        pin.forwardKinematics(m, self.data, pin.neutral(m))
        pin.updateFramePlacements(m, self.data)
        p = [self.data.oMi[i].translation for i in ids] + [
            self.data.oMf[self.tip_frame_id].translation]
        lengths = np.array([np.linalg.norm(p[k + 1] - p[k]) for k in range(3)])
        return PlanarGeometry(pivot=np.array([p[0][0], p[0][2]]), lengths=lengths)

    def _check_planar_exact(self, samples: int = 8, tol: float = 1e-9) -> bool:
        """Compare :meth:`planar_tip_state` with Pinocchio at seeded random states."""
        if self.geometry is None:
            return False
        other = [i for i in range(self.nv) if i not in self._planar_idx]
        if other != ([] if self._swing_idx is None else [self._swing_idx]):
            return False
        rng = np.random.default_rng(12345)
        lo = np.where(np.isfinite(self.lower), self.lower, -math.pi)
        hi = np.where(np.isfinite(self.upper), self.upper, math.pi)
        for _ in range(samples):
            q = rng.uniform(lo, hi)
            v = rng.normal(size=self.nv)
            p, J = self.tip_kinematics(q)
            x, z, xd, zd, jx, jz = self.planar_tip_state(q.tolist(), v.tolist())
            s = 0.0 if self._swing_idx is None else q[self._swing_idx]
            ex, ey = math.cos(s), math.sin(s)
            p_fast = np.array([x * ex, x * ey, z])
            J_fast = np.array([np.multiply(jx, ex), np.multiply(jx, ey), jz])
            if self._swing_idx is not None:
                J_fast[:, self._swing_idx] = (-x * ey, x * ex, 0.0)
            pd = J @ v
            if not (np.allclose(p_fast, p, rtol=0.0, atol=tol)
                    and np.allclose(J_fast, J, rtol=0.0, atol=tol)
                    and abs(xd - (pd[0] * ex + pd[1] * ey)) <= tol * (1.0 + abs(xd))
                    and abs(zd - pd[2]) <= tol * (1.0 + abs(zd))):
                return False
        return True

    # -- dynamics ------------------------------------------------------------------------
    def mass_matrix(self, q: Array) -> Array:
        """Joint-space inertia matrix M(q), symmetric positive definite, shape (n, n)."""
        return pin.crba(self.model, self.data, q)

    def nonlinear_effects(self, q: Array, v: Array) -> Array:
        """N(q, v) = C(q, v) v + G(q) [N m], shape (n,)."""
        return pin.nonLinearEffects(self.model, self.data, q, v)

    def gravity(self, q: Array) -> Array:
        """Gravity torque G(q) [N m], shape (n,)."""
        return pin.computeGeneralizedGravity(self.model, self.data, q)

    def coriolis_matrix(self, q: Array, v: Array) -> Array:
        """Coriolis matrix C(q, v) with Ṁ = C + Cᵀ, shape (n, n)."""
        return pin.computeCoriolisMatrix(self.model, self.data, q, v)

    def inverse_dynamics(self, q: Array, v: Array, a: Array) -> Array:
        """RNEA: tau = M(q) a + N(q, v) [N m]."""
        return pin.rnea(self.model, self.data, q, v, a)

    def forward_dynamics(self, q: Array, v: Array, tau: Array) -> Array:
        """ABA: a = M(q)⁻¹ (tau - N(q, v)) [rad/s²]."""
        return pin.aba(self.model, self.data, q, v, tau)

    def kinetic_energy(self, q: Array, v: Array) -> float:
        """½ vᵀ M(q) v [J]."""
        return float(pin.computeKineticEnergy(self.model, self.data, q, v))

    def potential_energy(self, q: Array) -> float:
        """Gravitational potential energy [J] (zero at z = 0 of the base frame)."""
        return float(pin.computePotentialEnergy(self.model, self.data, q))

    # -- kinematics ----------------------------------------------------------------------
    def tip_kinematics(self, q: Array) -> tuple[Array, Array]:
        """Bucket-tip position (3,) [m] and linear Jacobian (3, n), base-aligned.

        One call to Pinocchio's frame Jacobian gives both (it runs forward kinematics).
        """
        J = pin.computeFrameJacobian(
            self.model, self.data, q, self.tip_frame_id, pin.LOCAL_WORLD_ALIGNED)
        return self.data.oMf[self.tip_frame_id].translation.copy(), J[:3]

    def tip_position(self, q: Array) -> Array:
        """Bucket-tip position (3,) [m] in the base frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tip_frame_id].translation

    def tip_jacobian(self, q: Array) -> Array:
        """Linear Jacobian (3, n) of the bucket tip, base-aligned axes."""
        return pin.computeFrameJacobian(
            self.model, self.data, q, self.tip_frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]

    def tip_pose(self, q: Array) -> pin.SE3:
        """Bucket-tip placement in the base frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tip_frame_id].copy()

    def planar_tip_state(self, q, v) -> tuple[float, float, float, float, list[float],
                                               list[float]]:
        """Bucket tip in the dig (swing) plane by the analytic planar chain, in plain floats.

        With link angles ``phi_k`` (boom, boom + stick, boom + stick + bucket) and lengths
        ``a_k`` (:class:`PlanarGeometry`)::

            x = x_pivot + Σ a_k cos phi_k,     z = z_pivot + Σ a_k sin phi_k
            ∂x/∂q_j = -Σ_{k ≥ j} a_k sin phi_k,    ∂z/∂q_j = Σ_{k ≥ j} a_k cos phi_k

        ``x`` is measured along the swing direction (the arm's plane), so the swing joint,
        if any, has zero entries.  The same numbers as Pinocchio's frame kinematics when
        :attr:`planar_exact` holds, without building arrays (the plant calls this four
        times a step).

        Parameters
        ----------
        q, v : sequences of n floats
            Joint angles [rad] and rates [rad/s] in this model's joint order.

        Returns
        -------
        (x, z, xd, zd, dx_dq, dz_dq)
            Tip position [m], its rates [m/s], and the two Jacobian rows (lists of n).
        """
        i, j, k = self._planar_idx
        p2 = q[i]
        p3 = p2 + q[j]
        p4 = p3 + q[k]
        x2, x3, x4 = (self._a2 * math.cos(p2), self._a3 * math.cos(p3),
                      self._a4 * math.cos(p4))
        z2, z3, z4 = (self._a2 * math.sin(p2), self._a3 * math.sin(p3),
                      self._a4 * math.sin(p4))
        # column j of the Jacobian collects the links beyond joint j
        jz4, jx4 = x4, -z4
        jz3, jx3 = x3 + jz4, jx4 - z3
        jz2, jx2 = x2 + jz3, jx3 - z2
        vi, vj, vk = v[i], v[j], v[k]
        xd = jx2 * vi + jx3 * vj + jx4 * vk
        zd = jz2 * vi + jz3 * vj + jz4 * vk
        if self._planar_idx == (0, 1, 2) and self.nv == 3:
            jx, jz = [jx2, jx3, jx4], [jz2, jz3, jz4]
        else:
            jx, jz = [0.0] * self.nv, [0.0] * self.nv
            jx[i], jx[j], jx[k] = jx2, jx3, jx4
            jz[i], jz[j], jz[k] = jz2, jz3, jz4
        return (self._pivot_x + x2 + x3 + x4, self._pivot_z + z2 + z3 + z4, xd, zd, jx, jz)

    def planar_forward(self, q: Array) -> Array:
        """Tip (x, z) [m] and bucket angle phi [rad] of the planar chain, from q (n,)."""
        g = self._need_geometry()
        qb, qs, qk = (q[i] for i in self._planar_idx)
        a2, a3, a4 = g.lengths
        p2, p3, p4 = qb, qb + qs, qb + qs + qk
        x = g.pivot[0] + a2 * math.cos(p2) + a3 * math.cos(p3) + a4 * math.cos(p4)
        z = g.pivot[1] + a2 * math.sin(p2) + a3 * math.sin(p3) + a4 * math.sin(p4)
        return np.array([x, z, p4])

    def planar_inverse(self, x: float, z: float, phi: float, *, check_limits: bool = True
                       ) -> Array:
        """Analytic inverse kinematics of the boom-stick-bucket chain.

        Parameters
        ----------
        x, z : float
            Bucket-tip position in the dig plane [m].
        phi : float
            Absolute bucket angle (boom + stick + bucket angles) [rad].
        check_limits : bool
            Raise when the solution leaves the joint limits.

        Returns
        -------
        (3,) array
            Boom, stick, bucket angles [rad]; the elbow-up branch (stick angle < 0), the
            branch a backhoe works in.
        """
        g = self._need_geometry()
        a2, a3, a4 = g.lengths
        wx = x - a4 * math.cos(phi) - g.pivot[0]
        wz = z - a4 * math.sin(phi) - g.pivot[1]
        c3 = (wx * wx + wz * wz - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
        if not -1.0 <= c3 <= 1.0:
            raise KinematicsError(f'bucket tip ({x:.3f}, {z:.3f}) m is out of reach')
        q3 = -math.acos(c3)
        q2 = math.atan2(wz, wx) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
        q = np.array([q2, q3, phi - q2 - q3])
        if check_limits:
            lo = self.lower[list(self._planar_idx)]
            hi = self.upper[list(self._planar_idx)]
            bad = [PLANAR_JOINTS[i] for i in range(3) if not lo[i] <= q[i] <= hi[i]]
            if bad:
                raise KinematicsError(
                    f'bucket pose ({x:.3f}, {z:.3f}, {phi:.3f}) needs {", ".join(bad)} '
                    f'outside the joint limits (q = {np.round(q, 3).tolist()})')
        return q

    def planar_jacobian(self, q: Array) -> tuple[Array, Array]:
        """Jacobian of (x, z, phi) w.r.t. the planar joints, and the absolute link angles.

        Parameters
        ----------
        q : (n,) array
            Joint angles of this model [rad] (full vector; the planar joints are picked).

        Returns
        -------
        J : (3, 3) array
            d(x, z, phi)/d(q_boom, q_stick, q_bucket).
        phi : (3,) array
            Absolute link angles phi_k (boom, boom + stick, boom + stick + bucket) [rad].
        """
        g = self._need_geometry()
        a = g.lengths
        qq = np.array([q[i] for i in self._planar_idx])
        phi = np.cumsum(qq)
        dx = -a * np.sin(phi)
        dz = a * np.cos(phi)
        # column j collects the links k >= j
        J = np.empty((3, 3))
        J[0] = np.cumsum(dx[::-1])[::-1]
        J[1] = np.cumsum(dz[::-1])[::-1]
        J[2] = 1.0
        return J, phi

    def planar_bias_acceleration(self, q: Array, v: Array) -> Array:
        """J̇(q, v) v of the task coordinates (x, z, phi): tip acceleration at zero q̈."""
        g = self._need_geometry()
        a = g.lengths
        qq = np.array([q[i] for i in self._planar_idx])
        vv = np.array([v[i] for i in self._planar_idx])
        phi = np.cumsum(qq)
        w = np.cumsum(vv)
        return np.array([-np.sum(a * w * w * np.cos(phi)),
                         -np.sum(a * w * w * np.sin(phi)), 0.0])

    def _need_geometry(self) -> PlanarGeometry:
        if self.geometry is None:
            raise KinematicsError('this model has no boom-stick-bucket chain')
        return self.geometry

    @property
    def planar_indices(self) -> tuple[int, ...]:
        """Indices of boom, stick and bucket in this model's joint vector."""
        return self._planar_idx

    @property
    def swing_index(self) -> int | None:
        """Index of the swing joint in this model's joint vector (None without one)."""
        return self._swing_idx
