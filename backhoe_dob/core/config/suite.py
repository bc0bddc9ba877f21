"""Configuration: one parameter table for the nodes and the offline simulator.

Every tunable of the suite is a ROS parameter with a unique name (see :data:`PARAMS`), so
one YAML file with a ``ros__parameters`` block per node (``config/backhoe_dob.yaml``)
configures a ROS run, and :func:`load_config` reads the very same file (plus a preset
overlay and ``--set`` style overrides) for an offline run.  Values are validated by frozen
dataclasses; an invalid one raises a single :class:`ConfigError` naming it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from . import paramfile
from ..errors import ConfigError
from ..operator.haptic import validate_params as validate_haptic
from ..model.soil import PayloadParams, SoilParams
from ..operator.teleop import validate_params as validate_teleop
from .validate import boolean as _bool
from .validate import choice as _choice
from .validate import count as _count
from .validate import joint_vector as _vec
from .validate import number as _num
from .validate import fixed_vector

PACKAGE_DIR = Path(__file__).resolve().parents[2]


def share_dir() -> Path:
    """The package's data folder (config/, launch/): source tree or ament install."""
    src = PACKAGE_DIR.parent / 'config'
    if src.is_dir():
        return PACKAGE_DIR.parent
    try:  # installed with colcon: share/backhoe_dob
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('backhoe_dob'))
    except Exception:  # noqa: BLE001 - any failure means: not installed that way
        return PACKAGE_DIR.parent


def config_dir() -> Path:
    """Folder holding backhoe.urdf, backhoe_dob.yaml and presets/."""
    return share_dir() / 'config'


DEFAULT_PARAMS_FILE = 'backhoe_dob.yaml'
NODES = ('plant_node', 'trajectory_node', 'controller_node', 'observer_node')
SHARED = '/**'


#: ROS parameter types of the table (rcl_interfaces/ParameterType names, lower case).
KINDS = ('bool', 'integer', 'double', 'string', 'integer_array', 'double_array',
         'string_array')


