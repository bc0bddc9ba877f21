"""The controller's side of hydraulic actuation: the inner force loop, the applied torque
from the measured pressures, and the quasi-static weighing of a commercial system.

Inner loop (docs/hydraulics.md, "Control")
------------------------------------------
The computed-torque law (:mod:`.controller`) stays the outer loop and asks for joint
torques ``τ_d``.  Per actuator the inner loop wants the hydraulic force
``F_d = τ_d / η(q) + F̂_f(η v_d)`` (the joint's share plus the friction the cylinder must
overcome at the reference rod speed) and drives the measured force
``F = A_A p_A - A_B p_B`` to it.  With the chamber equations the force obeys
(leakage and reliefs aside)::

    Ḟ = b±(p) x_e - c(q) l̇,     c = β (A_A² / V_A + A_B² / V_B)
    b+ = β k (A_A g(p_S - p_A) / V_A + A_B g(p_B - p_T) / V_B)      (x_e > 0)
    b- = β k (A_A g(p_A - p_T) / V_A + A_B g(p_S - p_B) / V_B)      (x_e < 0)

so the spool opening ``x = (k_F (F_d - F) + c η v_d) / b±`` makes ``Ḟ = k_F (F_d - F)``
while the spool follows: a force loop of bandwidth ``k_F``.  The term ``x_ff = c η v_d / b``
is the flow feed-forward of the reference velocity (Alleyne & Liu's simplified force
control: velocity compensation plus force-error feedback, research notes [31]); dividing
by ``b``, from the measured pressures, is the valve's inverse flow gain (the square-root
law).  The spool lags its command by ``T_v`` (:attr:`~..model.hydraulics.HydraulicModel.
spool_lag`), which would leave the feed-forward flow late by ``T_v`` times its rate; the
command leads it by ``T_v ẋ_ff``, ``ẋ_ff = c (η a_d + η' v_d²) / b`` from the reference
acceleration (noise-free, unlike a derivative of measured signals).  With
``deadband_compensation`` the opening is mapped through the inverse of the spool overlap
(a smoothed jump, research [21]).  The command is saturated to [-1, 1]; the loop has no
integrator, and the observer's applied torque is the measured one, so a saturated valve
winds nothing up: the observer sees the torque the joint got.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..model import kernels as _kern
from ..model.hydraulics import HydraulicModel
from ..model.valves import orifice

Array = NDArray[np.float64]

#: Width of the smoothed deadband inverse, in spool travel [-].
DEADBAND_EPS = 0.005


def applied_torque(hyd: HydraulicModel, q: Array, v: Array, pressure: Array,
                   friction_scale: float = 1.0) -> Array:
    """Joint torque from measured chamber pressures [N m]:
    ``τ = η(q) (A_A p_A - A_B p_B - s F̂_f(η v))``, ``s`` the friction model's scale.

    The observer given this torque estimates the soil load plus what the cylinder model
    misses (friction error, pressure sensor errors), not the inner loop's tracking error.

    Parameters
    ----------
    q, v : (n,) measured joint angles [rad] and rates [rad/s]
    pressure : (2n,) measured (p_A, p_B) per joint [Pa]
    """
    p = np.asarray(pressure, dtype=float)
    return hyd.torque(q, v, p[0::2], p[1::2], friction_scale)


class ForceLoop:
    """Joint torque command to valve commands (the module docstring's law), and the
    observer's applied torque from the measured pressures (:meth:`applied`).

    Parameters
    ----------
    hyd : HydraulicModel
        The controller's model of the actuators.
    force_gain : float
        ``k_F`` [1/s].
    deadband_compensation : bool
    friction_scale : float
        Scale of the friction model in the feed-forward and the applied torque
        (nominal/true friction).
    kernels : {'compiled', 'pinocchio'}, optional
        The update in C (``force_update``, ``force_applied``), or in Python.

    The gains may be assigned after construction.
    """

    def __init__(self, hyd: HydraulicModel, *, force_gain: float,
                 deadband_compensation: bool = True, friction_scale: float = 1.0,
                 kernels: str | None = None) -> None:
        self.hyd = hyd
        self.kernels = _kern.resolve(kernels)
        self._compiled = self.kernels == 'compiled'
        n = hyd.n
        if self._compiled:
            hyd.kernels  # noqa: B018 - built and checked against the Python model
            self._F = _kern.force_block(hyd, force_gain=force_gain,
                                        deadband_compensation=deadband_compensation,
                                        friction_scale=friction_scale)
            self._FS = _kern.block('ForceS')
            self._xsat = _kern.field(self._FS, 'ForceS', 'saturated')[:n]
            self._xerr = _kern.field(self._FS, 'ForceS', 'force_error')[:n]
            self._zero = np.zeros(n)
            self._bad_input = _kern.kernel_input_error()
        self.force_gain = force_gain
        self.deadband_compensation = deadband_compensation
        self.friction_scale = friction_scale
        self.reset()
        if self._compiled and not getattr(hyd, '_force_loop_checked', False):
            check_force_loop(self)
            hyd._force_loop_checked = True

    def reset(self) -> None:
        """Forget the last sample (of :meth:`applied`) and the last command."""
        n = self.hyd.n
        if self._compiled:
            self._FS[:] = 0.0
        else:
            self._saturated = np.zeros(n, dtype=bool)
            self._force_error = np.zeros(n)
            self._tau_prev: Array | None = None

    def _param(self, key: str, value: float) -> None:
        if self._compiled:
            _kern.field(self._F, 'ForceP', key)[0] = value

    @property
    def force_gain(self) -> float:
        return self._force_gain

    @force_gain.setter
    def force_gain(self, value: float) -> None:
        self._force_gain = float(value)
        self._param('force_gain', self._force_gain)

    @property
    def deadband_compensation(self) -> bool:
        return self._deadband_compensation

    @deadband_compensation.setter
    def deadband_compensation(self, value: bool) -> None:
        self._deadband_compensation = bool(value)
        self._param('deadband_comp', 1.0 if self._deadband_compensation else 0.0)

    @property
    def friction_scale(self) -> float:
        return self._friction_scale

    @friction_scale.setter
    def friction_scale(self, value: float) -> None:
        self._friction_scale = float(value)
        self._param('friction_scale', self._friction_scale)

    @property
    def saturated(self) -> Array:
        """Where the last command was clipped to ±1 (n,) bool."""
        return self._xsat != 0.0 if self._compiled else self._saturated

    @property
    def force_error(self) -> Array:
        """``F_d - F`` of the last update [N], (n,)."""
        return self._xerr.copy() if self._compiled else self._force_error

    def applied(self, q: Array, v: Array, pressure: Array) -> Array:
        """The observer's applied torque [N m]: the torque from the measured pressures
        (:func:`applied_torque`, at :attr:`friction_scale`) averaged over the step as it
        acted over it, ``(τ_p(k-1) + τ_p(k)) / 2`` (the first sample's own)."""
        if self._compiled:
            out = np.empty(self.hyd.n)
            try:
                _kern._k.force_applied(self._F, self._FS, q, v, pressure, out)
            except self._bad_input:
                q, v, pressure = self._inputs(q, v, pressure)
                _kern._k.force_applied(self._F, self._FS, q, v, pressure, out)
            return out
        tau_p = applied_torque(self.hyd, q, v, pressure, self.friction_scale)
        out = tau_p if self._tau_prev is None else 0.5 * (self._tau_prev + tau_p)
        self._tau_prev = tau_p
        return out

    def _inputs(self, q: Array, v: Array, pressure: Array, *more: Array) -> list[Array]:
        """The arguments as float64 arrays of the sizes the loop needs, or InputError."""
        n = self.hyd.n
        try:
            arrays = [np.ascontiguousarray(np.asarray(x, dtype=float).reshape(-1))
                      for x in (q, v, pressure, *more)]
        except (TypeError, ValueError):
            raise InputError('inner loop needs numbers') from None
        if not all(len(x) == (2 * n if i == 2 else n) for i, x in enumerate(arrays)):
            raise InputError(f'inner loop needs {n} values of q, v, the torque and v_d, and '
                             f'{2 * n} pressures')
        return arrays

    def update(self, q: Array, v: Array, pressure: Array, tau_d: Array, v_d: Array,
               a_d: Array | None = None) -> Array:
        """Valve commands (n,) in [-1, 1] for the torque command ``tau_d`` [N m] at the
        measured state and pressures, the reference rates ``v_d`` [rad/s] and (for the
        spool-lag lead; none without) accelerations ``a_d`` [rad/s²].

        Raises
        ------
        InputError
            An input of the wrong size or not finite.
        """
        if self._compiled:
            out = np.empty(self.hyd.n)
            ad = self._zero if a_d is None else a_d
            try:
                _kern._k.force_update(self._F, self._FS, q, v, pressure, tau_d, v_d, ad, out)
            except self._bad_input:
                args = self._inputs(q, v, pressure, tau_d, v_d, ad)
                try:
                    _kern._k.force_update(self._F, self._FS, *args, out)
                except self._bad_input as exc:
                    raise InputError(str(exc)) from None
            return out
        hyd = self.hyd
        n = hyd.n
        try:
            ql, vl, tl, vdl = (np.asarray(x, dtype=float).reshape(-1).tolist()
                               for x in (q, v, tau_d, v_d))
            pl = np.asarray(pressure, dtype=float).reshape(-1).tolist()
        except (TypeError, ValueError):
            raise InputError('inner loop needs numbers') from None
        if not (len(ql) == len(vl) == len(tl) == len(vdl) == n and len(pl) == 2 * n):
            raise InputError(f'inner loop needs {n} values of q, v, the torque and v_d, and '
                             f'{2 * n} pressures')
        adl = [0.0] * n if a_d is None else np.asarray(a_d, dtype=float).reshape(-1).tolist()
        if len(adl) != n:
            raise InputError(f'inner loop needs {n} reference accelerations')
        if not all(map(math.isfinite, ql + vl + tl + vdl + pl + adl)):
            raise InputError('non-finite state, pressure or torque: no valve command')
        pa_all, pb_all = pl[0::2], pl[1::2]
        p_t, lam2, beta, kf = hyd.p_tank, hyd.p_laminar2, hyd.beta, self.force_gain
        lag = hyd.spool_lag
        d = hyd.deadband if self.deadband_compensation else 0.0
        floor = math.sqrt(math.sqrt(lam2))  # g at least that of p_tr: no division by ~0
        rows = []
        for i, a in enumerate(hyd.actuators):
            l, e = a.length_lever(ql[i])
            va, vb = a.volumes(l)
            pa, pb = pa_all[i], pb_all[i]
            w_ref = e * vdl[i]
            f_d = tl[i] / e + a.friction(w_ref, self.friction_scale)
            f = a.area_a * pa - a.area_b * pb
            self._force_error[i] = f_d - f
            c = beta * (a.area_a ** 2 / va + a.area_b ** 2 / vb)
            wd_ref = e * adl[i] + a.curvature(ql[i]) * vdl[i] * vdl[i]
            rows.append((kf * (f_d - f) + c * (w_ref + lag * wd_ref), va, vb, pa, pb))
        # the supply: constant, or (load sensing) the highest chamber about to be fed
        ps = hyd.supply_pressure(pa_all, pb_all, [r[0] for r in rows])
        out = np.empty(n)
        sat = np.zeros(n, dtype=bool)
        for i, (a, (num, va, vb, pa, pb)) in enumerate(zip(hyd.actuators, rows)):
            if num >= 0.0:
                ga, gb = orifice(ps - pa, lam2), orifice(pb - p_t, lam2)
            else:
                ga, gb = orifice(pa - p_t, lam2), orifice(ps - pb, lam2)
            b = beta * a.k_valve * (a.area_a * max(ga, floor) / va
                                    + a.area_b * max(gb, floor) / vb)
            x = num / b
            if d > 0.0:
                x = (1.0 - d) * x + d * math.tanh(x / DEADBAND_EPS)
            if x > 1.0:
                x, sat[i] = 1.0, True
            elif x < -1.0:
                x, sat[i] = -1.0, True
            out[i] = x
        self._saturated = sat
        return out


def random_force_loop_input(hyd: HydraulicModel, lower: Array, upper: Array,
                            rng: np.random.Generator) -> tuple[Array, ...]:
    """``(q, v, pressure, tau_d, v_d, a_d)`` of a force loop update: q within the limits,
    pressures over 0..22 MPa, torques ~ N(0, 300 N m), rates ~ N(0, 1), accelerations
    ~ N(0, 4)."""
    n = hyd.n
    return (rng.uniform(lower, upper), rng.normal(0.0, 1.0, n), rng.uniform(0.0, 22e6, 2 * n),
            rng.normal(0.0, 300.0, n), rng.normal(0.0, 1.0, n), rng.normal(0.0, 2.0, n))


def compare_force_loops(compiled: ForceLoop, reference: ForceLoop, x: tuple[Array, ...]
                        ) -> dict[str, float]:
    """Errors of one update of ``compiled`` against ``reference`` (same model and gains),
    each on its own scale: valve commands, force errors, saturation, applied torque (two
    samples, so the average is compared too)."""
    from ..model.kernels import rel_own
    q, v, p, tau_d, v_d, a_d = x
    u = compiled.update(q, v, p, tau_d, v_d, a_d)
    u_ref = reference.update(q, v, p, tau_d, v_d, a_d)
    compiled.reset()
    reference.reset()
    t = [compiled.applied(q, v, p), compiled.applied(q + 0.01, v, 0.9 * p)]
    t_ref = [reference.applied(q, v, p), reference.applied(q + 0.01, v, 0.9 * p)]
    return {'valve': rel_own(u, u_ref),
            'force_error': rel_own(compiled.force_error, reference.force_error),
            'saturated': float(np.any(compiled.saturated != reference.saturated)),
            'applied': max(rel_own(a, b) for a, b in zip(t, t_ref))}


def check_force_loop(loop: ForceLoop, *, samples: int = 4, seed: int = 20260723,
                     tol: float = 1e-9) -> float:
    """Compare a compiled force loop with the Python one at ``samples`` seeded random inputs
    (a twin on the same model and gains; the tests hold them to 1e-12 at 1,000), leaving it
    reset.  Returns
    the largest error; raises :class:`~..errors.ConfigError` beyond ``tol``."""
    from ..errors import ConfigError
    hyd = loop.hyd
    ref = ForceLoop(hyd, force_gain=loop.force_gain,
                    deadband_compensation=loop.deadband_compensation,
                    friction_scale=loop.friction_scale, kernels='pinocchio')
    rng = np.random.default_rng(seed)
    worst, what = 0.0, ''
    for _ in range(samples):
        x = random_force_loop_input(hyd, hyd._lower, hyd._upper, rng)
        for key, err in compare_force_loops(loop, ref, x).items():
            if not err <= worst:
                worst, what = err, key
    loop.reset()  # as it was built
    if not worst <= tol:
        raise ConfigError(f'compiled force loop disagrees with the Python one ({what}: '
                          f'relative error {worst:.1e}); use kernels: pinocchio and report '
                          'this')
    return worst


class QuasiStaticWeigher:
    """The payload as a commercial weighing system reads it: from the boom's pressures and
    the pose, no dynamics (patent EP0736752A1's principle, research notes [41]).

    The boom cylinder's torque ``η_boom (A_A p_A - A_B p_B)`` minus the empty arm's gravity
    torque at the boom ``Ĝ_boom(q)`` (the nominal model), divided by the boom torque of
    1 kg of payload at rest there (``G1_boom(q)``, the payload's centre in the bucket)::

        m̂ = (η_boom F_boom - Ĝ_boom(q) - b) / G1_boom(q)

    ``b`` is the tare: the mean residual of the empty bucket over a calibration window
    (:meth:`tare`).  Acceleration, velocity and friction all read as payload: what makes it
    a baseline.

    Parameters
    ----------
    model : BackhoeModel
        Nominal model of the empty arm (with its boom joint).
    hyd : HydraulicModel
    payload_model
        :class:`~.payload.PayloadBodyModel`: the 1 kg payload on the arm's kinematics.
    """

    def __init__(self, model, hyd: HydraulicModel, payload_model) -> None:
        if 'boom' not in model.joint_names:
            raise InputError('quasi-static weighing reads the boom')
        self.model = model
        self.hyd = hyd
        self.unit = payload_model
        self.boom = model.joint_names.index('boom')
        self.bias = 0.0

    def residual(self, q: Array, pressure: Array) -> tuple[float, float]:
        """``(η F - Ĝ_boom, G1_boom)`` at one sample [N m]."""
        i = self.boom
        a = self.hyd.actuators[i]
        _, e = a.length_lever(float(q[i]))
        force = a.area_a * float(pressure[2 * i]) - a.area_b * float(pressure[2 * i + 1])
        g = float(self.model.gravity(np.asarray(q, dtype=float))[i])
        g1 = float(self.unit.gravity(np.asarray(q, dtype=float))[i])
        return e * force - g, g1

    def weigh(self, q: Array, pressure: Array) -> float:
        """Payload mass at one sample [kg]."""
        r, g1 = self.residual(q, pressure)
        return (r - self.bias) / g1 if g1 != 0.0 else 0.0

    def tare(self, q: Array, pressure: Array) -> float:
        """Learn the bias from empty-bucket samples (rows); returns it [N m]."""
        self.bias = float(np.mean([self.residual(qk, pk)[0] for qk, pk in zip(q, pressure)]))
        return self.bias

    def weigh_window(self, q: Array, pressure: Array) -> float:
        """Mean weighing over samples (rows) [kg]."""
        return float(np.mean([self.weigh(qk, pk) for qk, pk in zip(q, pressure)]))


def weigh_quasi_static(weigher: QuasiStaticWeigher, windows, t_ns, q: Array,
                       pressure: Array) -> list[dict]:
    """Weigh each window of a run the quasi-static way: the tare window (``kind ==
    'tare'``, if any) sets the bias, then each loaded window's mean reading.

    Parameters
    ----------
    windows : sequence of :class:`~.payload.Weighing`
        The observer's weighing windows (:attr:`~.payload.PayloadEstimator.weighings`),
        so both estimators weigh the same samples.
    t_ns : (N,) sample stamps [ns];  q : (N, n);  pressure : (N, 2n) measured [Pa]

    Returns
    -------
    list of dict
        Per loaded window: ``cycle``, ``start_ns``, ``end_ns``, ``mass`` [kg], and
        ``spread`` (the readings' standard deviation over the window [kg]: what motion
        does to a weighing without dynamics).
    """
    t_ns = np.asarray(t_ns)
    rows = []
    for w in windows:
        k = np.nonzero((t_ns >= w.start_ns) & (t_ns <= w.end_ns))[0]
        if w.kind == 'tare' and len(k):
            weigher.tare(q[k], pressure[k])
    for w in windows:
        if w.kind != 'loaded':
            continue
        k = np.nonzero((t_ns >= w.start_ns) & (t_ns <= w.end_ns))[0]
        m = np.array([weigher.weigh(q[i], pressure[i]) for i in k])
        rows.append({'cycle': w.cycle, 'start_ns': int(w.start_ns), 'end_ns': int(w.end_ns),
                     'mass': float(np.mean(m)) if len(m) else float('nan'),
                     'spread': float(np.std(m)) if len(m) else float('nan')})
    return rows
