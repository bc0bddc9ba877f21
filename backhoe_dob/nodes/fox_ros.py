"""What the gateway's Foxglove capabilities reach in ROS: the nodes' parameters, the gateway's
services, the connection graph and the package's assets.

The foxglove-sdk server does the protocol (``parameters``/``parametersSubscribe``,
``services``, ``connectionGraph``, ``assets``); this module answers its callbacks from the ROS
graph:

- :class:`ParameterBridge` — every suite node's parameters, named as foxglove_bridge names
  them (``/trajectory_node.trajectory_mode``), read and set through the nodes' own
  ``rcl_interfaces`` parameter services, so a set from the app's Parameters panel passes the
  node's own validation (the node's reason comes back as a status when it refuses), and
  pushed to subscribed clients from ``/parameter_events``.
- :data:`SERVICES` — the gateway's services, one table: a new service is one entry (name,
  request and response JSON schema, handler).
- :func:`connection_graph` — publishers, subscribers and services of the graph.
- :func:`resolve_asset` — ``package://backhoe_dob/<path>`` (the URDF) from the package's
  share folder, and nothing outside it.

Service calls run on the SDK's callback threads and wait (bounded) for the node's executor,
which spins on another thread.
"""
from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import Parameter as RosParameter, ParameterType as RosType
from rcl_interfaces.msg import ParameterValue as RosValue
from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters

from ..core.config.paths import share_dir

#: Seconds a parameter service call may take before the request fails.
CALL_TIMEOUT = 3.0
PACKAGE = 'backhoe_dob'

_VALUE_FIELD = {
    RosType.PARAMETER_BOOL: 'bool_value', RosType.PARAMETER_INTEGER: 'integer_value',
    RosType.PARAMETER_DOUBLE: 'double_value', RosType.PARAMETER_STRING: 'string_value',
    RosType.PARAMETER_BYTE_ARRAY: 'byte_array_value',
    RosType.PARAMETER_BOOL_ARRAY: 'bool_array_value',
    RosType.PARAMETER_INTEGER_ARRAY: 'integer_array_value',
    RosType.PARAMETER_DOUBLE_ARRAY: 'double_array_value',
    RosType.PARAMETER_STRING_ARRAY: 'string_array_value',
}


class CallFailed(Exception):
    """A ROS service call that timed out or whose service is absent."""


def call(node, client, request, timeout: float = CALL_TIMEOUT):
    """Call a ROS service from a thread other than the node's executor's; wait `timeout`."""
    if not client.service_is_ready() and not client.wait_for_service(timeout_sec=timeout):
        raise CallFailed(f'{client.srv_name} is not available')
    done = threading.Event()
    future = client.call_async(request)
    future.add_done_callback(lambda _f: done.set())
    if not done.wait(timeout):
        future.cancel()
        raise CallFailed(f'{client.srv_name} did not answer within {timeout:g} s')
    return future.result()


def ros_to_native(value: RosValue) -> tuple[Any, str | None]:
    """``(native value, foxglove type hint)`` of a ROS parameter value."""
    field = _VALUE_FIELD.get(value.type)
    if field is None:
        return None, None
    native = getattr(value, field)
    if value.type == RosType.PARAMETER_BYTE_ARRAY:
        return bytes(b[0] if isinstance(b, bytes) else b for b in native), 'bytes'
    if value.type in (RosType.PARAMETER_BOOL_ARRAY, RosType.PARAMETER_INTEGER_ARRAY,
                      RosType.PARAMETER_DOUBLE_ARRAY, RosType.PARAMETER_STRING_ARRAY):
        native = [x.item() if hasattr(x, 'item') else x for x in native]
    hint = {RosType.PARAMETER_DOUBLE: 'float', RosType.PARAMETER_DOUBLE_ARRAY: 'floats'}
    return native, hint.get(value.type)


