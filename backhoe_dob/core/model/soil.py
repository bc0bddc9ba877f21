"""Soil-bucket load, paper eqs. (2)-(5), in the dig plane.

Resistance (eq. 5)::

    F_r = k_p [k_s b h + mu N + eps (1 + v_s / v_b) v_d]

with ``h`` the cut depth of the bucket tip below the ground profile, ``b`` the cut width and
``v_d`` the soil collected so far (capped at the bucket volume ``v_b``), swept in at
``dv_d/dt = b h |ṗ_tip|``.  The resistance acts along the direction of digging: the load
``F_L`` the bucket must push through the soil points along the tip's direction of travel
``u``, tilted by the paper's ``beta`` towards the upward normal ``n`` of the path::

    F_L = F_r (cos(beta) u + sin(beta) n)

whose horizontal and vertical components are exactly eq. (4),
``F_t = F_r cos(theta_dg - beta)``, ``F_n = -F_r sin(theta_dg - beta)``, with ``theta_dg``
the angle of the cut below the horizontal.  ``F_L`` is the force of the bucket on the soil
(minus the soil's force on the bucket), so the loading torque of eq. (2) is
``tau_dis = J(q)ᵀ F_L``, the torque the joints must supply, consistent with
``M a + N = tau - tau_dis``.

Out of the ground the load is zero; it fades in over the first ``fade_depth`` of cut (a
smoothstep), so the force has no jump when the tip leaves the ground with soil in the
bucket.  At a standstill the direction of travel is undefined; ``u`` is regularized as
``ṗ / sqrt(|ṗ|² + v_eps²)`` so the load fades out below about ``v_eps``.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SoilParams:
    """Parameters of eq. (5) and the ground; see README "Chosen parameters" for the values.

    Attributes
    ----------
    k_p : float
        Specific resistance factor [-].
    k_s : float
        Specific cutting resistance [N/m²].
    width : float
        Cut width b [m].
    mu : float
        Bucket-soil friction coefficient [-].
    pressure_force : float
        Pressure force N of the bucket on the soil [N].
    eps : float
        Filling resistance coefficient ε [N/m³].
    prism_volume : float
        Volume of the soil prism ahead of the bucket v_s [m³].
    bucket_volume : float
        Bucket volume v_b [m³].
    beta : float
        Tilt of the resultant towards the path normal [rad] (0.1 ≤ β ≤ 0.45).
    ground_x, ground_z : tuple of float
        Ground profile as a piecewise-linear z(x) [m]; held flat beyond its ends.
    fade_depth : float
        Cut depth over which the load fades in [m].
    v_eps : float
        Speed below which the load fades out [m/s].
    density : float
        Bulk density of the soil that enters the bucket [kg/m³]: the retained soil's mass
        is ``density * v_d``.  Table 2 prints 1.3 kg/m³, which is 1000 times lighter than
        air-dry soil; we read it as 1.3 t/m³ (loose earth, 1.2-1.5 t/m³).  Only the
        ``dig-swing-dump`` cycle carries the soil as a payload (docs/payload.md); the
        paper's planar dig leaves its weight out, as the paper does.
    """

    k_p: float = 1.0
    k_s: float = 250.0
    width: float = 0.6
    mu: float = 0.1
    pressure_force: float = 1.0
    eps: float = 250.0
    prism_volume: float = 0.05
    bucket_volume: float = 0.1
    beta: float = 0.1
    ground_x: tuple[float, ...] = (-1.0, 6.0)
    ground_z: tuple[float, ...] = (0.0, 0.0)
    fade_depth: float = 0.02
    v_eps: float = 0.01
    density: float = 1300.0


@dataclass(frozen=True)
class PayloadParams:
    """The retained soil as a body on the bucket, and how it is weighed (docs/payload.md).

    Attributes
    ----------
    com : (3,) tuple
        Centre of the soil in the bucket link frame [m] (x along the bucket from its pivot
        to the tip, z away from the opening: the soil sits in the cup behind the rim).
    size : (3,) tuple
        Extents of the box the soil fills, along the bucket frame axes [m].  The body keeps
        this shape at any fill (its density scales with ``v_d``), so its inertia is
        ``mass`` times :meth:`unit_inertia` and its centre does not move.
    hold_elevation, empty_elevation : float
        Out of the ground the bucket holds all of ``v_b`` while its opening faces at least
        ``hold_elevation`` above the horizontal, nothing at ``empty_elevation`` or below,
        and a smoothstep in between [rad]: what exceeds that capacity falls out (the dump).
        In the cut the surrounding soil keeps it in.
    swing_threshold : float
        A swing is weighed while the swing joint's rate exceeds this [rad/s].
    publish_period : float
        Sim time between two published payload samples [s].
    tare_model : {'links', 'arm', 'motion'}
        How the tare swing's bias carries over to the loaded swings
        (:class:`~..control.payload.PayloadEstimator`).
    """

    com: tuple[float, float, float] = (0.275, 0.0, 0.12)
    size: tuple[float, float, float] = (0.45, 0.6, 0.3)
    hold_elevation: float = 0.35
    empty_elevation: float = -0.17
    swing_threshold: float = 0.05
    publish_period: float = 0.01
    tare_model: str = 'links'

    def unit_inertia(self) -> Array:
        """Rotational inertia of 1 kg of the box about its centre, bucket frame (3, 3)."""
        lx, ly, lz = self.size
        return np.diag([(ly * ly + lz * lz) / 12.0, (lx * lx + lz * lz) / 12.0,
                        (lx * lx + ly * ly) / 12.0])

    def capacity_fraction(self, phi: float) -> float:
        """Share of the bucket volume it holds out of the ground at bucket angle ``phi``.

        The opening faces ``-z`` of the bucket frame, so its elevation ``e`` above the
        horizontal has ``sin e = -cos(phi)``; the compiled plant uses the same formula.
        """
        s = -math.cos(phi)
        lo, hi = math.sin(self.empty_elevation), math.sin(self.hold_elevation)
        x = (s - lo) / (hi - lo)
        if x >= 1.0:
            return 1.0
        if x <= 0.0:
            return 0.0
        return x * x * (3.0 - 2.0 * x)


class SoilModel:
    """Evaluate the bucket load from the tip's position and velocity in the dig plane."""

    def __init__(self, params: SoilParams) -> None:
        self.params = params
        gx = [float(x) for x in params.ground_x]
        gz = [float(z) for z in params.ground_z]
        self._gx, self._gz = gx, gz
        # slopes of the piecewise-linear profile, for a bisect lookup without numpy
        self._slope = [(gz[i + 1] - gz[i]) / (gx[i + 1] - gx[i]) for i in range(len(gx) - 1)]
        p = params
        self._c0 = p.k_p * p.mu * p.pressure_force
        self._c_cut = p.k_p * p.k_s * p.width
        self._c_fill = p.k_p * p.eps * (1.0 + p.prism_volume / p.bucket_volume)
        self._cb = math.cos(p.beta)
        self._sb = math.sin(p.beta)

    def ground_height(self, x: float) -> float:
        """Ground surface z at horizontal position x [m]."""
        gx = self._gx
        if x <= gx[0]:
            return self._gz[0]
        if x >= gx[-1]:
            return self._gz[-1]
        i = bisect.bisect_right(gx, x) - 1
        return self._gz[i] + self._slope[i] * (x - gx[i])

    def depth(self, x: float, z: float) -> float:
        """Cut depth h ≥ 0 of a point below the ground [m]."""
        return max(0.0, self.ground_height(x) - z)

    def load(self, x: float, z: float, xd: float, zd: float, v_d: float
             ) -> tuple[float, float, float, float]:
        """Load on the bucket tip and the rate at which soil enters the bucket.

        Parameters
        ----------
        x, z : float
            Tip position in the dig plane [m].
        xd, zd : float
            Tip velocity [m/s].
        v_d : float
            Soil already in the bucket [m³].

        Returns
        -------
        (F_x, F_z, F_r, dv_d/dt)
            ``F_L`` components [N] (force of the bucket on the soil), the resistance
            magnitude of eq. (5) [N] and the filling rate [m³/s].
        """
        h = self.ground_height(x) - z
        if h <= 0.0:
            return 0.0, 0.0, 0.0, 0.0
        return self.load_at_depth(h, xd, zd, v_d)

    def load_at_depth(self, h: float, xd: float, zd: float, v_d: float
                      ) -> tuple[float, float, float, float]:
        """:meth:`load` for a tip already known to be ``h > 0`` below the ground [m]."""
        p = self.params
        r = h / p.fade_depth
        gate = 1.0 if r >= 1.0 else r * r * (3.0 - 2.0 * r)
        F_r = gate * (self._c_cut * h + self._c0 + self._c_fill * v_d)
        speed2 = xd * xd + zd * zd
        inv = 1.0 / math.sqrt(speed2 + p.v_eps * p.v_eps)
        ux, uz = xd * inv, zd * inv
        # upward normal of the path: u turned by +90 deg when moving forward (+x), -90 deg
        # when moving back; tanh keeps the switch smooth through a vertical cut.
        s = math.tanh(xd / p.v_eps)
        nx, nz = -s * uz, s * ux
        Fx = F_r * (self._cb * ux + self._sb * nx)
        Fz = F_r * (self._cb * uz + self._sb * nz)
        fill = 0.0 if v_d >= p.bucket_volume else p.width * h * math.sqrt(speed2)
        return Fx, Fz, F_r, fill
