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

from .errors import InputError
from .model import BackhoeModel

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
    """

    def __init__(self, model: BackhoeModel, *, kp: Array, kd: Array, torque_limit: Array,
                 use_dob: bool = True) -> None:
        self.model = model
        self.kp = np.asarray(kp, dtype=float)
        self.kd = np.asarray(kd, dtype=float)
        self.torque_limit = np.asarray(torque_limit, dtype=float)
        self.use_dob = use_dob
        self.saturated = np.zeros(model.nv, dtype=bool)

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
        n = self.model.nv
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        try:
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
