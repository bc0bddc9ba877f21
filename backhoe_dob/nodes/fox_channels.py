"""The gateway's streamed channels: which ROS topics it streams, their JSON schemas and JSON
encoding (the ``/json/<topic>`` twins of the ``cdr`` channels), the per-topic :class:`Stream`
(its two Foxglove channels and sampled reader), and reading a raw sample and its
``header.stamp`` without deserializing.  Used by :mod:`.frontend_node`; docs/frontends.md.
"""
from __future__ import annotations

import json
import math
import struct

from geometry_msgs.msg import InertiaStamped, WrenchStamped
from sensor_msgs.msg import JointState

try:
    import foxglove
except ImportError:  # reported as a configuration error when the node starts
    foxglove = None

from ..bag.schemas import message_definition
from ..topics import TOPIC_BY_NAME

#: The JSON twin of a streamed topic is advertised as ``/json/<fully qualified name>``: apps
#: refuse two channels on one topic, so the twin needs a name of its own.
JSON_PREFIX = '/json'

_TIME = {'type': 'object', 'properties': {'sec': {'type': 'integer'},
                                          'nsec': {'type': 'integer'}}}
_HEADER = {'type': 'object', 'properties': {'stamp': _TIME, 'frame_id': {'type': 'string'}}}
_FLOATS = {'type': 'array', 'items': {'type': 'number'}}
_VEC3 = {'type': 'object', 'properties': {k: {'type': 'number'} for k in 'xyz'}}
JOINT_STATE_SCHEMA = {
    'title': 'sensor_msgs/msg/JointState', 'type': 'object',
    'properties': {'header': _HEADER, 'name': {'type': 'array', 'items': {'type': 'string'}},
                   'position': _FLOATS, 'velocity': _FLOATS, 'effort': _FLOATS}}
WRENCH_SCHEMA = {
    'title': 'geometry_msgs/msg/WrenchStamped', 'type': 'object',
    'properties': {'header': _HEADER, 'wrench': {
        'type': 'object', 'properties': {'force': _VEC3, 'torque': _VEC3}}}}
INERTIA_SCHEMA = {
    'title': 'geometry_msgs/msg/InertiaStamped', 'type': 'object',
    'properties': {'header': _HEADER, 'inertia': {
        'type': 'object', 'properties': {'m': {'type': 'number'}, 'com': _VEC3,
                                         **{k: {'type': 'number'} for k in (
                                             'ixx', 'ixy', 'ixz', 'iyy', 'iyz', 'izz')}}}}}
STATUS_SCHEMA = {
    'title': 'backhoe_dob/FrontendStatus', 'type': 'object',
    'properties': {'stamp': _TIME, 'clients': {'type': 'integer'},
                   'commands_accepted': {'type': 'integer'},
                   'commands_rejected': {'type': 'integer'},
                   'last_rejection': {'type': 'string'}, 'rate': {'type': 'number'}}}
TELEOP_STATUS_SCHEMA = {
    'title': 'backhoe_dob/TeleopStatus', 'type': 'object',
    'properties': {'stamp': _TIME, 'level': {'type': 'integer'},
                   'message': {'type': 'string'}, 'mode': {'type': 'string'},
                   'limits': {'type': 'array', 'items': {'type': 'string'}}}}
#: The channel of the trajectory node's teleop state, from its diagnostics.
TELEOP_STATUS_TOPIC = 'teleop/status'
#: The haptic bridge's passivity state and device loop, from its diagnostics (1 Hz).
HAPTIC_STATUS_SCHEMA = {
    'title': 'backhoe_dob/HapticStatus', 'type': 'object',
    'properties': {'stamp': _TIME, 'level': {'type': 'integer'},
                   'message': {'type': 'string'}, 'passivity': {'type': 'string'},
                   'device': {'type': 'string'},
                   **{k: {'type': ['number', 'null']} for k in (
                       'energy_mj', 'in_mj', 'out_mj', 'damping', 'dissipated_mj',
                       'active_samples', 'device_met_pct')}}}
HAPTIC_STATUS_TOPIC = 'haptic/status'
#: HAPTIC_STATUS_SCHEMA's numbers <- the bridge's diagnostics keys.
HAPTIC_STATUS_KEYS = {'energy_mj': 'tdpa_energy_mj', 'in_mj': 'tdpa_in_mj',
                      'out_mj': 'tdpa_out_mj', 'damping': 'tdpa_damping',
                      'dissipated_mj': 'tdpa_dissipated_mj',
                      'active_samples': 'tdpa_active_samples',
                      'device_met_pct': 'device_met_pct'}


def haptic_status(values: dict, level: int, message: str, stamp) -> dict:
    """The ``haptic/status`` message from the bridge's diagnostics values (a number that
    is missing or not finite is ``null``)."""
    out = {'stamp': stamp_json(stamp), 'level': level, 'message': message,
           'passivity': values.get('passivity', ''), 'device': values.get('device', 'generic')}
    for key, diag_key in HAPTIC_STATUS_KEYS.items():
        try:
            x = float(values[diag_key])
        except (KeyError, ValueError):
            x = None
        out[key] = x if x is not None and math.isfinite(x) else None
    return out

