"""frontend_node: WebSocket gateway (Foxglove protocol) and live web page for operators.

Streams ``joint_states``, ``disturbance_estimate``, ``disturbance_true``,
``bucket_wrench_estimate``, ``bucket_wrench_true``, ``haptic/force_feedback`` and, on the
dig-swing-dump cycle, ``payload_estimate``, ``payload_estimate_std``, ``payload_true``
(InertiaStamped as JSON; docs/payload.md) to WebSocket clients at up to ``frontend.rate``
messages per second per topic, the trajectory node's teleop state (``teleop/status``: level,
message, the limits holding the command back) from its ``diagnostics`` as they come, and
republishes teleop commands that clients publish as ``teleop/bucket_twist`` (TwistStamped).

Protocol: the Foxglove WebSocket protocol (``foxglove.sdk.v1``, served by the
``foxglove-sdk`` package), so the Foxglove app connects as it is (*Open connection* →
``ws://127.0.0.1:8765``).  Every channel is JSON-encoded with a JSON schema; the messages
mirror the ROS ones (``header.stamp`` as ``{sec, nsec}``, sim time).  Clients may advertise a
channel on ``teleop/bucket_twist`` (or ``/teleop/bucket_twist``) with encoding ``json`` and
publish ``geometry_msgs/TwistStamped`` (or ``Twist``) as JSON; each message is size-checked,
parsed and clamped by :func:`backhoe_dob.core.operator.teleop.parse_twist_json` (which refuses
unknown fields at any level and a ``header.frame_id`` other than ``base_link`` or empty, so the
republished ``base_link`` frame is true) and anything else is rejected, logged (throttled)
and counted on ``diagnostics`` and the ``frontend/status`` channel.  When a client that published teleop commands goes away, a zero twist is published
at once.  See README "Frontend protocol" for the schemas.

The web page (``backhoe_dob/web``) is served over HTTP on ``frontend.http_port`` together with
``/config.json`` (ports, joint names, link geometry, joint limits, ground profile, teleop
limits).  Both servers listen on ``frontend.host``, localhost by default.

Forwarding is in frames, at most ``frontend.rate`` a second, driven by ``disturbance_estimate``:
when one arrives and the last frame is at least 1/rate old, it is sent at once together with
the newest sample of every other streamed topic, so the estimate's WebSocket latency is the
processing time, not a timer period, and a frame's topics are at most a sample apart.  Only
that topic wakes the gateway (1 kHz, a cheap check); the others are read by a second,
never-spun node whose best-effort keep-last-1 readers hold just the newest sample, taken at
the frame rate — a tenth of the callbacks.  Without estimates (no observer), a timer makes
the frames.  While no client subscribes to anything, nothing is read at all.  The readers are raw (a message is deserialized only when forwarded) and best
effort, so the gateway adds no reliable reader to the 1 kHz loop.
"""
from __future__ import annotations

import functools
import json
import threading
import time
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import InertiaStamped, TwistStamped, WrenchStamped
import rclpy
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

try:
    import foxglove
    from foxglove.websocket import Capability, ServerListener
except ImportError:  # reported as a configuration error when the node starts
    foxglove = None
    ServerListener = object

from ..core.errors import BackhoeError, ConfigError, InputError
from ..core.build import make_nominal_model
from ..core.operator.teleop import TeleopConfig
from ..core.operator.commands import FrontendConfig, parse_twist_json
from .conversions import BASE_FRAME
from .diagnostics import Diagnostics
from .params import NodeParameters, check_params_files
from .ros_util import (ESTIMATE_QOS, ThrottledLogger, run_node, stamp_to_ns, topic_qos)
from .runtime import create_wall_timer

WEB_DIR = Path(__file__).resolve().parents[1] / 'web'
TELEOP_TOPIC = 'teleop/bucket_twist'
#: Teleop commands republished per client per second at most (the latest one is kept).
MAX_COMMAND_RATE = 200.0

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


def _stamp(stamp) -> dict:
    return {'sec': stamp.sec, 'nsec': stamp.nanosec}


def joint_state_json(msg: JointState) -> bytes:
    """A JointState as the gateway's JSON."""
    return json.dumps({
        'header': {'stamp': _stamp(msg.header.stamp), 'frame_id': msg.header.frame_id},
        'name': list(msg.name), 'position': list(msg.position),
        'velocity': list(msg.velocity), 'effort': list(msg.effort)},
        separators=(',', ':'), allow_nan=False).encode()


