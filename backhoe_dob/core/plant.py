"""The simulated backhoe: rigid-body dynamics (true parameters) plus the soil load.

State ``x = (q, v, v_d)``: joint angles, rates and the soil collected in the bucket.  Over a
step ``dt`` the commanded torque is held (zero-order hold) and::

    M(q) q̈ + N(q, v) = tau - tau_dis(q, v, v_d),   tau_dis = J(q)ᵀ F_L    (eqs. 1, 2)
    v̇_d = b h |ṗ_tip|   (until the bucket is full)

is integrated with Pinocchio's ABA, by classic RK4 (default) or semi-implicit Euler.
Sensor noise (Gaussian, seeded) is added to what :meth:`Plant.measure` returns, never to
the state.  In hydraulic hold the joints are locked where they are.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError
from .model import BackhoeModel
from .soil import SoilModel

Array = NDArray[np.float64]

INTEGRATORS = ('rk4', 'semi_implicit')


@dataclass(frozen=True)
class Measurement:
    """What the plant's sensors report at ``t_ns``.

    Attributes
    ----------
    t_ns : int
        Sim time [ns].
    q, v : (n,) arrays
        Measured joint angles [rad] and rates [rad/s] (noise included).
    tau : (n,) array
        Torque applied over the step that ended at ``t_ns`` [N m].
    tau_dis : (n,) array
        True loading torque at ``t_ns`` [N m] (ground truth, for logs and metrics).
    force : (3,) array
        True load F_L at the bucket tip, base frame [N].
    """

    t_ns: int
    q: Array
    v: Array
    tau: Array
    tau_dis: Array
    force: Array


class Plant:
    """Integrate the backhoe with the soil load.

    Parameters
    ----------
    model : BackhoeModel
        True model.
    soil : SoilModel
        Soil-bucket load.
    dt : float
        Step [s].
    integrator : {'rk4', 'semi_implicit'}
    position_noise, velocity_noise : float
        Standard deviation of the measurement noise [rad], [rad/s].
    seed : int
        Seed of the noise generator.
    """

    def __init__(self, model: BackhoeModel, soil: SoilModel, *, dt: float,
                 integrator: str = 'rk4', position_noise: float = 0.0,
                 velocity_noise: float = 0.0, seed: int = 0) -> None:
        if integrator not in INTEGRATORS:
            raise ConfigError(f'integrator must be one of {INTEGRATORS}, not {integrator!r}')
        self.model = model
        self.soil = soil
        self.dt = dt
        self.dt_ns = int(round(dt * 1e9))
        self.integrator = integrator
        self.position_noise = position_noise
        self.velocity_noise = velocity_noise
        self.seed = seed
        self._swing = (model.joint_names.index('swing') if 'swing' in model.joint_names
                       else None)
        self.reset(np.zeros(model.nv))

    def reset(self, q0: Array, v0: Array | None = None) -> None:
        """Start at rest (or at ``v0``) at ``q0``, empty bucket, t = 0."""
        n = self.model.nv
        self.q = np.array(q0, dtype=float)
        self.v = np.zeros(n) if v0 is None else np.array(v0, dtype=float)
        self.v_d = 0.0
        self.t_ns = 0
        self.tau = np.zeros(n)
        self.held = False
        self.rng = np.random.default_rng(self.seed)
        self._load: tuple[Array, Array, float] | None = None
        self._zero_torque = np.zeros(n)
        self._zero_force = np.zeros(3)

    # -- load ----------------------------------------------------------------------------
    def load(self, q: Array, v: Array, v_d: float) -> tuple[Array, Array, float]:
        """Loading torque tau_dis (n,), load F_L (3,) [N] and filling rate [m³/s]."""
        m = self.model
        px, py, pz = m.tip_position(q).tolist()
        if self._swing is None:
            ex, ey = 1.0, 0.0
        else:
            ex, ey = math.cos(q[self._swing]), math.sin(q[self._swing])
        x = px * ex + py * ey
        if self.soil.depth(x, pz) <= 0.0:
            return self._zero_torque, self._zero_force, 0.0
        J = m.tip_jacobian(q)
        vx, vy, vz = (J @ v).tolist()
        Fx, Fz, _, fill = self.soil.load(x, pz, vx * ex + vy * ey, vz, v_d)
        F = np.array((Fx * ex, Fx * ey, Fz))
        return F @ J, F, fill

    def _current_load(self) -> tuple[Array, Array, float]:
        """Load at the current state, computed once per step (measure and RK4 share it)."""
        if self._load is None:
            self._load = self.load(self.q, self.v, self.v_d)
        return self._load

    def _accel(self, q: Array, v: Array, v_d: float, tau: Array) -> tuple[Array, float]:
        tau_dis, _, fill = self.load(q, v, v_d)
        return self.model.forward_dynamics(q, v, tau - tau_dis), fill

    # -- stepping ------------------------------------------------------------------------
    def step(self, tau: Array) -> None:
        """Advance one step with ``tau`` held [N m]."""
        tau = np.array(tau, dtype=float)
        q, v, vd, h = self.q, self.v, self.v_d, self.dt
        tau_dis, _, f1 = self._current_load()
        a1 = self.model.forward_dynamics(q, v, tau - tau_dis)
        if self.integrator == 'semi_implicit':
            v_new = v + h * a1
            q_new = q + h * v_new
            vd_new = vd + h * f1
        else:
            hh = 0.5 * h
            q2, v2 = q + hh * v, v + hh * a1
            a2, f2 = self._accel(q2, v2, vd + hh * f1, tau)
            q3, v3 = q + hh * v2, v + hh * a2
            a3, f3 = self._accel(q3, v3, vd + hh * f2, tau)
            q4, v4 = q + h * v3, v + h * a3
            a4, f4 = self._accel(q4, v4, vd + h * f3, tau)
            h6 = h / 6.0
            q_new = q + h6 * (v + v4 + 2.0 * (v2 + v3))
            v_new = v + h6 * (a1 + a4 + 2.0 * (a2 + a3))
            vd_new = vd + h6 * (f1 + f4 + 2.0 * (f2 + f3))
        self.q, self.v = q_new, v_new
        self.v_d = min(vd_new, self.soil.params.bucket_volume)
        self.tau = tau
        self.held = False
        self._load = None
        self.t_ns += self.dt_ns

    def hold(self) -> None:
        """Hydraulic hold for one step: joints locked where they are, no torque applied."""
        self.v = np.zeros_like(self.v)
        self.tau = np.zeros_like(self.tau)
        self._load = None
        self.held = True
        self.t_ns += self.dt_ns

    def measure(self) -> Measurement:
        """Sensor reading at the current time, with the true load for logging."""
        tau_dis, F, _ = self._current_load()
        q, v = self.q, self.v
        if self.position_noise > 0.0:
            q = q + self.rng.normal(0.0, self.position_noise, q.shape)
        if self.velocity_noise > 0.0:
            v = v + self.rng.normal(0.0, self.velocity_noise, v.shape)
        return Measurement(t_ns=self.t_ns, q=q.copy(), v=v.copy(), tau=self.tau.copy(),
                           tau_dis=tau_dis, force=F)
