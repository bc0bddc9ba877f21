"""Messages <-> core objects, shared by the nodes (no algorithm here)."""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import InertiaStamped, WrenchStamped
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ..core.errors import ConfigError
from ..core.supervision import StampGate
from ..core.trajectory import ReferenceTable
from .ros_util import NS_PER_S, JointStateRejected, joint_state_to_arrays, ns_to_stamp, stamp_to_ns

BASE_FRAME = 'base_link'


def reference_to_msg(table: ReferenceTable, start_ns: int = 0) -> JointTrajectory:
    """The sampled dig cycle as a JointTrajectory (positions, velocities, accelerations).

    ``header.stamp`` is the time the cycle starts (sim time); ``time_from_start`` the
    sample times, exact to the nanosecond.
    """
    msg = JointTrajectory()
    ns_to_stamp(start_ns, msg.header.stamp)
    msg.header.frame_id = BASE_FRAME
    msg.joint_names = list(table.joint_names)
    points = []
    for i, t in enumerate(table.t_ns.tolist()):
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


def fill_wrench(msg: WrenchStamped, stamp_ns: int, force) -> WrenchStamped:
    """Force (3,) [N] at the bucket tip, in the base frame; no torque about the tip."""
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = BASE_FRAME
    fx, fy, fz = (float(x) for x in force)
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = fx, fy, fz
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
