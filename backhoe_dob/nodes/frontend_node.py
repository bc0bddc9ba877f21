"""frontend_node: WebSocket gateway (Foxglove protocol) and live web page for operators.

Streams ``joint_states``, ``disturbance_estimate``, ``disturbance_true``,
``bucket_wrench_estimate``, ``bucket_wrench_true``, ``haptic/force_feedback`` and, on the
dig-swing-dump cycle, ``payload_estimate``, ``payload_estimate_std``, ``payload_true``
(InertiaStamped as JSON; docs/payload.md) to WebSocket clients at up to ``frontend.rate``
messages per second per topic, the trajectory node's teleop state (``teleop/status``: level,
message, the limits holding the command back) and the haptic bridge's passivity state
(``haptic/status``: mode, port energy, damping added, energy dissipated, the device loop's
periods met) from their ``diagnostics`` as they come, and
republishes teleop commands that clients publish as ``teleop/bucket_twist`` (TwistStamped).

Protocol: the Foxglove WebSocket protocol, served by the ``foxglove-sdk`` package behind a
small relay of ours (:mod:`.fox_relay`: the SDK accepts only ``foxglove.sdk.v1`` and does not
answer a close frame), so ``foxglove.sdk.v1``, ``foxglove.websocket.v1`` and a client offering
no subprotocol all connect; docs/frontends.md.  Channels carry the fully qualified ROS names,
as in our bags (``/joint_states``): each streamed topic is a ``cdr`` channel with the
``ros2msg`` schema our bags hold (the DDS sample's bytes as they are), and its JSON twin is
``/json/<topic>`` (``jsonschema``; ``header.stamp`` as ``{sec, nsec}``) for clients that cannot
decode CDR (the page).  ``/frontend/status`` and ``/teleop/status`` are JSON.  Every
MessageData log time is sim time (the header stamp; the status channels the plant's
``clock``).  Capabilities: ``clientPublish`` (``/teleop/bucket_twist``: ``TwistStamped`` or
``Twist``, as JSON or CDR; each message is size-checked, parsed and clamped by
:func:`backhoe_dob.core.operator.teleop.parse_twist_json`, which refuses unknown fields at any
level and a ``header.frame_id`` other than ``base_link`` or empty, so the republished
``base_link`` frame is true), ``time`` (the plant's ``clock``), ``parameters`` and
``parametersSubscribe`` (every node's parameters, set through its own parameter service and
validation), ``services`` (:data:`.fox_ros.SERVICES`), ``connectionGraph`` and ``assets``
(``package://backhoe_dob/...``: the URDF).  Whatever a client sends that is refused is
answered with a status message to the clients, logged (throttled) and counted
(``commands_rejected`` on ``diagnostics`` and ``/frontend/status``).  When a client that
published teleop commands goes away, a zero twist is published at once.  See README
"Frontend protocol" for the schemas.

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

The code: this module is the node (frames, time, status, parameters, services, the server's
callbacks); next to it :mod:`.fox_channels` (the streamed topics' channels, schemas and JSON),
:mod:`.fox_teleop` (the teleop command input), :mod:`.fox_page` (the page over HTTP),
:mod:`.fox_relay` (the WebSocket front) and :mod:`.fox_ros` (parameters, services, graph,
assets, the URDF's frames).
"""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from rcl_interfaces.msg import ParameterEvent
import rclpy
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

try:
    import foxglove
    import foxglove.messages
    from foxglove import ParameterType, StatusLevel
    from foxglove.channels import FrameTransformsChannel
    from foxglove.websocket import Capability, ServerListener
except ImportError:  # reported as a configuration error when the node starts
    foxglove = None
    ServerListener = object

from ..bag.schemas import message_definition
from ..core.errors import BackhoeError, ConfigError
from ..core.config.paths import config_dir
from ..core.operator.commands import FrontendConfig
from .diagnostics import Diagnostics
from .fox_channels import (HAPTIC_STATUS_SCHEMA, HAPTIC_STATUS_TOPIC, haptic_status,
                           PAYLOAD_STREAMED, STATUS_SCHEMA, STREAMED, TELEOP_STATUS_SCHEMA,
                           TELEOP_STATUS_TOPIC, Stream, cdr_stamp_ns, json_schema,
                           make_streams, stamp_json, take_newest)
