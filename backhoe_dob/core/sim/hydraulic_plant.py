"""The simulated backhoe on hydraulic actuators: valve commands in, pressures measured.

State ``x = (q, v, v_d, p_A, p_B, x_v, ẋ_v)``: the rigid body and soil of
:class:`~.plant.Plant`, and per actuator the two chamber pressures and the spool
(:mod:`..model.hydraulics` gives every equation).  Over a plant step ``dt`` the valve
command ``u`` is held (zero-order hold) and the whole state is integrated by classic RK4 in
``N`` equal substeps: ``hydraulics.substeps``, or (0, the default) chosen at every step from
a bound of the stiffest rate the step can reach
(:meth:`~..model.hydraulics.HydraulicModel.substeps_at`: 1 or 2 at the 1 kHz loop on the
dig, up to 10,000 where a valve opens wide on a small pressure drop), times
``hydraulics.substep_factor``.  The rigid body is stepped exactly as the plant does (forward
dynamics with the soil load and the payload at every stage), its joint torque at each stage
``τ = η (A_A p_A - A_B p_B - F_f)`` from the stage's pressures.  Why this scheme and not an
implicit one: docs/hydraulics.md, "Integration".

:meth:`measure` reports the joint torque averaged over the last step (RK4's quadrature of
the stage torques: the true applied torque, for logs) and the pressure transducers'
readings (:class:`~..model.pressure_sensors.PressureSensors`).  ``hold`` closes the valves.

``kernels='compiled'`` (the default) runs the step and the reading in C
(``hyd_plant_step``, ``hyd_plant_measure`` of :mod:`..model.kernels`): the rigid state in
the plant's PlantS block, the hydraulic one in a HydS block, read and written through the
same attributes; the transducers' noise is drawn here, from the same generator, either way.
``kernels='pinocchio'`` is the Python reference (Pinocchio's ABA, the model's ``rates``).
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..model import kernels as _kern
from ..model.backhoe import BackhoeModel
from ..model.hydraulic_energy import hydraulic_energy
from ..model.hydraulics import HydraulicModel
from ..model.pressure_sensors import PressureSensors
from ..model.soil import PayloadParams, SoilModel
from .plant import Measurement, Plant

Array = NDArray[np.float64]


class HydraulicPlant(Plant):
    """:class:`~.plant.Plant` driven by valves.

    Parameters
    ----------
    model, soil, dt, position_noise, velocity_noise, seed, payload
        As :class:`~.plant.Plant`.
    hydraulics : HydraulicModel
        The actuators of ``model``'s joints (true parameters).
    kernels : {'compiled', 'pinocchio'}, optional
        The step in C, or the Python reference on Pinocchio.
    """

    def __init__(self, model: BackhoeModel, soil: SoilModel, hydraulics: HydraulicModel, *,
                 dt: float, position_noise: float = 0.0, velocity_noise: float = 0.0,
                 seed: int = 0, payload: PayloadParams | None = None,
                 kernels: str | None = None) -> None:
        self.hydraulics = hydraulics
        self.substeps = hydraulics.substeps(dt)
        self.sensors = PressureSensors(hydraulics.params, 2 * model.nv, seed)
        if _kern.resolve(kernels) == 'compiled':
            # before Plant.__init__, which resets the plant (and so these blocks)
            hydraulics.kernels  # noqa: B018 - built and checked against the Python model
            self._H = _kern.hydraulic_plant_block(hydraulics, self.substeps)
            self._X = _kern.block('HydS')
            view = lambda key: _kern.field(self._X, 'HydS', key)[:model.nv]  # noqa: E731
            self._xpa, self._xpb, self._xxv, self._xu = (view(k) for k in ('p_a', 'p_b',
                                                                           'x_v', 'u'))
            self._xsub = _kern.field(self._X, 'HydS', 'substeps_done')
        super().__init__(model, soil, dt=dt, integrator='rk4', position_noise=position_noise,
                         velocity_noise=velocity_noise, seed=seed, kernels=kernels,
                         payload=payload)

    # -- state ---------------------------------------------------------------------------
    def reset(self, q0: Array, v0: Array | None = None,
              pressure: Array | None = None) -> None:
        """Start at ``q0`` (at rest, or ``v0``), empty bucket, valves closed, with the chamber
        pressures ``pressure`` (2n: cap, rod per joint) or those that hold the arm's weight
        there (:meth:`~..model.hydraulics.HydraulicModel.holding_pressures`, the lower
        chamber of each actuator 1 MPa above tank)."""
        super().reset(q0, v0)
        n = self.model.nv
        if pressure is None:
            q = self.q
            pa, pb = self.hydraulics.holding_pressures(q, self.model.gravity(q))
        else:
            p = np.asarray(pressure, dtype=float)
            if p.shape != (2 * n,):
                raise InputError(f'plant needs {2 * n} chamber pressures')
            pa, pb = p[0::2].tolist(), p[1::2].tolist()
        self.sensors.reset()
        if self._compiled:
            self._X[:] = 0.0
            self._xpa[:], self._xpb[:] = pa, pb
            _kern.set_sensor_offsets(self._H, self.sensors.offset)
            return
        self._pa, self._pb = [float(x) for x in pa], [float(x) for x in pb]
        self._xv, self._xvd = [0.0] * n, [0.0] * n
        self._u = np.zeros(n)
        self._substeps_done = 0

    @property
    def pressure(self) -> Array:
        """True chamber pressures, (p_A, p_B) per joint [Pa], (2n,)."""
        out = np.empty(2 * self.model.nv)
        if self._compiled:
            out[0::2], out[1::2] = self._xpa, self._xpb
        else:
            out[0::2], out[1::2] = self._pa, self._pb
        return out

    @property
    def substeps_done(self) -> int:
        """RK4 substeps taken since the last reset (fixed or adaptive)."""
        return int(self._xsub[0]) if self._compiled else self._substeps_done

    @property
    def spool(self) -> Array:
        """Spool positions x_v [-], (n,)."""
        return self._xxv.copy() if self._compiled else np.array(self._xv)

    @property
    def valve_command(self) -> Array:
        """The valve command held over the last step [-], (n,)."""
        return self._xu.copy() if self._compiled else self._u.copy()

    # -- stepping ------------------------------------------------------------------------
    def step(self, u: Array) -> None:
        """Advance one step with the valve commands ``u`` (n, each within [-1, 1]: beyond it
        the spool saturates) held.

        Raises
        ------
        InputError
            A command of the wrong size or not finite; the state is not changed.
        """
        if self._compiled:
            try:
                _kern._k.hyd_plant_step(self._P, self._H, self._S, self._X, u)
            except self._bad_input:
                self._step_checked(u)
            self.t_ns += self.dt_ns
            return
        n = self.model.nv
        try:
            ul = [float(x) for x in np.asarray(u, dtype=float).reshape(-1)]
        except (TypeError, ValueError):
            raise InputError(f'plant needs {n} valve commands, got {u!r:.60}') from None
        if len(ul) != n:
            raise InputError(f'plant needs {n} valve commands, got {len(ul)}')
        if not all(map(math.isfinite, ul)):
            raise InputError('plant refused a non-finite valve command')
        rates, accel = self.hydraulics.rates, self._accel
        cap = self.soil.params.bucket_volume
        q, v, vd = self._q.tolist(), self._v.tolist(), self._v_d
        pa, pb, xv, xvd = self._pa, self._pb, self._xv, self._xvd
        tau_int = [0.0] * n
        vd0 = vd

        def stage(q, v, vd, pa, pb, xv, xvd):
            tau, dpa, dpb, dxv, dxvd = rates(q, v, pa, pb, xv, xvd, ul)
            a, fill = accel(q, v, vd, np.array(tau), tau)
            return tau, a, fill, dpa, dpb, dxv, dxvd

        def ahead(y, k, c):
            return [a + c * b for a, b in zip(y, k)]

        # the first stage does not depend on the substep: the adaptive count is chosen
        # from it (HydraulicModel.substeps_at)
        first = stage(q, v, vd, pa, pb, xv, xvd)
        hyd = self.hydraulics
        N = hyd.step_substeps(self.substeps or hyd.substeps_at(
            self.dt, q, v, first[1], pa, pb, xv, xvd, ul, first[3], first[4]))
        h = self.dt / N
        hh, h6 = 0.5 * h, h / 6.0
        for s in range(N):
            t1, a1, f1, pa1, pb1, x1, xd1 = first if s == 0 else stage(q, v, vd, pa, pb, xv,
                                                                        xvd)
            t2, a2, f2, pa2, pb2, x2, xd2 = stage(
                ahead(q, v, hh), ahead(v, a1, hh), vd + hh * f1, ahead(pa, pa1, hh),
                ahead(pb, pb1, hh), ahead(xv, x1, hh), ahead(xvd, xd1, hh))
            v2 = ahead(v, a1, hh)
            t3, a3, f3, pa3, pb3, x3, xd3 = stage(
                ahead(q, v2, hh), ahead(v, a2, hh), vd + hh * f2, ahead(pa, pa2, hh),
                ahead(pb, pb2, hh), ahead(xv, x2, hh), ahead(xvd, xd2, hh))
            v3 = ahead(v, a2, hh)
            v4 = ahead(v, a3, h)
            t4, a4, f4, pa4, pb4, x4, xd4 = stage(
                ahead(q, v3, h), v4, vd + h * f3, ahead(pa, pa3, h), ahead(pb, pb3, h),
                ahead(xv, x3, h), ahead(xvd, xd3, h))

            def comb(y, k1, k2, k3, k4):
                return [a + h6 * (b1 + b4 + 2.0 * (b2 + b3))
                        for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4)]

            q = comb(q, v, v2, v3, v4)
            v = comb(v, a1, a2, a3, a4)
            pa = comb(pa, pa1, pa2, pa3, pa4)
            pb = comb(pb, pb1, pb2, pb3, pb4)
            xv = comb(xv, x1, x2, x3, x4)
            xvd = comb(xvd, xd1, xd2, xd3, xd4)
            vd = min(vd + h6 * (f1 + f4 + 2.0 * (f2 + f3)), cap)
            tau_int = comb(tau_int, t1, t2, t3, t4)
            if not all(map(math.isfinite, q + v + pa + pb)):
                break  # refused below; no use going on
        if not all(map(math.isfinite, q + v + pa + pb)):
            raise InputError('hydraulic plant state became non-finite (a step too long for '
                             'the pressure dynamics: raise hydraulics.substeps)')
        self._q, self._v = np.array(q), np.array(v)
        self._pa, self._pb, self._xv, self._xvd = pa, pb, xv, xvd
        self._dug += vd - vd0
        self._v_d = vd
        self._tau = np.array(tau_int) / self.dt
        self._u = np.array(ul)
        self._substeps_done += N
        self._held = False
        self._load = None
        self._tau_pay = None
        self._release()
        self.t_ns += self.dt_ns

    def _step_checked(self, u: Array) -> None:
        """The compiled step of a command the kernel refused as given: the Python path's
        refusals (InputError, the state unchanged), else the step."""
        n = self.model.nv
        try:
            ua = np.ascontiguousarray(np.asarray(u, dtype=float).reshape(-1))
        except (TypeError, ValueError):
            raise InputError(f'plant needs {n} valve commands, got {u!r:.60}') from None
        if ua.shape != (n,):
            raise InputError(f'plant needs {n} valve commands, got {len(ua)}')
        try:
            _kern._k.hyd_plant_step(self._P, self._H, self._S, self._X, ua)
        except self._bad_input as exc:
            raise InputError(str(exc)) from None

    def step_n(self, u: Array, n: int) -> None:
        """``n`` steps with ``u`` held."""
        for _ in range(int(n)):
            self.step(u)

    def hold(self) -> None:
        """Hydraulic hold for one step: the valves closed (the arm rests on its oil)."""
        self.step(np.zeros(self.model.nv))
        if self._compiled:
            self._xheld[0] = 1.0
        else:
            self._held = True

    def measure(self) -> Measurement:
        """Sensor reading: encoders as :class:`~.plant.Plant`, and the pressure
        transducers; ``tau`` is the true joint torque averaged over the last step."""
        meas = super().measure()
        if self._compiled:
            # the load is already current (super's plant_update_load): the kernel reads the
            # transducers, as the fused loop's measure does
            out = np.empty(2 * self.model.nv)
            _kern._k.hyd_plant_measure(self._P, self._H, self._S, self._X,
                                       self.sensors.draw(), out)
            return meas._replace(pressure=out)
        return meas._replace(pressure=self.sensors.read(self.pressure))


def cycle_windows(cfg) -> list[tuple[str, float, float]]:
    """The run's cycles as ``(label, t0, t1)`` [s]: the dig (``dig``, its cycle_times),
    or the tare swings and each dig-swing-dump cycle (transit to swing back)."""
    dig = float(cfg.cycle_times[-1])
    if cfg.cycle != 'dig-swing-dump':
        return [('dig', 0.0, dig)]
    sd = cfg.swing_dump
    out, t = [], 0.0
    if sd.tare:
        out.append(('tare', 0.0, 2.0 * sd.swing_time))
        t = 2.0 * sd.swing_time
    for c in range(1, sd.cycles + 1):
        out.append((f'cycle {c}', t, t + sd.cycle_duration(dig, c)))
        t += sd.cycle_duration(dig, c)
    return out


def energy_per_cycle(cfg, result, hydraulics: HydraulicModel | None = None) -> list[dict]:
    """The energy of each cycle of a hydraulic run (:func:`cycle_windows`), from its series
    (:func:`~..model.hydraulic_energy.hydraulic_energy` on the true pressures and spools; a bag's
    measured pressures and commands give the same to their errors) [J].

    ``hydraulics``: the run's actuators (default: built from ``cfg`` on its URDF)."""
    if result.hydraulic is None:
        raise InputError('energy per cycle needs a run with actuation: hydraulic')
    h = result.hydraulic
    return energy_of_cycles(cfg, result.t, result.q, result.v, h['pressure_true'],
                            h['spool'], hydraulics)