def native_to_ros(native: Any, ros_type: int) -> RosValue:
    """A client's value as the ROS type the parameter has (a whole number for a double is
    the double; anything else that does not fit raises ``ValueError`` with the reason)."""
    v = RosValue(type=ros_type)
    field = _VALUE_FIELD.get(ros_type)
    if field is None:
        raise ValueError('the parameter is not set on its node')

    def scalar(x, kind):
        if kind is float and isinstance(x, (int, float)) and not isinstance(x, bool):
            return float(x)
        if kind is int and isinstance(x, int) and not isinstance(x, bool):
            return x
        if kind is bool and isinstance(x, bool):
            return x
        if kind is str and isinstance(x, str):
            return x
        raise ValueError(f'{x!r} is not a {kind.__name__}')
    kinds = {RosType.PARAMETER_BOOL: bool, RosType.PARAMETER_INTEGER: int,
             RosType.PARAMETER_DOUBLE: float, RosType.PARAMETER_STRING: str}
    arrays = {RosType.PARAMETER_BOOL_ARRAY: bool, RosType.PARAMETER_INTEGER_ARRAY: int,
              RosType.PARAMETER_DOUBLE_ARRAY: float, RosType.PARAMETER_STRING_ARRAY: str}
    if ros_type in kinds:
        setattr(v, field, scalar(native, kinds[ros_type]))
    elif ros_type in arrays:
        if not isinstance(native, (list, tuple)):
            raise ValueError(f'{native!r} is not an array')
        setattr(v, field, [scalar(x, arrays[ros_type]) for x in native])
    elif ros_type == RosType.PARAMETER_BYTE_ARRAY:
        if not isinstance(native, (bytes, bytearray)):
            raise ValueError(f'{native!r} is not a byte array')
        setattr(v, field, [bytes([b]) for b in native])
    return v


def split_name(full: str) -> tuple[str, str]:
    """``'/trajectory_node.k0'`` -> ``('/trajectory_node', 'k0')`` (the node's fully
    qualified name, then the parameter's, which may itself hold dots)."""
    node, sep, name = full.partition('.')
    if not sep or not node.startswith('/') or not name:
        raise ValueError(f'{full!r} is not /<node>.<parameter>')
    return node, name


class ParameterBridge:
    """The suite nodes' parameters for the gateway's ``parameters`` capability.

    ``nodes()`` lists the fully qualified names of the nodes to serve (every node of the graph
    that has parameter services, the gateway's own helpers excluded).
    """

    def __init__(self, node, exclude: Iterable[str] = ()) -> None:
        self.node = node
        self.exclude = set(exclude)
        self.clients: dict[tuple[str, str], Any] = {}
        self.types: dict[str, int] = {}         # full name -> ROS type, as last read
        self.lock = threading.Lock()

    def _client(self, node_name: str, kind: str):
        key = (node_name, kind)
        with self.lock:
            if key not in self.clients:
                srv = {'list': ListParameters, 'get': GetParameters, 'set': SetParameters}[kind]
                self.clients[key] = self.node.create_client(
                    srv, f'{node_name}/{kind}_parameters')
            return self.clients[key]

    def nodes(self) -> list[str]:
        found = []
        for name, ns in self.node.get_node_names_and_namespaces():
            full = f'{ns.rstrip("/")}/{name}'
            if name.startswith('_') or full in self.exclude:
                continue
            found.append(full)
        return sorted(set(found))

    def _read(self, node_name: str, names: list[str] | None) -> list[tuple[str, Any, str | None]]:
        if names is None:
            listed = call(self.node, self._client(node_name, 'list'),
                          ListParameters.Request(depth=0))
            names = sorted(listed.result.names)
        if not names:
            return []
        got = call(self.node, self._client(node_name, 'get'), GetParameters.Request(names=names))
        out = []
        for name, value in zip(names, got.values):
            full = f'{node_name}.{name}'
            if value.type == RosType.PARAMETER_NOT_SET:
                continue
            self.types[full] = value.type
            native, hint = ros_to_native(value)
            out.append((full, native, hint))
        return out

    def get(self, full_names: list[str]) -> tuple[list[tuple[str, Any, str | None]], list[str]]:
        """``(values, problems)``: every parameter of every node when `full_names` is empty,
        else those named; a node that does not answer is a problem, not a failure."""
        problems: list[str] = []
        wanted: dict[str, list[str] | None] = {}
        if not full_names:
            wanted = {n: None for n in self.nodes()}
        else:
            for full in full_names:
                try:
                    node_name, name = split_name(full)
                except ValueError as exc:
                    problems.append(str(exc))
                    continue
                wanted.setdefault(node_name, []).append(name)
        values = []
        for node_name, names in wanted.items():
            try:
                values += self._read(node_name, names)
            except CallFailed as exc:
                problems.append(str(exc))
        return values, problems

    def set(self, changes: list[tuple[str, Any]]) -> tuple[list[str], list[str]]:
        """Set ``(full name, native value)`` pairs through each node's ``set_parameters``.

        Returns ``(names set, refusals)``; a refusal is ``'<name>: <the node's reason>'``.
        """
        by_node: dict[str, list[tuple[str, str, Any]]] = {}
        refusals: list[str] = []
        for full, native in changes:
            try:
                node_name, name = split_name(full)
            except ValueError as exc:
                refusals.append(str(exc))
                continue
            by_node.setdefault(node_name, []).append((full, name, native))
        done: list[str] = []
        for node_name, items in by_node.items():
            try:
                unknown = [n for f, n, _ in items if f not in self.types]
                if unknown:
                    self._read(node_name, unknown)
                params, fulls = [], []
                for full, name, native in items:
                    if full not in self.types:
                        refusals.append(f'{full}: no such parameter on {node_name}')
                        continue
                    try:
                        value = native_to_ros(native, self.types[full])
                    except ValueError as exc:
                        refusals.append(f'{full}: {exc}')
                        continue
                    params.append(RosParameter(name=name, value=value))
                    fulls.append(full)
                if not params:
                    continue
                result = call(self.node, self._client(node_name, 'set'),
                              SetParameters.Request(parameters=params))
                for full, r in zip(fulls, result.results):
                    if r.successful:
                        done.append(full)
                    else:
                        refusals.append(f'{full}: {r.reason or "refused by the node"}')
            except CallFailed as exc:
                refusals.append(str(exc))
        return done, refusals