from .fox_page import page_config, serve_page
from .fox_relay import Relay
from .fox_ros import (SERVICES, ParameterBridge, UrdfFrames, connection_graph,
                      resolve_asset, ros_to_native, run_service)
from .fox_teleop import TELEOP_TOPIC, TeleopInput
from .params import NodeParameters, check_params_files
from .ros_util import (ESTIMATE_QOS, ThrottledLogger, run_node, stamp_to_ns, topic_qos)
from .runtime import create_wall_timer

#: Least interval between the ``time`` messages broadcast from the plant's clock [ns].
TIME_PERIOD_NS = 20_000_000
#: The latest reference is sent again this often [ns] while a client subscribes to it.
REFERENCE_REPEAT_NS = 1_000_000_000

#: The topic whose arrival makes a frame.
TRIGGER = 'disturbance_estimate'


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

    def on_get_parameters(self, client, param_names, request_id=None):
        return self.node.get_parameters_for(list(param_names))

    def on_set_parameters(self, client, parameters, request_id=None):
        return self.node.set_parameters_from(client.id, list(parameters))

    def on_parameters_subscribe(self, param_names) -> None:
        with self.node.lock:
            self.node.param_subscriptions.update(param_names)

    def on_parameters_unsubscribe(self, param_names) -> None:
        with self.node.lock:
            self.node.param_subscriptions.difference_update(param_names)

    def on_connection_graph_subscribe(self) -> None:
        self.node.graph_wanted = True

    def on_connection_graph_unsubscribe(self) -> None:
        self.node.graph_wanted = False