def energy_of_cycles(cfg, t: Array, q: Array, v: Array, pressure: Array, spool: Array,
                     hydraulics: HydraulicModel | None = None) -> list[dict]:
    """:func:`energy_per_cycle` of series given one by one: ``t`` (N,) [s], ``q``, ``v``
    (N, n), ``pressure`` (N, 2n) [Pa] and ``spool`` (N, n) (a bag's: the measured pressures
    and the valve commands)."""
    hyd = hydraulics or HydraulicModel(cfg.hydraulics, BackhoeModel(
        cfg.urdf_path, locked_joints=cfg.locked_joints))
    rows = []
    end = float(t[-1]) if len(t) else 0.0
    for label, t0, t1 in cycle_windows(cfg):
        if t0 >= end:
            break  # a run cut short (duration): its cycles up to where it ended
        t1 = min(t1, end)
        e = hydraulic_energy(hyd, t, q, v, pressure, spool, window=(t0, t1))
        rows.append({'cycle': label, 't0': t0, 't1': t1, **e})
    return rows


def format_energy(rows: list[dict]) -> str:
    """One line per cycle: what ``simulate`` and ``analyze`` print of a hydraulic run."""
    def kj(x: float) -> str:
        return f'{x * 1e-3:.2f} kJ'
    return '\n'.join(
        f'energy, {r["cycle"]} ({r["t0"]:g}-{r["t1"]:g} s): pump {kj(r["pump"])} (p_S Q), '
        f'throttled {kj(r["throttling"])}, relief {kj(r["relief"])}, into the arm '
        f'{kj(r["actuator_work"])} (friction {kj(r["friction"])}), return line '
        f'{kj(r["return_line"])}' for r in rows)