def wrench_json(msg: WrenchStamped) -> bytes:
    """A WrenchStamped as the gateway's JSON."""
    f, t = msg.wrench.force, msg.wrench.torque
    return json.dumps({
        'header': {'stamp': _stamp(msg.header.stamp), 'frame_id': msg.header.frame_id},
        'wrench': {'force': {'x': f.x, 'y': f.y, 'z': f.z},
                   'torque': {'x': t.x, 'y': t.y, 'z': t.z}}},
        separators=(',', ':'), allow_nan=False).encode()


def inertia_json(msg: InertiaStamped) -> bytes:
    """An InertiaStamped as the gateway's JSON."""
    i, c = msg.inertia, msg.inertia.com
    return json.dumps({
        'header': {'stamp': _stamp(msg.header.stamp), 'frame_id': msg.header.frame_id},
        'inertia': {'m': i.m, 'com': {'x': c.x, 'y': c.y, 'z': c.z}, 'ixx': i.ixx,
                    'ixy': i.ixy, 'ixz': i.ixz, 'iyy': i.iyy, 'iyz': i.iyz, 'izz': i.izz}},
        separators=(',', ':'), allow_nan=False).encode()


_ENCODE = {JointState: joint_state_json, WrenchStamped: wrench_json,
           InertiaStamped: inertia_json}

#: The topic whose arrival makes a frame.
TRIGGER = 'disturbance_estimate'


class _Stream:
    """One streamed topic: its Foxglove channel and, unless it is the trigger, its sampled
    reader."""

    __slots__ = ('topic', 'msgtype', 'channel', 'encode', 'sub', 'sent', 'clients')

    def __init__(self, topic, msgtype, channel) -> None:
        self.topic = topic
        self.msgtype = msgtype
        self.channel = channel
        self.encode = _ENCODE[msgtype]
        self.sub = None
        self.sent = 0
        self.clients = 0  # subscriptions of WebSocket clients

    def take(self) -> bytes | None:
        """The newest sample that arrived since the last take (raw), if any."""
        if self.sub is None:
            return None
        with self.sub.handle:
            taken = self.sub.handle.take_message(self.sub.msg_type, True)
        return None if taken is None else taken[0]


class _Listener(ServerListener):
    """Foxglove server callbacks (called on the server's threads)."""

    def __init__(self, node: FrontendNode) -> None:
        self.node = node

    def on_client_advertise(self, client, channel) -> None:
        self.node.client_advertised(client.id, channel)

    def on_client_unadvertise(self, client, channel_id) -> None:
        self.node.client_unadvertised(client.id, channel_id)

    def on_message_data(self, client, channel_id, data) -> None:
        self.node.client_message(client.id, channel_id, data)

    def on_subscribe(self, client, channel) -> None:
        self.node.client_seen(client.id, channel.id, +1)

    def on_unsubscribe(self, client, channel) -> None:
        self.node.client_seen(client.id, channel.id, -1)


class _PageHandler(SimpleHTTPRequestHandler):
    """Static files of the page, plus /config.json; GET and HEAD only."""

    config_json = b'{}'

    def do_GET(self) -> None:  # noqa: N802 - http.server API
        if self.path.split('?', 1)[0] == '/config.json':
            self.send_response(200)
            self.send_header('Content-Type', 'application/json')
            self.send_header('Cache-Control', 'no-store')
            self.send_header('Content-Length', str(len(self.config_json)))
            self.end_headers()
            self.wfile.write(self.config_json)
            return
        super().do_GET()

    def end_headers(self) -> None:
        self.send_header('Cache-Control', 'no-store')
        super().end_headers()

    def log_message(self, fmt, *args) -> None:  # quiet: one line per request is noise
        pass