class FrontendNode(TeleopInput, Node):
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
        self.client_channels: dict[tuple[int, int], type] = {}  # -> how to read its messages
        self.commanders: set[tuple[int, int]] = set()
        self.subscriptions_by_client: dict[int, int] = {}
        self.last_command_ns: dict[int, int] = {}
        self.held_commands: dict[int, tuple[bytes, type]] = {}
        self.last_rejection = ''
        self.connections = 0            # WebSocket clients of the relay
        self.sim_ns: int | None = None  # the plant's clock, as last read
        self.last_time_sent = 0
        self.param_subscriptions: set[str] = set()
        self.param_events_sub = None
        self.graph_wanted = False
        self.teleop_last = None         # the last teleop status forwarded (no repeats)
        self.teleop_topic = self.resolve_topic_name(TELEOP_TOPIC)
        self.pub_twist = self.create_publisher(TwistStamped, TELEOP_TOPIC,
                                               topic_qos(TELEOP_TOPIC, writer=True))
        self._twist = TwistStamped()
        if foxglove is None:
            raise ConfigError('frontend_node needs the foxglove-sdk package '
                              '(pip install foxglove-sdk==0.30.3)')
        self.fox_context = foxglove.Context()
        self.streams: dict[str, Stream] = {}
        # readers sampled at the frame rate live on a node no executor spins
        self.sampler = rclpy.create_node(f'{self.get_name()}_sampler',
                                         namespace=self.get_namespace(), context=self.context,
                                         start_parameter_services=False,
                                         enable_rosout=False)
        streamed = dict(STREAMED)
        if cfg.cycle == 'dig-swing-dump':
            streamed.update(PAYLOAD_STREAMED)
        self.streams.update(make_streams(self, self.fox_context, streamed))
        self.last_frame = 0
        self.last_trigger = 0
        self.trigger_sub = None  # only while some client listens: idle costs nothing
        self.clock_sub = None    # only while some client is connected
        self.channels: dict[int, tuple[Stream, str]] = {}
        for s in self.streams.values():
            self.channels[s.cdr.id()] = (s, 'cdr')
            self.channels[s.json.id()] = (s, 'json')
        # the URDF's frames from joint_states, as robot_state_publisher would publish them
        # (foxglove.FrameTransforms: tf2_msgs is not among the suite's message packages)
        self.frames = UrdfFrames(Path(cfg.values['urdf_path'] or
                                      config_dir() / 'backhoe.urdf').read_text())
        self.tf_channel = FrameTransformsChannel(self.resolve_topic_name('tf'),
                                                 context=self.fox_context)
        self.channels[self.tf_channel.id()] = (self.streams['joint_states'], 'tf')
        # the reference (a cycle is published once, transient local): forwarded as it comes
        # and again every REFERENCE_REPEAT_NS, so a client that subscribes later has the plan
        self.reference_channel = foxglove.Channel(
            self.resolve_topic_name('reference_trajectory'), message_encoding='cdr',
            context=self.fox_context, schema=foxglove.Schema(
                name='trajectory_msgs/msg/JointTrajectory', encoding='ros2msg',
                data=message_definition('trajectory_msgs/msg/JointTrajectory').encode()))
        self.reference_clients = 0
        self.reference_sub = None
        self.reference_raw: bytes | None = None
        self.reference_sent = 0
        self.status_channel = foxglove.Channel(
            self.resolve_topic_name('frontend/status'), message_encoding='json',
            context=self.fox_context, schema=json_schema(STATUS_SCHEMA))
        self.teleop_channel = foxglove.Channel(
            self.resolve_topic_name(TELEOP_STATUS_TOPIC), message_encoding='json',
            context=self.fox_context, schema=json_schema(TELEOP_STATUS_SCHEMA))
        self.haptic_channel = foxglove.Channel(
            self.resolve_topic_name(HAPTIC_STATUS_TOPIC), message_encoding='json',
            context=self.fox_context, schema=json_schema(HAPTIC_STATUS_SCHEMA))
        # the trajectory node's status is read always (1 Hz, or on a change): a client that
        # subscribes gets the current one, not a backlog
        self.diag_sub = self.create_subscription(DiagnosticArray, 'diagnostics',
                                                 self.on_diagnostics, topic_qos('diagnostics'))
        self.param_bridge = ParameterBridge(self, exclude={self.sampler.get_fully_qualified_name()})
        self.gateway = _GatewayFacade(self)
        services = [self._service(spec) for spec in SERVICES]
        try:
            # the SDK's own server listens on loopback only; clients reach it through the relay
            self.server = foxglove.start_server(
                name='backhoe_dob', host='127.0.0.1', port=0,
                capabilities=[Capability.ClientPublish, Capability.Parameters,
                              Capability.Services, Capability.Time,
                              Capability.ConnectionGraph],
                server_listener=_Listener(self), supported_encodings=['json', 'cdr'],
                services=services, asset_handler=resolve_asset, context=self.fox_context)
        except Exception as exc:  # noqa: BLE001 - the SDK raises RuntimeError/OSError
            raise ConfigError(f'cannot start the Foxglove server: {exc}') from None
        try:
            self.relay = Relay(self.fc.host, self.fc.port, self.server.port, self.relay_event)
        except OSError as exc:
            self.server.stop()
            raise ConfigError(f'cannot listen on {self.fc.host}:{self.fc.port} '
                              f'(frontend.host/frontend.port): {exc.strerror or exc}') from None
        self.ws_port = self.relay.port
        self.http = None
        self.http_port = None
        if self.fc.http_port >= 0:
            self.start_http(cfg)
        self.timer = create_wall_timer(self, min(max(self.period_ns * 0.5e-9, 0.001), 0.01),
                                       self.flush)
        self.status_timer = create_wall_timer(self, 1.0, self.publish_status)
        self.graph_timer = create_wall_timer(self, 2.0, self.publish_graph)
        page = f', page http://{self.fc.host}:{self.http_port}/' if self.http else ''
        self.diag.values['ws_url'] = f'ws://{self.fc.host}:{self.ws_port}'
        self.get_logger().info(f'frontend ready: ws://{self.fc.host}:{self.ws_port}{page} '
                               f'({self.fc.rate:g} Hz per topic)')

    # -- set-up ----------------------------------------------------------------------------
    def _service(self, spec) -> 'foxglove.Service':
        def schema(title: str, body: dict) -> 'foxglove.MessageSchema':
            return foxglove.MessageSchema(encoding='json', schema=foxglove.Schema(
                name=title, encoding='jsonschema', data=json.dumps(body).encode()))
        title = 'backhoe_dob/' + spec.name.rsplit('/', 1)[-1]
        return foxglove.Service(
            spec.name, schema=foxglove.ServiceSchema(
                title, request=schema(f'{title}_Request', spec.request),
                response=schema(f'{title}_Response', spec.response)),
            handler=lambda req, spec=spec: self.call_service(spec, req))

    def start_http(self, cfg) -> None:
        config = page_config(cfg, self.fc, self.ws_port, self.teleop_topic)
        try:
            self.http = serve_page(self.fc.host, self.fc.http_port, config)
        except OSError as exc:
            self.relay.stop()
            self.server.stop()
            raise ConfigError(f'cannot serve the page on {self.fc.host}:{self.fc.http_port} '
                              f'(frontend.http_port): {exc.strerror or exc}') from None
        self.http_port = self.http.server_address[1]

    def reconfigure(self, cfg) -> None:
        self.fc = FrontendConfig.from_values(cfg.values)
        self.period_ns = int(1e9 / self.fc.rate)
        self.get_logger().info(f'streaming at {self.fc.rate:g} Hz per topic')

    def destroy_node(self) -> None:
        for stop in (self.relay.stop, self.server.stop):
            try:
                stop()
            except Exception:  # noqa: BLE001 - already stopped
                pass
        if self.http is not None:
            self.http.shutdown()
            self.http.server_close()
        self.sampler.destroy_node()
        super().destroy_node()

    # -- time --------------------------------------------------------------------------------
    def now_ns(self) -> int:
        """The gateway's time for log times and stamps: the plant's clock once one was read
        (sim time, as the streams' stamps), the wall clock before."""
        return self.sim_ns if self.sim_ns is not None else time.time_ns()

    def read_clock(self) -> None:
        raw = take_newest(self.clock_sub)
        if raw is None:
            return
        self.sim_ns = cdr_stamp_ns(raw)
        now = time.monotonic_ns()
        if now - self.last_time_sent >= TIME_PERIOD_NS:
            self.last_time_sent = now
            self.server.broadcast_time(self.sim_ns)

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
        if self.reference_clients > 0 and self.reference_sub is None:
            self.reference_sub = self.create_subscription(
                JointTrajectory, 'reference_trajectory', self.on_reference,
                topic_qos('reference_trajectory'), raw=True)
        elif self.reference_clients == 0 and self.reference_sub is not None:
            self.destroy_subscription(self.reference_sub)
            self.reference_sub = None
            self.reference_raw = None
        if self.connections > 0 and self.clock_sub is None:
            self.clock_sub = self.sampler.create_subscription(
                Clock, 'clock', lambda _m: None, topic_qos('clock'), raw=True)
        elif self.connections == 0 and self.clock_sub is not None:
            self.sampler.destroy_subscription(self.clock_sub)
            self.clock_sub = None
        if self.param_subscriptions and self.param_events_sub is None:
            self.param_events_sub = self.create_subscription(
                ParameterEvent, '/parameter_events', self.on_parameter_event, 100)
        elif not self.param_subscriptions and self.param_events_sub is not None:
            self.destroy_subscription(self.param_events_sub)
            self.param_events_sub = None
        listening = any(s.clients > 0 for s in self.streams.values())
        if listening and self.trigger_sub is None:
            self.trigger_sub = self.create_subscription(
                self.streams[TRIGGER].msgtype, TRIGGER, self.on_trigger, ESTIMATE_QOS,
                raw=True)
        elif not listening and self.trigger_sub is not None:
            self.destroy_subscription(self.trigger_sub)
            self.trigger_sub = None

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        """Forward the trajectory node's teleop state to /teleop/status clients as it comes
        (on a change, and the node's 1 Hz period, so a new subscriber has it within a
        second), stamped with the node's sim time (the gateway's while the node has read no
        clock); the same message twice is sent once."""
        for st in msg.status:
            if st.name.endswith('/haptic_bridge_node'):
                self.forward_haptic(msg, st)
                continue
            if not st.name.endswith('/trajectory_node'):
                continue
            values = {kv.key: kv.value for kv in st.values}
            limits = values.get('limits', 'none')
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            status = {'stamp': stamp_json(msg.header.stamp), 'level': level,
                      'message': st.message, 'mode': values.get('trajectory_mode', ''),
                      'limits': [] if limits == 'none' else limits.split(', ')}
            stamp = stamp_to_ns(msg.header.stamp) or self.now_ns()
            key = (stamp, level, st.message, status['mode'], tuple(status['limits']))
            if key == self.teleop_last:
                continue
            self.teleop_last = key
            self.teleop_channel.log(json.dumps(status).encode(), log_time=stamp)

    def forward_haptic(self, msg: DiagnosticArray, st) -> None:
        """The haptic bridge's passivity state (energy, damping added, dissipated) and its
        device loop to ``haptic/status`` clients, as its diagnostics come (1 Hz)."""
        values = {kv.key: kv.value for kv in st.values}
        level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
        status = haptic_status(values, level, st.message, msg.header.stamp)
        self.haptic_channel.log(json.dumps(status).encode(),
                                log_time=stamp_to_ns(msg.header.stamp) or self.now_ns())

    def forward(self, stream: Stream, raw: bytes) -> None:
        stamp = cdr_stamp_ns(raw)
        if stream.cdr_clients > 0:
            stream.cdr.log(raw, log_time=stamp)
        if stream.json_clients > 0 or stream.tf_clients > 0:
            msg = deserialize_message(raw, stream.msgtype)
        if stream.tf_clients > 0:
            self.log_frames(msg, stamp)
        if stream.json_clients > 0:
            try:
                data = stream.encode(msg)
            except ValueError:  # NaN/inf: JSON cannot carry them (CDR clients get them)
                self.diag.count(f'{stream.topic}_non_finite')
            else:
                stream.json.log(data, log_time=stamp)
        stream.sent += 1

    def on_reference(self, raw: bytes) -> None:
        self.reference_raw = raw
        now = time.monotonic_ns()
        if now - self.reference_sent >= self.period_ns:  # teleop segments: at the frame rate
            self.send_reference(now)

    def send_reference(self, now: int) -> None:
        self.reference_sent = now
        self.reference_channel.log(self.reference_raw, log_time=self.now_ns())

    def log_frames(self, msg: JointState, stamp: int) -> None:
        """The model's frames at a joint state, on /tf, stamped as the state."""
        ts = foxglove.messages.Timestamp(sec=stamp // 1_000_000_000,
                                         nsec=stamp % 1_000_000_000)
        M = foxglove.messages
        self.tf_channel.log(M.FrameTransforms(transforms=[
            M.FrameTransform(timestamp=ts, parent_frame_id=parent, child_frame_id=child,
                             translation=M.Vector3(x=t[0], y=t[1], z=t[2]),
                             rotation=M.Quaternion(x=r[0], y=r[1], z=r[2], w=r[3]))
            for parent, child, t, r in self.frames.transforms(
                dict(zip(msg.name, msg.position)))]), log_time=stamp)

    def flush(self) -> None:
        self.check_trigger()
        self.read_clock()
        if self.reference_raw is not None and \
                time.monotonic_ns() - self.reference_sent >= REFERENCE_REPEAT_NS:
            self.send_reference(time.monotonic_ns())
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
            for client_id, (data, kind) in held.items():
                self.handle_command(client_id, data, kind, time.monotonic_ns())

    def publish_status(self) -> None:
        with self.lock:
            clients = self.connections
        now = self.now_ns()
        status = {'stamp': {'sec': now // 1_000_000_000, 'nsec': now % 1_000_000_000},
                  'clients': clients,
                  'commands_accepted': self.diag.counts['commands_accepted'],
                  'commands_rejected': self.diag.counts['commands_rejected'],
                  'last_rejection': self.last_rejection, 'rate': self.fc.rate}
        self.status_channel.log(json.dumps(status).encode(), log_time=now)
        self.diag.values['clients'] = str(clients)
        for s in self.streams.values():
            self.diag.values[f'sent_{s.topic}'] = str(s.sent)

    def publish_graph(self) -> None:
        """The ROS graph to connection-graph subscribers (from a timer: the SDK forbids
        publishing it from its subscribe callback)."""
        if not self.graph_wanted:
            return
        pubs, subs, services = connection_graph(self)
        graph = foxglove.ConnectionGraph()
        for topic, ids in pubs.items():
            graph.set_published_topic(topic, ids)
        for topic, ids in subs.items():
            graph.set_subscribed_topic(topic, ids)
        for name, ids in services.items():
            graph.set_advertised_service(name, ids)
        for spec in SERVICES:
            graph.set_advertised_service(spec.name, [self.get_fully_qualified_name()])
        try:
            self.server.publish_connection_graph(graph)
        except Exception as exc:  # noqa: BLE001 - stopping
            self.log.warning('graph', 'cannot publish the connection graph: %s', exc)

    # -- parameters (server threads) ---------------------------------------------------------
    def get_parameters_for(self, names: list[str]) -> list:
        values, problems = self.param_bridge.get(names)
        for p in problems:
            self.server.publish_status(f'parameters: {p}', StatusLevel.Warning)
        return [_fox_parameter(n, v, h) for n, v, h in values]

    def set_parameters_from(self, client_id: int, parameters: list) -> list:
        changes = [(p.name, p.get_value()) for p in parameters]
        done, refusals = self.param_bridge.set(changes)
        for reason in refusals:
            self.reject(f'client {client_id} set parameter {reason}', count=False)
        values, _ = self.param_bridge.get([p.name for p in parameters])
        return [_fox_parameter(n, v, h) for n, v, h in values]

    def on_parameter_event(self, event: ParameterEvent) -> None:
        with self.lock:
            wanted = set(self.param_subscriptions)
        node = event.node if event.node.startswith('/') else '/' + event.node
        out = []
        for p in (*event.new_parameters, *event.changed_parameters):
            full = f'{node}.{p.name}'
            if full in wanted:
                native, hint = ros_to_native(p.value)
                out.append(_fox_parameter(full, native, hint))
        if out:
            self.server.publish_parameter_values(out)

    # -- services (server threads) -----------------------------------------------------------
    def call_service(self, spec, request) -> bytes:
        self.diag.count('service_calls')
        return run_service(self.gateway, spec, bytes(request.payload))

    def trajectory_node(self) -> str:
        """The trajectory node's fully qualified name (this gateway's namespace)."""
        ns = self.get_namespace().rstrip('/')
        return f'{ns}/trajectory_node'

    # -- clients -> ROS (server threads) -----------------------------------------------------
    def relay_event(self, kind: str, detail: str) -> None:
        """The relay's news: a client connected or left, a handshake or message refused."""
        with self.lock:
            if kind == 'open':
                self.connections += 1
                self.diag.count(f'clients_{detail.replace(".", "_")}')
            elif kind == 'close':
                self.connections = max(0, self.connections - 1)
        if kind == 'refused':
            self.diag.count('handshakes_refused')
            self.log.warning('handshake', 'refused a WebSocket client: %s', detail)
        elif kind == 'message':
            self.reject(detail)

    def client_seen(self, client_id: int, channel_id: int, delta: int) -> None:
        with self.lock:
            found = self.channels.get(channel_id)
            if channel_id == self.reference_channel.id():
                self.reference_clients = max(0, self.reference_clients + delta)
            if found is not None:
                stream, kind = found
                if kind == 'cdr':
                    stream.cdr_clients = max(0, stream.cdr_clients + delta)
                elif kind == 'tf':
                    stream.tf_clients = max(0, stream.tf_clients + delta)
                else:
                    stream.json_clients = max(0, stream.json_clients + delta)
            n = self.subscriptions_by_client.get(client_id, 0) + delta
            if n > 0:
                self.subscriptions_by_client[client_id] = n
            else:
                self.subscriptions_by_client.pop(client_id, None)

    def reject(self, reason: str, count: bool = True) -> None:
        """Refuse a client's message: counted, logged (throttled) and told to the clients."""
        if count:
            self.diag.count('commands_rejected')
        self.last_rejection = reason
        self.log.warning('reject', 'rejected client message: %s', reason)
        try:
            self.server.publish_status(f'refused: {reason}', StatusLevel.Warning)
        except Exception:  # noqa: BLE001 - stopping
            pass


class _GatewayFacade:
    """What a service handler of :data:`.fox_ros.SERVICES` may use of the gateway."""

    def __init__(self, node: FrontendNode) -> None:
        self.params = node.param_bridge
        self.trajectory_node = node.trajectory_node


def _fox_parameter(name: str, value, hint: str | None):
    kind = {'float': ParameterType.Float64, 'floats': ParameterType.Float64Array,
            'bytes': ParameterType.ByteArray}.get(hint)
    if kind is ParameterType.Float64Array and not value:
        kind = None  # an empty array has no element type to keep
    return foxglove.Parameter(name, value=value, type=kind)


def main(args: list[str] | None = None) -> None:
    check_params_files(args)
    run_node(FrontendNode, args, config_errors=(BackhoeError,))


if __name__ == '__main__':
    main()
