"""The gateway's teleop command input: clients that advertise ``teleop/bucket_twist``
(``TwistStamped`` or ``Twist``, as JSON or CDR), their messages size-checked, rate-limited per
client (the latest one is kept), parsed and clamped by
:func:`backhoe_dob.core.operator.commands.parse_twist_json` and republished as ``base_link``
``TwistStamped``; a zero twist at once when a commanding client goes away.  docs/frontends.md.
"""
from __future__ import annotations

import json
import time

from geometry_msgs.msg import Twist, TwistStamped
from rclpy.serialization import deserialize_message

from ..core.errors import InputError
from ..core.operator.commands import parse_twist_json
from .conversions import fill_twist

TELEOP_TOPIC = 'teleop/bucket_twist'
#: Teleop commands republished per client per second at most (the latest one is kept).
MAX_COMMAND_RATE = 200.0
#: Client messages the gateway republishes: schema names accepted on the teleop channel.
TWIST_TYPES = {'geometry_msgs/msg/TwistStamped': TwistStamped, 'geometry_msgs/msg/Twist': Twist,
               'geometry_msgs/TwistStamped': TwistStamped, 'geometry_msgs/Twist': Twist}


def _vec(v) -> dict:
    return {'x': v.x, 'y': v.y, 'z': v.z}


def twist_cdr_to_json(data: bytes, msgtype) -> bytes:
    """A CDR ``TwistStamped``/``Twist`` as the JSON :func:`parse_twist_json` checks, so both
    encodings pass the one validation."""
    msg = deserialize_message(bytes(data), msgtype)
    if msgtype is TwistStamped:
        out = {'header': {'stamp': {'sec': msg.header.stamp.sec,
                                    'nanosec': msg.header.stamp.nanosec},
                          'frame_id': msg.header.frame_id},
               'twist': {'linear': _vec(msg.twist.linear), 'angular': _vec(msg.twist.angular)}}
    else:
        out = {'linear': _vec(msg.linear), 'angular': _vec(msg.angular)}
    return json.dumps(out, allow_nan=True).encode()


class TeleopInput:
    """The clients -> ROS half of :class:`.frontend_node.FrontendNode` (called on the Foxglove
    server's threads).  The node provides ``lock``, ``fc``, ``teleop_topic``, ``pub_twist``,
    ``_twist``, ``client_channels``, ``commanders``, ``held_commands``, ``last_command_ns``,
    ``diag``, ``reject`` and its ROS clock and logger."""

    def client_advertised(self, client_id: int, channel) -> None:
        if channel.topic not in (TELEOP_TOPIC, self.teleop_topic):
            self.reject(f'client {client_id} channel {channel.id} on {channel.topic!r}: only '
                        f'{self.teleop_topic} is accepted')
            return
        if channel.encoding == 'json':
            kind = None
        elif channel.encoding == 'cdr' and channel.schema_name in TWIST_TYPES:
            kind = TWIST_TYPES[channel.schema_name]
        else:
            self.reject(f'client {client_id} channel {channel.id} on {channel.topic!r}: '
                        f'encoding {channel.encoding!r} with schema {channel.schema_name!r}; '
                        'accepted: json, or cdr with geometry_msgs/msg/TwistStamped or Twist')
            return
        with self.lock:
            self.client_channels[(client_id, channel.id)] = kind
        self.get_logger().info(f'client {client_id} publishes {self.teleop_topic} '
                               f'({channel.encoding})')

    def client_unadvertised(self, client_id: int, channel_id: int) -> None:
        key = (client_id, channel_id)
        with self.lock:
            self.client_channels.pop(key, None)
            was_commanding = key in self.commanders
            self.commanders.discard(key)
            self.held_commands.pop(client_id, None)
        if was_commanding:  # the operator went away: stop now, not after the deadman
            self.publish_twist(0.0, 0.0, 0.0, 0.0)
            self.get_logger().info(f'client {client_id} left: teleop stopped')

    def client_message(self, client_id: int, channel_id: int, data: bytes) -> None:
        try:
            key = (client_id, channel_id)
            with self.lock:
                known = key in self.client_channels
                kind = self.client_channels.get(key)
            if not known:
                self.reject(f'client {client_id}: message on channel {channel_id}, which was '
                            'not accepted')
                return
            now = time.monotonic_ns()
            if len(data) > self.fc.max_message_bytes:
                self.reject(f'message of {len(data)} bytes exceeds '
                            f'{self.fc.max_message_bytes} (frontend.max_message_bytes)')
                return
            with self.lock:
                self.commanders.add(key)
                last = self.last_command_ns.get(client_id, 0)
                if now - last < 1e9 / MAX_COMMAND_RATE:
                    self.held_commands[client_id] = (bytes(data), kind)  # the latest wins
                    return
            self.handle_command(client_id, data, kind, now)
        except Exception as exc:  # noqa: BLE001 - nothing a client sends may kill the server
            self.reject(f'internal error on a client message: {exc}')

    def handle_command(self, client_id: int, data: bytes, kind, now: int) -> None:
        try:
            if kind is not None:
                try:
                    data = twist_cdr_to_json(data, kind)
                except Exception as exc:  # noqa: BLE001 - any malformed CDR
                    raise InputError(f'not a CDR {kind.__name__}: {exc}') from None
            tw = parse_twist_json(data, max_bytes=self.fc.max_message_bytes,
                                  max_tip_speed=self.fc.max_tip_speed,
                                  max_curl_rate=self.fc.max_curl_rate,
                                  max_swing_rate=self.fc.max_swing_rate)
        except InputError as exc:
            self.reject(str(exc))
            return
        with self.lock:
            self.last_command_ns[client_id] = now
        self.publish_twist(*tw)
        self.diag.count('commands_accepted')

    def publish_twist(self, vx: float, vz: float, wy: float, wz: float = 0.0) -> None:
        with self.lock:
            msg = fill_twist(self._twist, self.get_clock().now().nanoseconds, vx, vz, wy, wz)
            try:
                self.pub_twist.publish(msg)
            except Exception:  # noqa: BLE001 - shutting down
                pass