# -- the gateway's services --------------------------------------------------------------------
@dataclass(frozen=True)
class GatewayService:
    """One service of the gateway: JSON request and response, each with a JSON schema.

    ``handler(gateway, request: dict) -> dict``; raising ``ValueError`` answers the call with
    a failure carrying the message.
    """

    name: str
    doc: str
    request: dict
    response: dict
    handler: Callable[[Any, dict], dict]


_RESULT = {'type': 'object', 'properties': {'success': {'type': 'boolean'},
                                            'message': {'type': 'string'}}}


def _set_mode(mode: str) -> Callable[[Any, dict], dict]:
    def handler(gateway, request: dict) -> dict:
        if request:
            raise ValueError(f'takes no fields, got {sorted(request)}')
        node = gateway.trajectory_node()
        done, refusals = gateway.params.set([(f'{node}.trajectory_mode', mode)])
        if refusals:
            return {'success': False, 'message': '; '.join(refusals)}
        return {'success': True, 'message': f'{node} switched to trajectory_mode {mode}'}
    return handler


def _reindex(gateway, request: dict) -> dict:
    from ..bag.reindex import reindex
    extra = set(request) - {'path'}
    if extra or not isinstance(request.get('path'), str) or not request['path']:
        raise ValueError('needs {"path": "<bag directory>"} and nothing else')
    path = Path(request['path']).expanduser()
    if not path.is_dir():
        raise ValueError(f'{path} is not a bag directory')
    from ..core.errors import BackhoeError
    try:
        result = reindex(path)
    except BackhoeError as exc:
        return {'success': False, 'message': str(exc)}
    return {'success': True, 'message': '; '.join(result.lines())}


#: The gateway's services (``services`` capability), one entry each.  The start/stop of a
#: cycle go through the trajectory node's own ``trajectory_mode`` parameter (its validation);
#: when the suite gains ROS services of its own (a tare, a cycle action), an entry here
#: forwards to them.
SERVICES: tuple[GatewayService, ...] = (
    GatewayService('/backhoe_dob/start_cycle',
                   'run the dig cycle from the current pose (trajectory_mode := cycle)',
                   {'type': 'object', 'properties': {}}, _RESULT, _set_mode('cycle')),
    GatewayService('/backhoe_dob/stop_cycle',
                   'hold the reference and take teleop commands (trajectory_mode := teleop)',
                   {'type': 'object', 'properties': {}}, _RESULT, _set_mode('teleop')),
    GatewayService('/backhoe_dob/reindex_bag',
                   'rebuild the index and metadata.yaml of a bag whose recorder was killed '
                   '(backhoe-dob reindex)',
                   {'type': 'object', 'properties': {'path': {'type': 'string'}},
                    'required': ['path']}, _RESULT, _reindex),
)


