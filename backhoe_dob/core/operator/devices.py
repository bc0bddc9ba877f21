"""Haptic devices as their ROS 2 drivers see them: the presets of ``haptic.device``, ROS-free.

A preset says in which frame a driver takes its force and gives its state, how strong the
device is, and how a force is laid out in the driver's command message.  The topics and
their QoS are in :mod:`backhoe_dob.topics` (``DEVICE_TOPICS``); what each driver's source
says, with the frames and the scaling, is in docs/frontends.md ("Device presets").

- ``generic``: today's topics, ``haptic/force_feedback`` (WrenchStamped in
  ``haptic.frame_id``) and no device state; the axis map is ``haptic.axis_map``.
- ``forcedimension``: ICube-Robotics/forcedimension_ros2 (ros2_control at 1 kHz).  The
  force goes to its ``effort_controllers/JointGroupEffortController`` as
  ``std_msgs/Float64MultiArray`` on ``/fd/fd_controller/commands``, ``data`` in the order of
  the controller's joints ``fd_x, fd_y, fd_z`` [N] (then torques and the gripper when those
  joints are configured); the state is ``/fd/ee_pose`` (PoseStamped, ``fd_base``, m) and
  ``/fd/joint_states`` (the joint_state_broadcaster's: ``fd_x, fd_y, fd_z`` position [m],
  velocity [m/s] from ``dhdGetLinearVelocity``, effort [N]).  The Force Dimension frame:
  x towards the operator, y to the operator's right, z up.
- ``geomagic_touch``: the geomagic_touch driver's interface (force command
  ``omni1/force_command`` WrenchStamped [N]; state ``omni1/pose`` PoseStamped [m],
  ``omni1/twist`` TwistStamped [m/s], ``omni1/joint_states``), in the frame its ROS 2 port
  publishes: the base frame ``base``, x forward (away from the operator), y left, z up.

The clutch of bilateral teleop (``haptic.bilateral``) is a ``std_msgs/Bool``: the
forcedimension driver's ``fd_clutch_broadcaster`` publishes ``/fd/fd_clutch`` (true while the
button is pressed, every controller update); the Touch driver's buttons come in a message of
its own package (``omni_msgs/OmniButtonEvent``), so for it the suite reads ``haptic/clutch``,
which a pedal, a relay of the stylus button or a script publishes.

The axis maps are ``A`` of :mod:`backhoe_dob.core.operator.haptic` (device axes per base
axis, the operator facing the bucket); a preset other than ``generic`` replaces
``haptic.axis_map``, and its ``max_force`` caps ``haptic.max_force``.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

__all__ = ['DEVICES', 'DevicePreset', 'device_preset']


@dataclass(frozen=True)
class DevicePreset:
    """One driver's conventions.

    Attributes
    ----------
    name : str
        The ``haptic.device`` value.
    axis_map : tuple of 9 float or None
        ``A``, row-major (device axes per base axis); ``None``: ``haptic.axis_map``.
    max_force : float
        The largest force the device renders continuously [N] (caps ``haptic.max_force``).
    command : str or None
        Topic of the force command (a name of ``topics.DEVICE_TOPICS``); ``None``: no device
        loop (``generic``: ``haptic/force_feedback`` only).
    command_kind : str
        ``array``: ``Float64MultiArray``, the force in ``data[0:3]``; ``wrench``:
        ``WrenchStamped``, the force in ``wrench.force``, ``header.frame_id`` = ``frame_id``.
    command_length : int
        Length of ``data`` for ``array`` (the controller's joints; zeros past the force).
    pose, twist, joints : str or None
        State topics (PoseStamped, TwistStamped, JointState), ``None`` if the driver has none.
    velocity_joints : tuple of str
        With ``joints`` and no ``twist``: the JointState names whose ``velocity`` is the
        hand's linear velocity (x, y, z) in ``frame_id``.
    frame_id : str
        The driver's device frame: the state's ``header.frame_id``, the command's frame.
    clutch : str or None
        The clutch (deadman) of bilateral teleop (``haptic.bilateral``): a ``std_msgs/Bool``
        topic, true while engaged; the driver's own where it has one in a standard type.
    reports_force : bool
        The ``joints`` state carries, for ``velocity_joints``, the position [m] and the force
        the device is applying [N] (``effort``, as the hardware reads it back), in one
        message: what ``haptic.tdpa_observer: device`` measures the port's energy from.
    """

    name: str
    axis_map: tuple[float, ...] | None
    max_force: float
    command: str | None = None
    command_kind: str = 'wrench'
    command_length: int = 3
    pose: str | None = None
    twist: str | None = None
    joints: str | None = None
    velocity_joints: tuple[str, ...] = ()
    frame_id: str = ''
    clutch: str | None = None
    reports_force: bool = False

    @property
    def loop(self) -> bool:
        """Whether the bridge runs a device loop for this device."""
        return self.command is not None

    def command_values(self, force: Sequence[float]) -> list[float]:
        """``data`` of an ``array`` command: the force, then zeros up to the length."""
        fx, fy, fz = (float(x) for x in force)
        if not all(math.isfinite(x) for x in (fx, fy, fz)):
            raise ValueError(f'non-finite device force {(fx, fy, fz)}')
        return [fx, fy, fz] + [0.0] * (self.command_length - 3)


DEVICES: dict[str, DevicePreset] = {p.name: p for p in (
    DevicePreset('generic', None, math.inf),
    # x to the operator = -x_base, y to the operator's right = -y_base, z up
    DevicePreset('forcedimension', (-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0), 12.0,
                 command='/fd/fd_controller/commands', command_kind='array',
                 command_length=3, pose='/fd/ee_pose', joints='/fd/joint_states',
                 velocity_joints=('fd_x', 'fd_y', 'fd_z'), frame_id='fd_base',
                 clutch='/fd/fd_clutch', reports_force=True),
    # x forward (away from the operator) = x_base, y left = y_base, z up
    DevicePreset('geomagic_touch', (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), 3.3,
                 command='/omni1/force_command', command_kind='wrench',
                 pose='/omni1/pose', twist='/omni1/twist', joints='/omni1/joint_states',
                 frame_id='base', clutch='haptic/clutch'),
)}


def device_preset(name: str) -> DevicePreset:
    """The preset called `name` (a ``haptic.device`` choice)."""
    try:
        return DEVICES[name]
    except KeyError:
        raise ValueError(f'unknown haptic device {name!r}; one of {sorted(DEVICES)}') from None
