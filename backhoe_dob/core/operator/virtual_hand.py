"""A virtual operator holding a virtual haptic device, for tests and benches, ROS-free.

The hand is a mass-spring-damper pulled towards where the operator means it to be,
``x_ref(t)``; it grips the device rigidly, so the two move as one body of mass ``m_h + m_d``::

    (m_h + m_d) a = k_h (x_ref - x) + b_h (v_ref - v) - b_d v + f

with ``f`` the force the device renders onto the hand (device frame, [N]) and ``b_d`` the
device's own damping (friction of its linkage, to ground).  Integrated at a fixed period
(1 kHz by default) with the semi-implicit (symplectic) Euler step, velocity first: for the
undamped spring it neither gains nor loses energy on average, so a growing oscillation in a
closed loop is the loop's, not the integrator's.  The device's pose and velocity are the
hand's.

Defaults: an operator's relaxed grip on a desktop device (the ranges of the haptics
literature: arm mass 0.2-1 kg, grip stiffness 100-1000 N/m, damping 2-10 N s/m) and a
Touch-sized device (about 0.05 kg effective mass, little damping).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class HandParams:
    """The virtual operator and device.

    Attributes
    ----------
    hand_mass, hand_stiffness, hand_damping : float
        ``m_h`` [kg], ``k_h`` [N/m], ``b_h`` [N s/m] of the operator's hand and arm.
    device_mass, device_damping : float
        ``m_d`` [kg] and ``b_d`` [N s/m] of the device.
    dt : float
        Integration period [s] (the device loop's: 1 ms).
    """

    hand_mass: float = 0.5
    hand_stiffness: float = 200.0
    hand_damping: float = 4.0
    device_mass: float = 0.05
    device_damping: float = 0.5
    dt: float = 0.001

    def __post_init__(self) -> None:
        if not (self.hand_mass + self.device_mass > 0 and self.dt > 0):
            raise ValueError('the hand and device need a mass and the step a period')
        if min(self.hand_stiffness, self.hand_damping, self.device_damping,
               self.hand_mass, self.device_mass) < 0:
            raise ValueError('masses, stiffness and dampings must be >= 0')


class VirtualHand:
    """Hand plus device: :meth:`step` takes the rendered force, returns pose and velocity.

    Parameters
    ----------
    params : HandParams
    x0 : (3,) array, optional
        Initial pose (at rest) [m]; zero by default.
    """

    def __init__(self, params: HandParams = HandParams(), x0: Sequence[float] | None = None
                 ) -> None:
        self.p = params
        self._x = [0.0, 0.0, 0.0] if x0 is None else [float(a) for a in x0]
        self._v = [0.0, 0.0, 0.0]
        self.t = 0.0

    def step(self, force: Sequence[float], x_ref: Sequence[float],
             v_ref: Sequence[float] | None = None) -> tuple[Array, Array]:
        """Advance one period with the rendered ``force`` held.

        Plain float arithmetic on the three axes: numpy's per-call overhead made a step
        cost 76 us, too much for a virtual device publishing at 1 kHz beside the bridge on
        a 2-core machine.

        Returns
        -------
        x, v : (3,) arrays
            The device's pose [m] and velocity [m/s] at the end of the period (copies).
        """
        p = self.p
        k, b, bd, dt = p.hand_stiffness, p.hand_damping, p.device_damping, p.dt
        m = p.hand_mass + p.device_mass
        vr = (0.0, 0.0, 0.0) if v_ref is None else v_ref
        x, v = self._x, self._v
        for i, (xr, vri, f) in enumerate(zip(x_ref, vr, force)):
            v[i] += dt * (k * (xr - x[i]) + b * (vri - v[i]) - bd * v[i] + f) / m
            x[i] += dt * v[i]
        self.t += dt
        return np.array(x), np.array(v)

    @property
    def x(self) -> Array:
        """The device's pose [m] (a copy)."""
        return np.array(self._x)

    @property
    def v(self) -> Array:
        """The device's velocity [m/s] (a copy)."""
        return np.array(self._v)
