"""Energy of a hydraulic run from its series (docs/hydraulics.md, "Energy")."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .hydraulics import HydraulicModel

Array = NDArray[np.float64]

ENERGY_TERMS = ('pump', 'throttling', 'relief', 'leakage', 'return_line', 'compression',
                'actuator_work', 'friction')


def _trapezoid(y: Array, t: Array) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if len(t) > 1 else 0.0


def hydraulic_energy(model: HydraulicModel, t: Array, q: Array, v: Array, pressure: Array,
                     spool: Array, window: tuple[float, float] | None = None
                     ) -> dict[str, float]:
    """Energy of a run (or of ``window = (t0, t1)`` of it) from its series [J].

    Parameters
    ----------
    t : (N,) [s];  q, v : (N, n) joint angles and rates;
    pressure : (N, 2n) chamber pressures, (p_A, p_B) per actuator in joint order [Pa];
    spool : (N, n) spool positions x_v (the plant's, or the commands' for a bag) [-].

    Returns
    -------
    dict
        ``pump`` (∫ p_S Q_P), ``throttling`` (Σ Δp Q over the metering edges),
        ``relief`` (Σ (p - p_T) Q_R, with the make-up valves'), ``leakage``,
        ``return_line`` (p_T times the flow to tank), ``compression`` (∫ Σ p V ṗ / β: the
        oil's stored energy, ~0 over a cycle), ``actuator_work`` (∫ Σ (A_A p_A - A_B p_B)
        l̇, into the arm) and ``friction`` (∫ Σ F_f l̇, part of ``actuator_work``).  The
        balance ``pump = throttling + relief + leakage + return_line + compression +
        actuator_work`` holds up to the sampling of the series (trapezoid rule).
    """
    t = np.asarray(t, dtype=float)
    sel = slice(None)
    if window is not None:
        idx = np.nonzero((t >= window[0]) & (t <= window[1]))[0]
        sel = slice(int(idx[0]), int(idx[-1]) + 1) if len(idx) else slice(0, 0)
    t, q, v = t[sel], np.asarray(q)[sel], np.asarray(v)[sel]
    pressure, spool = np.asarray(pressure)[sel], np.asarray(spool)[sel]
    N = len(t)
    terms = {k: np.zeros(N) for k in ENERGY_TERMS}
    p_t = model.p_tank
    pa_all, pb_all = pressure[:, 0::2], pressure[:, 1::2]
    dp_a = np.gradient(pa_all, t, axis=0) if N > 1 else np.zeros_like(pa_all)
    dp_b = np.gradient(pb_all, t, axis=0) if N > 1 else np.zeros_like(pb_all)
    for k in range(N):
        fl = model.flows(q[k], v[k], pa_all[k], pb_all[k], spool[k])
        p_s = float(fl['p_supply'])
        pa, pb = pa_all[k], pb_all[k]
        terms['pump'][k] = p_s * float(np.sum(fl['supply_a'] + fl['supply_b']))
        terms['throttling'][k] = float(np.sum(
            (p_s - pa) * fl['supply_a'] + (p_s - pb) * fl['supply_b']
            + (pa - p_t) * fl['tank_a'] + (pb - p_t) * fl['tank_b']))
        terms['relief'][k] = float(np.sum(
            (pa - p_t) * fl['relief_a'] + (pb - p_t) * fl['relief_b']
            + (p_t - pa) * fl['makeup_a'] + (p_t - pb) * fl['makeup_b']))
        terms['leakage'][k] = float(np.sum((pa - pb) * fl['leak']))
        terms['return_line'][k] = p_t * float(np.sum(
            fl['tank_a'] + fl['tank_b'] + fl['relief_a'] + fl['relief_b']
            - fl['makeup_a'] - fl['makeup_b']))
        comp = 0.0
        work = 0.0
        fric = 0.0
        for i, a in enumerate(model.actuators):
            va, vb = a.volumes(a.length_lever(float(q[k, i]))[0])
            comp += (pa[i] * va * dp_a[k, i] + pb[i] * vb * dp_b[k, i]) / model.beta
            w = float(fl['ldot'][i])
            work += (a.area_a * pa[i] - a.area_b * pb[i]) * w
            fric += a.friction(w) * w
        terms['compression'][k] = comp
        terms['actuator_work'][k] = work
        terms['friction'][k] = fric
    return {k: _trapezoid(y, t) for k, y in terms.items()}
