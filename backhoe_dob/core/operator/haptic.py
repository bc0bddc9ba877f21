"""Force feedback for haptic devices from the estimated bucket load: the shaping, ROS-free.

Symbols (SI units): ``F`` estimated force of the bucket on the soil, base frame (x forward,
z up) [N]; ``f`` force the device applies to the operator's hand, device frame [N]; ``A``
(3, 3) axis map from the dig frame to the device frame; ``s`` scale [device N per bucket N];
``v_hand`` hand velocity, device frame; ``v_b`` bucket-tip velocity, base frame; times ``t``
in integer nanoseconds of any monotonic clock.

**Sign convention: the device resists the dig.**  The soil pushes back on the bucket with
``-F``; the device renders that reaction, ``f = -s A F`` (after the deadband).  The teleop
mapping that goes with it moves the bucket through the same axes as the hand,
``v_b = k Aᵀ v_hand`` with a gain ``k > 0`` (:func:`bucket_velocity_from_hand`; for the shipped
maps ``A`` is a rotation, so ``Aᵀ = A⁻¹`` and the bucket goes where the hand goes).  The power
the device puts into the hand is then::

    f · v_hand = -s (A F) · v_hand = -s F · (Aᵀ v_hand) = -(s / k) F · v_b  <=  0

because the soil only ever takes work from the bucket: eq. (5) gives
``F = F_r (cos β u + sin β n)`` with ``u`` along the tip's travel, ``n ⊥ u`` and β < π/2, so
``F · v_b = F_r |v_b| cos β >= 0``.  It holds for any ``A`` (the transpose, not the inverse,
is what makes it so).  The deadband and the saturation scale a force by a factor in [0, 1],
and the low-pass and the rate limit move the output along a straight line towards such a
force, so none of them turns a resisting force into a pushing one while the direction of
travel holds (``test/core/test_haptic.py`` checks it as a property, open loop and in the
closed teleop loop).

**Passivity guard.**  That argument is about the true load and the bucket's own motion.  What
is rendered is an estimate, and the bucket follows the command only within its tracking
error: at the start of a cut in hard soil the load step deflects the bucket for some
milliseconds and the estimate follows the deflection, and with a model error (README,
limits) the estimate carries a steady bias.  Either way its reaction can point along the
hand (measured in the closed loop: up to 54 % of the rendered force along the hand's motion
at the start of a hard cut, 86 % for a downward drag with the model 10 % light).  Given the
commanded bucket velocity ``v`` (the bridge reads it from ``teleop/bucket_twist``),
:class:`ForceShaper` removes the part of ``F`` that opposes ``v`` before mapping it, so the
target always has ``F · v >= 0`` and the later stages keep the output in that half-space
while ``v`` holds: ``f · v_hand <= 0`` exactly.  When the command turns, the force built up
for the old direction decays through the low-pass and the rate limit.

:class:`ForceShaper` runs, at every :meth:`ForceShaper.update`::

    F  ->  deadband      F (1 - d / |F|)⁺             (continuous: no step at |F| = d)
       ->  guard         F - min(0, F·v) v / |v|²      v: commanded motion, when known
       ->  map, scale    u = -s A F                    the reaction, device frame
       ->  low-pass      y += (1 - exp(-2π f_c Δt)) (u - y)    exact for any Δt
       ->  saturation    y |y|⁻¹ min(|y|, f_max)       direction kept
       ->  rate limit    |f_k - f_{k-1}| <= r Δt       along the straight line
       ->  f

Saturation and the rate limit act on the Euclidean norm, so the direction is kept and the
output stays inside the ``f_max`` ball (a straight step between two points of a ball stays in
it).  When no valid input came for longer than ``stale_timeout`` the output ramps linearly
from its value at that moment to zero over ``stale_ramp_time`` (the rate limit does not
slow this ramp down, so the time is kept) and stays there; the next valid input starts the
filter from the current output, so the force comes back through the rate limit, never with
a jump.  A non-finite, wrongly sized or implausibly large input raises :class:`InputError`
and changes nothing; the output is always finite.

:class:`JointFeedbackShaper` does the same per joint for one-lever-per-joint rigs: the
reaction torque ``-tau_dis_hat / joint_scale``, low-passed, clipped to [-1, 1] per joint,
rate limited per joint, with the same stale ramp.  A lever that drives its joint at a rate
``q̇_j = k w_j / joint_scale_j`` (``w_j`` the lever's velocity, one ``k > 0`` for all) then
takes power ``-Σ τ̂_j q̇_j / k <= 0`` from the soil in total (``τ_dis · q̇ = F · v_b``); one
lever alone may be pushed while the others resist.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..config.table import checked, section
from ..errors import InputError
from .devices import device_preset
from .passivity import SERIES, PassivityConfig

Array = NDArray[np.float64]

#: Axis map of a 3D Systems Touch (OpenHaptics frame: x right, y up, z towards the user)
#: held by an operator who faces the bucket: forward -> away (-z), up -> up (+y),
#: left (+y of the base) -> left (-x).  Row-major; the device renders ``f = -s A F``.
TOUCH_AXIS_MAP = (0.0, -1.0, 0.0,
                  0.0, 0.0, 1.0,
                  -1.0, 0.0, 0.0)

#: Every axis map the package ships (``haptic.axis_map`` values it documents), by name.
SHIPPED_AXIS_MAPS = {'touch': TOUCH_AXIS_MAP}


def bucket_velocity_from_hand(axis_map: ArrayLike, v_hand: ArrayLike, gain: float = 1.0
                              ) -> Array:
    """The teleop mapping that makes the rendered force resist: ``v_b = gain Aᵀ v_hand``.

    A device driver that commands the bucket from the hand's motion uses this mapping (with
    ``linear.x, linear.z`` of the result on ``teleop/bucket_twist``) so that
    ``f · v_hand <= 0`` for the force of :class:`ForceShaper` (module docstring).

    Parameters
    ----------
    axis_map : (9,) or (3, 3) array
        ``A`` of ``haptic.axis_map``, row-major.
    v_hand : (3,) array
        Hand velocity in the device frame [m/s].
    gain : float
        ``k > 0`` [bucket m/s per hand m/s].

    Returns
    -------
    (3,) array
        Bucket-tip velocity in the base frame [m/s] (y is out of the dig plane).
    """
    if not gain > 0:
        raise ValueError(f'gain must be > 0, got {gain}')
    A = np.asarray(axis_map, dtype=float).reshape(3, 3)
    return gain * (A.T @ np.asarray(v_hand, dtype=float))


@dataclass(frozen=True)
class HapticConfig:
    """Shaping of the bucket force into a device force (see the module docstring).

    Attributes
    ----------
    axis_map : (3, 3) array
        ``A``: device force per unit base-frame force, row-major from 9 values.
    scale : float
        ``s`` [device N per bucket N], > 0.
    deadband : float
        ``d``: bucket forces below this magnitude render nothing [N], >= 0.
    cutoff_hz : float
        Low-pass cut-off ``f_c`` [Hz]; 0 = no filter.
    rate_limit : float
        Largest output change ``r`` [N/s]; 0 = no limit.
    max_force : float
        Saturation ``f_max`` of the output magnitude [N], > 0 (a Touch renders about 3 N).
    max_input_force : float
        A larger input magnitude is rejected as implausible [N].
    stale_timeout : float
        Input older than this counts as stale [s], > 0.
    stale_ramp_time : float
        Time to ramp the output to zero once stale [s]; 0 = at once.
    joint_scale : (n,) array
        Loading torque mapped to ±1 on ``haptic/joint_feedback`` [N m], > 0.
    passivity : str
        ``guard``, ``tdpa``, ``guard+tdpa`` or ``off`` (``haptic.passivity``).
    teleop_gain : float
        ``k`` of :func:`bucket_velocity_from_hand` of the driver that commands the bucket.
    device : str
        ``haptic.device``: a preset of :mod:`backhoe_dob.core.operator.devices`; any but
        ``generic`` replaces ``axis_map`` by the preset's and caps ``max_force`` by its.
    tdpa : PassivityConfig
        The device port's observer and controller (series form: the device has impedance
        causality), from ``haptic.tdpa_*``; ``max_gap`` is ``stale_timeout``.
    """

    axis_map: Array
    scale: float = 0.02
    deadband: float = 5.0
    cutoff_hz: float = 15.0
    rate_limit: float = 40.0
    max_force: float = 2.0
    max_input_force: float = 1.0e5
    stale_timeout: float = 0.1
    stale_ramp_time: float = 0.25
    joint_scale: Array = None  # type: ignore[assignment]
    passivity: str = 'guard'
    teleop_gain: float = 1.0
    tdpa: PassivityConfig = PassivityConfig()
    device: str = 'generic'

    @cached_property
    def hand_map(self) -> Array:
        """(3, 3): the hand velocity per bucket velocity, ``(Aᵀ)⁺ / teleop_gain``: the
        inverse of :func:`bucket_velocity_from_hand` (the pseudo-inverse, so a map that
        drops an axis gives no velocity along it; ``A / teleop_gain`` for the shipped maps,
        which are rotations)."""
        return np.linalg.pinv(self.axis_map.T) / self.teleop_gain

    @property
    def guard(self) -> bool:
        """Whether the commanded motion guards the force (``guard``, ``guard+tdpa``)."""
        return self.passivity in ('guard', 'guard+tdpa')

    @property
    def tdpa_on(self) -> bool:
        """Whether the passivity controller corrects the output (``tdpa``, ``guard+tdpa``)."""
        return self.passivity in ('tdpa', 'guard+tdpa')

    @cached_property
    def joint_scale_list(self) -> list[float]:
        """joint_scale as floats."""
        return [float(x) for x in self.joint_scale]

    @cached_property
    def axis_rows(self) -> tuple[tuple[float, float, float], ...]:
        """The axis map as three row tuples of floats."""
        return tuple(tuple(float(x) for x in row) for row in self.axis_map)

    @classmethod
    def from_values(cls, values: Mapping[str, Any], n_joints: int | None = None
                    ) -> HapticConfig:
        """Validated config from the flat parameter mapping (``haptic.*`` names).

        Raises
        ------
        ConfigError
            Naming the offending parameter.
        """
        v = {k[7:]: x for k, x in checked(values, section('haptic.'), n_joints).items()}
        scale = np.array(v['joint_scale'], dtype=float)
        if n_joints is not None and scale.size == 1:
            scale = np.full(n_joints, scale[0])
        preset = device_preset(v.get('device', 'generic'))
        axis_map = v['axis_map'] if preset.axis_map is None else preset.axis_map
        max_force = min(v['max_force'], preset.max_force)
        return cls(axis_map=np.array(axis_map, dtype=float).reshape(3, 3),
                   scale=v['scale'], deadband=v['deadband'], cutoff_hz=v['cutoff_hz'],
                   rate_limit=v['rate_limit'], max_force=max_force, device=preset.name,
                   max_input_force=v['max_input_force'], stale_timeout=v['stale_timeout'],
                   stale_ramp_time=v['stale_ramp_time'], joint_scale=scale,
                   passivity=v['passivity'], teleop_gain=v['teleop_gain'],
                   tdpa=PassivityConfig(form=SERIES,
                                        velocity_threshold=v['tdpa_velocity_threshold'],
                                        max_damping=v['tdpa_max_damping'],
                                        energy_cap=v['tdpa_energy_cap'],
                                        debt=v['tdpa_debt'], max_gap=v['stale_timeout'],
                                        max_force=max_force,
                                        observe=tdpa_observe(v['tdpa_observer'], preset)))


def tdpa_observe(choice: str, preset) -> str:
    """``haptic.tdpa_observer`` resolved for `preset`: ``auto`` is ``device`` where the
    driver reports the force it applies, else ``sample``."""
    if choice == 'auto':
        return 'device' if preset.reports_force else 'sample'
    return choice


class _RampedShaper:
    """Low-pass, saturation, rate limit and the stale ramp on a vector; the subclasses say
    what saturation and the rate limit measure (a norm or each component).

    The arithmetic is on plain floats: at 1 kHz on 3-vectors that is several times cheaper
    than numpy's per-call overhead.
    """

    def __init__(self, dim: int, cfg: HapticConfig) -> None:
        self.dim = dim
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        """Zero output, no input seen."""
        self._out = [0.0] * self.dim
        self.output = np.zeros(self.dim)
        self._target = [0.0] * self.dim
        self._raw = [0.0] * self.dim
        self._filtered = [0.0] * self.dim
        self._t_ns: int | None = None
        self._input_ns: int | None = None
        self._stale_from: list[float] | None = None
        self._stale_since: int | None = None

    def configure(self, cfg: HapticConfig) -> None:
        """New settings from the next update on; the output carries on from its value."""
        self.cfg = cfg

    @property
    def stale(self) -> bool:
        """No valid input within ``stale_timeout`` of the last update (or none yet)."""
        return self._stale_since is not None or self._input_ns is None

    def _shape_input(self, x: list[float]) -> list[float]:
        raise NotImplementedError

    def _target_of(self, raw: list[float], motion: list[float] | None) -> list[float]:
        return raw

    def _saturate(self, y: list[float]) -> list[float]:
        raise NotImplementedError

    def _limit_step(self, step: list[float], max_step: float) -> list[float]:
        raise NotImplementedError

    def _check(self, value: ArrayLike) -> list[float]:
        try:
            x = [float(v) for v in value]
        except (TypeError, ValueError):
            raise InputError(f'input must be {self.dim} numbers, got {value!r}') from None
        if len(x) != self.dim:
            raise InputError(f'input has {len(x)} values, expected {self.dim}')
        if not all(math.isfinite(v) for v in x):
            raise InputError(f'non-finite input {x}')
        return x

    def update(self, t_ns: int, value: ArrayLike | None = None,
               motion: ArrayLike | None = None) -> Array:
        """Advance to time ``t_ns`` with a new input (or ``None``: none arrived).

        ``motion`` is the commanded bucket velocity (base frame, (3,) [m/s]) where the
        subclass uses it (:class:`ForceShaper`: the passivity guard), ``None`` if unknown.

        Returns
        -------
        (dim,) array
            The output at ``t_ns`` (a copy), always finite.

        Raises
        ------
        InputError
            ``value`` non-finite, wrongly sized or implausible; nothing changed.
        """
        cfg = self.cfg
        raw = None if value is None else self._shape_input(self._check(value))
        if motion is not None:
            motion = [float(v) for v in motion]
            if len(motion) != 3 or not all(math.isfinite(v) for v in motion):
                raise InputError(f'motion must be 3 finite numbers, got {motion}')
        t_ns = int(t_ns)
        dt = 0.0 if self._t_ns is None else max(0, t_ns - self._t_ns) * 1e-9
        self._t_ns = t_ns if self._t_ns is None else max(t_ns, self._t_ns)
        if raw is not None:
            if self._stale_since is not None:  # back from stale: restart from the output
                self._filtered = list(self._out)
                self._stale_since = self._stale_from = None
            self._raw = raw
            self._input_ns = self._t_ns
        elif self._input_ns is not None and self._stale_since is None and \
                self._t_ns - self._input_ns > cfg.stale_timeout * 1e9:
            self._stale_since = self._input_ns + int(cfg.stale_timeout * 1e9)
            self._stale_from = list(self._out)
        if self._stale_since is not None:
            ramp = cfg.stale_ramp_time
            k = 0.0 if ramp <= 0 else max(0.0, 1.0 - (self._t_ns - self._stale_since)
                                          * 1e-9 / ramp)
            out = [v * k for v in self._stale_from]
        elif self._input_ns is None:
            out = self._out
        else:
            self._target = self._target_of(self._raw, motion)  # the newest motion, always
            if cfg.cutoff_hz > 0:
                alpha = 1.0 - math.exp(-2.0 * math.pi * cfg.cutoff_hz * dt)
                self._filtered = [f + alpha * (g - f)
                                  for f, g in zip(self._filtered, self._target)]
            else:
                self._filtered = list(self._target)
            out = self._saturate(self._filtered)
            if cfg.rate_limit > 0:
                step = self._limit_step([a - b for a, b in zip(out, self._out)],
                                        cfg.rate_limit * dt)
                out = [b + s for b, s in zip(self._out, step)]
        if not all(math.isfinite(v) for v in out):  # cannot happen with finite inputs
            self.reset()
            out = self._out
        self._out = list(out)
        self.output = np.array(self._out)
        return self.output.copy()


class ForceShaper(_RampedShaper):
    """Bucket force (base frame) -> device force (device frame); see the module docstring.

    Examples
    --------
    >>> shaper = ForceShaper(cfg)
    >>> f = shaper.update(t_ns, (120.0, 0.0, -40.0))   # on a new estimate
    >>> f = shaper.update(t_ns)                        # on a timer tick without one
    >>> f = shaper.update(t_ns, motion=(-0.2, 0.0, 0.0))   # guarded by the command
    """

    def __init__(self, cfg: HapticConfig) -> None:
        super().__init__(3, cfg)

    def _shape_input(self, F: list[float]) -> list[float]:
        cfg = self.cfg
        mag = math.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2])
        if mag > cfg.max_input_force:
            raise InputError(f'implausible force {mag:.3g} N (> {cfg.max_input_force:g} N)')
        if mag <= cfg.deadband:
            return [0.0, 0.0, 0.0]
        k = 1.0 - cfg.deadband / mag
        return [k * F[0], k * F[1], k * F[2]]

    def _target_of(self, F: list[float], motion: list[float] | None) -> list[float]:
        """Guard, then map: the reaction ``-s A F`` to a deadbanded bucket force ``F``."""
        if motion is not None:
            # passivity guard: drop the part of F that opposes the commanded motion, so the
            # reaction never points along the hand that commands it (module docstring)
            vv = motion[0] * motion[0] + motion[1] * motion[1] + motion[2] * motion[2]
            fv = F[0] * motion[0] + F[1] * motion[1] + F[2] * motion[2]
            if fv < 0.0 and vv > 0.0:
                c = fv / vv
                F = [F[0] - c * motion[0], F[1] - c * motion[1], F[2] - c * motion[2]]
        k = -self.cfg.scale  # the reaction: minus the bucket's force on the soil
        return [k * (r[0] * F[0] + r[1] * F[1] + r[2] * F[2]) for r in self.cfg.axis_rows]

    def _saturate(self, y: list[float]) -> list[float]:
        mag = math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2])
        if mag <= self.cfg.max_force:
            return y
        k = self.cfg.max_force / mag
        return [v * k for v in y]

    def _limit_step(self, step: list[float], max_step: float) -> list[float]:
        mag = math.sqrt(sum(v * v for v in step))
        if mag <= max_step:
            return step
        k = max_step / mag
        return [v * k for v in step]


class JointFeedbackShaper(_RampedShaper):
    """Loading torque (n,) [N m] -> normalized lever feedback in [-1, 1] per joint.

    The reaction ``-tau_dis_hat / joint_scale``, low-passed with ``cutoff_hz``, clipped to
    [-1, 1] per joint, each joint's change limited to ``rate_limit / max_force`` per second
    (the force channel's full-scale slew), the same stale ramp.  No deadband.
    """

    def __init__(self, cfg: HapticConfig, n: int | None = None) -> None:
        super().__init__(len(cfg.joint_scale) if n is None else n, cfg)

    def _shape_input(self, tau: list[float]) -> list[float]:
        cfg = self.cfg
        scale = cfg.joint_scale_list
        if len(scale) == 1:
            scale = scale * len(tau)
        if any(abs(v) > cfg.max_input_force for v in tau):
            raise InputError(f'implausible torque {max(abs(v) for v in tau):.3g} N m')
        return [-v / s for v, s in zip(tau, scale)]  # the reaction on each joint

    def _saturate(self, y: list[float]) -> list[float]:
        return [min(1.0, max(-1.0, v)) for v in y]

    def _limit_step(self, step: list[float], max_step: float) -> list[float]:
        m = max_step / self.cfg.max_force
        return [min(m, max(-m, v)) for v in step]
