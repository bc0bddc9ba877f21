"""Bilateral teleoperation: the haptic device's pose commands the bucket, ROS-free.

The force channel (:mod:`.haptic`) brings the estimated load to the hand; this is the other
way: the hand's position on the device becomes a ``teleop/bucket_twist`` that the trajectory
node integrates (:mod:`.teleop`, with its workspace box, joint limits, speed and acceleration
limits and its deadman), so the device drives the bucket through the one teleop path every
other frontend uses.

Symbols (SI units): ``p`` the device's position in the driver's frame [m]; ``p0`` where it
was when the clutch engaged; ``d = p - p0`` its displacement, clamped to the ball of radius
``R`` (direction kept); ``A`` the preset's axis map (device axes per base axis); ``e`` the
dig-plane part (x, z) of ``Aᵀ d``, the displacement in the base frame (the transpose, as in
:func:`~.haptic.bucket_velocity_from_hand`, so the bucket goes where the hand goes and the
rendered reaction resists it); ``v`` the commanded tip velocity (base frame, x forward, z up)
[m/s], ``|v| <= v_max``.

**position–rate** (``rate``, the default of a bilateral device): the hand's offset from the
engage point sets the bucket's velocity, ``v = k (|e| - δ)⁺ e / |e|`` (deadband ``δ``,
continuous: no step at ``|e| = δ``; gain ``k`` [bucket m/s per device m]), saturated at
``v_max``.  A small device (a few centimetres of travel) drives a workspace of metres this
way, as excavator joysticks and the rate-control haptics literature do.

**position–position** (``position``): the bucket tip is to be offset by ``o = c e`` (scale
``c`` [bucket m per device m]) from where it was at the engage point.  The bridge cannot see
the bucket, so it keeps ``r``, the offset its own commands have asked for since the engage
point (the integral of the twists it sent, each held until the next), and commands the rate
towards the target, ``v = k_p (o - r)`` [``k_p`` in 1/s], saturated at ``v_max``.  The
twist still goes through the integrator, whose clamps stay in force; where one holds the
bucket back ``r`` runs ahead of the bucket, and the correspondence shifts by that much (as
after a clutch re-index).

**The swing** is rate-controlled in both modes, as an excavator's swing lever is: the
sideways part ``e_y`` of ``Aᵀ d`` (base y, left) sets the swing rate
``ω = k_s sign(e_y) (|e_y| - δ)⁺`` (``k_s`` [rad/s per device m], 0: no swing; left is
counterclockwise seen from above, so the bucket goes where the hand goes).  The trajectory
node clamps it to ``teleop.max_swing_rate``; on a chain without a swing it moves nothing.

**Clutch.**  Motion is commanded only while the clutch is engaged and the pose fresh.  At
each engagement ``p0`` is taken anew (re-indexing: the operator can re-centre the hand with
the clutch open), ``r`` is zeroed.  When the clutch opens, the pose goes stale or turns
non-finite, :meth:`BilateralMapping.update` returns one zero twist (the trajectory node
brakes at once, without waiting for its deadman) and then nothing (``None``: send nothing,
so another frontend may command).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ..config.table import checked, section
from ..errors import InputError
from .commands import ZERO_TWIST, BucketTwist

__all__ = ['BilateralConfig', 'BilateralMapping']


@dataclass(frozen=True)
class BilateralConfig:
    """The mapping's settings (``haptic.bilateral*``, whose defaults and bounds are in the
    parameter table; see the module docstring).

    Attributes
    ----------
    axis_map : tuple of 9 float
        ``A`` row-major (the preset's, or ``haptic.axis_map``).
    mode : str
        ``off``, ``rate`` (position–rate) or ``position`` (position–position).
    gain : float
        ``k`` of ``rate`` [bucket m/s per device m], > 0.
    deadband : float
        ``δ`` of ``rate`` [device m], >= 0, below ``radius``.
    radius : float
        ``R``: the displacement is clamped to this ball [device m], > 0.
    scale : float
        ``c`` of ``position`` [bucket m per device m], > 0.
    position_gain : float
        ``k_p`` of ``position`` [1/s], > 0.
    swing_gain : float
        ``k_s`` [swing rad/s per device m], >= 0.
    max_speed : float
        ``v_max`` [m/s], > 0.
    rate : float
        Twists published a second while engaged [Hz].
    timeout : float
        The pose and the clutch are stale after this long without a message [s].
    """

    axis_map: tuple[float, ...]
    mode: str
    gain: float
    deadband: float
    radius: float
    scale: float
    position_gain: float
    swing_gain: float
    max_speed: float
    rate: float
    timeout: float

    @classmethod
    def from_values(cls, values: Mapping[str, Any], axis_map: Sequence[float]
                    ) -> BilateralConfig:
        """Validated settings from the flat parameter mapping; raises ConfigError."""
        v = {k[len('haptic.bilateral'):].lstrip('_') or 'mode': x
             for k, x in checked(values, section('haptic.bilateral')).items()}
        return cls(axis_map=tuple(float(x) for x in np.asarray(axis_map, float).ravel()), **v)

    @property
    def on(self) -> bool:
        return self.mode != 'off'


def _finite3(p, what: str) -> tuple[float, float, float]:
    try:
        x = tuple(float(v) for v in p)
    except (TypeError, ValueError):
        raise InputError(f'{what} must be 3 numbers, got {p!r}') from None
    if len(x) != 3:
        raise InputError(f'{what} has {len(x)} values, expected 3')
    if not all(math.isfinite(v) for v in x):
        raise InputError(f'non-finite {what} {x}')
    return x


def _saturate(vx: float, vz: float, vmax: float) -> tuple[float, float]:
    speed = math.hypot(vx, vz)
    if speed > vmax:
        return vx * vmax / speed, vz * vmax / speed
    return vx, vz


class BilateralMapping:
    """Device pose and clutch -> bucket twist commands (module docstring).

    Call :meth:`update` every publishing period with the newest fresh position (``None``
    when there is none, or it is stale) and whether the clutch is engaged; it returns the
    twist to send, or ``None`` for nothing.
    """

    def __init__(self, cfg: BilateralConfig) -> None:
        self.cfg = cfg
        self.engaged = False
        self.origin: tuple[float, float, float] | None = None   # p0, device frame
        self.offset = (0.0, 0.0)     # r: the commanded offset since the engage point
        self.last = ZERO_TWIST       # the twist last returned
        self.t_ns: int | None = None
        self.displacement = (0.0, 0.0)  # e, the clamped dig-plane displacement [m]
        self.lateral = 0.0              # e_y, its sideways part (base y) [m]
        self.engagements = 0
        self._stop_owed = False      # a rejected position ended an engagement

    def configure(self, cfg: BilateralConfig) -> None:
        """New gains from the next update on (an engagement carries on)."""
        self.cfg = cfg

    def release(self) -> BucketTwist | None:
        """Disengage: a zero twist if motion was being commanded (or an engagement ended on
        a rejected position since the last call), else None."""
        was = self.engaged or self._stop_owed
        self.engaged, self.origin, self.t_ns, self._stop_owed = False, None, None, False
        self.offset, self.last, self.displacement = (0.0, 0.0), ZERO_TWIST, (0.0, 0.0)
        self.lateral = 0.0
        return ZERO_TWIST if was else None

    def plane_displacement(self, p: tuple[float, float, float]) -> tuple[float, float]:
        """``e``: the displacement from the engage point, clamped to the radius (device
        frame, 3D), in the base frame's dig plane (x, z)."""
        bx, _, bz = self.base_displacement(p)
        return bx, bz

    def base_displacement(self, p: tuple[float, float, float]
                          ) -> tuple[float, float, float]:
        """``Aᵀ d``: the displacement from the engage point, clamped to the radius (device
        frame, 3D), in the base frame (x forward, y left, z up)."""
        o = self.origin
        d = [p[0] - o[0], p[1] - o[1], p[2] - o[2]]
        n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        R = self.cfg.radius
        if n > R:
            d = [x * R / n for x in d]
        A = self.cfg.axis_map  # row i: device axis i per base axis; Aᵀ d = sum_i d_i A[i, :]
        bx = d[0] * A[0] + d[1] * A[3] + d[2] * A[6]
        by = d[0] * A[1] + d[1] * A[4] + d[2] * A[7]
        bz = d[0] * A[2] + d[1] * A[5] + d[2] * A[8]
        return bx, by, bz

    def update(self, t_ns: int, position: Sequence[float] | None, engaged: bool
               ) -> BucketTwist | None:
        """The twist to send at ``t_ns`` (ns, any monotonic clock), or None.

        Raises
        ------
        InputError
            A non-finite or wrongly sized position.  The engagement ends (a new engage
            point is taken once positions are good again), and the zero twist that stops
            the bucket is what the next :meth:`release` (or :meth:`update` without a
            position) returns: call it at once.
        """
        if position is None or not engaged:
            return self.release()
        try:
            p = _finite3(position, 'device position')
        except InputError:
            owed = self.engaged or self._stop_owed
            self.release()
            self._stop_owed = owed
            raise
        cfg = self.cfg
        t_ns = int(t_ns)
        if not self.engaged:
            self.engaged, self.origin, self.t_ns = True, p, t_ns
            self.offset = (0.0, 0.0)
            self.engagements += 1
        dt = min(max(0, t_ns - self.t_ns) * 1e-9, cfg.timeout)
        self.t_ns = max(self.t_ns, t_ns)
        ex, ey, ez = self.base_displacement(p)
        self.displacement, self.lateral = (ex, ez), ey
        if cfg.mode == 'position':
            # r: what the twists sent so far asked for, each held until the next
            rx = self.offset[0] + self.last.vx * dt
            rz = self.offset[1] + self.last.vz * dt
            self.offset = (rx, rz)
            k = cfg.position_gain
            vx, vz = k * (cfg.scale * ex - rx), k * (cfg.scale * ez - rz)
        else:
            mag = math.hypot(ex, ez)
            if mag <= cfg.deadband:
                vx = vz = 0.0
            else:
                g = cfg.gain * (mag - cfg.deadband) / mag
                vx, vz = g * ex, g * ez
        vx, vz = _saturate(vx, vz, cfg.max_speed)
        wz = math.copysign(cfg.swing_gain * max(0.0, abs(ey) - cfg.deadband), ey)
        self.last = BucketTwist(vx, vz, 0.0, wz)
        return self.last
