"""The parameter table: every tunable of the suite, one :class:`ParamSpec` each.

Each entry is a ROS parameter with a unique name, so one YAML file with a
``ros__parameters`` block per node (``config/backhoe_dob.yaml``) configures a ROS run, and
the offline simulator reads the very same file.  Every rule of a value is here, written once
(:mod:`.spec` says what each field means); ``docs/parameters.md`` is generated from it.
"""
from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

from ..model.hydraulics import HydraulicParams
from ..model.soil import SoilParams
from .paths import preset_names
from .spec import (DISTINCT, FILE, INCREASING, JOINT, JOINT_OR_EMPTY, MIN_BELOW_MAX, NAME, NAMES,
                   NONZERO, NOT_ALL_ZERO, RELATIONS, REMAPS, SHARED, ParamSpec, Rule, check)

CYCLES = ('dig', 'dig-swing-dump')
_POSE = Rule('empty or x, z, bucket angle', lambda x: len(x) in (0, 3))
_WHOLE_CYCLE = ('cycle', 'dig-swing-dump')
_FORWARD = ('command_interface', 'forward_command')
_TOPIC_BASED = ('command_interface', 'topic_based')
_ON_REQUEST = ('cycle_start', 'on_request')


def _p(name, node, default, description, **kw) -> ParamSpec:
    return ParamSpec(name, node, default, description, **kw)


def _soil(name, description, **kw) -> ParamSpec:
    default = getattr(_SOIL, name)
    if isinstance(default, tuple):
        default = list(default)
    return ParamSpec(f'soil.{name}', 'plant_node', default, f'Soil (eq. 5): {description}',
                     **kw)


def _swing_dump(name, default, description, **kw) -> ParamSpec:
    return ParamSpec(f'swing_dump.{name}', SHARED, default, description, when=_WHOLE_CYCLE,
                     **kw)


_EACH_NONZERO = Rule('each non-zero', lambda x: all(v != 0 for v in x))
_TRIPLES = Rule('triples (3 values each)', lambda x: len(x) % 3 == 0)
_SOIL = SoilParams()
_HYD = HydraulicParams()
_HYDRAULIC = ('actuation', 'hydraulic')


def _hyd(name, description, node=SHARED, when=_HYDRAULIC, **kw) -> ParamSpec:
    """A ``hydraulics.*`` parameter (docs/hydraulics.md), default from HydraulicParams;
    read with ``actuation: hydraulic`` (and ``when``, if another)."""
    default = getattr(_HYD, name)
    if isinstance(default, tuple):
        default = list(default)
    return ParamSpec(f'hydraulics.{name}', node, default, description, when=when,
                     requires=() if when == _HYDRAULIC else (_HYDRAULIC,), **kw)


_CYL = ' (boom, stick, bucket)'
_PINS = ('pins a_x, a_z (in the {0} frame) and b_x, b_z (in the {1} frame) of the {2} '
         'cylinder, in the arm\'s plane [m]')