#: ROS topic -> (message type, JSON schema) of every streamed topic.
STREAMED = {
    'joint_states': (JointState, JOINT_STATE_SCHEMA),
    'disturbance_estimate': (JointState, JOINT_STATE_SCHEMA),
    'disturbance_true': (JointState, JOINT_STATE_SCHEMA),
    'bucket_wrench_estimate': (WrenchStamped, WRENCH_SCHEMA),
    'bucket_wrench_true': (WrenchStamped, WRENCH_SCHEMA),
    'haptic/force_feedback': (WrenchStamped, WRENCH_SCHEMA),
}
#: Streamed too on the dig-swing-dump cycle: the weighed payload and the true one.
PAYLOAD_STREAMED = {t: (InertiaStamped, INERTIA_SCHEMA)
                    for t in ('payload_estimate', 'payload_estimate_std', 'payload_true')}


def stamp_json(stamp) -> dict:
    return {'sec': stamp.sec, 'nsec': stamp.nanosec}


def joint_state_json(msg: JointState) -> bytes:
    """A JointState as the gateway's JSON."""
    return json.dumps({
        'header': {'stamp': stamp_json(msg.header.stamp), 'frame_id': msg.header.frame_id},
        'name': list(msg.name), 'position': list(msg.position),
        'velocity': list(msg.velocity), 'effort': list(msg.effort)},
        separators=(',', ':'), allow_nan=False).encode()


def wrench_json(msg: WrenchStamped) -> bytes:
    """A WrenchStamped as the gateway's JSON."""
    f, t = msg.wrench.force, msg.wrench.torque
    return json.dumps({
        'header': {'stamp': stamp_json(msg.header.stamp), 'frame_id': msg.header.frame_id},
        'wrench': {'force': {'x': f.x, 'y': f.y, 'z': f.z},
                   'torque': {'x': t.x, 'y': t.y, 'z': t.z}}},
        separators=(',', ':'), allow_nan=False).encode()


def inertia_json(msg: InertiaStamped) -> bytes:
    """An InertiaStamped as the gateway's JSON."""
    i, c = msg.inertia, msg.inertia.com
    return json.dumps({
        'header': {'stamp': stamp_json(msg.header.stamp), 'frame_id': msg.header.frame_id},
        'inertia': {'m': i.m, 'com': {'x': c.x, 'y': c.y, 'z': c.z}, 'ixx': i.ixx,
                    'ixy': i.ixy, 'ixz': i.ixz, 'iyy': i.iyy, 'iyz': i.iyz, 'izz': i.izz}},
        separators=(',', ':'), allow_nan=False).encode()


_ENCODE = {JointState: joint_state_json, WrenchStamped: wrench_json,
           InertiaStamped: inertia_json}


class Stream:
    """One streamed topic: its two Foxglove channels (CDR, JSON twin) and, unless it is the
    trigger, its sampled reader."""

    __slots__ = ('topic', 'name', 'msgtype', 'cdr', 'json', 'encode', 'sub', 'sent',
                 'cdr_clients', 'json_clients', 'tf_clients')

    def __init__(self, topic, name, msgtype, cdr, json_channel) -> None:
        self.topic = topic          # as the suite names it (relative)
        self.name = name            # fully qualified, as in bags
        self.msgtype = msgtype
        self.cdr = cdr
        self.json = json_channel
        self.encode = _ENCODE[msgtype]
        self.sub = None
        self.sent = 0
        self.cdr_clients = 0  # subscriptions of WebSocket clients, per channel
        self.json_clients = 0
        self.tf_clients = 0   # /tf (joint_states only): the model's frames from it

    @property
    def clients(self) -> int:
        return self.cdr_clients + self.json_clients + self.tf_clients

    def take(self) -> bytes | None:
        """The newest sample that arrived since the last take (raw), if any."""
        return take_newest(self.sub)


def take_newest(sub) -> bytes | None:
    if sub is None:
        return None
    with sub.handle:
        taken = sub.handle.take_message(sub.msg_type, True)
    return None if taken is None else taken[0]


def cdr_stamp_ns(raw: bytes) -> int:
    """``header.stamp`` of a serialized message that starts with a ``std_msgs/Header`` (or the
    ``clock`` of a ``rosgraph_msgs/Clock``), read from the CDR bytes without deserializing."""
    order = '<' if raw[1] == 1 else '>'
    sec, nsec = struct.unpack_from(order + 'iI', raw, 4)
    return sec * 1_000_000_000 + nsec


def json_schema(schema: dict) -> 'foxglove.Schema':
    return foxglove.Schema(name=schema['title'], encoding='jsonschema',
                           data=json.dumps(schema).encode())


def make_streams(node, context, streamed: dict) -> dict[str, Stream]:
    """The :class:`Stream` of every topic of ``streamed`` (ROS topic -> (message type, JSON
    schema)): a ``cdr`` channel with the ``ros2msg`` schema our bags hold and its JSON twin,
    both on ``node``'s fully qualified topic name."""
    streams: dict[str, Stream] = {}
    for topic, (msgtype, schema) in streamed.items():
        name = node.resolve_topic_name(topic)
        ros_type = TOPIC_BY_NAME[topic].msgtype
        cdr = foxglove.Channel(
            name, message_encoding='cdr', context=context,
            schema=foxglove.Schema(name=ros_type, encoding='ros2msg',
                                   data=message_definition(ros_type).encode()))
        twin = foxglove.Channel(JSON_PREFIX + name, message_encoding='json',
                                context=context, schema=json_schema(schema))
        streams[topic] = Stream(topic, name, msgtype, cdr, twin)
    return streams
