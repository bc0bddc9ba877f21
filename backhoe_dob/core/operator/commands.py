"""Teleop commands from outside: the bucket twist, its frame, clamping, JSON parsing, and the
gateway's settings.

ROS-free.  A command (a ``teleop/bucket_twist`` from a joystick driver, or a JSON message
from the gateway's clients) is a tip velocity in the dig plane, a bucket curl rate and a swing rate
(the dig plane turning about the base's vertical axis, on a chain with a swing joint).
Everything from outside passes :func:`clamp_twist` — finite numbers only, tip speed, curl
rate and swing rate clamped — and the JSON ones :func:`parse_twist_json` first, which bounds
their size and shape.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple

from ..config.table import checked, section
from ..errors import InputError


#: Frames a ``teleop/bucket_twist`` may be expressed in: the dig frame ``base_link`` (x
#: forward, z up), or none given (``''``, as a plain Twist or a hand-typed ``ros2 topic pub``
#: has), which means ``base_link``.  No transform from any other frame is known here (the
#: suite runs no tf tree), so a twist in another frame is refused rather than misread.
TWIST_FRAMES = ('base_link', '')


def check_twist_frame(frame_id: Any) -> None:
    """Raise :class:`InputError` unless ``frame_id`` is one of :data:`TWIST_FRAMES`."""
    if not isinstance(frame_id, str):
        raise InputError(f'header.frame_id must be a string, got {type(frame_id).__name__}')
    if frame_id not in TWIST_FRAMES:
        raise InputError(f'twist in frame {frame_id[:40]!r}: only base_link (or no frame) '
                         'is accepted, no transform from it is known')


class BucketTwist(NamedTuple):
    """A teleop command: tip velocity in the dig plane [m/s] (linear.x along the arm, out
    from the swing axis; linear.z up), bucket curl rate [rad/s] (angular.y) and swing rate
    [rad/s] (angular.z, counterclockwise seen from above: the swing joint's axis)."""

    vx: float
    vz: float
    wy: float
    wz: float = 0.0


ZERO_TWIST = BucketTwist(0.0, 0.0, 0.0, 0.0)


def clamp_twist(vx: float, vz: float, wy: float, wz: float = 0.0, *, max_tip_speed: float,
                max_curl_rate: float, max_swing_rate: float) -> BucketTwist:
    """A command inside the limits: tip speed clamped by its norm (direction kept), curl and
    swing rate by their magnitudes.

    Raises
    ------
    InputError
        A component that is not a finite number.
    """
    vals = []
    for name, x in (('linear.x', vx), ('linear.z', vz), ('angular.y', wy),
                    ('angular.z', wz)):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise InputError(f'{name} must be a number, got {type(x).__name__}')
        x = float(x)
        if not math.isfinite(x):
            raise InputError(f'{name} is not finite ({x})')
        vals.append(x)
    vx, vz, wy, wz = vals
    speed = math.hypot(vx, vz)
    if speed > max_tip_speed:
        vx, vz = vx * max_tip_speed / speed, vz * max_tip_speed / speed
    wy = min(max(wy, -max_curl_rate), max_curl_rate)
    wz = min(max(wz, -max_swing_rate), max_swing_rate)
    return BucketTwist(vx, vz, wy, wz)


def _vector(obj: Any, where: str) -> tuple[float, float, float]:
    if obj is None:
        return 0.0, 0.0, 0.0
    if not isinstance(obj, dict):
        raise InputError(f'{where} must be an object with x, y, z')
    extra = set(obj) - {'x', 'y', 'z'}
    if extra:
        raise InputError(f'{where} has unknown field {sorted(extra)[0]!r}')
    out = []
    for k in ('x', 'y', 'z'):
        x = obj.get(k, 0.0)
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise InputError(f'{where}.{k} must be a number')
        if not math.isfinite(float(x)):
            raise InputError(f'{where}.{k} is not finite')
        out.append(float(x))
    return out[0], out[1], out[2]


def parse_twist_json(data: bytes | str, *, max_bytes: int, max_tip_speed: float,
                     max_curl_rate: float, max_swing_rate: float) -> BucketTwist:
    """A teleop command from JSON: a ``geometry_msgs/TwistStamped`` or ``Twist`` as JSON.

    Accepted shapes, and nothing else::

        {"header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "base_link"},
         "twist": {"linear": {"x": 0.1, "z": 0.0}, "angular": {"y": 0.2, "z": 0.1}}}
        {"linear": {"x": 0.1, "y": 0, "z": 0.0}, "angular": {"x": 0, "y": 0.2, "z": 0}}

    ``header`` is optional (so are ``stamp``, which may say ``nsec`` for ``nanosec``, and
    ``frame_id``); the frame must be one of :data:`TWIST_FRAMES`.  Only linear.x, linear.z,
    angular.y and angular.z (the swing) are used; linear.y and angular.x must be numbers but
    are ignored.
    Missing components are zero.  A field of any other name, at any level, is rejected.  The
    result is clamped (:func:`clamp_twist`).

    Raises
    ------
    InputError
        Larger than ``max_bytes``, not UTF-8 JSON, not of those shapes (an unknown field
        included), a frame other than ``base_link``, or a value that is not a finite number
        (JSON ``NaN``/``Infinity`` included).
    """
    if len(data) > max_bytes:
        raise InputError(f'message of {len(data)} bytes exceeds {max_bytes}')
    try:
        text = data.decode('utf-8') if isinstance(data, (bytes, bytearray)) else data
        obj = json.loads(text, parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError) as exc:
        raise InputError(f'not JSON: {str(exc).splitlines()[0][:80]}') from None
    if not isinstance(obj, dict):
        raise InputError('a twist must be a JSON object')
    if 'twist' in obj:  # TwistStamped
        _only(obj, ('header', 'twist'), 'a TwistStamped')
        _check_header(obj.get('header'))
        body = obj['twist']
        if not isinstance(body, dict):
            raise InputError('"twist" must be an object with linear and/or angular')
    else:
        body = obj
    _only(body, ('linear', 'angular'), 'a Twist')
    if not ({'linear', 'angular'} & set(body)):
        raise InputError('a twist needs "linear" and/or "angular" (or "twist": {...})')
    lin = _vector(body.get('linear'), 'linear')
    ang = _vector(body.get('angular'), 'angular')
    return clamp_twist(lin[0], lin[2], ang[1], ang[2], max_tip_speed=max_tip_speed,
                       max_curl_rate=max_curl_rate, max_swing_rate=max_swing_rate)


def _only(obj: dict, allowed: tuple[str, ...], what: str) -> None:
    extra = sorted(str(k) for k in set(obj) - set(allowed))
    if extra:
        raise InputError(f'{what} has no field {extra[0][:40]!r} (fields: '
                         f'{", ".join(allowed)})')


def _check_header(header: Any) -> None:
    if header is None:
        return
    if not isinstance(header, dict):
        raise InputError('header must be an object with stamp and frame_id')
    _only(header, ('stamp', 'frame_id'), 'header')
    stamp = header.get('stamp')
    if stamp is not None:
        if not isinstance(stamp, dict):
            raise InputError('header.stamp must be an object with sec and nanosec')
        _only(stamp, ('sec', 'nanosec', 'nsec'), 'header.stamp')
        for k, v in stamp.items():
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise InputError(f'header.stamp.{k} must be a non-negative integer')
    check_twist_frame(header.get('frame_id', ''))


def _reject_constant(name: str) -> float:
    raise ValueError(f'{name} is not a finite number')


@dataclass(frozen=True)
class FrontendConfig:
    """The gateway's settings (``frontend.*`` parameters of frontend_node).

    Ports: 0 = any free port; ``http_port`` -1 = no web page.
    """

    host: str = '127.0.0.1'
    port: int = 8765
    http_port: int = 8766
    rate: float = 100.0
    max_message_bytes: int = 4096
    max_tip_speed: float = 0.3
    max_curl_rate: float = 0.8
    max_swing_rate: float = 0.6

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> FrontendConfig:
        """Validated settings from the flat parameter mapping; raises ConfigError."""
        v = {k[9:]: x for k, x in checked(values, section('frontend.')).items()}
        return cls(**v)
