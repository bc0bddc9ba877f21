"""The simulated backhoe: rigid-body dynamics (true parameters) plus the soil load.

State ``x = (q, v, v_d)``: joint angles, rates and the soil collected in the bucket.  Over a
step ``dt`` the commanded torque is held (zero-order hold) and::

    M(q) q̈ + N(q, v) = tau - tau_dis(q, v, v_d),   tau_dis = J(q)ᵀ F_L    (eqs. 1, 2)
    v̇_d = b h |ṗ_tip|   (until the bucket is full)

is integrated with Pinocchio's ABA, by classic RK4 (default) or semi-implicit Euler.  The
stage arithmetic runs on plain floats (the state has 3 or 4 joints, where a numpy ufunc
costs more than the whole Python loop); only ABA sees arrays.
Sensor noise (Gaussian, seeded) is added to what :meth:`Plant.measure` returns, never to
the state.  In hydraulic hold the joints are locked where they are.

With a ``payload`` (the dig-swing-dump cycle, docs/payload.md) the soil swept in stays in
the bucket as a rigid body of mass ``density * v_d`` (:class:`.soil.PayloadParams`: a box
of fixed shape in the bucket frame), part of the arm's dynamics at every RK4 stage: the
compiled path adds its inertia to the bucket link's after forward kinematics, the Pinocchio
path sets the bucket inertia of its own copy of the model before each ABA.  Out of the
ground, what exceeds the bucket's capacity at its current tilt falls out at the end of the
step (the dump); ``dug`` and ``dumped`` count the volumes.  The true disturbance then
reported is the soil load plus the payload's torque at the acceleration of the applied
torque (what a model without the payload, as the observer's, attributes to a disturbance).

``kernels='compiled'`` (the default) runs the same step in C (:mod:`.kernels`): the state
then lives in a float64 block the kernels update in place, read and written through the
same attributes (``q``, ``v``, ``v_d``, ``tau``, ``held``; reading gives a copy).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

import pinocchio as pin

from ..model import kernels as _kern
from ..errors import ConfigError, InputError
from ..model.backhoe import TIP_FRAME, BackhoeModel
from ..model.soil import PayloadParams, SoilModel

Array = NDArray[np.float64]

INTEGRATORS = ('rk4', 'semi_implicit')


class Measurement(NamedTuple):
    """What the plant's sensors report at ``t_ns`` (immutable; a NamedTuple, cheap to make).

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
    payload : float
        True mass of the soil in the bucket [kg] (0 unless the plant carries a payload).
    pressure : (2n,) array
        Measured chamber pressures, cap then rod side per joint [Pa] (``actuation:
        hydraulic``, :mod:`.hydraulic_plant`; empty otherwise).
    """

    t_ns: int
    q: Array
    v: Array
    tau: Array
    tau_dis: Array
    force: Array
    payload: float = 0.0
    pressure: Array = np.zeros(0)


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
    kernels : {'compiled', 'pinocchio'}, optional
        Run the step in the compiled kernels or on Pinocchio from Python.
    payload : PayloadParams, optional
        Carry the retained soil (``soil.params.density`` per m³ of ``v_d``) as a body on
        the bucket; None (default): the soil's weight is not modelled, as in the paper.
    """

    def __init__(self, model: BackhoeModel, soil: SoilModel, *, dt: float,
                 integrator: str = 'rk4', position_noise: float = 0.0,
                 velocity_noise: float = 0.0, seed: int = 0,
                 kernels: str | None = None, payload: PayloadParams | None = None) -> None:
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
        # The analytic planar kinematics (validated against Pinocchio by the model) give the
        # tip state in plain floats; other chains go through Pinocchio's frame Jacobian.
        self._planar = model.planar_exact
        self.kernels = _kern.resolve(kernels)
        self._compiled = self.kernels == 'compiled'
        self.payload = payload if payload is not None and soil.params.density > 0 else None
        self.density = soil.params.density if self.payload is not None else 0.0
        if self.payload is not None:
            self._setup_payload(self.payload)
        if self._compiled:
            n = model.nv
            self._P = _kern.plant_block(model.kernels.chain, soil, dt=dt,
                                        rk4=integrator == 'rk4',
                                        swing=-1 if self._swing is None else self._swing,
                                        payload=self._payload_block())
            self._S = _kern.block('PlantS')
            view = lambda key: _kern.field(self._S, 'PlantS', key)  # noqa: E731
            self._xq, self._xv, self._xtau = view('q')[:n], view('v')[:n], view('tau')[:n]
            self._xdis, self._xF = view('tau_dis')[:n], view('F')
            self._xvd, self._xheld, self._xvalid = view('v_d'), view('held'), view('load_valid')
            self._xdug, self._xdumped = view('dug'), view('dumped')
            self._ivd = _kern.offset('PlantS', 'v_d')
            self._slices = tuple(slice(_kern.offset('PlantS', key),
                                       _kern.offset('PlantS', key) + m)
                                 for key, m in (('q', n), ('v', n), ('tau', n),
                                                ('tau_dis', n), ('F', 3), ('tau_pay', n)))
            self._bad_input = _kern.kernel_input_error()
        self.reset(np.zeros(model.nv))

    # -- payload -------------------------------------------------------------------------
    def _setup_payload(self, payload: PayloadParams) -> None:
        """The Pinocchio side of the payload: the bucket link, the phi joints, and two
        copies of the model (with the payload on the bucket; with only the payload)."""
        model = self.model
        frame = model.model.frames[model.tip_frame_id]
        self._pay_jid = frame.parentJoint if hasattr(frame, 'parentJoint') else frame.parent
        self._phi_idx = list(model.planar_indices)
        self._pay_com = np.array(payload.com, dtype=float)
        self._pay_unit = payload.unit_inertia()
        self._s_hold = math.sin(payload.hold_elevation)
        self._s_empty = math.sin(payload.empty_elevation)
        if self.kernels == 'pinocchio':
            self._pin = model.model.copy()
            self._pin_data = self._pin.createData()
            self._bucket_inertia = model.model.inertias[self._pay_jid].copy()
            self._pin_pay = model.model.copy()
            for j in range(1, self._pin_pay.njoints):
                self._pin_pay.inertias[j] = pin.Inertia.Zero()
            self._pin_pay.armature[:] = 0.0
            self._pin_pay_data = self._pin_pay.createData()

    def _payload_block(self) -> dict | None:
        """C struct Payload of the compiled plant (None: no payload)."""
        if self.payload is None:
            return None
        phi_w = np.zeros(self.model.nv)
        phi_w[self._phi_idx] = 1.0
        return {'density': self.density, 'link': self._pay_jid - 1, 'lever': self._pay_com,
                'Iunit': self._pay_unit, 'phi_w': phi_w, 's_hold': self._s_hold,
                's_empty': self._s_empty}

    def payload_inertia(self, mass: float) -> pin.Inertia:
        """The payload of ``mass`` kg as a Pinocchio inertia in the bucket joint's frame."""
        return pin.Inertia(float(mass), self._pay_com, float(mass) * self._pay_unit)

    def _mass_of(self, v_d: float) -> float:
        return self.density * v_d if self.density > 0.0 and v_d > 0.0 else 0.0

    def _fd(self, q: Array, v: Array, tau: Array, v_d: float) -> Array:
        """ABA with the payload of ``v_d`` on the bucket (Pinocchio path)."""
        m = self._mass_of(v_d) if self.payload is not None else 0.0
        if m == 0.0:
            return self.model.forward_dynamics(q, v, tau)
        self._pin.inertias[self._pay_jid] = self._bucket_inertia + self.payload_inertia(m)
        return pin.aba(self._pin, self._pin_data, q, v, tau)

    def payload_torque(self, q: Array, v: Array, a: Array, v_d: float) -> Array:
        """Torque the joints supply for the payload of ``v_d`` alone at (q, v, a) [N m]."""
        q, v, a = (np.ascontiguousarray(x, dtype=float) for x in (q, v, a))
        if self._compiled:
            out = np.empty(self.model.nv)
            _kern._k.payload_torque(self._P, q, v, float(v_d), a, out)
            return out
        m = self._mass_of(v_d) if self.payload is not None else 0.0
        if m == 0.0:
            return np.zeros(self.model.nv)
        self._pin_pay.inertias[self._pay_jid] = self.payload_inertia(m)
        return pin.rnea(self._pin_pay, self._pin_pay_data, q, v, a).copy()

    def acceleration(self, q: Array, v: Array, v_d: float, tau: Array) -> Array:
        """q̈ at a state with ``v_d`` of soil, under ``tau``: the soil load and the payload
        included, as every integration stage computes it [rad/s²]."""
        q, v, tau = (np.ascontiguousarray(x, dtype=float) for x in (q, v, tau))
        if self._compiled:
            out = np.empty(self.model.nv)
            _kern._k.plant_accel(self._P, q, v, float(v_d), tau, out)
            return out
        return np.array(self._accel(q.tolist(), v.tolist(), float(v_d), tau,
                                    tau.tolist())[0])

    def capacity(self, q: Array) -> float:
        """Soil the bucket holds out of the ground at joint angles ``q`` [m³]."""
        phi = 0.0
        for i in self._phi_idx:
            phi += float(q[i])
        x = (-math.cos(phi) - self._s_empty) / (self._s_hold - self._s_empty)
        frac = 1.0 if x >= 1.0 else (0.0 if x <= 0.0 else x * x * (3.0 - 2.0 * x))
        return self.soil.params.bucket_volume * frac

    def _tip_depth(self, q: list[float]) -> float:
        """Depth of the tip below the ground (<= 0: out of it) [m]."""
        if self._planar:
            x, z = self.model.planar_tip_state(q, [0.0] * len(q))[:2]
        else:
            ex, ey = ((1.0, 0.0) if self._swing is None
                      else (math.cos(q[self._swing]), math.sin(q[self._swing])))
            px, py, z = self.model.tip_position(np.array(q)).tolist()
            x = px * ex + py * ey
        return self.soil.ground_height(x) - z

    def _release(self) -> None:
        """Out of the ground, what exceeds the capacity at the current tilt falls out."""
        if self.payload is None or not self._v_d > 0.0:
            return
        q = self._q.tolist()
        if self._tip_depth(q) > 0.0:
            return
        cap = self.capacity(q)
        if self._v_d > cap:
            self._dumped += self._v_d - cap
            self._v_d = cap

    @property
    def payload_mass(self) -> float:
        """Mass of the soil in the bucket [kg] (0 without a payload)."""
        return self._mass_of(self.v_d)

    @property
    def dug(self) -> float:
        """Soil volume swept into the bucket so far [m³]."""
        return float(self._xdug[0]) if self._compiled else self._dug

    @property
    def dumped(self) -> float:
        """Soil volume fallen out of the bucket so far [m³]."""
        return float(self._xdumped[0]) if self._compiled else self._dumped

    # -- state ---------------------------------------------------------------------------
    # One set of attributes for both paths; the compiled one keeps them in its state block.
    @property
    def q(self) -> Array:
        """Joint angles [rad] (a copy on the compiled path)."""
        return self._xq.copy() if self._compiled else self._q

    @q.setter
    def q(self, value: Array) -> None:
        if self._compiled:
            self._xq[:] = value
            self._xvalid[0] = 0.0
        else:
            self._q = np.array(value, dtype=float)
            self._load = None
            self._tau_pay = None

    @property
    def v(self) -> Array:
        """Joint rates [rad/s]."""
        return self._xv.copy() if self._compiled else self._v

    @v.setter
    def v(self, value: Array) -> None:
        if self._compiled:
            self._xv[:] = value
            self._xvalid[0] = 0.0
        else:
            self._v = np.array(value, dtype=float)
            self._load = None
            self._tau_pay = None

    @property
    def v_d(self) -> float:
        """Soil in the bucket [m³]."""
        return float(self._xvd[0]) if self._compiled else self._v_d

    @v_d.setter
    def v_d(self, value: float) -> None:
        if self._compiled:
            self._xvd[0] = value
            self._xvalid[0] = 0.0
        else:
            self._v_d = float(value)
            self._load = None
            self._tau_pay = None

    @property
    def tau(self) -> Array:
        """Torque applied over the last step [N m]."""
        return self._xtau.copy() if self._compiled else self._tau

    @property
    def held(self) -> bool:
        """The last step was a hydraulic hold."""
        return bool(self._xheld[0]) if self._compiled else self._held

    def reset(self, q0: Array, v0: Array | None = None) -> None:
        """Start at rest (or at ``v0``) at ``q0``, empty bucket, t = 0."""
        n = self.model.nv
        q = np.array(q0, dtype=float)
        v = np.zeros(n) if v0 is None else np.array(v0, dtype=float)
        if q.shape != (n,) or v.shape != (n,):
            raise InputError(f'plant needs q and v of {n} values')
        self.t_ns = 0
        self.rng = np.random.default_rng(self.seed)
        self._load: tuple[Array, Array, float] | None = None
        self._zero_torque = np.zeros(n)
        self._zero_force = np.zeros(3)
        if self._compiled:
            self._S[:] = 0.0
            self._xq[:], self._xv[:] = q, v
            return
        self._q, self._v, self._v_d = q, v, 0.0
        self._tau = np.zeros(n)
        self._held = False
        self._dug = self._dumped = 0.0
        self._tau_pay: Array | None = None

    # -- load ----------------------------------------------------------------------------
    def _tip_load(self, q: list[float], v: list[float], v_d: float
                  ) -> tuple[list[float], tuple[float, float, float], float] | None:
        """Load at a state given as float lists: tau_dis, F_L, fill; None out of the ground.

        ``tau_dis = Jᵀ F_L`` with ``F_L = (F_x e_x, F_x e_y, F_z)``, ``e`` the swing
        direction: only the in-plane rows of J (∂x/∂q, ∂z/∂q along the swing plane) enter.
        """
        if self._swing is None:
            ex, ey = 1.0, 0.0
        else:
            s = q[self._swing]
            ex, ey = math.cos(s), math.sin(s)
        soil = self.soil
        if self._planar:
            x, z, xd, zd, jx, jz = self.model.planar_tip_state(q, v)
            h = soil.ground_height(x) - z
            if h <= 0.0:
                return None
        else:
            qa = np.array(q)
            px, py, z = self.model.tip_position(qa).tolist()
            x = px * ex + py * ey
            h = soil.ground_height(x) - z
            if h <= 0.0:
                return None
            J = self.model.tip_jacobian(qa)
            vx, vy, zd = J.dot(np.array(v)).tolist()
            xd = vx * ex + vy * ey
            jx = (J[0] * ex + J[1] * ey).tolist()
            jz = J[2].tolist()
        Fx, Fz, _, fill = soil.load_at_depth(h, xd, zd, v_d)
        return ([Fx * a + Fz * b for a, b in zip(jx, jz)], (Fx * ex, Fx * ey, Fz), fill)

    def load(self, q: Array, v: Array, v_d: float) -> tuple[Array, Array, float]:
        """Loading torque tau_dis (n,), load F_L (3,) [N] and filling rate [m³/s]."""
        if self._compiled:
            tau_dis, F = np.empty(self.model.nv), np.empty(3)
            fill = _kern._k.plant_load(self._P, np.ascontiguousarray(q, dtype=float),
                                       np.ascontiguousarray(v, dtype=float), float(v_d),
                                       tau_dis, F)
            if fill is None:
                return self._zero_torque, self._zero_force, 0.0
            return tau_dis, F, fill
        out = self._tip_load(np.asarray(q, dtype=float).tolist(),
                             np.asarray(v, dtype=float).tolist(), v_d)
        if out is None:
            return self._zero_torque, self._zero_force, 0.0
        tau_dis, F, fill = out
        return np.array(tau_dis), np.array(F), fill

    def _current_payload_torque(self, tau_dis: Array) -> Array:
        """The payload's torque at the current state and the acceleration the applied
        torque gives it (none in hydraulic hold), computed once per step."""
        if self._tau_pay is None:
            a = np.zeros(self.model.nv)
            if self._mass_of(self._v_d) > 0.0 and not self._held:
                try:
                    a = self._fd(self._q, self._v, self._tau - tau_dis, self._v_d)
                except (RuntimeError, ValueError):
                    a = np.zeros(self.model.nv)
            self._tau_pay = self.payload_torque(self._q, self._v, a, self._v_d)
        return self._tau_pay

    def _current_load(self) -> tuple[Array, Array, float]:
        """Load at the current state, computed once per step (measure and RK4 share it)."""
        if self._load is None:
            self._load = self.load(self._q, self._v, self._v_d)
        return self._load

    def _accel(self, q: list[float], v: list[float], v_d: float, tau: Array,
               tau_list: list[float]) -> tuple[list[float], float]:
        """q̈ (list) by ABA and the filling rate at a state given as float lists."""
        out = self._tip_load(q, v, v_d)
        if out is None:
            tau_net, fill = tau, 0.0  # tau - 0, exactly
        else:
            tau_net = np.array([t - d for t, d in zip(tau_list, out[0])])
            fill = out[2]
        return self._fd(np.array(q), np.array(v), tau_net, v_d).tolist(), fill

    # -- stepping ------------------------------------------------------------------------
    def step(self, tau: Array) -> None:
        """Advance one step with ``tau`` held [N m]."""
        if self._compiled:
            try:
                _kern._k.plant_step(self._P, self._S, tau)
            except self._bad_input:
                tau = np.ascontiguousarray(tau, dtype=float)
                if tau.shape != (self.model.nv,):
                    raise InputError(f'plant needs {self.model.nv} torques, got '
                                     f'{tau.shape}') from None
                _kern._k.plant_step(self._P, self._S, tau)
            self.t_ns += self.dt_ns
            return
        tau = np.array(tau, dtype=float)
        h, vd = self.dt, self._v_d
        tau_dis, _, f1 = self._current_load()
        a1 = self._fd(self._q, self._v, tau - tau_dis, vd).tolist()
        q, v = self._q.tolist(), self._v.tolist()
        if self.integrator == 'semi_implicit':
            v_new = [b + h * a for b, a in zip(v, a1)]
            q_new = [p + h * b for p, b in zip(q, v_new)]
            vd_new = vd + h * f1
        else:
            tl = tau.tolist()
            hh = 0.5 * h
            q2 = [p + hh * b for p, b in zip(q, v)]
            v2 = [b + hh * a for b, a in zip(v, a1)]
            a2, f2 = self._accel(q2, v2, vd + hh * f1, tau, tl)
            q3 = [p + hh * b for p, b in zip(q, v2)]
            v3 = [b + hh * a for b, a in zip(v, a2)]
            a3, f3 = self._accel(q3, v3, vd + hh * f2, tau, tl)
            q4 = [p + h * b for p, b in zip(q, v3)]
            v4 = [b + h * a for b, a in zip(v, a3)]
            a4, f4 = self._accel(q4, v4, vd + h * f3, tau, tl)
            h6 = h / 6.0
            q_new = [p + h6 * (b1 + b4 + 2.0 * (b2 + b3))
                     for p, b1, b2, b3, b4 in zip(q, v, v2, v3, v4)]
            v_new = [b + h6 * (c1 + c4 + 2.0 * (c2 + c3))
                     for b, c1, c2, c3, c4 in zip(v, a1, a2, a3, a4)]
            vd_new = vd + h6 * (f1 + f4 + 2.0 * (f2 + f3))
        self._q, self._v = np.array(q_new), np.array(v_new)
        vd_new = min(vd_new, self.soil.params.bucket_volume)
        self._dug += vd_new - vd
        self._v_d = vd_new
        self._tau = tau
        self._held = False
        self._load = None
        self._tau_pay = None
        self._release()
        self.t_ns += self.dt_ns

    def step_n(self, tau: Array, n: int) -> None:
        """``n`` steps with ``tau`` held: the same numbers as ``n`` calls of :meth:`step`
        (a late realtime tick catches up in one call)."""
        if n <= 0:
            return
        if self._compiled:
            tau = np.ascontiguousarray(tau, dtype=float)
            if tau.shape != (self.model.nv,):
                raise InputError(f'plant needs {self.model.nv} torques, got {tau.shape}')
            _kern._k.plant_step_n(self._P, self._S, tau, int(n))
            self.t_ns += int(n) * self.dt_ns
            return
        for _ in range(int(n)):
            self.step(tau)

    def hold(self) -> None:
        """Hydraulic hold for one step: joints locked where they are, no torque applied."""
        if self._compiled:
            _kern._k.plant_hold(self._P, self._S)
        else:
            self._v = np.zeros_like(self._v)
            self._tau = np.zeros_like(self._tau)
            self._load = None
            self._tau_pay = None
            self._held = True
        self.t_ns += self.dt_ns

    def measure(self) -> Measurement:
        """Sensor reading at the current time, with the true load for logging."""
        if self._compiled:
            _kern._k.plant_update_load(self._P, self._S)
            x = self._S.copy()  # one copy; the reading's arrays are views of it
            sq, sv, stau, sdis, sF, spay = self._slices
            ivd = self._ivd
            q, v = x[sq], x[sv]
            dis = x[sdis] + x[spay] if self.payload is not None else x[sdis]
            if self.position_noise > 0.0:
                q = q + self.rng.normal(0.0, self.position_noise, q.shape)
            if self.velocity_noise > 0.0:
                v = v + self.rng.normal(0.0, self.velocity_noise, v.shape)
            return Measurement(self.t_ns, q, v, x[stau], dis, x[sF],
                               self._mass_of(float(x[ivd])))
        tau_dis, F, _ = self._current_load()
        if self.payload is not None:
            tau_dis = tau_dis + self._current_payload_torque(tau_dis)
        q = (self._q + self.rng.normal(0.0, self.position_noise, self._q.shape)
             if self.position_noise > 0.0 else self._q.copy())
        v = (self._v + self.rng.normal(0.0, self.velocity_noise, self._v.shape)
             if self.velocity_noise > 0.0 else self._v.copy())
        return Measurement(self.t_ns, q, v, self._tau.copy(), tau_dis, F,
                           self._mass_of(self._v_d))
