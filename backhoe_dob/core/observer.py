"""Disturbance observer of the loading torque, paper eqs. (7)-(9), without acceleration.

Derivation (plant ``M q̈ + N = tau - tau_dis``, ``N = C v + G``, ``Ṁ = C + Cᵀ``)
-----------------------------------------------------------------------------------
Take the estimate as an internal state minus a momentum term (eq. 7 with its sign fixed)::

    tau_hat = z - K0 M(q) v                                      (7')
    ż       = K0 (tau - N(q, v) + Ṁ(q, v) v - tau_hat)           (8')

Then ``d/dt tau_hat = ż - K0 (M q̈ + Ṁ v) = K0 (tau - N - M q̈ - tau_hat)`` and, by the plant
equation, ``d/dt tau_hat = K0 (tau_dis - tau_hat)`` (eq. 9 with its sign fixed).  The error
``tau_dis - tau_hat`` therefore decays as ``exp(-K0 t)`` for a slowly varying load (remark
2), and no acceleration is ever formed: only q, v and the applied torque enter.  Because
``Ṁ v - N = Cᵀ v - G``, eq. (8') reads ``ż = K0 (tau + Cᵀ v - G - tau_hat)``: this is the
generalized-momentum observer (p = M v).

The paper's equations differ in three places: eq. (7) adds ``+K0 M̂ q̇`` where the sign must
be negative, eq. (8) is written for ``eta`` rather than its rate, and eq. (9)/(11) print
``d/dt tau_hat = -K0 (tau_dis - tau_hat)``, whose error grows as ``exp(+K0 t)`` for
``K0 > 0``.  The paper also leaves out ``Ṁ v``; ``form='paper'`` keeps that omission (signs
fixed), whose error obeys ``ė = -K0 e + K0 Ṁ v``: it is biased wherever M(q) changes.

Discretization
--------------
Samples arrive at ``t_k`` with the torque held over ``[t_k, t_{k+1}]``.  ``z`` is
integrated with the trapezoid rule for the state terms and a discrete gain
``kappa = (1 - exp(-K0 dt)) / dt`` in place of ``K0``, so that for a constant load the
sampled error decays by exactly ``exp(-K0 dt)`` per step; ``kappa -> K0`` as dt -> 0.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .errors import InputError
from .model import BackhoeModel

Array = NDArray[np.float64]

FORMS = ('momentum', 'paper')


class DisturbanceObserver:
    """Estimate tau_dis from joint positions, velocities and applied torques.

    Parameters
    ----------
    model : BackhoeModel
        Estimated model (M̂, Ĉ, Ĝ).
    k0 : (n,) array
        Diagonal observer gain K0 [1/s]: the error's decay rate.
    form : {'momentum', 'paper'}
        ``'momentum'`` includes Ṁ v exactly; ``'paper'`` omits it as the paper does.
    """

    def __init__(self, model: BackhoeModel, *, k0: Array, form: str = 'momentum') -> None:
        if form not in FORMS:
            raise InputError(f'observer form must be one of {FORMS}, not {form!r}')
        self.model = model
        self.k0 = np.asarray(k0, dtype=float)
        self.form = form
        self.reset()

    def reset(self, tau_dis_hat: Array | None = None) -> None:
        """Forget the past; the next sample starts the estimate at ``tau_dis_hat`` (or 0)."""
        n = self.model.nv
        self.tau_dis_hat = np.zeros(n) if tau_dis_hat is None else np.array(tau_dis_hat,
                                                                             dtype=float)
        self._t_ns: int | None = None
        self._dt_ns = 0
        # The per-sample arithmetic is on float lists: for 3-4 joints a numpy ufunc costs
        # more than the whole Python expression.  Same operations in the same order.
        self._kappa = [0.0] * n
        self._dt_kappa = [0.0] * n
        self._z = [0.0] * n
        self._p = [0.0] * n
        self._beta = [0.0] * n

    def _terms(self, q: Array, v: Array) -> tuple[list[float], list[float]]:
        """Momentum p = M v and the state term beta = N - Ṁ v (or N for the paper form)."""
        m = self.model
        p = m.mass_matrix(q).dot(v)
        if self.form == 'momentum':
            beta = m.gravity(q) - v.dot(m.coriolis_matrix(q, v))
        else:
            beta = m.nonlinear_effects(q, v)
        return p.tolist(), beta.tolist()

    def update(self, t_ns: int, q: Array, v: Array, tau: Array) -> Array:
        """Take the sample at ``t_ns`` and return the estimate there [N m].

        Parameters
        ----------
        t_ns : int
            Sample time [ns]; must increase.
        q, v : (n,) arrays
            Measured joint positions [rad] and rates [rad/s] at ``t_ns``.
        tau : (n,) array
            Torque applied since the previous sample [N m] (ignored on the first sample).

        Raises
        ------
        InputError
            A sample not after the previous one, inputs of the wrong size, or inputs that
            make the estimate non-finite (the sample is then dropped, the state kept).
        """
        n = self.model.nv
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        if q.shape != (n,) or v.shape != (n,):
            raise InputError(f'observer needs q and v of {n} values, got {q.shape}, {v.shape}')
        if self._t_ns is None:
            p, beta = self._terms(q, v)
            if not all(map(math.isfinite, p + beta)):
                # a first sample with non-finite terms would poison every later one
                raise InputError('observer input is too large to start from; sample dropped')
            self._t_ns = t_ns
            self._p, self._beta = p, beta
            return self.tau_dis_hat
        dt_ns = t_ns - self._t_ns
        if dt_ns <= 0:
            raise InputError(f'observer sample at {t_ns} ns is not after {self._t_ns} ns')
        tau_l = np.asarray(tau, dtype=float).tolist()
        if len(tau_l) != n:
            raise InputError(f'observer needs {n} torques, got {len(tau_l)}')
        p, beta = self._terms(q, v)
        hat = self.tau_dis_hat.tolist()
        kappa, dt_kappa, z = self._kappa, self._dt_kappa, self._z
        if dt_ns != self._dt_ns:
            # New step size: change the discrete gain, keeping the estimate continuous.
            dt = dt_ns * 1e-9
            kappa_a = (1.0 - np.exp(-self.k0 * dt)) / dt
            kappa, dt_kappa = kappa_a.tolist(), (dt * kappa_a).tolist()
            z = [h + k * p0 for h, k, p0 in zip(hat, kappa, self._p)]
        z = [zi + dk * (ti - 0.5 * (b0 + b1) - hi)
             for zi, dk, ti, b0, b1, hi in zip(z, dt_kappa, tau_l, self._beta, beta, hat)]
        tau_hat = [zi - k * pi for zi, k, pi in zip(z, kappa, p)]
        if not all(map(math.isfinite, tau_hat)):
            raise InputError('observer input made the estimate non-finite; sample dropped')
        self._kappa, self._dt_kappa, self._z, self._dt_ns = kappa, dt_kappa, z, dt_ns
        self.tau_dis_hat = out = np.array(tau_hat)
        self._t_ns, self._p, self._beta = t_ns, p, beta
        return out
