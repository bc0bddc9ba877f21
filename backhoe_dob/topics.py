"""The suite's topics: names (relative), message types, the QoS they are offered and read
with, and why — the one place each is written.

ROS-free, so the offline simulator, the recorder and the analysis agree on one table; the
nodes build their QoS profiles from it (``nodes/ros_util.topic_qos``) and the README's topic
table is generated from it (``python -m backhoe_dob.paramdoc --write``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

RELIABLE, BEST_EFFORT = 'reliable', 'best_effort'
VOLATILE, TRANSIENT_LOCAL = 'volatile', 'transient_local'

#: History of the publishers of logged topics, by mode: a reliable KEEP_LAST writer
#: overwrites what a slow reader has not acknowledged yet, so with depth 10 a recorder that
#: stalls for 10 ms at 1 kHz loses messages (seen: 89 states lost during a 90 ms stall on a
#: loaded machine).  Lockstep runs as fast as the loop can (~700-1,500 steps/s here), so
#: 1,000 covered only ~1 s of a stalled recorder (one stopped for 4 s lost 1,225 of 8,000
#: states of a ``backhoe-dob run`` bag); 10,000 cover ~10 s (~1.5 MB per writer).
LOG_DEPTH = {'lockstep': 10000, 'realtime': 1000}
#: The observer's reader of the plant's streams in lockstep: as deep as their writers.
#: With the DOB the loop waits for its estimate, so it is never more than a state behind;
#: without (``--no-dob``) the plant and controller run ahead of it, and a 100-deep reader
#: overwrote states it had not integrated (``backhoe-dob run --no-dob --duration 2``: 57
#: and 302 of 2,000 estimates missing, ``restarts_gap`` 8, in 2 of 6 runs over UDP).
OBSERVER_LOCKSTEP = {'observer_node/lockstep': LOG_DEPTH['lockstep']}
#: How the frontends read an estimate: best effort, the newest only (a best-effort reader
#: matches a reliable writer; a haptic device wants the newest value, never a backlog).
FRONTEND_READ = (BEST_EFFORT, 1)


@dataclass(frozen=True)
class Topic:
    """One topic and its QoS.

    ``reliability``/``durability`` are what its writers offer and its readers in the loop
    ask for; ``depth`` is the readers' history (and the writers' unless ``logged``: then
    they keep :data:`LOG_DEPTH`, so a stalled recorder loses nothing); ``readers`` gives a
    reader its own depth (``'controller_node/realtime'``: only in that mode).  ``route``
    and ``why`` are the README's columns.
    """

    name: str
    msgtype: str
    reliability: str
    durability: str
    depth: int
    route: str
    why: str
    logged: bool = False
    readers: Mapping[str, int | tuple[str, int]] = field(default_factory=dict)

    @property
    def qos(self) -> tuple[str, str, int]:
        """``(reliability, durability, depth)`` as offered (the readers' depth)."""
        return self.reliability, self.durability, self.depth

    def writer_depth(self, mode: str) -> int:
        return LOG_DEPTH[mode] if self.logged else self.depth

    def reader(self, node: str, mode: str) -> tuple[str, int]:
        """``(reliability, depth)`` a reader in `node` asks for in `mode`."""
        got = self.readers.get(f'{node}/{mode}', self.readers.get(node, self.depth))
        return got if isinstance(got, tuple) else (self.reliability, got)


TOPICS: tuple[Topic, ...] = (
    Topic('joint_states', 'sensor_msgs/msg/JointState', RELIABLE, VOLATILE, 10,
          'plant → all', 'lockstep must not lose a state; the observer integrates every '
          'state and keeps 100 in realtime, in lockstep as many as a logged writer (the loop '
          'does not wait for it without the DOB), the controller in realtime only the newest',
          logged=True, readers={'observer_node': 100, **OBSERVER_LOCKSTEP,
                                'controller_node/realtime': 1,
                                'trajectory_node': FRONTEND_READ}),
    Topic('reference_trajectory', 'trajectory_msgs/msg/JointTrajectory', RELIABLE,
          TRANSIENT_LOCAL, 1, 'trajectory → controller',
          'a controller that starts late still gets the plan'),
    Topic('effort_command', 'sensor_msgs/msg/JointState', RELIABLE, VOLATILE, 10,
          'controller → plant', '`header.stamp` = the stamp of the state it answers',
          logged=True),
    Topic('disturbance_estimate', 'sensor_msgs/msg/JointState', RELIABLE, VOLATILE, 10,
          'observer → controller, frontends', 'it is in the loop; frontends read it best '
          'effort, which matches', logged=True),
    Topic('disturbance_true', 'sensor_msgs/msg/JointState', RELIABLE, VOLATILE, 10,
          'plant → logs', 'ground truth for the metrics', logged=True),
    Topic('bucket_wrench_estimate', 'geometry_msgs/msg/WrenchStamped', BEST_EFFORT, VOLATILE,
          1, 'observer → frontends', 'a haptic device wants the newest value, never a '
          'backlog'),
    Topic('bucket_wrench_true', 'geometry_msgs/msg/WrenchStamped', RELIABLE, VOLATILE, 10,
          'plant → logs', 'ground truth', logged=True),
    Topic('cycle_status', 'diagnostic_msgs/msg/DiagnosticArray', RELIABLE, TRANSIENT_LOCAL,
          1, 'trajectory → operator, logs', 'one status of a cycle started on request: '
          'idle, transit, cycle, stopping or holding, on each change and at 10 Hz; a late '
          'reader gets the newest'),
    Topic('clock', 'rosgraph_msgs/msg/Clock', BEST_EFFORT, VOLATILE, 1, 'plant → all',
          "as rclcpp's clock QoS and the time source rclpy subscribes with"),
    Topic('diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', RELIABLE, VOLATILE, 10,
          'all', 'counters of accepted/rejected messages, holds, timeouts, 1 Hz; run reads '
          '50 deep (it lists what degraded when)', readers={'backhoe_dob_run': 50}),
    # haptic and teleop frontends
    Topic('haptic/force_feedback', 'geometry_msgs/msg/WrenchStamped', BEST_EFFORT, VOLATILE,
          1, 'haptic bridge → device', 'the newest force only'),
    Topic('haptic/joint_feedback', 'sensor_msgs/msg/JointState', BEST_EFFORT, VOLATILE, 1,
          'haptic bridge → levers', 'the newest reaction only'),
    Topic('teleop/bucket_twist', 'geometry_msgs/msg/TwistStamped', RELIABLE, VOLATILE, 10,
          'operator, haptic bridge (`haptic.bilateral`) → trajectory, haptic bridge',
          'sent reliably; the trajectory node and '
          'the bridge read it best effort, the newest command only',
          readers={'trajectory_node': FRONTEND_READ}),
    # the dig-swing-dump cycle's payload (docs/payload.md)
    Topic('payload_estimate', 'geometry_msgs/msg/InertiaStamped', RELIABLE, VOLATILE, 10,
          'observer → cab display, logs', 'every weighing kept', logged=True),
    Topic('payload_estimate_std', 'geometry_msgs/msg/InertiaStamped', RELIABLE, VOLATILE,
          10, 'observer → logs', 'its uncertainty', logged=True),
    Topic('payload_weight', 'diagnostic_msgs/msg/DiagnosticArray', RELIABLE,
          TRANSIENT_LOCAL, 10, 'observer → cab display, fleet, logs', 'one message per '
          'bucket weighed (mass, 1-σ, cycle, the tare used: docs/payload.md); a display '
          'that starts late still gets the last ones', logged=True),
    Topic('payload_true', 'geometry_msgs/msg/InertiaStamped', RELIABLE, VOLATILE, 10,
          'plant → logs', 'ground truth', logged=True),
    # actuation: hydraulic (docs/hydraulics.md, "On the node graph")
    Topic('chamber_pressures', 'sensor_msgs/msg/JointState', RELIABLE, VOLATILE, 10,
          'plant → controller, observer, logs', 'the transducers\' readings, `effort` [Pa] '
          'per chamber (`boom_cap`, `boom_rod`, …; the swing motor `swing_a`, `swing_b`), '
          'stamped as the state they belong to: lockstep must not lose one; the observer and '
          'the controller read it as joint_states', logged=True,
          readers={'observer_node': 100, **OBSERVER_LOCKSTEP, 'controller_node/realtime': 1}),
    Topic('valve_command', 'sensor_msgs/msg/JointState', RELIABLE, VOLATILE, 10,
          'controller → plant', '`position` = spool command −1..1 of each joint\'s valve, '
          '`header.stamp` = the stamp of the state it answers', logged=True),
)

#: The suffixes of a joint's two chambers on ``chamber_pressures``: a cylinder's cap (A)
#: and rod (B) side, the motor's ports A and B.
CHAMBER_SUFFIXES = {'cylinder': ('cap', 'rod'), 'motor': ('a', 'b')}


def chamber_names(joint_names) -> list[str]:
    """``chamber_pressures``' names in the core's order, (p_A, p_B) per joint:
    ``<joint>_cap``, ``<joint>_rod`` for a cylinder, ``<joint>_a``, ``<joint>_b`` for the swing
    motor."""
    from .core.model.hydraulics import MOTOR_JOINT
    return [f'{j}_{side}' for j in joint_names
            for side in CHAMBER_SUFFIXES['motor' if j == MOTOR_JOINT else 'cylinder']]



#: ros2_control's forward_command_controller input (``command_interface: forward_command``;
#: its name is ``<command_controller>/commands``, so it is not a suite topic of its own).
FORWARD_COMMANDS = Topic('<command_controller>/commands', 'std_msgs/msg/Float64MultiArray',
                         RELIABLE, VOLATILE, 10, 'controller → ros2_control',
                         "the forward_command_controller's own (rclcpp's default QoS)")

#: The haptic devices' drivers' own topics (``haptic.device``, the presets of
#: ``core/operator/devices.py``; docs/frontends.md, "Device presets").  Absolute, as each
#: driver's launch names them; a remap (``-r /fd/ee_pose:=/left/fd/ee_pose``) moves one.
#: The bridge writes the command reliably (the drivers read with rclcpp's default QoS,
#: reliable, which a best-effort writer would not match) and reads the state best effort,
#: the newest only.  ``haptic/clutch`` is the suite's own (relative), for a driver whose
#: button message is not a standard type.
DEVICE_TOPICS: tuple[Topic, ...] = (
    Topic('/fd/fd_controller/commands', 'std_msgs/msg/Float64MultiArray', RELIABLE,
          VOLATILE, 10, 'haptic bridge → forcedimension_ros2',
          "its JointGroupEffortController's input (rclcpp's default QoS): `data` = force "
          '[N] along fd_x, fd_y, fd_z of `fd_base`, every device period'),
    Topic('/fd/ee_pose', 'geometry_msgs/msg/PoseStamped', RELIABLE, VOLATILE, 10,
          'forcedimension_ros2 → haptic bridge', "its ee_pose_broadcaster's (frame "
          '`fd_base`, m); read best effort, the newest only'),
    Topic('/fd/joint_states', 'sensor_msgs/msg/JointState', RELIABLE, VOLATILE, 10,
          'forcedimension_ros2 → haptic bridge', "its joint_state_broadcaster's: fd_x, "
          'fd_y, fd_z position [m], velocity [m/s]; read best effort, the newest only'),
    Topic('/omni1/force_command', 'geometry_msgs/msg/WrenchStamped', RELIABLE, VOLATILE,
          10, 'haptic bridge → geomagic_touch', 'the force [N] in `base` (x forward, y '
          'left, z up), torque zero, every device period'),
    Topic('/omni1/pose', 'geometry_msgs/msg/PoseStamped', RELIABLE, VOLATILE, 1,
          'geomagic_touch → haptic bridge', 'the stylus in `base` [m]; read best effort'),
    Topic('/omni1/twist', 'geometry_msgs/msg/TwistStamped', RELIABLE, VOLATILE, 1,
          'geomagic_touch → haptic bridge', 'the stylus velocity in `base` [m/s]: the '
          "passivity observer's velocity; read best effort"),
    Topic('/omni1/joint_states', 'sensor_msgs/msg/JointState', RELIABLE, VOLATILE, 1,
          'geomagic_touch → haptic bridge', 'the six joint angles; read best effort'),
    Topic('/fd/fd_clutch', 'std_msgs/msg/Bool', RELIABLE, VOLATILE, 10,
          'forcedimension_ros2 → haptic bridge', "its fd_clutch_broadcaster's: true while the "
          'button is pressed (`haptic.bilateral`: motion only then); read best effort, the '
          'newest only'),
    Topic('haptic/clutch', 'std_msgs/msg/Bool', RELIABLE, VOLATILE, 10,
          'pedal / button relay → haptic bridge', 'the clutch of `haptic.bilateral` with '
          'geomagic_touch: true while engaged, republished at least every '
          '`haptic.bilateral_timeout` (a deadman); read best effort, the newest only'),
)

#: joint_trajectory_controller's own input, which the controller also reads: what a sender
#: with rclcpp's default QoS (volatile; MoveIt's or a script's) can reach, as
#: reference_trajectory's transient-local reader would refuse a volatile writer.
JTC_TRAJECTORY = Topic('~/joint_trajectory', 'trajectory_msgs/msg/JointTrajectory', RELIABLE,
                       VOLATILE, 10, 'anyone → controller',
                       "joint_trajectory_controller's own (~/joint_trajectory, rclcpp's "
                       'default QoS): taken as reference_trajectory is')

#: topic_based_ros2_control's commands to its robot (``command_interface: topic_based``;
#: named by ``joint_commands_topic``): the plugin publishes them with ``rclcpp::QoS(1)``.
TOPIC_BASED_COMMANDS = Topic('<joint_commands_topic>', 'sensor_msgs/msg/JointState',
                             RELIABLE, VOLATILE, 1, 'controller → topic-based robot',
                             "topic_based_ros2_control's own (rclcpp::QoS(1): the newest "
                             'command only)')
#: What topic_based_ros2_control reads its robot's joint states with (SensorDataQoS:
#: best effort, depth 5); the controller's joint_states reader with ``topic_based``, so a
#: robot publishing for that plugin, best effort as its test robot does, is matched.
TOPIC_BASED_STATES_READ = (BEST_EFFORT, 5)

#: The payload topics (recorded on the dig-swing-dump cycle).
PAYLOAD_TOPICS = ('payload_estimate', 'payload_estimate_std', 'payload_weight',
                  'payload_true')

TOPIC_BY_NAME = {t.name: t for t in (*TOPICS, JTC_TRAJECTORY, FORWARD_COMMANDS,
                                      TOPIC_BASED_COMMANDS, *DEVICE_TOPICS)}

#: What a hydraulic run adds to the recorded topics (``actuation: hydraulic``).
HYDRAULIC_TOPICS = ('chamber_pressures', 'valve_command')

#: Topics the analysis needs in a bag.
ANALYSIS_TOPICS = ('joint_states', 'reference_trajectory', 'disturbance_estimate',
                   'disturbance_true')


def bare(name: str) -> str:
    """Topic name without namespace or leading slash: ``/ns/joint_states`` -> ``joint_states``."""
    return name.rstrip('/').rsplit('/', 1)[-1]


def qos_text(topic: Topic) -> str:
    """The README's QoS cell: policies, depths, why."""
    rel = topic.reliability.replace('_', ' ')
    dur = '**transient local**' if topic.durability == TRANSIENT_LOCAL else 'volatile'
    depth = f'depth {topic.depth}' + (', logged¹' if topic.logged else '')
    return f'{rel}, {dur}, {depth}: {topic.why}'


def readme_table() -> str:
    """The README's topic table."""
    rows = ['| topic | type | from → to | QoS and why |', '|---|---|---|---|']
    for t in (*TOPICS, JTC_TRAJECTORY, FORWARD_COMMANDS, TOPIC_BASED_COMMANDS, *DEVICE_TOPICS):
        pkg, _, name = t.msgtype.split('/')
        rows.append(f'| `{t.name}` | {pkg}/{name} | {t.route} | {qos_text(t)} |')
    rows.append(f'\n¹ Logged topics\' writers keep {LOG_DEPTH["lockstep"]:,} messages in '
                f'lockstep, {LOG_DEPTH["realtime"]:,} in realtime, so a stalled recorder loses '
                'nothing; the readers in the loop keep the depth given.')
    return '\n'.join(rows) + '\n'