_FIRST = ('hydraulics.valve_model', 'first_order')
_SECOND = ('hydraulics.valve_model', 'second_order')
_LS = ('hydraulics.supply', 'load_sensing')
PARAMS: tuple[ParamSpec, ...] = (
    # shared
    _p('preset', SHARED, '',
       'Gains preset applied on top of the parameter file; empty = none',
       choices=('', *preset_names())),
    _p('joint_names', SHARED, ['boom', 'stick', 'bucket'],
       'Joints of the dig model, in vector order; messages are mapped by these names',
       min_length=1, rules=(NAMES, DISTINCT)),
    _p('urdf_path', SHARED, '', 'URDF of the backhoe; empty = the package\'s backhoe.urdf',
       rules=(FILE,)),
    _p('locked_joints', SHARED, ['swing'],
       'Joints locked at zero (Pinocchio reduced model); [swing] = planar dig model. A '
       'joint named in joint_names is never locked (so [swing, boom, stick, bucket] frees '
       'the swing even where an empty list cannot be passed, as in a ROS parameter file)'),
    _p('dt', SHARED, 0.001, 'Plant step and control period [s]', lo=1e-5, hi=0.1),
    _p('mode', SHARED, 'lockstep',
       'lockstep: the plant steps when the command for its state arrives; realtime: on a '
       'wall-clock timer', choices=('lockstep', 'realtime'), reads='nodes',
       no_sweep='does not change an offline run'),
    _p('exit_when_done', SHARED, False,
       'Shut the node down when its work is done: the plant after duration, the replay at '
       'the end of the bag (backhoe-dob run sets it)', runtime=True, reads='nodes'),
    _p('nominal_mass_scale', SHARED, [1.0],
       'Estimated/true link mass ratio of the controller and observer model',
       lo=0.0, lo_open=True, length=JOINT),
    _p('nominal_inertia_scale', SHARED, [1.0],
       'Estimated/true link inertia ratio of the controller and observer model',
       lo=0.0, lo_open=True, length=JOINT),
    _p('kernels', SHARED, 'compiled',
       'compiled: dynamics, plant step, observer, controller and reference in the C kernels '
       'derived from the Pinocchio model; pinocchio: the same on Pinocchio from Python '
       '(slower, for re-deriving a result)', choices=('compiled', 'pinocchio'),
       no_sweep='sweeps run the compiled batch loop (kernels: compiled)'),
    _p('actuation', SHARED, 'ideal',
       'ideal: the joints get the commanded torques; hydraulic: cylinders, swing motor, '
       'valves and supply (hydraulics.*, docs/hydraulics.md) between the controller\'s '
       'torque and the joints, the observer\'s applied torque from the measured pressures '
       '(offline, in sweeps and on the node graph: chamber_pressures, valve_command)',
       choices=('ideal', 'hydraulic')),
    # the whole cycle with the retained soil as a payload (docs/payload.md)
    _p('cycle', SHARED, 'dig',
       'dig: the paper\'s planar dig cycle (swing locked, the soil\'s weight not modelled); '
       'dig-swing-dump: tare swing, then dig, swing loaded, dump, swing back (4-DOF chain: '
       'the default joint_names gain the swing in front; the retained soil a payload on the '
       'bucket, weighed by the observer)', choices=CYCLES),
    _swing_dump('swing_angle', 1.5708, 'Swing to the dump point and back [rad]',
                lo=-math.pi, hi=math.pi, rules=(NONZERO,)),
    _swing_dump('swing_time', 3.5, 'Duration of each swing [s]', lo=0.1),
    _swing_dump('dump_pose', [1.8, 0.9, -1.0],
                'Bucket tip x [m], z [m] and bucket angle [rad] of the dump (bucket opened)',
                length=3),
    _swing_dump('dump_time', 2.5, 'Move from the carry pose to the dump pose, and back [s]',
                lo=0.1),
    _swing_dump('dump_hold', 0.5, 'Time held at the dump pose [s]', lo=0.0),
    _swing_dump('transit_time', 2.5, 'Move from the carry pose to the first dig waypoint [s]',
                lo=0.1),
    _swing_dump('cycles', 2, 'Dig-swing-dump cycles in a run', lo=1, hi=1000),
    _swing_dump('swing_angles', [],
                'Swing of each loaded cycle in turn (repeated when shorter than cycles), each '
                'the sign of swing_angle [rad]; empty = swing_angle every cycle (the tare '
                'swings swing_angle)', kind='double_array', lo=-math.pi, hi=math.pi,
                rules=(_EACH_NONZERO,)),
    _swing_dump('swing_times', [],
                'Duration of each loaded cycle\'s swings in turn [s]; empty = swing_time',
                kind='double_array', lo=0.1),
    _swing_dump('carry_poses', [],
                'Carry pose of each loaded cycle in turn: tip x [m], z [m] and bucket angle '
                '[rad] triples, reached from the dig\'s end in transit_time; empty = the '
                'dig\'s last waypoint (the tare\'s pose)', kind='double_array',
                rules=(_TRIPLES,)),
    _swing_dump('tare', True, 'Start with an empty-bucket swing that learns the bias model '
                'error puts into the payload estimate'),
    _p('payload.com', SHARED, [0.275, 0.0, 0.12],
       'Centre of the retained soil in the bucket frame [m] (x along the bucket, z away '
       'from its opening)', length=3, when=_WHOLE_CYCLE),
    _p('payload.size', SHARED, [0.45, 0.6, 0.3],
       'Box the retained soil fills, extents along the bucket frame axes [m]: its inertia '
       'per kg', length=3, lo=0.0, lo_open=True, when=_WHOLE_CYCLE),
    _p('payload.publish_period', SHARED, 0.01,
       'Sim time between two published payload samples [s]', lo=1e-4, hi=1.0,
       when=_WHOLE_CYCLE),
    # plant: only start_gate, command_timeout and exit_when_done act while it runs
    _p('integrator', 'plant_node', 'rk4', 'Integrator of the plant dynamics',
       choices=('rk4', 'semi_implicit')),
    _p('engine', 'plant_node', 'pinocchio', 'Physics engine of the plant',
       choices=('pinocchio', 'mujoco'),
       no_sweep='sweeps run the compiled batch loop (engine: pinocchio)'),
    _p('duration', 'plant_node', 0.0,
       'Sim time to run [s]; 0 = the dig cycle plus settle_time', lo=0.0),
    _p('settle_time', 'plant_node', 0.5, 'Time simulated after the dig cycle ends [s]',
       lo=0.0, when=('duration', 0.0)),
    _p('stamp_clock', 'plant_node', 'sim',
       'sim: joint_states and every other topic of the plant stamped with sim time from 0; '
       'wall: offset by the wall clock (whole seconds of the epoch) at the plant\'s start, '
       'as a machine stamps them (a test robot for cycle_start: on_request)',
       choices=('sim', 'wall'), reads='nodes'),
    _p('initial_pose', 'plant_node', [],
       'Bucket tip x [m], z [m] and bucket angle [rad] the plant starts in, at rest; empty '
       '= the cycle\'s start (a test robot for cycle_start: on_request)',
       kind='double_array', rules=(_POSE,), reads='nodes'),
    _p('position_noise', 'plant_node', 0.0, 'Encoder noise, standard deviation [rad]',
       lo=0.0),
    _p('velocity_noise', 'plant_node', 0.0, 'Velocity noise, standard deviation [rad/s]',
       lo=0.0),
    _p('seed', 'plant_node', 0, 'Seed of the sensor-noise generator', lo=0,
       no_sweep='the noise seed is set by repeats and seed'),
    _p('wait_for_subscribers', 'plant_node', 0,
       'Do not start before joint_states has this many subscribers (backhoe-dob run: 3, '
       'so the recorder sees the first state)', lo=0, hi=100, reads='nodes'),
    _p('start_gate', 'plant_node', False,
       'Hold at t = 0 until this is set false at run time (backhoe-dob run opens it once '
       'its recorder is matched with every publisher)', runtime=True, reads='nodes'),
    _p('command_timeout', SHARED, 0.05,
       'Realtime mode: the plant\'s hydraulic hold when no fresh command for this long [s] '
       '(the controller reads it too: the arm moves on under the last command this long '
       'before a hold, which hold_pauses_plan does not pause for)',
       lo=1e-4, runtime=True, reads='realtime'),
    _p('payload.hold_elevation', 'plant_node', 0.35,
       'Out of the ground the bucket holds all its soil while its opening faces at least '
       'this far above the horizontal [rad]', lo=-math.pi / 2, hi=math.pi / 2,
       when=_WHOLE_CYCLE),
    _p('payload.empty_elevation', 'plant_node', -0.17,
       '... and none once it faces this far (below hold_elevation) [rad]',
       lo=-math.pi / 2, hi=math.pi / 2, when=_WHOLE_CYCLE),
    _soil('k_p', 'specific resistance factor k_p [-]', lo=0.0),
    _soil('k_s', 'specific cutting resistance k_s [N/m²]', lo=0.0),
    _soil('width', 'cut width b [m]', lo=0.0, lo_open=True),
    _soil('mu', 'bucket-soil friction coefficient μ [-]', lo=0.0),
    _soil('pressure_force', 'pressure force N of the bucket on the soil [N]', lo=0.0),
    _soil('eps', 'filling resistance coefficient ε [N/m³]', lo=0.0),
    _soil('prism_volume', 'volume of the soil prism ahead of the bucket v_s [m³]', lo=0.0),
    _soil('bucket_volume', 'bucket volume v_b [m³]', lo=0.0, lo_open=True),
    _soil('beta', 'tilt β of the resultant towards the path normal [rad] (the paper: '
          '0.1 ≤ β ≤ 0.45)', lo=0.0, hi=0.5),
    _soil('ground_x', 'ground profile z(x): x of its points [m], held flat beyond the ends',
          min_length=2, rules=(INCREASING,)),
    _soil('ground_z', 'ground profile z(x): z of its points [m]'),
    _soil('fade_depth', 'cut depth over which the load fades in [m]', lo=0.0, lo_open=True),
    _soil('v_eps', 'tip speed below which the load fades out [m/s]', lo=0.0, lo_open=True),
    _soil('density', 'bulk density of the soil that enters the bucket [kg/m³]: the retained '
          'soil\'s mass is density · v_d (Table 2\'s 1.3 is in t/m³)', lo=0.0),
    # trajectory
    _p('cycle_times', 'trajectory_node', [0.0, 1.5, 2.3, 3.3, 5.0, 6.5, 8.0],
       'Times of the dig-cycle waypoints [s]', lo=0.0, min_length=2, rules=(INCREASING,),
       runtime=True),
    _p('cycle_waypoints', 'trajectory_node',
       [1.90, 0.45, -1.5708, 1.95, 0.06, -2.0944, 1.75, -0.055, -2.3562,
        1.50, -0.20, -2.618, 1.00, -0.22, -3.0543, 0.80, -0.02, -4.0143, 0.90, 0.45, -4.1888],
       'Waypoints x [m], z [m], bucket angle [rad], flattened: approach, three points on '
       'the 30 deg penetration line, end of drag, curl, lift out (each within reach)',
       runtime=True),
    _p('cycle_start', 'trajectory_node', 'at_zero',
       'at_zero: publish the cycle at once, timed from t = 0 of the joint_states stamps; '
       'on_request: publish nothing until ~/start_cycle, which plans a transit from the '
       'measured state to the cycle\'s start and the cycle, timed from the request in the '
       'clock of the states (a machine\'s wall clock); ~/stop brings it to rest',
       choices=('at_zero', 'on_request'), reads='nodes'),
    _p('start.max_speed', 'trajectory_node', 0.02,
       'A start is refused while any joint moves faster than this [rad/s]', lo=0.0,
       lo_open=True, hi=1.0, runtime=True, reads='nodes', when=_ON_REQUEST),
    _p('start.state_timeout', 'trajectory_node', 0.5,
       'A start is refused when the newest joint_states is older than this [s]', lo=0.0,
       lo_open=True, hi=10.0, runtime=True, reads='nodes', when=_ON_REQUEST),
    _p('sample_period', 'trajectory_node', 0.01,
       'Spacing of the published reference samples [s]', lo=1e-4, hi=1.0, runtime=True),
    # controller
    _p('kp', 'controller_node', [900.0], 'Proportional gains K_p [1/s²]', lo=0.0,
       length=JOINT, runtime=True),
    _p('kd', 'controller_node', [60.0], 'Derivative gains K_d [1/s]', lo=0.0, length=JOINT,
       runtime=True),
    _p('torque_limit', 'controller_node', [],
       'Actuator limits [N m]; empty = the URDF effort limits', kind='double_array',
       lo=0.0, lo_open=True, length=JOINT_OR_EMPTY, runtime=True),
    _p('use_dob', 'controller_node', True,
       'Add the disturbance estimate to the command (CTC + DOB)', runtime=True),
    _p('estimate_timeout', 'controller_node', 0.05,
       'Drop the compensation when the estimate is older than this [s]', lo=1e-4,
       runtime=True, reads='realtime'),
    _p('estimate_fade_time', 'controller_node', 0.2,
       'Time to fade the compensation to zero (and back) [s]', lo=0.0, runtime=True,
       reads='realtime'),
    _p('state_timeout', 'controller_node', 0.05,
       'Stop commanding when joint_states is older than this [s]', lo=1e-4, runtime=True,
       reads='realtime'),
    _p('hold_pauses_plan', 'controller_node', True,
       'A hydraulic hold of the plant (states marked hydraulic_hold: a link cut, a stall) '
       'pauses the reference, which resumes where it was when the hold ends; false: the '
       'reference runs on and the arm catches up (docs/deployment.md; the suite\'s plant '
       'only: not with command_interface forward_command or topic_based)', runtime=True,
       reads='realtime'),
    # ros2_control: joint_states from joint_state_broadcaster, commands to an effort
    # forward_command_controller (docs/ros2.md)
    _p('start_tolerance', 'controller_node', 0.1,
       'A reference_trajectory is refused if its first point (at time_from_start 0) is '
       'farther than this from the reference it takes over from (or the measured state '
       'when none runs), or if a trajectory already under way when it arrives is that far '
       'from the running reference now [rad]', lo=0.0, lo_open=True, hi=math.pi,
       runtime=True, reads='nodes'),
    _p('check_velocity_limits', 'controller_node', True,
       'Refuse a reference_trajectory faster than the URDF velocity limits (positions are '
       'always checked against the joint limits); false for a test cycle planned faster '
       '(the compact swing-dump cycle of the tests swings at 3x the swing limit)',
       runtime=True, reads='nodes'),
    _p('command_interface', 'controller_node', 'joint_state',
       'joint_state: effort_command (sensor_msgs/JointState, by name); forward_command: '
       'std_msgs/Float64MultiArray on <command_controller>/commands in command_joints order, '
       'for a ros2_control forward_command_controller; topic_based: sensor_msgs/JointState '
       'efforts on joint_commands_topic, what topic_based_ros2_control sends its robot '
       '(both need mode realtime; joint_states may then carry other joints too)',
       choices=('joint_state', 'forward_command', 'topic_based'), reads='nodes'),
    _p('joint_commands_topic', 'controller_node', 'joint_commands',
       'Topic of the effort commands with command_interface topic_based '
       '(topic_based_ros2_control\'s joint_commands_topic)', rules=(NAME,), reads='nodes',
       when=_TOPIC_BASED),
    _p('command_controller', 'controller_node', 'effort_controller',
       'Name of the ros2_control forward_command_controller (forward_command only)',
       rules=(NAME,), reads='nodes', when=_FORWARD),
    _p('command_joints', 'controller_node', [],
       'Joint order of the commands, the forward_command_controller\'s joints parameter '
       '(topic_based: the joints of its ros2_control URDF); empty = joint_names',
       kind='string_array', reads='nodes'),
    # recorder
    _p('bag_path', 'recorder_node', '', 'New bag directory; empty = bags/backhoe_<time>'),
    _p('record_topics', 'recorder_node', [],
       'Topics to record; empty = all of the suite\'s', kind='string_array'),
    _p('compression', 'recorder_node', 'none',
       'MCAP chunk compression: none (rosbag2\'s default), lz4 or zstd',
       choices=('none', 'lz4', 'zstd')),
    _p('flush_period', 'recorder_node', 0.1,
       'Chunk period [s]: at most this much is lost on a hard kill', lo=0.001, hi=0.25),
    _p('max_bag_size', 'recorder_node', 0,
       'Split the bag into a new file once one holds this many bytes; 0 = never (as ros2 bag '
       'record --max-bag-size)', lo=0),
    _p('max_bag_duration', 'recorder_node', 0.0,
       'Split the bag into a new file once one spans this much log time [s]; 0 = never (as '
       '--max-bag-duration)', lo=0.0),
    # replay
    _p('bag', 'replay_node', '', 'Bag to replay: directory or .mcap'),
    _p('rate', 'replay_node', 1.0, 'Replay speed factor', lo=1e-3, hi=1e3),
    _p('loop', 'replay_node', False, 'Start over at the end'),
    _p('replay_topics', 'replay_node', [], 'Topics to replay; empty = all but clock',
       kind='string_array'),
    _p('remap', 'replay_node', [], 'Topic remaps FROM:=TO', kind='string_array',
       rules=(REMAPS,)),
    _p('publish_clock', 'replay_node', False, 'Also replay the recorded clock'),
    _p('start_delay', 'replay_node', 2.0,
       'Start when every topic has a reader, or after this long at the latest [s]',
       lo=0.0, hi=60.0),
    _p('wait_for_readers', 'replay_node', 1,
       'Readers every replayed topic needs before the replay starts (within start_delay)',
       lo=1, hi=100),
    # observer
    _p('k0', 'observer_node', [150.0], 'Observer gains K_0 [1/s]', lo=0.0, length=JOINT,
       runtime=True),
    _p('observer_form', 'observer_node', 'momentum',
       'momentum: exact (Ṁ v included); paper: Ṁ v omitted as in the paper',
       choices=('momentum', 'paper'), runtime=True),
    _p('payload.swing_threshold', 'observer_node', 0.05,
       'A swing is weighed while the swing rate exceeds this [rad/s]', lo=0.0,
       when=_WHOLE_CYCLE),
    _p('payload.tare_model', 'observer_node', 'links',
       'How the empty tare swing\'s bias carries over to loaded swings of any pose and '
       'timing: links: a relative mass-and-inertia error per link, fitted on the tare; arm: '
       'one error for the whole arm; motion: the tare\'s estimate replayed against the time '
       'into the swing (only for loaded swings moving as the tare did)',
       choices=('links', 'arm', 'motion'), when=_WHOLE_CYCLE),
    # -- hydraulic actuation (actuation: hydraulic; docs/hydraulics.md)
    _hyd('bore', 'Cylinder bores' + _CYL + ' [m]', length=3, lo=0.0, lo_open=True),
    _hyd('rod', 'Piston rod diameters' + _CYL + ' [m]', length=3, lo=0.0, lo_open=True),
    _hyd('boom_pins', 'Boom cylinder: ' + _PINS.format('turret', 'boom_link', 'boom'),
         length=4),
    _hyd('stick_pins', 'Stick cylinder: ' + _PINS.format('boom_link', 'stick_link', 'stick'),
         length=4),
    _hyd('bucket_pins', 'Bucket cylinder: ' + _PINS.format('stick_link', 'bucket_link',
                                                           'bucket'), length=4),
    _hyd('dead_volume_fraction', 'Dead volume of each chamber, share of the cylinder\'s '
         'swept volume [-]', lo=0.0, hi=1.0),
    _hyd('hose_volume', 'Hose and port volume of each chamber [m³]', lo=0.0, lo_open=True),
    _hyd('bulk_modulus', 'Effective bulk modulus of oil, hoses and entrained air [Pa]',
         lo=0.0, lo_open=True),
    _hyd('oil_density', 'Oil density [kg/m³]', lo=0.0, lo_open=True),
    _hyd('supply', 'constant: the pump holds supply_pressure; load_sensing: the highest '
         'fed chamber plus load_sensing_margin, at most supply_pressure',
         choices=('constant', 'load_sensing')),
    _hyd('supply_pressure', 'Pump pressure (constant supply), or its maximum (load '
         'sensing) [Pa]', lo=0.0, lo_open=True),
    _hyd('load_sensing_margin', 'Pump pressure above the highest load pressure [Pa]',
         lo=0.0, lo_open=True, when=_LS),
    _hyd('tank_pressure', 'Return line (tank) pressure [Pa]', lo=0.0),
    _hyd('relief_pressure', 'Cracking pressure of the port relief valves [Pa]', lo=0.0,
         lo_open=True),
    _hyd('relief_override', 'Pressure above cracking at the rated relief flow [Pa]',
         lo=0.0, lo_open=True),
    _hyd('relief_flow', 'Rated flow of a port relief valve [m³/s]', lo=0.0, lo_open=True),
    _hyd('discharge_coefficient', 'Orifice discharge coefficient C_d of the valves [-]',
         lo=0.0, lo_open=True, hi=1.0),
    _hyd('valve_area', 'Full opening area of each metering edge' + _CYL + ' [m²]',
         length=3, lo=0.0, lo_open=True),
    _hyd('laminar_pressure', 'Pressure drop below which an orifice turns laminar [Pa]',
         lo=0.0, lo_open=True),
    _hyd('valve_model', 'Spool dynamics: first_order (time constant) or second_order '
         '(natural frequency, damping)', choices=('first_order', 'second_order')),
    _hyd('valve_time_constant', 'Spool time constant [s]', lo=0.0, lo_open=True,
         when=_FIRST),
    _hyd('valve_frequency', 'Spool natural frequency [Hz]', lo=0.0, lo_open=True,
         when=_SECOND),
    _hyd('valve_damping', 'Spool damping ratio [-]', lo=0.0, lo_open=True, when=_SECOND),
    _hyd('deadband', 'Spool overlap, share of the spool travel (0: critically centred) '
         '[-]', lo=0.0, hi=0.5),
    _hyd('leakage', 'Internal leakage across each piston [m³/(s Pa)]', lo=0.0),
    _hyd('coulomb_friction', 'Cylinder Coulomb friction' + _CYL + ' [N]', length=3,
         lo=0.0),
    _hyd('static_friction', 'Cylinder breakaway friction' + _CYL + ' [N]', length=3,
         lo=0.0),
    _hyd('stribeck_velocity', 'Stribeck velocity of the cylinders [m/s]', lo=0.0,
         lo_open=True),
    _hyd('viscous_friction', 'Cylinder viscous friction' + _CYL + ' [N s/m]', length=3,
         lo=0.0),
    _hyd('coulomb_smoothing', 'Rod speed over which the cylinders\' Coulomb friction '
         'turns (tanh) [m/s]', lo=0.0, lo_open=True),
    _hyd('swing_displacement', 'Swing motor displacement, per radian of swing (gear '
         'included) [m³/rad]', lo=0.0, lo_open=True),
    _hyd('swing_volume', 'Swing motor volume of each side, hose included [m³]', lo=0.0,
         lo_open=True),
    _hyd('swing_valve_area', 'Full opening area of a swing valve edge [m²]', lo=0.0,
         lo_open=True),
    _hyd('swing_coulomb_friction', 'Swing motor Coulomb friction [N m]', lo=0.0),
    _hyd('swing_viscous_friction', 'Swing motor viscous friction [N m s/rad]', lo=0.0),
    _hyd('swing_coulomb_smoothing', 'Swing rate over which its Coulomb friction turns '
         '[rad/s]', lo=0.0, lo_open=True),
    _hyd('pressure_noise', 'Pressure transducer noise, standard deviation [Pa]', lo=0.0,
         node='plant_node'),
    _hyd('pressure_offset', 'Pressure transducer offsets, standard deviation (drawn once '
         'per run) [Pa]', lo=0.0, node='plant_node'),
    _hyd('pressure_quantization', 'Pressure transducer resolution; 0 = none [Pa]', lo=0.0,
         node='plant_node'),
    _hyd('pressure_full_scale', 'Pressure transducer range (readings clipped to 0..this) '
         '[Pa]', lo=0.0, lo_open=True, node='plant_node'),
    _hyd('substeps', 'RK4 substeps per plant step; 0 = chosen at every step, the least '
         'that keeps the stiffest rate the step can reach times a substep at most 1 '
         '(docs/hydraulics.md, "Integration")', lo=0, hi=10000,
         node='plant_node'),
    _hyd('substep_factor', 'Every plant step\'s RK4 substeps (fixed or chosen) times this: 2 '
         'halves the substep (the convergence check of docs/hydraulics.md)', lo=1, hi=100,
         node='plant_node'),
    _hyd('force_gain', 'Inner loop: bandwidth of the force feedback [1/s]', lo=0.0,
         lo_open=True, node='controller_node'),
    _hyd('deadband_compensation', 'Inner loop: invert the spool deadband',
         node='controller_node'),
    _hyd('nominal_friction_scale', 'Estimated/true cylinder friction ratio of the inner '
         'loop and the observer\'s applied torque [-]', lo=0.0),
    # real-time scheduling of a node's process, as ros2_control's controller manager does;
    # applied once at start-up, see docs/realtime.md
    _p('realtime_priority', SHARED, 0,
       'SCHED_FIFO priority of the node\'s threads (1-99); 0 = the normal scheduler. When '
       'not permitted: one warning, and the node runs on', lo=0, hi=99, reads='nodes'),
    _p('cpu_affinity', SHARED, [],
       'CPUs the node\'s threads may run on; empty = all', kind='integer_array', lo=0,
       rules=(DISTINCT,), reads='nodes'),
    _p('lock_memory', SHARED, False,
       'Lock the process\'s memory in RAM (mlockall) so a page fault never stalls a cycle',
       reads='nodes'),
    # managed bring-up of the loop nodes, docs/deployment.md "Lifecycle"
    _p('lifecycle', SHARED, 'autostart',
       'controller_node and observer_node are lifecycle nodes: autostart = they configure '
       'and activate themselves at start; managed = they start unconfigured and wait for '
       'configure and activate on ~/change_state (ros2 lifecycle set, backhoe-dob run '
       '--managed, the launch file\'s lifecycle:=managed); an inactive controller never '
       'commands', choices=('autostart', 'managed'), reads='nodes'),
    # -- haptic_bridge_node
    _p('haptic.axis_map', 'haptic_bridge_node',
       [0.0, -1.0, 0.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0],
       'Device axes of the base axes A, 3x3 row-major: the device renders -scale A F (the '
       'soil\'s reaction) and a driver moves the bucket at A^T times the hand velocity '
       '(default: 3D Systems Touch, x right, y up, z towards the operator, who faces the '
       'bucket)', length=9, rules=(NOT_ALL_ZERO,), runtime=True),
    _p('haptic.scale', 'haptic_bridge_node', 0.02,
       'Device newtons per newton of estimated bucket force', lo=0.0, lo_open=True,
       runtime=True),
    _p('haptic.deadband', 'haptic_bridge_node', 5.0,
       'Estimated bucket forces below this magnitude render nothing [N]', lo=0.0,
       runtime=True),
    _p('haptic.cutoff_hz', 'haptic_bridge_node', 15.0,
       'Low-pass cut-off of the rendered force [Hz]; 0 = no filter', lo=0.0, runtime=True),
    _p('haptic.rate_limit', 'haptic_bridge_node', 40.0,
       'Largest change of the rendered force [N/s]; 0 = no limit', lo=0.0, runtime=True),
    _p('haptic.max_force', 'haptic_bridge_node', 2.0,
       'Saturation of the rendered force magnitude [N] (a Touch renders about 3 N)',
       lo=0.0, lo_open=True, runtime=True),
    _p('haptic.max_input_force', 'haptic_bridge_node', 1.0e5,
       'Estimates of larger magnitude are rejected as implausible [N]', lo=0.0,
       lo_open=True, runtime=True),
    _p('haptic.stale_timeout', 'haptic_bridge_node', 0.1,
       'The estimate is stale after this long without a valid one [s]', lo=0.0,
       lo_open=True, runtime=True),
    _p('haptic.stale_ramp_time', 'haptic_bridge_node', 0.25,
       'Once stale, the force ramps linearly to zero over this time [s]', lo=0.0,
       runtime=True),
    _p('haptic.output_rate', 'haptic_bridge_node', 500.0,
       'Least publishing rate of the feedback topics (ramps, keep-alive) [Hz]',
       lo=1.0, hi=2000.0),
    _p('haptic.joint_scale', 'haptic_bridge_node', [150.0, 150.0, 50.0],
       'Loading torque whose reaction is full scale (∓1) on haptic/joint_feedback [N m]',
       lo=0.0, lo_open=True, length=JOINT, runtime=True),
    _p('haptic.frame_id', 'haptic_bridge_node', 'haptic_device',
       'frame_id of haptic/force_feedback', runtime=True),
    _p('haptic.passivity', 'haptic_bridge_node', 'guard',
       'What keeps the rendered force passive: guard (drop the part of the estimate that '
       'opposes the commanded motion), tdpa (time-domain passivity at the device port: a '
       'damping that dissipates exactly what the port gave out beyond what it took), '
       'guard+tdpa, or off; the passivity observer runs in every mode (docs/frontends.md, '
       'Passivity)', choices=('guard', 'tdpa', 'guard+tdpa', 'off'), runtime=True),
    _p('haptic.teleop_gain', 'haptic_bridge_node', 1.0,
       'Bucket m/s per hand m/s of the device driver that commands teleop/bucket_twist: '
       'the hand velocity the passivity observer takes is A twist / gain', lo=0.0,
       lo_open=True, runtime=True),
    _p('haptic.tdpa_velocity_threshold', 'haptic_bridge_node', 1.0e-3,
       'Below this hand speed the passivity controller adds no damping (noise at low '
       'speed) [m/s]', lo=0.0, hi=0.1, runtime=True),
    _p('haptic.tdpa_max_damping', 'haptic_bridge_node', 20.0,
       'Cap of the damping that pays an energy debt, beyond cancelling the output [N s/m]; '
       'keep it below 2 m / period of the device and hand', lo=0.0, lo_open=True,
       hi=1000.0, runtime=True),
    _p('haptic.tdpa_energy_cap', 'haptic_bridge_node', 0.01,
       'Largest energy credit the passivity observer keeps, so a long passive stretch '
       'cannot fund a later active burst [J]; 0 = unbounded', lo=0.0, hi=10.0,
       runtime=True),
    _p('haptic.tdpa_debt', 'haptic_bridge_node', 'damp',
       'While the port owes energy: damp (keep the force, add the damping that pays) or '
       'withhold (render only that damping)', choices=('damp', 'withhold'), runtime=True),
    _p('haptic.tdpa_observer', 'haptic_bridge_node', 'auto',
       'Whose energy the passivity controller is credited with: sample (the force and '
       'velocity the bridge exchanges, f v dt), device (what the device reports: the force '
       'it was applying times its displacement, from its own state; needs a driver that '
       'reports its force, haptic.device forcedimension) or auto (device where the driver '
       'reports its force, else sample); docs/frontends.md, Passivity',
       choices=('auto', 'sample', 'device'), runtime=True),
    _p('haptic.device', 'haptic_bridge_node', 'generic',
       'The device\'s driver: generic (haptic/force_feedback only), forcedimension '
       '(forcedimension_ros2) or geomagic_touch; any but generic runs a device loop at '
       'haptic.device_rate that reads the driver\'s state and writes its force command in '
       'its own frame and message, with the preset\'s axis map and force limit '
       '(docs/frontends.md, Device presets)',
       choices=('generic', 'forcedimension', 'geomagic_touch')),
    _p('haptic.device_rate', 'haptic_bridge_node', 1000.0,
       'Rate of the device loop [Hz] (its own thread, at realtime_priority + 1)',
       lo=100.0, hi=4000.0),
    _p('haptic.bilateral', 'haptic_bridge_node', 'off',
       'Bilateral teleoperation: the device\'s position drives the bucket on '
       'teleop/bucket_twist while its clutch is engaged (needs haptic.device other than '
       'generic): off, rate (position-rate: the hand\'s offset from the engage point sets '
       'the tip velocity) or position (position-position: the offset, scaled, is the tip\'s '
       'offset); docs/frontends.md, Bilateral teleoperation',
       choices=('off', 'rate', 'position')),
    _p('haptic.bilateral_gain', 'haptic_bridge_node', 10.0,
       'position-rate: tip velocity per device offset beyond the deadband [(m/s)/m]',
       lo=0.0, lo_open=True, hi=1000.0, runtime=True, when=('haptic.bilateral', 'rate')),
    _p('haptic.bilateral_deadband', 'haptic_bridge_node', 0.005,
       'Device offsets from the engage point up to this command no motion [m] (position-'
       'rate: of the tip; the swing\'s sideways offset in both modes)', lo=0.0, hi=0.1,
       runtime=True),
    _p('haptic.bilateral_scale', 'haptic_bridge_node', 20.0,
       'position-position: tip offset per device offset [m/m]', lo=0.0, lo_open=True,
       hi=1000.0, runtime=True, when=('haptic.bilateral', 'position')),
    _p('haptic.bilateral_position_gain', 'haptic_bridge_node', 5.0,
       'position-position: the commanded rate per metre of the tip short of its target '
       '[1/s]', lo=0.0, lo_open=True, hi=100.0, runtime=True,
       when=('haptic.bilateral', 'position')),
    _p('haptic.bilateral_swing_gain', 'haptic_bridge_node', 12.0,
       'Swing rate per sideways device offset beyond the deadband [(rad/s)/m], in rate and '
       'position mode alike (left: counterclockwise); 0 = the device does not swing (the '
       'trajectory node clamps to teleop.max_swing_rate, and a chain without a swing '
       'joint ignores it)', lo=0.0, hi=1000.0, runtime=True),
    _p('haptic.bilateral_radius', 'haptic_bridge_node', 0.05,
       'The device\'s offset from the engage point is clamped to a ball of this radius '
       '[m]', lo=0.0, lo_open=True, hi=0.5, runtime=True),
    _p('haptic.bilateral_max_speed', 'haptic_bridge_node', 0.3,
       'Largest tip speed the bilateral mapping commands [m/s] (the trajectory node clamps '
       'to teleop.max_tip_speed in any case)', lo=0.0, lo_open=True, hi=5.0, runtime=True),
    _p('haptic.bilateral_rate', 'haptic_bridge_node', 100.0,
       'teleop/bucket_twist messages a second while engaged [Hz] (every '
       'round(haptic.device_rate / this) device periods)', lo=10.0, hi=1000.0),
    _p('haptic.bilateral_timeout', 'haptic_bridge_node', 0.1,
       'The device\'s pose and clutch count as released after this long without a message '
       '[s]', lo=0.0, lo_open=True, hi=1.0, runtime=True),
    # -- trajectory_node teleop mode
    _p('trajectory_mode', 'trajectory_node', 'cycle',
       'cycle: publish the dig cycle; teleop: integrate teleop/bucket_twist into short '
       'reference segments (switchable at run time)', choices=('cycle', 'teleop'),
       runtime=True, reads='nodes'),
    _p('teleop.max_tip_speed', 'trajectory_node', 0.3, 'Largest bucket-tip speed [m/s]',
       lo=0.0, lo_open=True, hi=5.0, runtime=True, reads='nodes'),
    _p('teleop.max_curl_rate', 'trajectory_node', 0.8, 'Largest bucket curl rate [rad/s]',
       lo=0.0, lo_open=True, hi=10.0, runtime=True, reads='nodes'),
    _p('teleop.max_tip_accel', 'trajectory_node', 1.5, 'Largest tip acceleration [m/s²]',
       lo=0.0, lo_open=True, hi=100.0, runtime=True, reads='nodes'),
    _p('teleop.max_curl_accel', 'trajectory_node', 4.0,
       'Largest curl acceleration [rad/s²]', lo=0.0, lo_open=True, hi=1000.0, runtime=True,
       reads='nodes'),
    _p('teleop.max_swing_rate', 'trajectory_node', 0.6,
       'Largest swing rate [rad/s] (angular.z of teleop/bucket_twist; a chain with a swing '
       'joint only, held JOINT_MARGIN inside its limits)', lo=0.0, lo_open=True, hi=10.0,
       runtime=True, reads='nodes'),
    _p('teleop.max_swing_accel', 'trajectory_node', 1.0,
       'Largest swing acceleration [rad/s²]', lo=0.0, lo_open=True, hi=100.0, runtime=True,
       reads='nodes'),
    _p('teleop.deadman_timeout', 'trajectory_node', 0.15,
       'Without a teleop/bucket_twist for this long (wall time, however fast the simulation '
       'runs) the reference brakes to rest [s]', lo=0.0, lo_open=True, hi=10.0,
       runtime=True, reads='nodes'),
    _p('teleop.workspace', 'trajectory_node', [0.6, 2.3, -0.4, 1.4],
       'Bucket-tip box x_min, x_max, z_min, z_max [m]', length=4, rules=(MIN_BELOW_MAX,),
       runtime=True, reads='nodes'),
    _p('teleop.phi_range', 'trajectory_node', [-4.5, -1.0],
       'Range of the absolute bucket angle [rad]', length=2, rules=(MIN_BELOW_MAX,),
       runtime=True, reads='nodes'),
    _p('teleop.publish_period', 'trajectory_node', 0.02,
       'Wall time between two published teleop segments [s]', lo=0.001, hi=1.0,
       runtime=True, reads='nodes'),
    # -- frontend_node (WebSocket gateway and web page)
    _p('frontend.host', 'frontend_node', '127.0.0.1',
       'Address the WebSocket and HTTP servers listen on (0.0.0.0 = every interface)',
       rules=(NAME,)),
    _p('frontend.port', 'frontend_node', 8765,
       'Foxglove WebSocket port; 0 = any free port', lo=0, hi=65535),
    _p('frontend.http_port', 'frontend_node', 8766,
       'HTTP port of the web page; 0 = any free port, -1 = no page', lo=-1, hi=65535),
    _p('frontend.rate', 'frontend_node', 100.0,
       'Messages per second streamed per topic [Hz]', lo=0.0, lo_open=True, hi=1000.0,
       runtime=True),
    _p('frontend.max_message_bytes', 'frontend_node', 4096,
       'Client messages larger than this are rejected [bytes]', lo=64, hi=1048576,
       runtime=True),
    _p('frontend.max_tip_speed', 'frontend_node', 0.3,
       'Client teleop commands are clamped to this tip speed [m/s]', lo=0.0, lo_open=True,
       hi=5.0, runtime=True),
    _p('frontend.max_curl_rate', 'frontend_node', 0.8,
       'Client teleop commands are clamped to this curl rate [rad/s]', lo=0.0, lo_open=True,
       hi=10.0, runtime=True),
    _p('frontend.max_swing_rate', 'frontend_node', 0.6,
       'Client teleop commands are clamped to this swing rate [rad/s]', lo=0.0,
       lo_open=True, hi=10.0, runtime=True),
)

PARAM_BY_NAME: dict[str, ParamSpec] = {p.name: p for p in PARAMS}


def node_params(node: str) -> tuple[ParamSpec, ...]:
    """Parameters a node declares: the shared ones and its own."""
    return tuple(p for p in PARAMS if p.node in (SHARED, node))


def checked(values: Mapping[str, Any], names: Iterable[str], n_joints: int | None = None
            ) -> dict[str, Any]:
    """The values of `names` in `values` checked by their specs, and by the relations among
    them (a node's own settings: the haptic bridge's, the gateway's); one ConfigError for the
    first bad one."""
    names = tuple(names)
    out = {name: check(PARAM_BY_NAME[name], values[name], n_joints) for name in names}
    for relation in RELATIONS:
        if set(relation.names) <= set(names):
            relation.check(out)
    return out


def section(prefix: str) -> tuple[str, ...]:
    """The names of the table that start with `prefix` (``'haptic.'``)."""
    return tuple(p.name for p in PARAMS if p.name.startswith(prefix))
