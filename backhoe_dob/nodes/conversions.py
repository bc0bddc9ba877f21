"""Messages <-> core objects, shared by the nodes (no algorithm here)."""
from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import InertiaStamped, TwistStamped, WrenchStamped
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ..core.errors import ConfigError
from ..core.control.supervision import StampGate
from ..bag.cdr import encode_joint_state
from ..core.control.joint_trajectory import TrajectoryInput, wire_start
from ..core.control.trajectory import ReferenceTable
from .ros_util import NS_PER_S, JointStateRejected, joint_state_to_arrays, ns_to_stamp, stamp_to_ns

BASE_FRAME = 'base_link'


def reference_to_msg(table: ReferenceTable, start_ns: int = 0) -> JointTrajectory:
    """The sampled dig cycle as a JointTrajectory (positions, velocities, accelerations).

    ``header.stamp`` is the time the cycle starts in the states' clock; ``time_from_start``
    the sample times, exact to the nanosecond.  A start at t = 0 is written as
    :func:`~..core.control.joint_trajectory.wire_start` says (a zero stamp means "now").
    """
    msg = JointTrajectory()
    stamp_ns, shift = wire_start(start_ns)
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = BASE_FRAME
    msg.joint_names = list(table.joint_names)
    points = []
    for i, t in enumerate((table.t_ns + shift).tolist()):
        p = JointTrajectoryPoint()
        p.positions = table.q[i].tolist()
        p.velocities = table.v[i].tolist()
        p.accelerations = table.a[i].tolist()
        p.time_from_start = Duration(sec=t // NS_PER_S, nanosec=t % NS_PER_S)
        points.append(p)
    msg.points = points
    return msg


def msg_to_reference(msg: JointTrajectory, joint_names) -> ReferenceTable:
    """A received JointTrajectory as a ReferenceTable ordered as ``joint_names``.

    Raises
    ------
    ConfigError
        Missing joints or velocities/accelerations, non-increasing times, non-finite values.
    """
    names = list(msg.joint_names)
    if sorted(names) != sorted(joint_names) or len(set(names)) != len(names):
        raise ConfigError(f'trajectory joints {names} do not match {list(joint_names)}')
    perm = [names.index(j) for j in joint_names]
    m, n = len(msg.points), len(names)
    if m < 2:
        raise ConfigError('trajectory has fewer than two points')
    t = np.empty(m, dtype=np.int64)
    q = np.empty((m, n))
    v = np.empty((m, n))
    a = np.empty((m, n))
    for i, p in enumerate(msg.points):
        if len(p.positions) != n or len(p.velocities) != n or len(p.accelerations) != n:
            raise ConfigError(f'trajectory point {i} needs {n} positions, velocities and '
                              'accelerations')
        t[i] = p.time_from_start.sec * NS_PER_S + p.time_from_start.nanosec
        q[i] = p.positions
        v[i] = p.velocities
        a[i] = p.accelerations
    return ReferenceTable(t_ns=t, q=q[:, perm], v=v[:, perm], a=a[:, perm],
                          joint_names=tuple(joint_names))


def msg_to_input(msg: JointTrajectory) -> TrajectoryInput:
    """A received JointTrajectory as the core's :class:`TrajectoryInput` (every check is
    the core's; ``effort`` of the points is not used)."""
    points = msg.points
    return TrajectoryInput(
        joint_names=list(msg.joint_names), stamp_ns=stamp_to_ns(msg.header.stamp),
        times_ns=[p.time_from_start.sec * NS_PER_S + p.time_from_start.nanosec
                  for p in points],
        positions=[p.positions for p in points], velocities=[p.velocities for p in points],
        accelerations=[p.accelerations for p in points])


def fill_wrench(msg: WrenchStamped, stamp_ns: int, force) -> WrenchStamped:
    """Force (3,) [N] at the bucket tip, in the base frame; no torque about the tip."""
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = BASE_FRAME
    fx, fy, fz = (float(x) for x in force)
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = fx, fy, fz
    return msg


def fill_twist(msg: TwistStamped, stamp_ns: int, vx: float, vz: float, wy: float,
               wz: float = 0.0) -> TwistStamped:
    """A ``teleop/bucket_twist``: tip velocity (vx, vz) [m/s], curl rate wy and swing rate
    wz [rad/s] (:class:`~backhoe_dob.core.operator.commands.BucketTwist`); the other
    components zero."""
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = BASE_FRAME
    msg.twist.linear.x, msg.twist.linear.z, msg.twist.angular.y, msg.twist.angular.z = (
        float(vx), float(vz), float(wy), float(wz))
    return msg


def fill_diagnostic_array(msg: DiagnosticArray, d: dict) -> DiagnosticArray:
    """``msg`` filled from the plain dict ``d`` of a DiagnosticArray (payload_weight's, from
    :func:`~..core.control.payload.weight_message`)."""
    h = d['header']
    msg.header.stamp.sec, msg.header.stamp.nanosec = h['stamp']['sec'], h['stamp']['nanosec']
    msg.header.frame_id = h['frame_id']
    msg.status = [DiagnosticStatus(
        level=bytes([st['level']]), name=st['name'], message=st['message'],
        hardware_id=st['hardware_id'],
        values=[KeyValue(key=kv['key'], value=kv['value']) for kv in st['values']])
        for st in d['status']]
    return msg


def fill_payload(msg: InertiaStamped, stamp_ns: int, mass: float, frame: str, com,
                 unit_inertia) -> InertiaStamped:
    """A payload of ``mass`` [kg] centred at ``com`` of ``frame``, inertia ``mass`` times
    ``unit_inertia`` (3, 3) about its centre (payload_estimate, _std, payload_true)."""
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = frame
    m = float(mass)
    i = msg.inertia
    i.m = m
    i.com.x, i.com.y, i.com.z = (float(x) for x in com)
    u = unit_inertia
    i.ixx, i.ixy, i.ixz = m * u[0][0], m * u[0][1], m * u[0][2]
    i.iyy, i.iyz, i.izz = m * u[1][1], m * u[1][2], m * u[2][2]
    return msg


def accept_joint_state(msg, names, fields, gate: StampGate, now_ns: int, diag, log,
                       what: str, check=None):
    """Arrays of ``fields`` by name and the stamp, or None after counting the rejection.

    A message is rejected (counted as ``<what>_rejected`` on diagnostics, warned about at
    most once a second) when :func:`joint_state_to_arrays` refuses it, when its stamp does
    not pass ``gate``, or when ``check(arrays)`` returns a reason.
    """
    try:
        arrays = joint_state_to_arrays(msg, names, fields)
    except JointStateRejected as exc:
        reason = exc.reason
    else:
        stamp = stamp_to_ns(msg.header.stamp)
        reason = gate.check(stamp, now_ns) or (check(arrays) if check else None)
        if reason is None:
            gate.accept(stamp, now_ns)
            return arrays, stamp
    diag.count(f'{what}_rejected')
    log.warning(what, 'rejected %s: %s', what, reason)
    return None


# -- JointState on the wire ---------------------------------------------------------------
_JS_FIELDS = ('position', 'velocity', 'effort')


class JointStateWire:
    """CDR bytes of ``sensor_msgs/JointState`` for one fixed layout, both ways, fast.

    The loop's messages always have the same layout: our joint names in our order, the
    same fields filled (``fields``, ``n`` values each, the others empty) and one of a few
    ``frame_id`` values.  For that layout the byte offsets are fixed, so `encode` packs
    the stamp and values into a template and `decode` checks the fixed bytes and unpacks.
    Measured on the 2-core development machine (CPU time, load ~10): reading one 22 us
    through rclpy (deserialize, then by name) against 4 us here; publishing a JointState
    object 36 us against 11 us for its bytes (wall time, load ~5), packing them 3 us.  Per
    node and 1 kHz cycle, with the rest of the cuts, CPU fell from 390-600 to 160-320 us
    (``bench/bench_graph.py``), which is why this is hand-written rather than rclpy's.

    Anything else (other names, order, sizes, frame ids, non-finite values) goes through
    rclpy's deserialization and `joint_state_to_arrays`, so what is accepted or rejected,
    and why, is exactly as before.  rclpy reads the bytes as the same message (a test
    checks; rclpy's own serialization differs only in padding, which it leaves as is).

    Parameters
    ----------
    names : sequence of str
        Joint names in vector order.
    fields : sequence of {'position', 'velocity', 'effort'}
        Fields `decode` returns (and checks); `encode` takes the values of `layout`.
    layout : sequence of str, optional
        Fields carrying ``len(names)`` values in the messages of the fast path, the others
        empty; default `fields` (the plant's joint_states carry all three, the controller
        reads two).
    frame_ids : sequence of str
        ``header.frame_id`` values with a fast path.
    allow_extra : bool
        Accept messages with joints beyond `names` (ignored), as ros2_control's
        ``joint_state_broadcaster`` publishes every joint of the robot (slow path only).
    """

    def __init__(self, names, fields, layout=None, frame_ids=('',),
                 allow_extra: bool = False) -> None:
        import struct

        self.allow_extra = allow_extra
        self.names = list(names)
        self.fields = tuple(fields)
        self.layout = tuple(layout or fields)
        if not set(self.fields) <= set(self.layout):
            raise ValueError(f'fields {self.fields} must be part of the layout {self.layout}')
        self._pick = [self.layout.index(f) for f in self.fields]
        n = len(self.names)
        self.n = n
        self._vec = struct.Struct(f'<{n}d')
        self._size = 8 * n
        self._stamp = struct.Struct('<iI')
        self._layouts = {}
        for frame_id in frame_ids:
            template = bytearray(encode_joint_state(
                0, self.names, *(np.zeros(n) if f in self.layout else () for f in _JS_FIELDS),
                frame_id=frame_id))
            offsets = self._offsets(bytes(template))
            self._layouts[frame_id] = (bytes(template), offsets)
        # decode: a message is of a layout when its size and every byte but the stamp and
        # the values (frame id, names, the arrays' counts and padding) are the template's
        self._by_size: dict[int, list] = {}
        for frame_id, (template, offsets) in self._layouts.items():
            spans, start = [], 12
            for off in offsets:
                spans.append((start, off, template[start:off]))
                start = off + 8 * n
            spans.append((start, len(template), template[start:]))
            self._by_size.setdefault(len(template), []).append((frame_id, offsets, spans))

    def _offsets(self, data: bytes) -> tuple[int, ...]:
        """Start of the values of each field of `layout` (from the bag codec's layout)."""
        from ..bag.cdr import joint_state_layout

        layout = joint_state_layout(data)
        return tuple(start for f, start, count in zip(_JS_FIELDS, layout.data_offsets,
                                                      layout.counts) if f in self.layout)

    def encode(self, stamp_ns: int, *values, frame_id: str = '') -> bytes:
        """CDR bytes; ``values`` are the arrays of `layout`, in that order."""
        template, offsets = self._layouts[frame_id]
        buf = bytearray(template)
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self._stamp.pack_into(buf, 4, sec, nanosec)
        size = self._size
        for off, vals in zip(offsets, values):
            # the array's own bytes (a numpy array's items one by one to struct: 1.5 us more)
            raw = np.asarray(vals, dtype='<f8').tobytes()
            if len(raw) != size:
                raise ValueError(f'{len(raw) // 8} values for {self.n} joints')
            buf[off:off + size] = raw
        return bytes(buf)

    def decode(self, data: bytes):
        """``(arrays of `fields`, stamp_ns, frame_id)`` of a received message.

        Raises
        ------
        JointStateRejected
            As `joint_state_to_arrays` would, in one line.
        """
        # (plain loops: the generators they replace cost ~1 us a message)
        for frame_id, offsets, spans in self._by_size.get(len(data), ()):
            for a, b, fixed in spans:
                if data[a:b] != fixed:
                    break
            else:
                unpack = self._vec.unpack_from
                raw = [unpack(data, offsets[i]) for i in self._pick]
                for vals in raw:
                    if not math.isfinite(sum(vals)):
                        break  # to rclpy's reading, which says which value
                else:
                    sec, nanosec = self._stamp.unpack_from(data, 4)
                    return ([np.array(v) for v in raw], sec * NS_PER_S + nanosec, frame_id)
                break
        # anything else: rclpy's deserialization and the checks by name
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState

        try:
            msg = deserialize_message(data, JointState)
        except Exception as exc:  # noqa: BLE001 - rclpy raises its own errors for bad CDR
            raise JointStateRejected(f'not a JointState ({type(exc).__name__})') from None
        arrays = joint_state_to_arrays(msg, self.names, self.fields,
                                       allow_extra=self.allow_extra)
        return list(arrays), stamp_to_ns(msg.header.stamp), msg.header.frame_id


def accept_raw_joint_state(data: bytes, wire: JointStateWire, gate: StampGate, now_ns: int,
                           diag, log, what: str, check=None):
    """`accept_joint_state` for raw CDR bytes: ``(arrays, stamp, frame_id)`` or None after
    counting the rejection."""
    try:
        arrays, stamp, frame_id = wire.decode(data)
    except JointStateRejected as exc:
        reason = exc.reason
    else:
        reason = gate.check(stamp, now_ns) or (check(arrays) if check else None)
        if reason is None:
            gate.accept(stamp, now_ns)
            return arrays, stamp, frame_id
    diag.count(f'{what}_rejected')
    log.warning(what, 'rejected %s: %s', what, reason)
    return None


def decode_pressures(data: bytes, wire: JointStateWire, diag, log):
    """``(stamp_ns, (2n,) pressures)`` of a ``chamber_pressures`` message (``wire``: of the
    chamber names, ``effort``), or None after counting it as ``pressures_rejected``."""
    try:
        (p,), stamp, _ = wire.decode(data)
    except JointStateRejected as exc:
        diag.count('pressures_rejected')
        log.warning('pressures', 'rejected chamber_pressures: %s', exc.reason)
        return None
    return stamp, p