def kind_of(value: Any) -> str:
    """The parameter type a default value implies (an empty list implies none)."""
    if isinstance(value, bool):
        return 'bool'
    if isinstance(value, int):
        return 'integer'
    if isinstance(value, float):
        return 'double'
    if isinstance(value, str):
        return 'string'
    if isinstance(value, (list, tuple)) and value:
        if all(isinstance(x, str) for x in value):
            return 'string_array'
        if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
            return 'double_array'
    raise ValueError(f'no parameter type for default {value!r}: give kind=')


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: where it lives, its type and default, and how to describe it.

    ``node`` is ``'/**'`` for values every node reads (declared by each of them).  `kind`
    is the ROS type the node declares it with (statically: a set of another type is
    refused, but integers are accepted where a double is meant).  `min_value` and
    `max_value` bound a number or every element of an array; `choices` lists the values a
    string may take; `constraints` says in words what else is checked.  All of it goes into
    the node's ``ParameterDescriptor`` and into ``docs/parameters.md``.
    """

    name: str
    node: str
    default: Any
    description: str
    read_only: bool = False
    min_value: float | None = None
    max_value: float | None = None
    kind: str = ''
    choices: tuple[str, ...] = ()
    constraints: str = ''

    def __post_init__(self) -> None:
        if not self.kind:
            object.__setattr__(self, 'kind', kind_of(self.default))
        if self.kind not in KINDS:
            raise ValueError(f'{self.name}: unknown kind {self.kind!r}')

    @property
    def is_array(self) -> bool:
        return self.kind.endswith('_array')


def _p(name, node, default, description, **kw) -> ParamSpec:
    return ParamSpec(name, node, default, description, **kw)


def _soil(name, description, **kw) -> ParamSpec:
    default = getattr(_SOIL, name)
    if isinstance(default, tuple):
        default = list(default)
    return ParamSpec(f'soil.{name}', 'plant_node', default, f'Soil (eq. 5): {description}',
                     read_only=True, **kw)


_SOIL = SoilParams()
PARAMS: tuple[ParamSpec, ...] = (
    # shared
    _p('preset', SHARED, '',
       'Gains preset applied on top of the parameter file; empty = none', read_only=True,
       choices=('', 'paper-sim', 'paper-cosim', 'tuned', 'tuned-mismatch')),
    _p('joint_names', SHARED, ['boom', 'stick', 'bucket'],
       'Joints of the dig model, in vector order; messages are mapped by these names',
       read_only=True, constraints='distinct, non-empty names'),
    _p('urdf_path', SHARED, '', 'URDF of the backhoe; empty = the package\'s backhoe.urdf',
       read_only=True),
    _p('locked_joints', SHARED, ['swing'],
       'Joints locked at zero (Pinocchio reduced model); [swing] = planar dig model. A '
       'joint named in joint_names is never locked (so [swing, boom, stick, bucket] frees '
       'the swing even where an empty list cannot be passed, as in a ROS parameter file)',
       read_only=True),
    _p('dt', SHARED, 0.001, 'Plant step and control period [s]', read_only=True,
       min_value=1e-5, max_value=0.1),
    _p('mode', SHARED, 'lockstep',
       'lockstep: the plant steps when the command for its state arrives; realtime: on a '
       'wall-clock timer', read_only=True, choices=('lockstep', 'realtime')),
    _p('exit_when_done', SHARED, False,
       'Shut the node down when its work is done: the plant after duration, the replay at '
       'the end of the bag (backhoe-dob run sets it)'),
    _p('nominal_mass_scale', SHARED, [1.0],
       'Estimated/true link mass ratio of the controller and observer model',
       read_only=True, constraints='1 or one per joint, each > 0'),
    _p('nominal_inertia_scale', SHARED, [1.0],
       'Estimated/true link inertia ratio of the controller and observer model',
       read_only=True, constraints='1 or one per joint, each > 0'),
    _p('kernels', SHARED, 'compiled',
       'compiled: dynamics, plant step, observer, controller and reference in the C kernels '
       'derived from the Pinocchio model; pinocchio: the same on Pinocchio from Python '
       '(slower, for re-deriving a result)', read_only=True, choices=('compiled', 'pinocchio')),
    # the whole cycle with the retained soil as a payload (issue 15, docs/payload.md)
    _p('cycle', SHARED, 'dig',
       'dig: the paper\'s planar dig cycle (swing locked, the soil\'s weight not modelled); '
       'dig-swing-dump: tare swing, then dig, swing loaded, dump, swing back (4-DOF chain: '
       'the default joint_names gain the swing in front; the retained soil a payload on the '
       'bucket, weighed by the observer)',
       read_only=True, choices=('dig', 'dig-swing-dump')),
    _p('swing_dump.swing_angle', SHARED, 1.5708,
       'Swing to the dump point and back [rad]', read_only=True),
    _p('swing_dump.swing_time', SHARED, 3.5, 'Duration of each swing [s]', read_only=True,
       min_value=0.1),
    _p('swing_dump.dump_pose', SHARED, [1.8, 0.9, -1.0],
       'Bucket tip x [m], z [m] and bucket angle [rad] of the dump (bucket opened)',
       read_only=True, constraints='3 numbers'),
    _p('swing_dump.dump_time', SHARED, 2.5,
       'Move from the carry pose to the dump pose, and back [s]', read_only=True,
       min_value=0.1),
    _p('swing_dump.dump_hold', SHARED, 0.5, 'Time held at the dump pose [s]',
       read_only=True, min_value=0.0),
    _p('swing_dump.transit_time', SHARED, 2.5,
       'Move from the carry pose to the first dig waypoint [s]', read_only=True,
       min_value=0.1),
    _p('swing_dump.cycles', SHARED, 2, 'Dig-swing-dump cycles in a run', read_only=True,
       min_value=1, max_value=1000),
    _p('swing_dump.tare', SHARED, True,
       'Start with an empty-bucket swing that learns the bias model error puts into the '
       'payload estimate', read_only=True),
    _p('payload.com', SHARED, [0.275, 0.0, 0.12],
       'Centre of the retained soil in the bucket frame [m] (x along the bucket, z away '
       'from its opening)', read_only=True, constraints='3 numbers'),
    _p('payload.size', SHARED, [0.45, 0.6, 0.3],
       'Box the retained soil fills, extents along the bucket frame axes [m]: its inertia '
       'per kg', read_only=True, constraints='3 numbers, each > 0'),
    _p('payload.publish_period', SHARED, 0.01,
       'Sim time between two published payload samples [s]', read_only=True,
       min_value=1e-4, max_value=1.0),
    # plant: only start_gate, command_timeout and exit_when_done act while it runs
    _p('integrator', 'plant_node', 'rk4', 'Integrator of the plant dynamics',
       read_only=True, choices=('rk4', 'semi_implicit')),
    _p('engine', 'plant_node', 'pinocchio', 'Physics engine of the plant', read_only=True,
       choices=('pinocchio', 'mujoco')),
    _p('duration', 'plant_node', 0.0,
       'Sim time to run [s]; 0 = the dig cycle plus settle_time', min_value=0.0,
       read_only=True),
    _p('settle_time', 'plant_node', 0.5, 'Time simulated after the dig cycle ends [s]',
       min_value=0.0, read_only=True),
    _p('position_noise', 'plant_node', 0.0, 'Encoder noise, standard deviation [rad]',
       min_value=0.0, read_only=True),
    _p('velocity_noise', 'plant_node', 0.0, 'Velocity noise, standard deviation [rad/s]',
       min_value=0.0, read_only=True),
    _p('seed', 'plant_node', 0, 'Seed of the sensor-noise generator', min_value=0,
       read_only=True),

    _p('wait_for_subscribers', 'plant_node', 0,
       'Do not start before joint_states has this many subscribers (backhoe-dob run: 3, '
       'so the recorder sees the first state)', min_value=0, max_value=100,
       read_only=True),
    _p('start_gate', 'plant_node', False,
       'Hold at t = 0 until this is set false at run time (backhoe-dob run opens it once '
       'its recorder is matched with every publisher)'),
    _p('command_timeout', 'plant_node', 0.05,
       'Realtime mode: hydraulic hold when no fresh command for this long [s]',
       min_value=1e-4),
    _p('payload.hold_elevation', 'plant_node', 0.35,
       'Out of the ground the bucket holds all its soil while its opening faces at least '
       'this far above the horizontal [rad]', read_only=True),
    _p('payload.empty_elevation', 'plant_node', -0.17,
       '... and none once it faces this far (below hold_elevation) [rad]', read_only=True),
    _soil('k_p', 'specific resistance factor k_p [-]', min_value=0.0),
    _soil('k_s', 'specific cutting resistance k_s [N/m²]', min_value=0.0),
    _soil('width', 'cut width b [m]', constraints='> 0'),
    _soil('mu', 'bucket-soil friction coefficient μ [-]', min_value=0.0),
    _soil('pressure_force', 'pressure force N of the bucket on the soil [N]',
          min_value=0.0),
    _soil('eps', 'filling resistance coefficient ε [N/m³]', min_value=0.0),
    _soil('prism_volume', 'volume of the soil prism ahead of the bucket v_s [m³]',
          min_value=0.0),
    _soil('bucket_volume', 'bucket volume v_b [m³]', constraints='> 0'),
    _soil('beta', 'tilt β of the resultant towards the path normal [rad] (the paper: '
          '0.1 ≤ β ≤ 0.45)', min_value=0.0, max_value=0.5),
    _soil('ground_x', 'ground profile z(x): x of its points [m], held flat beyond the ends',
          constraints='at least 2, strictly increasing, as many as soil.ground_z'),
    _soil('ground_z', 'ground profile z(x): z of its points [m]',
          constraints='as many as soil.ground_x'),
    _soil('fade_depth', 'cut depth over which the load fades in [m]', constraints='> 0'),
    _soil('v_eps', 'tip speed below which the load fades out [m/s]', constraints='> 0'),
    _soil('density', 'bulk density of the soil that enters the bucket [kg/m³]: the retained '
          'soil\'s mass is density · v_d (Table 2\'s 1.3 is in t/m³)', min_value=0.0),
    # trajectory
    _p('cycle_times', 'trajectory_node', [0.0, 1.5, 2.3, 3.3, 5.0, 6.5, 8.0],
       'Times of the dig-cycle waypoints [s]', min_value=0.0,
       constraints='increasing, one per waypoint'),
    _p('cycle_waypoints', 'trajectory_node',
       [1.90, 0.45, -1.5708, 1.95, 0.06, -2.0944, 1.75, -0.055, -2.3562,
        1.50, -0.20, -2.618, 1.00, -0.22, -3.0543, 0.80, -0.02, -4.0143, 0.90, 0.45, -4.1888],
       'Waypoints x [m], z [m], bucket angle [rad], flattened: approach, three points on '
       'the 30 deg penetration line, end of drag, curl, lift out',
       constraints='3 per time, reachable'),
    _p('sample_period', 'trajectory_node', 0.01,
       'Spacing of the published reference samples [s]', min_value=1e-4, max_value=1.0),
    # controller
    _p('kp', 'controller_node', [900.0], 'Proportional gains K_p [1/s²]',
       min_value=0.0, constraints='1 or one per joint'),
    _p('kd', 'controller_node', [60.0], 'Derivative gains K_d [1/s]',
       min_value=0.0, constraints='1 or one per joint'),
    _p('torque_limit', 'controller_node', [],
       'Actuator limits [N m]; empty = the URDF effort limits', kind='double_array',
       constraints='empty, 1 or one per joint, each > 0'),
    _p('use_dob', 'controller_node', True,
       'Add the disturbance estimate to the command (CTC + DOB)'),
    _p('estimate_timeout', 'controller_node', 0.05,
       'Drop the compensation when the estimate is older than this [s]', min_value=1e-4),
    _p('estimate_fade_time', 'controller_node', 0.2,
       'Time to fade the compensation to zero (and back) [s]', min_value=0.0),
    _p('state_timeout', 'controller_node', 0.05,
       'Stop commanding when joint_states is older than this [s]', min_value=1e-4),
    # ros2_control: joint_states from joint_state_broadcaster, commands to an effort
    # forward_command_controller (docs/ros2.md)
    _p('command_interface', 'controller_node', 'joint_state',
       'joint_state: effort_command (sensor_msgs/JointState, by name); forward_command: '
       'std_msgs/Float64MultiArray on <command_controller>/commands in command_joints order, '
       'for a ros2_control forward_command_controller (needs mode realtime; joint_states may '
       'then carry other joints too)', read_only=True,
       choices=('joint_state', 'forward_command')),
    _p('command_controller', 'controller_node', 'effort_controller',
       'Name of the ros2_control forward_command_controller (forward_command only)',
       read_only=True, constraints='a ROS name'),
    _p('command_joints', 'controller_node', [],
       'Joint order of the commands, the forward_command_controller\'s joints parameter; '
       'empty = joint_names', read_only=True, kind='string_array',
       constraints='empty or the joint_names in any order'),
    # recorder
    _p('bag_path', 'recorder_node', '', 'New bag directory; empty = bags/backhoe_<time>',
       read_only=True),
    _p('record_topics', 'recorder_node', [],
       'Topics to record; empty = all of the suite\'s', read_only=True, kind='string_array'),
    _p('compression', 'recorder_node', 'none',
       'MCAP chunk compression: none (rosbag2\'s default), lz4 or zstd', read_only=True,
       choices=('none', 'lz4', 'zstd')),
    _p('flush_period', 'recorder_node', 0.1,
       'Chunk period [s]: at most this much is lost on a hard kill', read_only=True,
       min_value=0.001, max_value=0.25),
    _p('max_bag_size', 'recorder_node', 0,
       'Split the bag into a new file once one holds this many bytes; 0 = never (as ros2 bag '
       'record --max-bag-size)', read_only=True, min_value=0),
    _p('max_bag_duration', 'recorder_node', 0.0,
       'Split the bag into a new file once one spans this much log time [s]; 0 = never (as '
       '--max-bag-duration)', read_only=True, min_value=0.0),
    # replay
    _p('bag', 'replay_node', '', 'Bag to replay: directory or .mcap', read_only=True),
    _p('rate', 'replay_node', 1.0, 'Replay speed factor', read_only=True, min_value=1e-3,
       max_value=1e3),
    _p('loop', 'replay_node', False, 'Start over at the end', read_only=True),
    _p('replay_topics', 'replay_node', [], 'Topics to replay; empty = all but clock',
       read_only=True, kind='string_array'),
    _p('remap', 'replay_node', [], 'Topic remaps FROM:=TO', read_only=True,
       kind='string_array'),
    _p('publish_clock', 'replay_node', False, 'Also replay the recorded clock',
       read_only=True),
    _p('start_delay', 'replay_node', 2.0,
       'Start when every topic has a reader, or after this long at the latest [s]',
       read_only=True, min_value=0.0, max_value=60.0),
    _p('wait_for_readers', 'replay_node', 1,
       'Readers every replayed topic needs before the replay starts (within start_delay)',
       read_only=True, min_value=1, max_value=100),
    # observer
    _p('k0', 'observer_node', [150.0], 'Observer gains K_0 [1/s]',
       min_value=0.0, constraints='1 or one per joint'),
    _p('observer_form', 'observer_node', 'momentum',
       'momentum: exact (Ṁ v included); paper: Ṁ v omitted as in the paper',
       choices=('momentum', 'paper')),
    _p('payload.swing_threshold', 'observer_node', 0.05,
       'A swing is weighed while the swing rate exceeds this [rad/s]', read_only=True,
       min_value=0.0),
    # real-time scheduling of a node's process, as ros2_control's controller manager does
    # (issue 11); applied once at start-up, see docs/realtime.md
    _p('realtime_priority', SHARED, 0,
       'SCHED_FIFO priority of the node\'s threads (1-99); 0 = the normal scheduler. When '
       'not permitted: one warning, and the node runs on', read_only=True, min_value=0,
       max_value=99),
    _p('cpu_affinity', SHARED, [],
       'CPUs the node\'s threads may run on; empty = all', read_only=True,
       kind='integer_array', min_value=0, constraints='distinct CPU numbers'),
    _p('lock_memory', SHARED, False,
       'Lock the process\'s memory in RAM (mlockall) so a page fault never stalls a cycle',
       read_only=True),
    # haptic bridge, teleop and frontend gateway (issue 5) go below this line
    # -- haptic_bridge_node
    _p('haptic.axis_map', 'haptic_bridge_node',
       [0.0, -1.0, 0.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0],
       'Device axes of the base axes A, 3x3 row-major: the device renders -scale A F (the '
       'soil\'s reaction) and a driver moves the bucket at A^T times the hand velocity '
       '(default: 3D Systems Touch, x right, y up, z towards the operator, who faces the '
       'bucket)', constraints='9 numbers'),
    _p('haptic.scale', 'haptic_bridge_node', 0.02,
       'Device newtons per newton of estimated bucket force', min_value=0.0),
    _p('haptic.deadband', 'haptic_bridge_node', 5.0,
       'Estimated bucket forces below this magnitude render nothing [N]', min_value=0.0),
    _p('haptic.cutoff_hz', 'haptic_bridge_node', 15.0,
       'Low-pass cut-off of the rendered force [Hz]; 0 = no filter', min_value=0.0),
    _p('haptic.rate_limit', 'haptic_bridge_node', 40.0,
       'Largest change of the rendered force [N/s]; 0 = no limit', min_value=0.0),
    _p('haptic.max_force', 'haptic_bridge_node', 2.0,
       'Saturation of the rendered force magnitude [N] (a Touch renders about 3 N)',
       min_value=0.0),
    _p('haptic.max_input_force', 'haptic_bridge_node', 1.0e5,
       'Estimates of larger magnitude are rejected as implausible [N]', min_value=0.0),
    _p('haptic.stale_timeout', 'haptic_bridge_node', 0.1,
       'The estimate is stale after this long without a valid one [s]', min_value=0.0),
    _p('haptic.stale_ramp_time', 'haptic_bridge_node', 0.25,
       'Once stale, the force ramps linearly to zero over this time [s]', min_value=0.0),
    _p('haptic.output_rate', 'haptic_bridge_node', 500.0,
       'Least publishing rate of the feedback topics (ramps, keep-alive) [Hz]',
       read_only=True, min_value=1.0, max_value=2000.0),
    _p('haptic.joint_scale', 'haptic_bridge_node', [150.0, 150.0, 50.0],
       'Loading torque whose reaction is full scale (∓1) on haptic/joint_feedback [N m]',
       constraints='1 or one per joint, each > 0'),
    _p('haptic.frame_id', 'haptic_bridge_node', 'haptic_device',
       'frame_id of haptic/force_feedback'),
    # -- trajectory_node teleop mode
    _p('trajectory_mode', 'trajectory_node', 'cycle',
       'cycle: publish the dig cycle; teleop: integrate teleop/bucket_twist into short '
       'reference segments (switchable at run time)', choices=('cycle', 'teleop')),
    _p('teleop.max_tip_speed', 'trajectory_node', 0.3, 'Largest bucket-tip speed [m/s]',
       min_value=0.0, max_value=5.0),
    _p('teleop.max_curl_rate', 'trajectory_node', 0.8, 'Largest bucket curl rate [rad/s]',
       min_value=0.0, max_value=10.0),
    _p('teleop.max_tip_accel', 'trajectory_node', 1.5, 'Largest tip acceleration [m/s²]',
       min_value=0.0, max_value=100.0),
    _p('teleop.max_curl_accel', 'trajectory_node', 4.0,
       'Largest curl acceleration [rad/s²]', min_value=0.0, max_value=1000.0),
    _p('teleop.deadman_timeout', 'trajectory_node', 0.15,
       'Without a teleop/bucket_twist for this long (wall time, however fast the simulation '
       'runs) the reference brakes to rest [s]', min_value=0.0, max_value=10.0),
    _p('teleop.workspace', 'trajectory_node', [0.6, 2.3, -0.4, 1.4],
       'Bucket-tip box x_min, x_max, z_min, z_max [m]', constraints='4 numbers, min < max'),
    _p('teleop.phi_range', 'trajectory_node', [-4.5, -1.0],
       'Range of the absolute bucket angle [rad]', constraints='2 numbers, min < max'),
    _p('teleop.publish_period', 'trajectory_node', 0.02,
       'Wall time between two published teleop segments [s]', min_value=0.001,
       max_value=1.0),
    # -- frontend_node (WebSocket gateway and web page)
    _p('frontend.host', 'frontend_node', '127.0.0.1',
       'Address the WebSocket and HTTP servers listen on (0.0.0.0 = every interface)',
       read_only=True),
    _p('frontend.port', 'frontend_node', 8765,
       'Foxglove WebSocket port; 0 = any free port', read_only=True, min_value=0,
       max_value=65535),
    _p('frontend.http_port', 'frontend_node', 8766,
       'HTTP port of the web page; 0 = any free port, -1 = no page', read_only=True,
       min_value=-1, max_value=65535),
    _p('frontend.rate', 'frontend_node', 100.0,
       'Messages per second streamed per topic [Hz]', min_value=0.0, max_value=1000.0),
    _p('frontend.max_message_bytes', 'frontend_node', 4096,
       'Client messages larger than this are rejected [bytes]', min_value=64,
       max_value=1048576),
    _p('frontend.max_tip_speed', 'frontend_node', 0.3,
       'Client teleop commands are clamped to this tip speed [m/s]', min_value=0.0,
       max_value=5.0),
    _p('frontend.max_curl_rate', 'frontend_node', 0.8,
       'Client teleop commands are clamped to this curl rate [rad/s]', min_value=0.0,
       max_value=10.0),
)

#: Extra checks of the raw values for parameters without a SuiteConfig field (haptic,
#: teleop, frontend...): each takes the flat mapping and raises ConfigError.
EXTRA_VALIDATORS: list = []


EXTRA_VALIDATORS.extend((validate_haptic, validate_teleop))


def _validate_realtime(values: Mapping[str, Any]) -> None:
    """realtime_priority, cpu_affinity and lock_memory (issue 11)."""
    prio = values['realtime_priority']
    if not isinstance(prio, int) or isinstance(prio, bool) or not 0 <= prio <= 99:
        raise ConfigError(f'realtime_priority must be an integer in [0, 99], got {prio!r}')
    cpus = values['cpu_affinity']
    if (not isinstance(cpus, (list, tuple)) or not all(
            isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in cpus)
            or len(set(cpus)) != len(cpus)):
        raise ConfigError(f'cpu_affinity must be a list of distinct CPU numbers, got {cpus!r}')
    _bool('lock_memory', values['lock_memory'])


EXTRA_VALIDATORS.append(_validate_realtime)

PARAM_BY_NAME: dict[str, ParamSpec] = {p.name: p for p in PARAMS}


def node_params(node: str) -> tuple[ParamSpec, ...]:
    """Parameters a node declares: the shared ones and its own."""
    return tuple(p for p in PARAMS if p.node in (SHARED, node))


# -- validated configuration ------------------------------------------------------------
CYCLES = ('dig', 'dig-swing-dump')
#: The planar chain's joints (the default joint_names).
PLANAR_NAMES = ('boom', 'stick', 'bucket')


@dataclass(frozen=True)
class SwingDump:
    """Timing and poses of the ``dig-swing-dump`` cycle (``swing_dump.*``, validated).

    A run starts at rest in the carry pose (the dig's last waypoint) with the swing at 0:
    with ``tare``, an empty swing out and back first; then ``cycles`` times: transit to the
    first dig waypoint, the dig of ``cycle_times``/``cycle_waypoints``, the loaded swing
    out, the dump (move to ``dump_pose``, hold, move back) and the swing back.
    """

    swing_angle: float
    swing_time: float
    dump_pose: tuple[float, float, float]
    dump_time: float
    dump_hold: float
    transit_time: float
    cycles: int
    tare: bool

    def cycle_duration(self, dig_duration: float) -> float:
        """One cycle, transit to swing back [s]."""
        return (self.transit_time + dig_duration + 2.0 * self.swing_time
                + 2.0 * self.dump_time + self.dump_hold)

    def duration(self, dig_duration: float) -> float:
        """The whole run's reference: tare swings and every cycle [s]."""
        tare = 2.0 * self.swing_time if self.tare else 0.0
        return tare + self.cycles * self.cycle_duration(dig_duration)


@dataclass(frozen=True)
class SuiteConfig:
    """The whole suite's configuration, validated.

    Build it with :func:`load_config` or :meth:`from_values` (a flat ``{name: value}``
    mapping of :data:`PARAMS` names; missing names take their defaults).
    """

    values: Mapping[str, Any] = field(repr=False)
    preset: str
    joint_names: tuple[str, ...]
    urdf_path: Path
    locked_joints: tuple[str, ...]
    dt: float
    mode: str
    nominal_mass_scale: np.ndarray
    nominal_inertia_scale: np.ndarray
    integrator: str
    engine: str
    duration: float
    settle_time: float
    position_noise: float
    velocity_noise: float
    seed: int
    command_timeout: float
    exit_when_done: bool
    wait_for_subscribers: int
    start_gate: bool
    soil: SoilParams
    cycle_times: tuple[float, ...]
    cycle_waypoints: tuple[tuple[float, float, float], ...]
    sample_period: float
    kp: np.ndarray
    kd: np.ndarray
    torque_limit: np.ndarray | None
    use_dob: bool
    estimate_timeout: float
    estimate_fade_time: float
    state_timeout: float
    k0: np.ndarray
    observer_form: str
    kernels: str
    cycle: str
    swing_dump: SwingDump
    payload: PayloadParams

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> SuiteConfig:
        """Validate a flat mapping of parameter names to values."""
        unknown = sorted(set(values) - set(PARAM_BY_NAME))
        if unknown:
            raise ConfigError(f'unknown parameter {unknown[0]!r}')
        v = {p.name: p.default for p in PARAMS}
        v.update(values)
        if not isinstance(v['bag_path'], str):
            raise ConfigError(f'bag_path must be a path, got {v["bag_path"]!r}')
        rt = v['record_topics']
        if not isinstance(rt, (list, tuple)) or not all(isinstance(x, str) for x in rt):
            raise ConfigError(f'record_topics must be a list of topic names, got {rt!r}')
        _num('flush_period', v['flush_period'], lo=0.001, hi=0.25)
        _choice('compression', v['compression'], ('none', 'lz4', 'zstd'))
        _count('max_bag_size', v['max_bag_size'])
        _num('max_bag_duration', v['max_bag_duration'], lo=0.0)
        if not isinstance(v['bag'], str):
            raise ConfigError(f'bag must be a path, got {v["bag"]!r}')
        _num('rate', v['rate'], lo=1e-3, hi=1e3)
        _num('start_delay', v['start_delay'], lo=0.0, hi=60.0)
        if _count('wait_for_readers', v['wait_for_readers']) < 1:
            raise ConfigError(f'wait_for_readers must be >= 1, got {v["wait_for_readers"]}')
        for key in ('replay_topics', 'remap'):
            val = v[key]
            if not isinstance(val, (list, tuple)) or not all(isinstance(x, str) for x in val):
                raise ConfigError(f'{key} must be a list of strings, got {val!r}')
        for key in ('loop', 'publish_clock'):
            _bool(key, v[key])
        _choice('command_interface', v['command_interface'],
                PARAM_BY_NAME['command_interface'].choices)
        if v['command_interface'] == 'forward_command' and v['mode'] != 'realtime':
            raise ConfigError('command_interface forward_command needs mode realtime: a '
                              'ros2_control robot does not wait for each command')
        ctl = v['command_controller']
        if not isinstance(ctl, str) or not ctl or any(c.isspace() for c in ctl):
            raise ConfigError(f'command_controller must be a controller name, got {ctl!r}')
        cj = v['command_joints']
        if not isinstance(cj, (list, tuple)) or not all(isinstance(x, str) for x in cj):
            raise ConfigError(f'command_joints must be a list of joint names, got {cj!r}')
        if cj and sorted(cj) != sorted(v['joint_names']):
            raise ConfigError(f'command_joints must be the joint_names {list(v["joint_names"])} '
                              f'in some order, got {list(cj)}')
        for check in EXTRA_VALIDATORS:
            check(v)
        preset = v['preset']
        if not isinstance(preset, str) or (preset and preset not in preset_names()):
            raise ConfigError(f'unknown preset {preset!r}; known: {", ".join(preset_names())}')
        names = v['joint_names']
        if (not isinstance(names, (list, tuple)) or not names
                or not all(isinstance(x, str) and x for x in names)
                or len(set(names)) != len(names)):
            raise ConfigError(f'joint_names must be distinct non-empty names, got {names!r}')
        cycle = _choice('cycle', v['cycle'], CYCLES)
        if cycle == 'dig-swing-dump' and tuple(names) == PLANAR_NAMES:
            # the whole cycle swings: the planar default chain gains the swing in front
            names = ['swing', *names]
        n = len(names)
        urdf = v['urdf_path']
        if not isinstance(urdf, str):
            raise ConfigError(f'urdf_path must be a path, got {urdf!r}')
        urdf_path = Path(urdf) if urdf else config_dir() / 'backhoe.urdf'
        if not urdf_path.is_file():
            raise ConfigError(f'urdf_path: file not found: {urdf_path}')
        locked = v['locked_joints']
        if not isinstance(locked, (list, tuple)) or not all(isinstance(x, str) for x in locked):
            raise ConfigError(f'locked_joints must be a list of joint names, got {locked!r}')
        soil_kw = {}
        for f in fields(SoilParams):
            key = f'soil.{f.name}'
            val = v[key]
            if isinstance(f.default, tuple):
                arr = _vec(key, val, len(val) if isinstance(val, (list, tuple)) else 1,
                           nonneg=False)
                soil_kw[f.name] = tuple(float(x) for x in arr)
            else:
                soil_kw[f.name] = _num(key, val, lo=0.0)
        for key in ('soil.width', 'soil.bucket_volume', 'soil.fade_depth', 'soil.v_eps'):
            if soil_kw[key[5:]] <= 0:
                raise ConfigError(f'{key} must be > 0, got {soil_kw[key[5:]]}')
        if not 0.0 <= soil_kw['beta'] <= 0.5:
            raise ConfigError(f'soil.beta must be within [0, 0.5] rad, got {soil_kw["beta"]}')
        gx, gz = soil_kw['ground_x'], soil_kw['ground_z']
        if len(gx) < 2 or len(gx) != len(gz) or any(b <= a for a, b in zip(gx, gx[1:])):
            raise ConfigError('soil.ground_x must increase strictly and match soil.ground_z '
                              '(at least two points)')
        times = _vec('cycle_times', v['cycle_times'], len(v['cycle_times'])
                     if isinstance(v['cycle_times'], (list, tuple)) else 1)
        wp = v['cycle_waypoints']
        if not isinstance(wp, (list, tuple)) or len(wp) != 3 * len(times):
            raise ConfigError(f'cycle_waypoints needs 3 values (x, z, angle) per time: '
                              f'{3 * len(times)} for {len(times)} times')
        wpa = _vec('cycle_waypoints', wp, len(wp), nonneg=False)
        torque_limit = v['torque_limit']
        tl = None if (isinstance(torque_limit, (list, tuple)) and len(torque_limit) == 0) \
            else _vec('torque_limit', torque_limit, n, positive=True)
        seed = v['seed']
        if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
            raise ConfigError(f'seed must be a non-negative integer, got {seed!r}')
        swing_dump, payload = _swing_dump(v), _payload(v)
        if cycle == 'dig-swing-dump':
            if 'swing' not in names:
                raise ConfigError(f'cycle dig-swing-dump swings the arm: joint_names must '
                                  f'name the swing too, got {list(names)}')
            if v['engine'] != 'pinocchio':
                raise ConfigError('cycle dig-swing-dump needs engine: pinocchio (the MuJoCo '
                                  'plant carries no payload)')
        return cls(
            values=dict(v),
            preset=preset,
            joint_names=tuple(names),
            urdf_path=urdf_path,
            # rcl passes an empty list in a parameter file on as "not set", so a node could
            # not be told locked_joints: []; naming a joint in joint_names frees it instead
            locked_joints=tuple(j for j in locked if j not in names),
            dt=_num('dt', v['dt'], lo=1e-5, hi=0.1),
            mode=_choice('mode', v['mode'], ('lockstep', 'realtime')),
            nominal_mass_scale=_vec('nominal_mass_scale', v['nominal_mass_scale'], n,
                                    positive=True),
            nominal_inertia_scale=_vec('nominal_inertia_scale', v['nominal_inertia_scale'], n,
                                       positive=True),
            integrator=_choice('integrator', v['integrator'], ('rk4', 'semi_implicit')),
            engine=_choice('engine', v['engine'], ('pinocchio', 'mujoco')),
            duration=_num('duration', v['duration'], lo=0.0),
            settle_time=_num('settle_time', v['settle_time'], lo=0.0),
            position_noise=_num('position_noise', v['position_noise'], lo=0.0),
            velocity_noise=_num('velocity_noise', v['velocity_noise'], lo=0.0),
            seed=seed,
            command_timeout=_num('command_timeout', v['command_timeout'], lo=0.0,
                                 strict_lo=True),
            exit_when_done=_bool('exit_when_done', v['exit_when_done']),
            wait_for_subscribers=_count('wait_for_subscribers', v['wait_for_subscribers']),
            start_gate=_bool('start_gate', v['start_gate']),
            soil=SoilParams(**soil_kw),
            cycle_times=tuple(times.tolist()),
            cycle_waypoints=tuple(tuple(wpa[i:i + 3].tolist()) for i in range(0, len(wpa), 3)),
            sample_period=_num('sample_period', v['sample_period'], lo=1e-4, hi=1.0),
            kp=_vec('kp', v['kp'], n),
            kd=_vec('kd', v['kd'], n),
            torque_limit=tl,
            use_dob=_bool('use_dob', v['use_dob']),
            estimate_timeout=_num('estimate_timeout', v['estimate_timeout'], lo=0.0,
                                  strict_lo=True),
            estimate_fade_time=_num('estimate_fade_time', v['estimate_fade_time'], lo=0.0),
            state_timeout=_num('state_timeout', v['state_timeout'], lo=0.0, strict_lo=True),
            k0=_vec('k0', v['k0'], n),
            observer_form=_choice('observer_form', v['observer_form'], ('momentum', 'paper')),
            kernels=_choice('kernels', v['kernels'], ('compiled', 'pinocchio')),
            cycle=cycle,
            swing_dump=swing_dump,
            payload=payload,
        )

    def replace(self, **changes: Any) -> SuiteConfig:
        """A copy with some parameters changed (validated again)."""
        values = dict(self.values)
        values.update(changes)
        return SuiteConfig.from_values(values)

    @property
    def cycle_duration(self) -> float:
        """End of the planned reference [s]: the dig, or every phase of dig-swing-dump."""
        if self.cycle == 'dig-swing-dump':
            return self.swing_dump.duration(self.cycle_times[-1])
        return self.cycle_times[-1]

    @property
    def run_duration(self) -> float:
        """Sim time of a run [s]: ``duration`` or the cycle plus ``settle_time``."""
        return self.duration if self.duration > 0 else self.cycle_duration + self.settle_time


def _swing_dump(v: Mapping[str, Any]) -> SwingDump:
    """``swing_dump.*`` validated."""
    angle = _num('swing_dump.swing_angle', v['swing_dump.swing_angle'])
    if angle == 0.0 or abs(angle) > math.pi:
        raise ConfigError(f'swing_dump.swing_angle must be non-zero and within ±π rad, '
                          f'got {angle}')
    cycles = v['swing_dump.cycles']
    if not isinstance(cycles, int) or isinstance(cycles, bool) or not 1 <= cycles <= 1000:
        raise ConfigError(f'swing_dump.cycles must be an integer in 1..1000, got {cycles!r}')
    return SwingDump(
        swing_angle=angle,
        swing_time=_num('swing_dump.swing_time', v['swing_dump.swing_time'], lo=0.1),
        dump_pose=tuple(fixed_vector('swing_dump.dump_pose', v['swing_dump.dump_pose'],
                                     3).tolist()),
        dump_time=_num('swing_dump.dump_time', v['swing_dump.dump_time'], lo=0.1),
        dump_hold=_num('swing_dump.dump_hold', v['swing_dump.dump_hold'], lo=0.0),
        transit_time=_num('swing_dump.transit_time', v['swing_dump.transit_time'], lo=0.1),
        cycles=cycles,
        tare=_bool('swing_dump.tare', v['swing_dump.tare']))


def _payload(v: Mapping[str, Any]) -> PayloadParams:
    """``payload.*`` validated."""
    size = fixed_vector('payload.size', v['payload.size'], 3)
    if np.any(size <= 0):
        raise ConfigError(f'payload.size must be > 0, got {size.tolist()}')
    hold = _num('payload.hold_elevation', v['payload.hold_elevation'], lo=-math.pi / 2,
                hi=math.pi / 2)
    empty = _num('payload.empty_elevation', v['payload.empty_elevation'], lo=-math.pi / 2,
                 hi=math.pi / 2)
    if not empty < hold:
        raise ConfigError(f'payload.empty_elevation ({empty}) must be below '
                          f'payload.hold_elevation ({hold})')
    return PayloadParams(
        com=tuple(fixed_vector('payload.com', v['payload.com'], 3).tolist()),
        size=tuple(size.tolist()), hold_elevation=hold, empty_elevation=empty,
        swing_threshold=_num('payload.swing_threshold', v['payload.swing_threshold'],
                             lo=0.0),
        publish_period=_num('payload.publish_period', v['payload.publish_period'], lo=1e-4,
                            hi=1.0))


# -- files --------------------------------------------------------------------------------
def read_params_file(path: str | Path) -> dict[str, Any]:
    """Flat ``{name: value}`` from a ROS parameter file (``node: ros__parameters: ...``).

    Values are typed as rcl types them (:mod:`backhoe_dob.core.config.paramfile`), so ``1e-3`` is
    a number here as it is in a node. Blocks are merged in file order; a name given in the
    block of a node it does not belong to is an error, so a typo cannot silently configure
    nothing. ``/**`` (or any wildcard) blocks may hold every node's parameters.
    """
    values: dict[str, Any] = {}
    for node, params in paramfile.load(path).items():
        node_name = node.rsplit('/', 1)[-1]
        for name, val in params.items():
            spec = PARAM_BY_NAME.get(name)
            if spec is None:
                raise ConfigError(f'{path}: unknown parameter {name!r} in block {node!r}')
            if '*' not in node and spec.node not in (SHARED, node_name):
                raise ConfigError(f'{path}: parameter {name!r} belongs to {spec.node}, '
                                  f'not {node_name}')
            values[name] = val
    return values


def preset_names() -> list[str]:
    """Presets shipped in config/presets/."""
    return sorted(p.stem for p in (config_dir() / 'presets').glob('*.yaml'))


def preset_path(name: str) -> Path:
    """Path of a shipped preset, or a ConfigError listing the known ones."""
    path = config_dir() / 'presets' / f'{name}.yaml'
    if not path.is_file():
        raise ConfigError(f'unknown preset {name!r}; known: {", ".join(preset_names())}')
    return path


def load_config(params_file: str | Path | None = None, preset: str | None = None,
                overrides: Mapping[str, Any] | None = None) -> SuiteConfig:
    """The suite's configuration: package defaults, then a params file, preset, overrides.

    Parameters
    ----------
    params_file : path, optional
        A ROS parameter file; default the package's ``config/backhoe_dob.yaml``.
    preset : str, optional
        Name of a preset in ``config/presets`` applied on top.
    overrides : mapping, optional
        Flat ``{name: value}`` applied last.
    """
    values = read_params_file(params_file or config_dir() / DEFAULT_PARAMS_FILE)
    preset = preset or values.get('preset') or (overrides or {}).get('preset')
    if preset:
        values.update(read_params_file(preset_path(preset)))
        values['preset'] = preset
    if overrides:
        values.update(overrides)
    return SuiteConfig.from_values(values)
