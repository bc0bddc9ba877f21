"""Hydraulic actuation of the arm: cylinders, swing motor, proportional valves, supply.

Symbols (SI units; pressures are gauge pressures [Pa])
-----------------------------------------------------
Per actuator ``i`` on joint ``j`` (boom, stick, bucket: a cylinder; swing: a motor):

``l`` cylinder length pin to pin [m], ``η = ∂l/∂q`` its lever arm [m/rad], ``l̇ = η v``;
``A_A``, ``A_B`` the cap and annulus (rod side) areas [m²]; ``p_A``, ``p_B`` the chamber
pressures; ``x_v`` the spool position (-1..1, normalized to full opening), ``u`` the valve
command (the same scale); ``p_S`` supply, ``p_T`` tank pressure; ``β`` the effective bulk
modulus [Pa]; ``ρ`` the oil density [kg/m³].

Cylinder kinematics
-------------------
``l(q)² = c0 + c1 cos q + c2 sin q``, ``η(q) = (c2 cos q - c1 sin q) / (2 l)`` from the two
pins (:mod:`.cylinder_pins` derives ``c0, c1, c2`` from the Pinocchio model), piston
position ``x = l - l_min``, stroke ``s`` (the joint limits are its ends).

Forces, torques
---------------
``F = A_A p_A - A_B p_B - F_f(l̇)``, ``τ_j = η F`` (paper eq. 1's ``tau``), with
Stribeck and viscous friction smoothed through zero::

    F_f(w) = [F_c + (F_s - F_c) exp(-(w / v_s)²)] tanh(w / v_t) + b w

The swing motor is the same with ``l = q``, ``η = 1``, ``A_A = A_B = D`` the displacement
per radian [m³/rad] (``τ = D (p_A - p_B) - T_f(v)``, Coulomb and viscous), and volumes that
do not change.

Chamber pressures
-----------------
``V_A = V_A0 + A_A x``, ``V_B = V_B0 + A_B (s - x)``, dead volumes
``V_0 = f_dead A s + V_hose``::

    ṗ_A = β / V_A (Q_A - A_A l̇ - Q_L - Q_R(p_A) + Q_M(p_A))
    ṗ_B = β / V_B (Q_B + A_B l̇ + Q_L - Q_R(p_B) + Q_M(p_B))

with internal leakage ``Q_L = C_L (p_A - p_B)``, a port relief valve on every chamber
``Q_R(p) = K_R max(0, p - p_R)`` (``K_R = Q_R,rated / Δp_override``: the pressure over the
cracking pressure ``p_R`` at rated relief flow, so a closed valve under load settles at
``p_R + Q / K_R``, never beyond ``p_R + Δp_override`` while ``Q`` stays below rated) and
an anti-cavitation check valve ``Q_M(p) = K_R max(0, p_T - p)`` from the tank.

Valve and supply
----------------
A critically centred 4/3 proportional valve: the deadband (spool overlap), the orifice law
with laminar smoothing and the load-sensing supply are in :mod:`.valves`.

Spool: ``τ_v ẋ_v = sat(u) - x_v`` (first order) or
``ẍ_v = ω_v² (sat(u) - x_v) - 2 ζ_v ω_v ẋ_v`` (second order), ``sat`` to [-1, 1].

Flat layout (for the compiled port)
-----------------------------------
:meth:`HydraulicModel.pack` gives the parameters as one float64 block: :data:`GLOBAL_FIELDS`
then, per actuator, :data:`ACTUATOR_FIELDS`.  The plant's hydraulic state is the float64
block ``[p_A (m), p_B (m), x_v (m), ẋ_v (m)]`` after the rigid body's ``[q, v, v_d]``
(:data:`STATE_FIELDS`).  Everything else (pressure sensors, the controller) reads these;
the compiled kernels (:mod:`.kernels`, docs/kernels.md) take the block as it is.

Pressure transducers: :mod:`.pressure_sensors`; the energy of a run: :mod:`.hydraulic_energy`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from .cylinder_pins import RANGE_SAMPLES, length_and_lever, pin_coefficients, \
    pins_length_range
from .valves import deadband, load_sensing_supply, orifice

Array = NDArray[np.float64]

#: Joints driven by a cylinder, in the order of the per-cylinder parameters.
CYLINDER_JOINTS = ('boom', 'stick', 'bucket')
#: Joint driven by the hydraulic motor.
MOTOR_JOINT = 'swing'
#: Actuator kinds in the packed block.
CYLINDER, MOTOR = 0.0, 1.0
#: A lever arm below this over the joints' planned travel is a dead centre [m].
MIN_LEVER = 0.01
#: Pressure of the chamber that carries no load when a plant starts at rest, above tank
#: [Pa] (the valves closed on a precharged circuit).
HOLD_PRECHARGE = 1.0e6
#: At most this many RK4 substeps per plant step (the parameter table's bound, the
#: kernels' SUBSTEPS_MAX).
SUBSTEPS_MAX = 10000
#: Adaptive substeps: the stiffest rate a step can reach times its substep, at most (RK4 is
#: stable to 2.78 on the real axis and 2.83 on the imaginary one; 1 keeps it accurate).
STIFFNESS_STEP = 1.0
#: Adaptive substeps: each joint's effective inertia is bounded below by this share of the
#: least of this many seeded configurations over the joint ranges (a payload only adds
#: inertia).
INERTIA_SAMPLES, INERTIA_SHARE = 256, 0.5


@dataclass(frozen=True)
class HydraulicParams:
    """The ``hydraulics.*`` parameters (validated by the parameter table; docs/hydraulics.md
    gives every value's source).

    Per-cylinder tuples are in :data:`CYLINDER_JOINTS` order (boom, stick, bucket); pins are
    ``(a_x, a_z, b_x, b_z)``: pin a in the parent link's frame, pin b in the child link's,
    in the arm's plane (y = 0) [m].
    """

    bore: tuple[float, ...] = (0.050, 0.040, 0.040)
    rod: tuple[float, ...] = (0.028, 0.022, 0.022)
    boom_pins: tuple[float, ...] = (0.25, 0.62, 0.45, -0.04)
    stick_pins: tuple[float, ...] = (0.85, 0.14, -0.12, 0.08)
    bucket_pins: tuple[float, ...] = (0.12, 0.15, -0.08, 0.07)
    dead_volume_fraction: float = 0.005
    hose_volume: float = 7.9e-5
    bulk_modulus: float = 1.0e9
    oil_density: float = 850.0
    supply: str = 'constant'
    supply_pressure: float = 16.0e6
    load_sensing_margin: float = 2.0e6
    tank_pressure: float = 0.1e6
    relief_pressure: float = 20.0e6
    relief_override: float = 0.5e6
    relief_flow: float = 1.6667e-4
    discharge_coefficient: float = 0.62
    valve_area: tuple[float, ...] = (7.41e-6, 4.74e-6, 4.74e-6)
    laminar_pressure: float = 2.0e5
    valve_model: str = 'first_order'
    valve_time_constant: float = 4.5e-3
    valve_frequency: float = 80.0
    valve_damping: float = 0.7
    deadband: float = 0.0
    leakage: float = 0.0
    coulomb_friction: tuple[float, ...] = (110.0, 90.0, 90.0)
    static_friction: tuple[float, ...] = (150.0, 120.0, 120.0)
    stribeck_velocity: float = 0.005
    viscous_friction: tuple[float, ...] = (300.0, 250.0, 250.0)
    coulomb_smoothing: float = 5.0e-4
    swing_displacement: float = 2.7e-5
    swing_volume: float = 1.6e-4
    swing_valve_area: float = 1.185e-6
    swing_coulomb_friction: float = 8.0
    swing_viscous_friction: float = 10.0
    swing_coulomb_smoothing: float = 5.0e-3
    pressure_noise: float = 0.0
    pressure_offset: float = 0.0
    pressure_quantization: float = 0.0
    pressure_full_scale: float = 25.0e6
    substeps: int = 0
    substep_factor: int = 1
    force_gain: float = 300.0
    deadband_compensation: bool = True
    nominal_friction_scale: float = 1.0

    def pins(self, joint: str) -> tuple[float, ...]:
        """The pins of the cylinder on ``joint``."""
        return getattr(self, f'{joint}_pins')

    def replace(self, **changes: Any) -> HydraulicParams:
        """A copy with some values changed (not validated: tests, sweeps of the model)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return HydraulicParams(**values)


# -- the model --------------------------------------------------------------------------
#: Global parameter block, in order (the C struct of a later port).
GLOBAL_FIELDS = ('n_act', 'beta', 'p_tank', 'p_supply', 'load_sensing', 'ls_margin',
                 'p_relief', 'k_relief', 'p_laminar2', 'deadband', 'spool_order', 'tau_v',
                 'omega_v', 'zeta_v', 'leakage')
#: Per-actuator parameter block, in order.
ACTUATOR_FIELDS = ('kind', 'joint', 'c0', 'c1', 'c2', 'l_min', 'stroke', 'area_a', 'area_b',
                   'vol_a0', 'vol_b0', 'vgain_a', 'vgain_b', 'k_valve', 'f_coulomb',
                   'f_static', 'v_stribeck', 'viscous', 'v_smooth')
#: The plant's state after the rigid body's q (n), v (n), v_d (1): m values each.
STATE_FIELDS = ('p_a', 'p_b', 'x_v', 'xd_v')


@dataclass(frozen=True)
class Actuator:
    """One actuator's constants (:data:`ACTUATOR_FIELDS`; see the module docstring)."""

    kind: float
    joint: int
    c0: float
    c1: float
    c2: float
    l_min: float
    stroke: float
    area_a: float
    area_b: float
    vol_a0: float
    vol_b0: float
    vgain_a: float
    vgain_b: float
    k_valve: float
    f_coulomb: float
    f_static: float
    v_stribeck: float
    viscous: float
    v_smooth: float
    name: str = field(default='', compare=False)

    @property
    def is_motor(self) -> bool:
        return self.kind == MOTOR

    def length_lever(self, q: float) -> tuple[float, float]:
        """``(l, η)`` at joint angle ``q`` (the motor: ``(q, 1)``)."""
        if self.kind == MOTOR:
            return q, 1.0
        return length_and_lever((self.c0, self.c1, self.c2), q)

    def curvature(self, q: float) -> float:
        """``∂η/∂q = ∂²l/∂q²`` [m/rad²] (0 for the motor):
        ``(-c1 cos q - c2 sin q - 2 η²) / (2 l)``."""
        if self.kind == MOTOR:
            return 0.0
        l, e = self.length_lever(q)
        return (-self.c1 * math.cos(q) - self.c2 * math.sin(q) - 2.0 * e * e) / (2.0 * l)

    def volumes(self, l: float) -> tuple[float, float]:
        """Chamber volumes ``(V_A, V_B)`` [m³] at length ``l``."""
        x = l - self.l_min
        return self.vol_a0 + self.vgain_a * x, self.vol_b0 + self.vgain_b * (self.stroke - x)

    def friction(self, w: float, scale: float = 1.0) -> float:
        """Friction force [N] (torque [N m] for the motor) at rod speed ``w`` [m/s]."""
        e = w / self.v_stribeck
        f = (self.f_coulomb + (self.f_static - self.f_coulomb) * math.exp(-e * e)) \
            * math.tanh(w / self.v_smooth) + self.viscous * w
        return scale * f


class HydraulicModel:
    """The actuators of a :class:`~.backhoe.BackhoeModel`'s joints, with the shared circuit.

    Parameters
    ----------
    params : HydraulicParams
    model : BackhoeModel
        The model whose joints the actuators drive (every joint needs one: boom, stick and
        bucket take a cylinder, the swing the motor); its Pinocchio model gives the frames.

    Attributes
    ----------
    actuators : tuple of Actuator
        One per joint, in joint order (``actuators[i].joint == i``).
    """

    STIFFNESS_STEP = STIFFNESS_STEP  # read by kernels.hydraulic_plant_block

    def __init__(self, params: HydraulicParams, model: Any) -> None:
        self.params = params
        p = params
        pm = model.model
        self._lower, self._upper = np.asarray(model.lower), np.asarray(model.upper)
        self._model = model
        self._kernels = None
        self._inertia_floor: Array | None = None
        names = tuple(model.joint_names)
        self.joint_names = names
        self.n = len(names)
        sqrt2rho = math.sqrt(2.0 / p.oil_density)
        acts = []
        for i, name in enumerate(names):
            if name == MOTOR_JOINT:
                acts.append(Actuator(
                    kind=MOTOR, joint=i, c0=0.0, c1=0.0, c2=0.0, l_min=0.0, stroke=0.0,
                    area_a=p.swing_displacement, area_b=p.swing_displacement,
                    vol_a0=p.swing_volume, vol_b0=p.swing_volume, vgain_a=0.0, vgain_b=0.0,
                    k_valve=p.discharge_coefficient * p.swing_valve_area * sqrt2rho,
                    f_coulomb=p.swing_coulomb_friction, f_static=p.swing_coulomb_friction,
                    v_stribeck=1.0, viscous=p.swing_viscous_friction,
                    v_smooth=p.swing_coulomb_smoothing, name=name))
                continue
            if name not in CYLINDER_JOINTS:
                raise ConfigError(f'actuation hydraulic drives {", ".join(CYLINDER_JOINTS)} '
                                  f'and {MOTOR_JOINT}; joint {name!r} has no actuator')
            k = CYLINDER_JOINTS.index(name)
            c = pin_coefficients(pm, name, p.pins(name))
            lo, hi = float(model.lower[i]), float(model.upper[i])
            l_min, l_max = pins_length_range(pm, name, p.pins(name), lo, hi)
            if not l_min >= 0.01:
                raise ConfigError(f'hydraulics.{name}_pins give the {name} cylinder no '
                                  f'positive length over its joint range ({l_min:.4f} m)')
            stroke = l_max - l_min
            area_a = math.pi / 4.0 * p.bore[k] ** 2
            area_b = area_a - math.pi / 4.0 * p.rod[k] ** 2
            acts.append(Actuator(
                kind=CYLINDER, joint=i, c0=c[0], c1=c[1], c2=c[2], l_min=l_min,
                stroke=stroke, area_a=area_a, area_b=area_b,
                vol_a0=p.dead_volume_fraction * area_a * stroke + p.hose_volume,
                vol_b0=p.dead_volume_fraction * area_b * stroke + p.hose_volume,
                vgain_a=area_a, vgain_b=area_b,
                k_valve=p.discharge_coefficient * p.valve_area[k] * sqrt2rho,
                f_coulomb=p.coulomb_friction[k], f_static=p.static_friction[k],
                v_stribeck=p.stribeck_velocity, viscous=p.viscous_friction[k],
                v_smooth=p.coulomb_smoothing, name=name))
        self.actuators: tuple[Actuator, ...] = tuple(acts)
        self.beta = p.bulk_modulus
        self.p_tank = p.tank_pressure
        self.p_supply = p.supply_pressure
        self.load_sensing = p.supply == 'load_sensing'
        self.ls_margin = p.load_sensing_margin
        self.p_relief = p.relief_pressure
        self.k_relief = p.relief_flow / p.relief_override
        self.p_laminar2 = p.laminar_pressure ** 2
        self.deadband = p.deadband
        self.second_order = p.valve_model == 'second_order'
        self.tau_v = p.valve_time_constant
        self.omega_v = 2.0 * math.pi * p.valve_frequency
        self.zeta_v = p.valve_damping
        #: the spool's lag at low frequency [s]: τ_v, or 2 ζ_v / ω_v (second order)
        self.spool_lag = 2.0 * self.zeta_v / self.omega_v if self.second_order else self.tau_v
        self.leakage = p.leakage
        # the hot loop's constants as one tuple per actuator
        self._rows = tuple((a.kind == MOTOR, a.c0, a.c1, a.c2, a.l_min, a.stroke, a.area_a,
                            a.area_b, a.vol_a0, a.vol_b0, a.vgain_a, a.vgain_b, a.k_valve,
                            a.f_coulomb, a.f_static - a.f_coulomb, 1.0 / a.v_stribeck,
                            a.viscous, 1.0 / a.v_smooth) for a in self.actuators)

    # -- packing -----------------------------------------------------------------------
    @property
    def kernels(self):
        """The compiled counterparts of :meth:`rates` and :meth:`torque`
        (:class:`.kernels.HydraulicKernels`), built on first use and checked against them
        at a few seeded random states (a :class:`ConfigError` beyond 1e-9)."""
        if self._kernels is None:
            from .kernels import HydraulicKernels, check_hydraulics
            kern = HydraulicKernels(self)
            check_hydraulics(kern, self, self._lower, self._upper)
            self._kernels = kern
        return self._kernels

    def pack(self) -> Array:
        """The parameters as one float64 block: :data:`GLOBAL_FIELDS`, then
        :data:`ACTUATOR_FIELDS` per actuator."""
        g = [float(self.n), self.beta, self.p_tank, self.p_supply,
             1.0 if self.load_sensing else 0.0, self.ls_margin, self.p_relief, self.k_relief,
             self.p_laminar2, self.deadband, 2.0 if self.second_order else 1.0, self.tau_v,
             self.omega_v, self.zeta_v, self.leakage]
        rows = [[float(getattr(a, f)) for f in ACTUATOR_FIELDS] for a in self.actuators]
        return np.array(g + [x for r in rows for x in r], dtype=float)

    # -- kinematics --------------------------------------------------------------------
    def lengths_levers(self, q: Sequence[float]) -> tuple[list[float], list[float]]:
        """Lengths ``l`` [m] (angles for the motor) and levers ``η`` [m/rad] at ``q``."""
        out_l, out_e = [], []
        for a in self.actuators:
            l, e = a.length_lever(float(q[a.joint]))
            out_l.append(l)
            out_e.append(e)
        return out_l, out_e

    def levers(self, q: Sequence[float]) -> Array:
        """``η(q)`` per joint [m/rad] (1 for the motor)."""
        return np.array(self.lengths_levers(q)[1])

    def check_travel(self, q_lo: Sequence[float], q_hi: Sequence[float]) -> None:
        """Refuse a planned joint travel ``[q_lo, q_hi]`` (per joint) that takes a cylinder
        through a dead centre (``|η| < MIN_LEVER``): no force there could move the joint."""
        for a in self.actuators:
            if a.is_motor:
                continue
            lo, hi = float(q_lo[a.joint]), float(q_hi[a.joint])
            signs = set()
            worst = math.inf
            for q in np.linspace(lo, hi, RANGE_SAMPLES):
                e = a.length_lever(float(q))[1]
                worst = min(worst, abs(e))
                signs.add(e > 0.0)
            if worst < MIN_LEVER or len(signs) > 1:
                raise ConfigError(
                    f'hydraulics.{a.name}_pins: the {a.name} cylinder\'s lever arm falls to '
                    f'{worst * 1000:.1f} mm within the planned travel [{lo:.3f}, {hi:.3f}] '
                    f'rad (a dead centre; at least {MIN_LEVER * 1000:.0f} mm needed)')

    # -- forces --------------------------------------------------------------------------
    def hydraulic_force(self, p_a: Sequence[float], p_b: Sequence[float]) -> list[float]:
        """``A_A p_A - A_B p_B`` per actuator [N] (N m for the motor)."""
        return [a.area_a * pa - a.area_b * pb for a, pa, pb in zip(self.actuators, p_a, p_b)]

    def torque(self, q: Sequence[float], v: Sequence[float], p_a: Sequence[float],
               p_b: Sequence[float], friction_scale: float = 1.0) -> Array:
        """Joint torques ``η (A_A p_A - A_B p_B - s F_f(η v))`` [N m] (``s`` scales the
        friction model: 1 for the true torque, a nominal scale for an estimate)."""
        out = np.empty(self.n)
        for a, pa, pb in zip(self.actuators, p_a, p_b):
            j = a.joint
            _, e = a.length_lever(float(q[j]))
            w = e * float(v[j])
            out[j] = e * (a.area_a * pa - a.area_b * pb - a.friction(w, friction_scale))
        return out

    def holding_pressures(self, q: Sequence[float], tau: Sequence[float],
                          passive: float | None = None) -> tuple[list[float], list[float]]:
        """Chamber pressures that give the joint torques ``tau`` at rest (no friction), the
        lower of the two at ``passive`` (default :data:`HOLD_PRECHARGE` above tank: a
        chamber left at tank pressure would sit on its anti-cavitation valve's edge)."""
        passive = self.p_tank + HOLD_PRECHARGE if passive is None else passive
        pa, pb = [], []
        for a in self.actuators:
            _, e = a.length_lever(float(q[a.joint]))
            force = float(tau[a.joint]) / e
            p_cap = (force + a.area_b * passive) / a.area_a
            if p_cap >= passive:
                pa.append(p_cap)
                pb.append(passive)
            else:
                pa.append(passive)
                pb.append((a.area_a * passive - force) / a.area_b)
        return pa, pb

    def supply_pressure(self, p_a: Sequence[float], p_b: Sequence[float],
                        x_e: Sequence[float]) -> float:
        """``p_S``: constant, or load sensing (the highest fed chamber plus the margin,
        capped at the supply pressure)."""
        if not self.load_sensing:
            return self.p_supply
        return load_sensing_supply(self.p_supply, self.p_tank, self.ls_margin, p_a, p_b, x_e)

    # -- rates ---------------------------------------------------------------------------
    def rates(self, q: Sequence[float], v: Sequence[float], p_a: Sequence[float],
              p_b: Sequence[float], x_v: Sequence[float], xd_v: Sequence[float],
              u: Sequence[float]):
        """Everything one integration stage needs, on float lists.

        Returns
        -------
        tau : list of n
            Joint torques [N m].
        dp_a, dp_b, dx_v, dxd_v : lists of m
            ``ṗ_A``, ``ṗ_B`` [Pa/s], ``ẋ_v``, ``ẍ_v`` [1/s, 1/s²].
        """
        beta, p_t, p_lam2, d = self.beta, self.p_tank, self.p_laminar2, self.deadband
        k_r, p_r, c_l = self.k_relief, self.p_relief, self.leakage
        n = len(self._rows)
        xe = [deadband(x, d) for x in x_v] if d > 0.0 else [
            1.0 if x > 1.0 else (-1.0 if x < -1.0 else x) for x in x_v]
        p_s = self.supply_pressure(p_a, p_b, xe) if self.load_sensing else self.p_supply
        tau = [0.0] * len(q)
        dp_a, dp_b = [0.0] * n, [0.0] * n
        sqrt, cos, sin, exp, tanh = math.sqrt, math.cos, math.sin, math.exp, math.tanh
        for i, row in enumerate(self._rows):
            (motor, c0, c1, c2, l_min, stroke, aa, ab, va0, vb0, ga, gb, kv, fc, fsc, ivs,
             visc, ivt) = row
            qi, vi = q[i], v[i]
            if motor:
                e, x = 1.0, 0.0
            else:
                cq, sq = cos(qi), sin(qi)
                l = sqrt(c0 + c1 * cq + c2 * sq)
                e = (c2 * cq - c1 * sq) / (2.0 * l)
                x = l - l_min
            w = e * vi
            pa, pb = p_a[i], p_b[i]
            s = w * ivs
            f_fric = (fc + fsc * exp(-s * s)) * tanh(w * ivt) + visc * w
            tau[i] = e * (aa * pa - ab * pb - f_fric)
            xi = xe[i]
            if xi > 0.0:
                dpa = p_s - pa
                dpb = pb - p_t
                qa = kv * xi * dpa / sqrt(sqrt(dpa * dpa + p_lam2))
                qb = -kv * xi * dpb / sqrt(sqrt(dpb * dpb + p_lam2))
            elif xi < 0.0:
                dpa = pa - p_t
                dpb = p_s - pb
                qa = kv * xi * dpa / sqrt(sqrt(dpa * dpa + p_lam2))
                qb = -kv * xi * dpb / sqrt(sqrt(dpb * dpb + p_lam2))
            else:
                qa = qb = 0.0
            ql = c_l * (pa - pb)
            if pa > p_r:
                qa -= k_r * (pa - p_r)
            elif pa < p_t:
                qa += k_r * (p_t - pa)
            if pb > p_r:
                qb -= k_r * (pb - p_r)
            elif pb < p_t:
                qb += k_r * (p_t - pb)
            dp_a[i] = beta / (va0 + ga * x) * (qa - aa * w - ql)
            dp_b[i] = beta / (vb0 + gb * (stroke - x)) * (qb + ab * w + ql)
        if self.second_order:
            om, ze = self.omega_v, self.zeta_v
            om2 = om * om
            dx = list(xd_v)
            dxd = [om2 * ((1.0 if ui > 1.0 else (-1.0 if ui < -1.0 else ui)) - xv)
                   - 2.0 * ze * om * xd for ui, xv, xd in zip(u, x_v, xd_v)]
        else:
            itv = 1.0 / self.tau_v
            dx = [((1.0 if ui > 1.0 else (-1.0 if ui < -1.0 else ui)) - xv) * itv
                  for ui, xv in zip(u, x_v)]
            dxd = [0.0] * n
        return tau, dp_a, dp_b, dx, dxd

    def flows(self, q: Sequence[float], v: Sequence[float], p_a: Sequence[float],
              p_b: Sequence[float], x_v: Sequence[float]) -> dict[str, Array]:
        """Every flow of the circuit at one state [m³/s], per actuator (for continuity and
        energy): ``supply_a``/``supply_b`` (pump into A/B), ``tank_a``/``tank_b`` (A/B to
        tank through the valve), ``relief_a``/``relief_b``, ``makeup_a``/``makeup_b``,
        ``leak`` (A to B), ``piston`` (``l̇`` times the areas: ``A_A l̇``, ``A_B l̇``), and
        ``p_supply`` [Pa]."""
        d, p_t, p_lam2, k_r, p_r = (self.deadband, self.p_tank, self.p_laminar2,
                                    self.k_relief, self.p_relief)
        xe = [deadband(x, d) for x in x_v]
        p_s = self.supply_pressure(p_a, p_b, xe)
        keys = ('supply_a', 'supply_b', 'tank_a', 'tank_b', 'relief_a', 'relief_b',
                'makeup_a', 'makeup_b', 'leak', 'piston_a', 'piston_b', 'ldot')
        out = {k: np.zeros(self.n) for k in keys}
        for i, a in enumerate(self.actuators):
            _, e = a.length_lever(float(q[i]))
            w = e * float(v[i])
            pa, pb, x = float(p_a[i]), float(p_b[i]), xe[i]
            if x > 0.0:
                out['supply_a'][i] = a.k_valve * x * orifice(p_s - pa, p_lam2)
                out['tank_b'][i] = a.k_valve * x * orifice(pb - p_t, p_lam2)
            elif x < 0.0:
                out['tank_a'][i] = -a.k_valve * x * orifice(pa - p_t, p_lam2)
                out['supply_b'][i] = -a.k_valve * x * orifice(p_s - pb, p_lam2)
            out['relief_a'][i] = k_r * max(0.0, pa - p_r)
            out['relief_b'][i] = k_r * max(0.0, pb - p_r)
            out['makeup_a'][i] = k_r * max(0.0, p_t - pa)
            out['makeup_b'][i] = k_r * max(0.0, p_t - pb)
            out['leak'][i] = self.leakage * (pa - pb)
            out['piston_a'][i] = a.area_a * w
            out['piston_b'][i] = a.area_b * w
            out['ldot'][i] = w
        out['p_supply'] = np.array(p_s)
        return out

    # -- stiffness -----------------------------------------------------------------------
    def stiffness(self, q: Sequence[float]) -> Array:
        """Hydraulic joint stiffness with closed valves
        ``k_θ = β η² (A_A²/V_A + A_B²/V_B)`` [N m/rad] per joint."""
        out = np.empty(self.n)
        for a in self.actuators:
            l, e = a.length_lever(float(q[a.joint]))
            va, vb = a.volumes(l)
            out[a.joint] = self.beta * e * e * (a.area_a ** 2 / va + a.area_b ** 2 / vb)
        return out

    def natural_frequencies(self, q: Sequence[float], mass_matrix: Array) -> Array:
        """``ω_h = √(k_θ / m_eff)`` per joint [rad/s], ``m_eff = 1 / (M⁻¹)_jj`` (the joint's
        inertia with the others free), i.e. ``ω_h² = β A² (1/V_A + 1/V_B) / m`` of a
        cylinder reflected to the joint."""
        m_eff = 1.0 / np.diag(np.linalg.inv(np.asarray(mass_matrix)))
        return np.sqrt(self.stiffness(q) / m_eff)

    def stiffest_rate(self) -> float:
        """Largest decay rate of a chamber pressure through its own valve, relief and
        leakage [1/s]: ``β / V_min (k / √p_tr + K_R + C_L)`` over the chambers (the laminar
        slope is the orifice's steepest).  An explicit step ``h`` needs ``rate h`` within
        RK4's stability interval (2.78)."""
        worst = 0.0
        for a in self.actuators:
            v_min = min(a.vol_a0, a.vol_b0)
            slope = a.k_valve / math.sqrt(math.sqrt(self.p_laminar2)) + self.k_relief \
                + self.leakage
            worst = max(worst, self.beta / v_min * slope)
        if self.second_order:
            worst = max(worst, 2.0 * self.zeta_v * self.omega_v)
        else:
            worst = max(worst, 1.0 / self.tau_v)
        return worst

    def substeps(self, dt: float) -> int:
        """Fixed substeps of a plant step ``dt`` (``hydraulics.substeps``), or 0: chosen at
        every step by :meth:`substeps_at` (the default)."""
        return int(self.params.substeps)

    @property
    def inertia_floor(self) -> Array:
        """Per joint a lower bound of its effective inertia ``m_eff = 1 / (M⁻¹)_jj`` (the
        joint's inertia with the others free) over the joint ranges [kg m²]:
        :data:`INERTIA_SHARE` of the least of :data:`INERTIA_SAMPLES` seeded configurations
        of the model the actuators were built on."""
        if self._inertia_floor is None:
            model = self._model
            lo = np.where(np.isfinite(self._lower), self._lower, -math.pi)
            hi = np.where(np.isfinite(self._upper), self._upper, math.pi)
            rng = np.random.default_rng(20260724)
            least = np.full(self.n, np.inf)
            for _ in range(INERTIA_SAMPLES):
                M = np.asarray(model.mass_matrix(rng.uniform(lo, hi)))
                M = np.triu(M) + np.triu(M, 1).T
                least = np.minimum(least, 1.0 / np.diag(np.linalg.inv(M)))
            self._inertia_floor = INERTIA_SHARE * least
        return self._inertia_floor

    def substeps_at(self, dt: float, q: Sequence[float], v: Sequence[float],
                    acc: Sequence[float], p_a: Sequence[float], p_b: Sequence[float],
                    x_v: Sequence[float], xd_v: Sequence[float], u: Sequence[float],
                    dp_a: Sequence[float], dp_b: Sequence[float]) -> int:
        """Substeps of one plant step ``dt`` chosen from its start (``substeps: 0``): the
        least ``N`` with ``ρ dt / N`` at most :data:`STIFFNESS_STEP`, ``ρ`` a bound of the stiffest rate the step can reach, from the
        state, the held command ``u`` and the start's rates (``acc`` the joint
        accelerations, ``dp_a``, ``dp_b`` the pressure rates: RK4's first stage, which does
        not depend on ``N``).  Per actuator, the largest of:

        - each chamber's relaxation through its valve at the widest opening the step can
          reach (``max(|x_v|, |sat u|)``, plus ``|ẋ_v| dt`` for the second-order spool), on
          the laminar slope (the orifice's steepest), its relief or make-up valve where the
          pressure is within ``|ṗ| dt`` of them, and leakage:
          ``β / V (k o / √p_tr + K_R + C_L)``;
        - friction near zero rod speed (``F_s / v_t sech²(w / v_t)`` at the least rod speed
          the step can reach, ``|η v| - |η q̈| dt``, plus the Stribeck and viscous slopes)
          over the joint's :attr:`inertia_floor`;
        - the oil column ``√(β η² (A_A²/V_A + A_B²/V_B) / m)`` on the same inertia;
        - the spool (``1/τ_v``, or ``2 ω_v``: the second-order spool is oscillatory, and its
          RMS figures moved by 1e-3 at ``ω_v`` but ~5e-5 at ``2 ω_v`` when the substep
          halved).

        The compiled plant computes the same bound operation by operation.
        """
        m = self.inertia_floor.tolist()
        beta, p_t, p_r, k_r, c_l = (self.beta, self.p_tank, self.p_relief, self.k_relief,
                                    self.leakage)
        islope = 1.0 / math.sqrt(math.sqrt(self.p_laminar2))
        second = self.second_order
        rate = 2.0 * self.omega_v if second else 1.0 / self.tau_v
        for i, a in enumerate(self.actuators):
            l, e = a.length_lever(float(q[i]))
            va, vb = a.volumes(l)
            ui = float(u[i])
            us = 1.0 if ui > 1.0 else (-1.0 if ui < -1.0 else ui)
            xi = float(x_v[i])
            if second:
                o = max(abs(xi), abs(us)) + abs(float(xd_v[i])) * dt
                o = 1.0 if o > 1.0 else o
            else:
                xs = 1.0 if xi > 1.0 else (-1.0 if xi < -1.0 else xi)
                o = max(abs(xs), abs(us))
            g = a.k_valve * o * islope
            for p, dp, vol in ((float(p_a[i]), float(dp_a[i]), va),
                               (float(p_b[i]), float(dp_b[i]), vb)):
                reach = abs(dp) * dt
                relief = k_r if (p + reach >= p_r or p - reach <= p_t) else 0.0
                r = beta / vol * (g + relief + c_l)
                if r > rate:
                    rate = r
            w = abs(e * float(v[i])) - abs(e * float(acc[i])) * dt
            w = 0.0 if w < 0.0 else w
            t = math.tanh(w / a.v_smooth)
            slope = a.f_static / a.v_smooth * (1.0 - t * t) \
                + (a.f_static - a.f_coulomb) / a.v_stribeck + a.viscous
            r = e * e * slope / m[i]
            if r > rate:
                rate = r
            s2 = beta * e * e * (a.area_a * a.area_a / va + a.area_b * a.area_b / vb) / m[i]
            r = math.sqrt(s2) if s2 > 0.0 else 0.0
            if r > rate:
                rate = r
        x = dt * rate / STIFFNESS_STEP
        return 1 if not x >= 1.0 else (SUBSTEPS_MAX if x >= SUBSTEPS_MAX else math.ceil(x))

    def step_substeps(self, fixed_or_chosen: int) -> int:
        """A step's substeps: its fixed or chosen count times ``hydraulics.substep_factor``,
        at most :data:`SUBSTEPS_MAX`."""
        n = fixed_or_chosen * int(self.params.substep_factor)
        return SUBSTEPS_MAX if n > SUBSTEPS_MAX else n