def run_service(gateway, service: GatewayService, payload: bytes) -> bytes:
    """Answer one call: the handler's JSON, or ``{"success": false, "message": ...}``."""
    try:
        request = json.loads(payload.decode('utf-8')) if payload.strip() else {}
        if not isinstance(request, dict):
            raise ValueError('the request must be a JSON object')
        response = service.handler(gateway, request)
    except (ValueError, UnicodeDecodeError) as exc:
        response = {'success': False, 'message': f'{service.name}: {exc}'}
    except Exception as exc:  # noqa: BLE001 - a call must never take the gateway down
        response = {'success': False, 'message': f'{service.name} failed: {exc}'}
    return json.dumps(response).encode()


# -- connection graph and assets -------------------------------------------------------------
def connection_graph(node) -> tuple[dict[str, list[str]], dict[str, list[str]],
                                    dict[str, list[str]]]:
    """``(published, subscribed, services)``: topic or service -> node names, of the graph."""
    pubs: dict[str, list[str]] = {}
    subs: dict[str, list[str]] = {}
    for topic, _types in node.get_topic_names_and_types():
        pubs[topic] = sorted({f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                              for i in node.get_publishers_info_by_topic(topic)})
        subs[topic] = sorted({f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                              for i in node.get_subscriptions_info_by_topic(topic)})
    services: dict[str, list[str]] = {}
    for name, ns in node.get_node_names_and_namespaces():
        full = f'{ns.rstrip("/")}/{name}'
        try:
            names = node.get_service_names_and_types_by_node(name, ns)
        except Exception:  # noqa: BLE001 - the node left meanwhile
            continue
        for srv, _types in names:
            services.setdefault(srv, []).append(full)
    return pubs, subs, services


def resolve_asset(uri: str) -> bytes | None:
    """The bytes of ``package://backhoe_dob/<path>`` from the package's share folder (the
    source tree or the colcon install); ``None`` for another package, a path leaving that
    folder, or a missing file."""
    prefix = f'package://{PACKAGE}/'
    if not uri.startswith(prefix):
        return None
    root = share_dir().resolve()
    path = (root / uri[len(prefix):]).resolve()
    if root not in path.parents or not path.is_file():
        return None
    return path.read_bytes()


# -- the robot model's frames --------------------------------------------------------------------
class UrdfFrames:
    """The transforms of every URDF joint (parent link -> child link) for joint positions, as
    robot_state_publisher computes them: the joint's origin, then its rotation about its axis
    by the position (revolute/continuous) or its translation along it (prismatic).  The 3D
    panels of the apps place the URDF's links by these."""

    def __init__(self, urdf_text: str) -> None:
        import xml.etree.ElementTree as ET
        import numpy as np
        self.np = np
        self.joints = []
        for j in ET.fromstring(urdf_text).iter('joint'):
            origin = j.find('origin')
            xyz = [float(v) for v in (origin.get('xyz', '0 0 0') if origin is not None
                                      else '0 0 0').split()]
            rpy = [float(v) for v in (origin.get('rpy', '0 0 0') if origin is not None
                                      else '0 0 0').split()]
            axis_el = j.find('axis')
            axis = np.array([float(v) for v in (axis_el.get('xyz') if axis_el is not None
                                                else '1 0 0').split()])
            self.joints.append((j.get('name'), j.find('parent').get('link'),
                                j.find('child').get('link'), j.get('type'), np.array(xyz),
                                _quat_rpy(*rpy), axis / np.linalg.norm(axis)))

    def transforms(self, positions: dict[str, float]):
        """``(parent, child, translation xyz, rotation xyzw)`` of every joint; a movable
        joint without a position is at 0."""
        np = self.np
        out = []
        for name, parent, child, kind, xyz, q0, axis in self.joints:
            q = positions.get(name, 0.0)
            t, rot = xyz, q0
            if kind in ('revolute', 'continuous'):
                s = np.sin(q / 2)
                rot = _quat_mul(q0, (axis[0] * s, axis[1] * s, axis[2] * s, np.cos(q / 2)))
            elif kind == 'prismatic':
                t = xyz + _quat_rotate(q0, axis * q)
            out.append((parent, child, tuple(float(v) for v in t),
                        tuple(float(v) for v in rot)))
        return out


def _quat_rpy(r: float, p: float, y: float) -> tuple[float, float, float, float]:
    import math
    cr, sr, cp, sp = math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2)
    cy, sy = math.cos(y / 2), math.sin(y / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def _quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def _quat_rotate(q, v):
    import numpy as np
    x, y, z, w = _quat_mul(_quat_mul(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return np.array([x, y, z])
