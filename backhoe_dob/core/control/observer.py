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

The compiled path (``kernels='compiled'``, :mod:`.kernels`) runs the same update in C and
forms ``Cᵀ v`` without the Coriolis matrix: with ``h_i`` the spatial momentum of the
links from joint ``i`` on, ``(Cᵀ v)_i = (v_{i-1} × S_i) · h_i`` (the ``Ṁ v`` terms that
are not ``C v``), O(n) instead of O(n³).
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..model import kernels as _kern
from ..errors import InputError
from ..model.backhoe import BackhoeModel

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
    kernels : {'compiled', 'pinocchio'}, optional
        Run the update in the compiled kernels or on Pinocchio from Python.
    """

    def __init__(self, model: BackhoeModel, *, k0: Array, form: str = 'momentum',
                 kernels: str | None = None) -> None:
        if form not in FORMS:
            raise InputError(f'observer form must be one of {FORMS}, not {form!r}')
        self.model = model
        self.form = form
        self.kernels = _kern.resolve(kernels)
        self._compiled = self.kernels == 'compiled'
        if self._compiled:
            self._P = _kern.block('ObsP')
            _kern.field(self._P, 'ObsP', 'chain')[:] = model.kernels.chain
            _kern.field(self._P, 'ObsP', 'paper')[0] = 1.0 if form == 'paper' else 0.0
            self._S = _kern.block('ObsS')
            self._xhat = _kern.field(self._S, 'ObsS', 'hat')[:model.nv]
            self._bad_input = _kern.kernel_input_error()
        self.k0 = k0
        self.reset()

    @property
    def k0(self) -> Array:
        """Observer gains K0 [1/s], (n,); takes effect at the next change of step size
        (or after :meth:`reset`)."""
        return self._k0

    @k0.setter
    def k0(self, value: Array) -> None:
        k0 = np.asarray(value, dtype=float)
        if self._compiled:
            n = self.model.nv
            if k0.shape != (n,):
                raise InputError(f'observer needs {n} gains, got {k0.shape}')
            _kern.field(self._P, 'ObsP', 'k0')[:n] = k0
        self._k0 = k0

    def reset(self, tau_dis_hat: Array | None = None) -> None:
        """Forget the past; the next sample starts the estimate at ``tau_dis_hat`` (or 0)."""
        n = self.model.nv
        self.tau_dis_hat = np.zeros(n) if tau_dis_hat is None else np.array(tau_dis_hat,
                                                                             dtype=float)
        self._t_ns: int | None = None
        if self._compiled:
            if self.tau_dis_hat.shape != (n,):
                raise InputError(f'observer estimate needs {n} values')
            self._S[:] = 0.0
            self._xhat[:] = self.tau_dis_hat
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
        if self._compiled:
            return self._update_compiled(t_ns, q, v, tau)
        n = self.model.nv
        q, v = _floats(q), _floats(v)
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
        tau_l = _floats(tau).tolist()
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

    def _update_compiled(self, t_ns: int, q: Array, v: Array, tau: Array) -> Array:
        """:meth:`update` in the compiled kernels: same checks, same messages."""
        last = self._t_ns
        dt_ns = 0 if last is None else t_ns - last
        if last is not None and dt_ns <= 0:
            raise InputError(f'observer sample at {t_ns} ns is not after {last} ns')
        out = np.empty(self.model.nv)
        try:
            _kern._k.obs_update(self._P, self._S, dt_ns, q, v, tau, out)
        except self._bad_input as exc:
            if 'sample dropped' in str(exc):
                raise InputError(str(exc)) from None
            q, v, tau = self._checked(q, v, tau, first=last is None)
            try:
                _kern._k.obs_update(self._P, self._S, dt_ns, q, v, tau, out)
            except self._bad_input as again:
                raise InputError(str(again)) from None
        self._t_ns = t_ns
        self.tau_dis_hat = out
        return out

    def _checked(self, q, v, tau, *, first: bool) -> tuple[Array, Array, Array]:
        n = self.model.nv
        q, v = _floats(q), _floats(v)
        if q.shape != (n,) or v.shape != (n,):
            raise InputError(f'observer needs q and v of {n} values, got {q.shape}, {v.shape}')
        if first:
            return q, v, np.zeros(n)  # the first sample ignores the torque
        tau = _floats(tau)
        if tau.shape != (n,):
            raise InputError(f'observer needs {n} torques, got {tau.size}')
        return q, v, tau


def _floats(x) -> Array:
    """A contiguous float64 array of ``x``, or an InputError."""
    try:
        return np.ascontiguousarray(x, dtype=float)
    except (ValueError, TypeError):
        raise InputError(f'observer input must be numbers, got {x!r:.60}') from None