class FrontendNode(Node):
    """Foxglove WebSocket gateway + HTTP page; publishes teleop/bucket_twist."""

    def __init__(self) -> None:
        super().__init__('frontend_node')
        self.params = NodeParameters(self, 'frontend_node', on_change=self.reconfigure)
        cfg = self.params.config
        self.fc = FrontendConfig.from_values(cfg.values)
        self.period_ns = int(1e9 / self.fc.rate)
        self.log = ThrottledLogger(self.get_logger())
        self.diag = Diagnostics(self)
        self.lock = threading.Lock()
        self.client_channels: dict[tuple[int, int], str] = {}
        self.commanders: set[tuple[int, int]] = set()
        self.subscriptions_by_client: dict[int, int] = {}
        self.last_command_ns: dict[int, int] = {}
        self.held_commands: dict[int, bytes] = {}
        self.last_rejection = ''
        self.pub_twist = self.create_publisher(TwistStamped, TELEOP_TOPIC,
                                               topic_qos(TELEOP_TOPIC, writer=True))
        self._twist = TwistStamped()
        if foxglove is None:
            raise ConfigError('frontend_node needs the foxglove-sdk package '
                              '(pip install foxglove-sdk==0.30.3)')
        self.fox_context = foxglove.Context()
        self.streams: dict[str, _Stream] = {}
        # readers sampled at the frame rate live on a node no executor spins
        self.sampler = rclpy.create_node(f'{self.get_name()}_sampler',
                                         namespace=self.get_namespace(), context=self.context,
                                         start_parameter_services=False,
                                         enable_rosout=False)
        streamed = dict(STREAMED)
        if cfg.cycle == 'dig-swing-dump':
            streamed.update(PAYLOAD_STREAMED)
        for topic, (msgtype, schema) in streamed.items():
            channel = foxglove.Channel(
                topic, message_encoding='json', context=self.fox_context,
                schema=foxglove.Schema(name=schema['title'], encoding='jsonschema',
                                       data=json.dumps(schema).encode()))
            stream = self.streams[topic] = _Stream(topic, msgtype, channel)
        self.last_frame = 0
        self.last_trigger = 0
        self.trigger_sub = None  # only while some client listens: idle costs nothing
        self.streams_by_channel = {s.channel.id(): s for s in self.streams.values()}
        self.status_channel = foxglove.Channel(
            'frontend/status', message_encoding='json', context=self.fox_context,
            schema=foxglove.Schema(name=STATUS_SCHEMA['title'], encoding='jsonschema',
                                   data=json.dumps(STATUS_SCHEMA).encode()))
        self.teleop_channel = foxglove.Channel(
            TELEOP_STATUS_TOPIC, message_encoding='json', context=self.fox_context,
            schema=foxglove.Schema(name=TELEOP_STATUS_SCHEMA['title'], encoding='jsonschema',
                                   data=json.dumps(TELEOP_STATUS_SCHEMA).encode()))
        self.teleop_clients = 0
        self.diag_sub = None  # only while a client listens to teleop/status
        try:
            self.server = foxglove.start_server(
                name='backhoe_dob', host=self.fc.host, port=self.fc.port,
                capabilities=[Capability.ClientPublish], server_listener=_Listener(self),
                supported_encodings=['json'], context=self.fox_context)
        except Exception as exc:  # noqa: BLE001 - the SDK raises RuntimeError/OSError
            raise ConfigError(f'cannot listen on {self.fc.host}:{self.fc.port} '
                              f'(frontend.host/frontend.port): {exc}') from None
        self.ws_port = self.server.port
        self.http = None
        self.http_port = None
        if self.fc.http_port >= 0:
            self.start_http(cfg)
        self.timer = create_wall_timer(self, min(max(self.period_ns * 0.5e-9, 0.001), 0.01),
                                       self.flush)
        self.status_timer = create_wall_timer(self, 1.0, self.publish_status)
        page = f', page http://{self.fc.host}:{self.http_port}/' if self.http else ''
        self.diag.values['ws_url'] = f'ws://{self.fc.host}:{self.ws_port}'
        self.get_logger().info(f'frontend ready: ws://{self.fc.host}:{self.ws_port}{page} '
                               f'({self.fc.rate:g} Hz per topic)')

    # -- set-up ----------------------------------------------------------------------------
    def start_http(self, cfg) -> None:
        model = make_nominal_model(cfg)
        tc = TeleopConfig.from_values(cfg.values)
        g = model.geometry
        idx = list(model.planar_indices)
        page_config = {
            'ws_port': self.ws_port, 'rate': self.fc.rate,
            'joint_names': list(cfg.joint_names),
            'planar_joints': [cfg.joint_names[i] for i in idx],
            'pivot': g.pivot.tolist(), 'lengths': g.lengths.tolist(),
            'lower': model.lower[idx].tolist(), 'upper': model.upper[idx].tolist(),
            'effort_limit': model.effort_limit[idx].tolist(),
            'ground_x': list(cfg.soil.ground_x), 'ground_z': list(cfg.soil.ground_z),
            'max_tip_speed': min(self.fc.max_tip_speed, tc.max_tip_speed),
            'max_curl_rate': min(self.fc.max_curl_rate, tc.max_curl_rate),
            'teleop_topic': TELEOP_TOPIC, 'cycle': cfg.cycle,
        }
        handler = type('PageHandler', (_PageHandler,),
                       {'config_json': json.dumps(page_config).encode()})
        try:
            self.http = ThreadingHTTPServer(
                (self.fc.host, self.fc.http_port),
                functools.partial(handler, directory=str(WEB_DIR)))
        except OSError as exc:
            self.server.stop()
            raise ConfigError(f'cannot serve the page on {self.fc.host}:{self.fc.http_port} '
                              f'(frontend.http_port): {exc.strerror or exc}') from None
        self.http.daemon_threads = True
        self.http_port = self.http.server_address[1]
        threading.Thread(target=self.http.serve_forever, name='frontend-http',
                         daemon=True).start()

    def reconfigure(self, cfg) -> None:
        self.fc = FrontendConfig.from_values(cfg.values)
        self.period_ns = int(1e9 / self.fc.rate)
        self.get_logger().info(f'streaming at {self.fc.rate:g} Hz per topic')

    def destroy_node(self) -> None:
        try:
            self.server.stop()
        except Exception:  # noqa: BLE001 - already stopped
            pass
        if self.http is not None:
            self.http.shutdown()
            self.http.server_close()
        self.sampler.destroy_node()
        super().destroy_node()

    # -- ROS -> clients ----------------------------------------------------------------------
    def on_trigger(self, raw: bytes) -> None:
        now = self.last_trigger = time.monotonic_ns()
        # 5 % slack: a 1 kHz source still gives every 10th message at 100 Hz
        if now - self.last_frame >= self.period_ns * 0.95:
            self.frame(now, raw)

    def frame(self, now: int, trigger: bytes | None) -> None:
        """Send the trigger message (if any) and the newest sample of every other topic that
        a client subscribed to."""
        self.last_frame = now
        for stream in self.streams.values():
            raw = trigger if stream.topic == TRIGGER else stream.take()
            if raw is not None and stream.clients > 0:
                self.forward(stream, raw)

    def check_trigger(self) -> None:
        """Read a topic only while a client listens to it (the trigger: to anything), so an
        unwatched gateway reads nothing and wakes no publisher's other readers."""
        for s in self.streams.values():
            if s.topic == TRIGGER:
                continue
            if s.clients > 0 and s.sub is None:
                s.sub = self.sampler.create_subscription(s.msgtype, s.topic, lambda _m: None,
                                                         ESTIMATE_QOS, raw=True)  # the newest
            elif s.clients == 0 and s.sub is not None:
                self.sampler.destroy_subscription(s.sub)
                s.sub = None
        if self.teleop_clients > 0 and self.diag_sub is None:
            self.diag_sub = self.create_subscription(DiagnosticArray, 'diagnostics',
                                                     self.on_diagnostics,
                                                     topic_qos('diagnostics'))
        elif self.teleop_clients == 0 and self.diag_sub is not None:
            self.destroy_subscription(self.diag_sub)
            self.diag_sub = None
        listening = any(s.clients > 0 for s in self.streams.values())
        if listening and self.trigger_sub is None:
            self.trigger_sub = self.create_subscription(
                self.streams[TRIGGER].msgtype, TRIGGER, self.on_trigger, ESTIMATE_QOS,
                raw=True)
        elif not listening and self.trigger_sub is not None:
            self.destroy_subscription(self.trigger_sub)
            self.trigger_sub = None

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        """Forward the trajectory node's teleop state to teleop/status clients."""
        for st in msg.status:
            if not st.name.endswith('/trajectory_node'):
                continue
            values = {kv.key: kv.value for kv in st.values}
            limits = values.get('limits', 'none')
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            status = {'stamp': _stamp(msg.header.stamp), 'level': level,
                      'message': st.message, 'mode': values.get('trajectory_mode', ''),
                      'limits': [] if limits == 'none' else limits.split(', ')}
            self.teleop_channel.log(json.dumps(status).encode())

    def forward(self, stream: _Stream, raw: bytes) -> None:
        msg = deserialize_message(raw, stream.msgtype)
        try:
            data = stream.encode(msg)
        except ValueError:  # NaN/inf: JSON cannot carry them, and no client should see them
            self.diag.count(f'{stream.topic}_non_finite')
            return
        stream.channel.log(data, log_time=stamp_to_ns(msg.header.stamp))
        stream.sent += 1

    def flush(self) -> None:
        self.check_trigger()
        if self.trigger_sub is None and not self.held_commands:
            return
        now = time.monotonic_ns()
        # without estimates for a while the clock makes the frames; while they come, only a
        # late one (1.5 periods) does, so a frame never steals an estimate's turn
        idle = now - self.last_trigger > 3 * self.period_ns
        if self.trigger_sub is not None and \
                now - self.last_frame >= (0.95 if idle else 1.5) * self.period_ns:
            self.frame(now, None)
        if self.held_commands:
            with self.lock:
                held, self.held_commands = self.held_commands, {}
            for client_id, data in held.items():
                self.handle_command(client_id, data, time.monotonic_ns())

    def publish_status(self) -> None:
        with self.lock:
            clients = len(self.subscriptions_by_client)
        status = {'stamp': _stamp(self.get_clock().now().to_msg()), 'clients': clients,
                  'commands_accepted': self.diag.counts['commands_accepted'],
                  'commands_rejected': self.diag.counts['commands_rejected'],
                  'last_rejection': self.last_rejection, 'rate': self.fc.rate}
        self.status_channel.log(json.dumps(status).encode())
        self.diag.values['clients'] = str(clients)
        for s in self.streams.values():
            self.diag.values[f'sent_{s.topic}'] = str(s.sent)

    # -- clients -> ROS (server threads) -----------------------------------------------------
    def client_seen(self, client_id: int, channel_id: int, delta: int) -> None:
        with self.lock:
            stream = self.streams_by_channel.get(channel_id)
            if stream is not None:
                stream.clients = max(0, stream.clients + delta)
            elif channel_id == self.teleop_channel.id():
                self.teleop_clients = max(0, self.teleop_clients + delta)
            n = self.subscriptions_by_client.get(client_id, 0) + delta
            if n > 0:
                self.subscriptions_by_client[client_id] = n
            else:
                self.subscriptions_by_client.pop(client_id, None)

    def reject(self, reason: str) -> None:
        self.diag.count('commands_rejected')
        self.last_rejection = reason
        self.log.warning('reject', 'rejected client message: %s', reason)

    def client_advertised(self, client_id: int, channel) -> None:
        topic = channel.topic.lstrip('/')
        if topic != TELEOP_TOPIC:
            self.reject(f'client channel on {channel.topic!r}: only {TELEOP_TOPIC} is accepted')
            return
        if channel.encoding != 'json':
            self.reject(f'client channel on {channel.topic!r} has encoding '
                        f'{channel.encoding!r}; only json is accepted')
            return
        with self.lock:
            self.client_channels[(client_id, channel.id)] = topic
        self.get_logger().info(f'client {client_id} publishes {TELEOP_TOPIC}')

    def client_unadvertised(self, client_id: int, channel_id: int) -> None:
        key = (client_id, channel_id)
        with self.lock:
            self.client_channels.pop(key, None)
            was_commanding = key in self.commanders
            self.commanders.discard(key)
            self.held_commands.pop(client_id, None)
        if was_commanding:  # the operator went away: stop now, not after the deadman
            self.publish_twist(0.0, 0.0, 0.0)
            self.get_logger().info(f'client {client_id} left: teleop stopped')

    def client_message(self, client_id: int, channel_id: int, data: bytes) -> None:
        try:
            key = (client_id, channel_id)
            with self.lock:
                known = key in self.client_channels
            if not known:
                self.reject(f'message on channel {channel_id} that was not accepted')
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
                    self.held_commands[client_id] = bytes(data)  # the latest wins
                    return
            self.handle_command(client_id, data, now)
        except Exception as exc:  # noqa: BLE001 - nothing a client sends may kill the server
            self.reject(f'internal error on a client message: {exc}')

    def handle_command(self, client_id: int, data: bytes, now: int) -> None:
        try:
            tw = parse_twist_json(data, max_bytes=self.fc.max_message_bytes,
                                  max_tip_speed=self.fc.max_tip_speed,
                                  max_curl_rate=self.fc.max_curl_rate)
        except InputError as exc:
            self.reject(str(exc))
            return
        with self.lock:
            self.last_command_ns[client_id] = now
        self.publish_twist(*tw)
        self.diag.count('commands_accepted')

    def publish_twist(self, vx: float, vz: float, wy: float) -> None:
        with self.lock:
            msg = self._twist
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = BASE_FRAME
            msg.twist.linear.x, msg.twist.linear.z, msg.twist.angular.y = vx, vz, wy
            try:
                self.pub_twist.publish(msg)
            except Exception:  # noqa: BLE001 - shutting down
                pass


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    run_node(FrontendNode, args, config_errors=(BackhoeError,))


if __name__ == '__main__':
    main()
