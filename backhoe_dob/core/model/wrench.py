"""Bucket-tip force from joint torques: the inverse of eq. (2), tau = Jᵀ F."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .backhoe import BackhoeModel

Array = NDArray[np.float64]


def tip_force_from_torque(model: BackhoeModel, q: Array, tau: Array) -> Array:
    """Least-squares F (3,) [N], base frame, with Jᵀ F = tau: ``F = (Jᵀ)⁺ tau``.

    For the planar dig model Jᵀ has a zero column (no lateral force can act on the joints),
    so the pseudo-inverse returns F_y = 0 and the in-plane force exactly when the three
    torques are consistent with a force at the tip (two of their three degrees of freedom).
    """
    J = model.tip_jacobian(q)
    F, *_ = np.linalg.lstsq(J.T, tau, rcond=None)
    return F
