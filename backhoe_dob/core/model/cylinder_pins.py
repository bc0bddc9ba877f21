"""Cylinder kinematics from two pins, read off the Pinocchio model.

Pin ``a`` sits in the parent link's frame, pin ``b`` in the child link's (the joint's)
frame; both frames and the joint placement and axis are read from the Pinocchio model.
With ``w = R_pᵀ (t_p - a)`` (``(R_p, t_p)`` the joint placement in the parent joint's frame,
``a`` there too) and Rodrigues' formula for the rotation by ``q`` about the axis ``u``::

    l(q)² = c0 + c1 cos q + c2 sin q,       η(q) = (c2 cos q - c1 sin q) / (2 l)
    c0 = |w|² + |b|² + 2 (w·u)(u·b),  c1 = 2 (w·b - (w·u)(u·b)),  c2 = 2 w·(u × b)

(the triangle ``l² = a² + c² - 2 a c cos(q + φ)`` of a planar arm is the special case).  The
piston position is ``x = l - l_min``, ``l_min``/``l_max`` the extremes of ``l`` over the
URDF joint range (the cylinder's stroke ends are the joint limits), stroke ``s``
(:mod:`.hydraulics` builds the actuators from these).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError

Array = NDArray[np.float64]

#: The links the pins of each cylinder's joint sit on (parent, child).
PIN_LINKS = {'boom': ('turret', 'boom_link'), 'stick': ('boom_link', 'stick_link'),
             'bucket': ('stick_link', 'bucket_link')}
#: Samples of the joint range where a pin geometry is checked.
RANGE_SAMPLES = 721


def _parent(frame) -> int:
    return frame.parentJoint if hasattr(frame, 'parentJoint') else frame.parent


def _frame_parent(frame) -> int:
    return frame.parentFrame if hasattr(frame, 'parentFrame') else frame.previousFrame


def _joint_axis(pm, j: int) -> Array:
    kind = pm.joints[j].shortname()
    axes = {'JointModelRX': (1.0, 0.0, 0.0), 'JointModelRY': (0.0, 1.0, 0.0),
            'JointModelRZ': (0.0, 0.0, 1.0)}
    if kind in axes:
        return np.array(axes[kind])
    if kind == 'JointModelRevoluteUnaligned':
        return np.array(pm.joints[j].extract().axis, dtype=float)
    raise ConfigError(f'hydraulic actuation needs revolute joints; {pm.names[j]!r} is {kind}')


def pin_coefficients(pm, joint: str, pins: Sequence[float]) -> tuple[float, float, float]:
    """``(c0, c1, c2)`` of ``l(q)² = c0 + c1 cos q + c2 sin q`` for a cylinder on ``joint``
    of the Pinocchio model ``pm`` with ``pins = (a_x, a_z, b_x, b_z)`` (see the module
    docstring): pin a in the joint's parent link frame, pin b in its child link frame."""
    if not pm.existJointName(joint):
        raise ConfigError(f'the model has no joint {joint!r} for its cylinder')
    j = pm.getJointId(joint)
    jframe = pm.frames[pm.getFrameId(joint)]
    parent_link = pm.frames[_frame_parent(jframe)]
    child = [f for f in pm.frames if _frame_parent(f) == pm.getFrameId(joint)
             and _parent(f) == j]
    if not child:
        raise ConfigError(f'joint {joint!r} carries no link for its cylinder pin')
    ax, az, bx, bz = (float(x) for x in pins)
    a = parent_link.placement.act(np.array([ax, 0.0, az]))  # in the parent joint's frame
    b = child[0].placement.act(np.array([bx, 0.0, bz]))     # in the joint's frame
    placement = pm.jointPlacements[j]
    u = _joint_axis(pm, j)
    w = np.asarray(placement.rotation).T @ (np.asarray(placement.translation) - a)
    wu, ub = float(w @ u), float(u @ b)
    c0 = float(w @ w + b @ b + 2.0 * wu * ub)
    c1 = float(2.0 * (w @ b - wu * ub))
    c2 = float(2.0 * (w @ np.cross(u, b)))
    return c0, c1, c2


def length_and_lever(c: tuple[float, float, float], q: float) -> tuple[float, float]:
    """``l(q)`` [m] and ``η(q) = ∂l/∂q`` [m/rad] from :func:`pin_coefficients`."""
    c0, c1, c2 = c
    cq, sq = math.cos(q), math.sin(q)
    l = math.sqrt(max(c0 + c1 * cq + c2 * sq, 0.0))
    return l, (c2 * cq - c1 * sq) / (2.0 * l) if l > 0.0 else 0.0


def pins_length_range(pm, joint: str, pins: Sequence[float], lower: float, upper: float
                      ) -> tuple[float, float]:
    """Shortest and longest pin-to-pin length over ``[lower, upper]`` [m] (sampled, and the
    analytic extremes of ``c1 cos q + c2 sin q`` inside the range)."""
    c = pin_coefficients(pm, joint, pins)
    qs = list(np.linspace(lower, upper, RANGE_SAMPLES))
    phase = math.atan2(c[2], c[1])  # extremes of c1 cos q + c2 sin q at q = phase + kπ
    for k in range(-4, 5):
        q = phase + k * math.pi
        if lower <= q <= upper:
            qs.append(q)
    sq = [c[0] + c[1] * math.cos(q) + c[2] * math.sin(q) for q in qs]
    return math.sqrt(max(min(sq), 0.0)), math.sqrt(max(max(sq), 0.0))


def full_model(urdf_path: str):
    """The URDF's unreduced Pinocchio model (cached by path and mtime, never modified)."""
    from pathlib import Path

    from .backhoe import _reduced_model
    path = Path(urdf_path)
    return _reduced_model(str(path), path.stat().st_mtime_ns, ())


def check_pins(urdf_path: str, joint: str, pins: Sequence[float]) -> bool:
    """The pins of ``joint``'s cylinder keep a positive length (at least 1 cm: pins that
    meet or pass through each other are not a cylinder) over the URDF joint range."""
    try:
        pm = full_model(urdf_path)
    except (ConfigError, OSError):
        return True  # the URDF's own rule refuses it
    j = pm.getJointId(joint) if pm.existJointName(joint) else 0
    if j == 0:
        return True
    lo, hi = float(pm.lowerPositionLimit[j - 1]), float(pm.upperPositionLimit[j - 1])
    return pins_length_range(pm, joint, pins, lo, hi)[0] >= 0.01
