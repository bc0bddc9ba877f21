"""Computed-torque controller, paper eq. (6) with its sign made consistent.

With the plant ``M a + N = tau - tau_dis`` the control law that cancels the load is::

    tau = M̂(q) (a_d + K_p e + K_d ė) + N̂(q, v) + tau_dis_hat,    e = q_d - q

The paper prints ``- tau_dis_hat``; with its own eq. (1) that would double the load instead
of cancelling it.  Substituting, ``ë + K_d ė + K_p e = M⁻¹ (tau_dis - tau_dis_hat)`` for an
exact model, so the tracking error is driven only by the observer error.  The result is
saturated to the actuator limits.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..model import kernels as _kern
from ..errors import InputError
from ..model.backhoe import BackhoeModel

Array = NDArray[np.float64]


class ComputedTorqueController:
    """Eq. (6) on the estimated model.

    Parameters
    ----------
    model : BackhoeModel
        Estimated (nominal) model M̂, N̂.
    kp, kd : (n,) arrays
        Diagonal proportional [1/s²] and derivative [1/s] gains.
    torque_limit : (n,) array
        Symmetric actuator limits [N m].
    use_dob : bool
        Add the disturbance estimate (CTC + DOB) or not (CTC alone).
    kernels : {'compiled', 'pinocchio'}, optional
        Run the law in the compiled kernels or on Pinocchio from Python.

    The gains, limits and ``use_dob`` may be assigned after construction (the controller
    node builds a new controller when they change).
    """

    def __init__(self, model: BackhoeModel, *, kp: Array, kd: Array, torque_limit: Array,
                 use_dob: bool = True, kernels: str | None = None) -> None:
        self.model = model
        self.saturated = np.zeros(model.nv, dtype=bool)
        self.kernels = _kern.resolve(kernels)
        self._compiled = self.kernels == 'compiled'
        if self._compiled:
            self._P = _kern.block('CtrlP')
            _kern.field(self._P, 'CtrlP', 'chain')[:] = model.kernels.chain
            self._unsaturated = np.zeros(model.nv, dtype=bool)
            self._bad_input = _kern.kernel_input_error()
        self.kp, self.kd, self.torque_limit, self.use_dob = kp, kd, torque_limit, use_dob

    def _vector(self, name: str, key: str, value: Array) -> Array:
        arr = np.asarray(value, dtype=float)
        if self._compiled:
            n = self.model.nv
            if arr.shape != (n,):
                raise InputError(f'controller {name} needs {n} values, got {arr.shape}')
            _kern.field(self._P, 'CtrlP', key)[:n] = arr
        return arr

    @property
    def kp(self) -> Array:
        """Proportional gains K_p [1/s²], (n,)."""
        return self._kp

    @kp.setter
    def kp(self, value: Array) -> None:
        self._kp = self._vector('kp', 'kp', value)

    @property
    def kd(self) -> Array:
        """Derivative gains K_d [1/s], (n,)."""
        return self._kd

    @kd.setter
    def kd(self, value: Array) -> None:
        self._kd = self._vector('kd', 'kd', value)

    @property
    def torque_limit(self) -> Array:
        """Symmetric actuator limits [N m], (n,)."""
        return self._torque_limit

    @torque_limit.setter
    def torque_limit(self, value: Array) -> None:
        self._torque_limit = self._vector('torque_limit', 'lim', value)

    @property
    def use_dob(self) -> bool:
        """Add the disturbance estimate (CTC + DOB)."""
        return self._use_dob

    @use_dob.setter
    def use_dob(self, value: bool) -> None:
        self._use_dob = bool(value)
        if self._compiled:
            _kern.field(self._P, 'CtrlP', 'use_dob')[0] = 1.0 if value else 0.0

    def update(self, q: Array, v: Array, q_d: Array, v_d: Array, a_d: Array,
               tau_dis_hat: Array | None = None) -> Array:
        """Torque command [N m] for the measured state and the reference.

        ``M̂ a_ref + N̂`` is one RNEA call (``inverse_dynamics``), the same quantity as the
        mass matrix times ``a_ref`` plus the nonlinear effects, in a third of the time.

        Raises
        ------
        InputError
            An input of the wrong size, or a non-finite one (the command would be
            meaningless); nothing is returned then.
        """
        if self._compiled:
            return self._update_compiled(q, v, q_d, v_d, a_d, tau_dis_hat)
        n = self.model.nv
        try:
            q = np.asarray(q, dtype=float)
            v = np.asarray(v, dtype=float)
            a_ref = a_d + self.kp * (q_d - q) + self.kd * (v_d - v)
            if a_ref.shape != (n,) or v.shape != (n,):
                raise ValueError
            tau = self.model.inverse_dynamics(q, v, a_ref)
            if self.use_dob and tau_dis_hat is not None:
                tau = tau + tau_dis_hat
                if tau.shape != (n,):
                    raise ValueError
        except (ValueError, TypeError):
            raise InputError(f'controller needs {n} values for each of q, v, q_d, v_d, a_d '
                             'and the estimate') from None
        # Checks on a float list: cheaper than numpy reductions for 3-4 joints.
        tl = tau.tolist()
        if not all(map(math.isfinite, tl)):
            raise InputError('non-finite state, reference or estimate: no command computed')
        lim = self.torque_limit
        if any(map(float.__lt__, lim.tolist(), map(abs, tl))):  # some |tau| > limit
            out = np.minimum(np.maximum(tau, -lim), lim)
            self.saturated = out != tau
            return out
        self.saturated = np.zeros(n, dtype=bool)
        return tau

    def _update_compiled(self, q, v, q_d, v_d, a_d, tau_dis_hat) -> Array:
        """:meth:`update` in the compiled kernels: same checks, same messages."""
        n = self.model.nv
        out, sat = np.empty(n), np.empty(n)
        hat = tau_dis_hat if self.use_dob else None
        try:
            any_sat = _kern._k.ctrl_update(self._P, q, v, q_d, v_d, a_d, hat, out, sat)
        except self._bad_input as exc:
            if 'non-finite' in str(exc):
                raise InputError(str(exc)) from None
            try:
                args = [np.ascontiguousarray(x, dtype=float) for x in (q, v, q_d, v_d, a_d)]
                if hat is not None:
                    hat = np.ascontiguousarray(hat, dtype=float)
            except (ValueError, TypeError):
                args = []
            if (len(args) != 5 or any(x.shape != (n,) for x in args)
                    or (hat is not None and hat.shape != (n,))):
                raise InputError(f'controller needs {n} values for each of q, v, q_d, v_d, '
                                 'a_d and the estimate') from None
            try:
                any_sat = _kern._k.ctrl_update(self._P, *args, hat, out, sat)
            except self._bad_input as again:
                raise InputError(str(again)) from None
        self.saturated = sat != 0.0 if any_sat else self._unsaturated
        return out
