# backhoe_dob parameters, every one under /** (all nodes): each node declares its own and
# ignores the rest.  Why not one block per node: rclpy applies the blocks of all parameter
# files and -p options in the order their node names first appear, so a `controller_node:`
# block here would beat a later `-p use_dob:=false` (a `/**` assignment).  With everything
# under /**, whatever comes later on the command line wins, as users expect:
#   ros2 run backhoe_dob controller_node --ros-args --params-file config/backhoe_dob.yaml \
#       -p use_dob:=false
# `backhoe-dob simulate --params config/backhoe_dob.yaml` reads the same file offline.
# The values here are the defaults (a test keeps them equal to the code's, which declares
# them too); presets in presets/ override a few of them.  Units are SI.
/**:
  ros__parameters:
    preset: ''                           # gains preset applied on top of this file
    joint_names: [boom, stick, bucket]   # vector order; messages are mapped by name
    urdf_path: ''                        # '' = the package's config/backhoe.urdf
    locked_joints: [swing]               # planar dig model of the paper's section 4.1
    dt: 0.001                            # plant step and control period [s]
    mode: lockstep                       # lockstep | realtime
    exit_when_done: false                # plant: after duration; replay: at the bag's end
    nominal_mass_scale: [1.0]            # controller/observer model: estimated/true mass
    nominal_inertia_scale: [1.0]         # ... and inertia (1 value or one per joint)
    kernels: compiled                    # compiled (C, from the Pinocchio model) | pinocchio
    actuation: ideal                     # ideal | hydraulic (docs/hydraulics.md)
    realtime_priority: 0                 # SCHED_FIFO 1-99, 0 = off (docs/realtime.md)
    cpu_affinity: []                     # CPUs of the node's threads; [] = all
    lock_memory: false                   # mlockall: no page faults in a cycle
    lifecycle: autostart                 # controller, observer: autostart | managed (docs/deployment.md)
    cycle: dig                           # dig (the paper's) | dig-swing-dump (docs/payload.md)
    swing_dump:                          # cycle dig-swing-dump only
      swing_angle: 1.5708                # swing to the dump point [rad]
      swing_time: 3.5                    # each swing [s]
      dump_pose: [1.8, 0.9, -1.0]        # tip x, z [m], bucket angle [rad] of the dump
      dump_time: 2.5                     # carry pose -> dump pose, and back [s]
      dump_hold: 0.5                     # [s] at the dump pose
      transit_time: 2.5                  # carry pose -> first dig waypoint [s]
      cycles: 2                          # cycles per run
      tare: true                         # start with an empty-bucket swing (tare)
      swing_angles: []                   # each loaded cycle's swing in turn; [] = swing_angle
      swing_times: []                    # each loaded cycle's swing time [s]; [] = swing_time
      carry_poses: []                    # x, z, bucket angle triples per loaded cycle; [] = dig's end
    payload:                             # the retained soil, a box in the bucket
      com: [0.275, 0.0, 0.12]            # its centre, bucket frame [m]
      size: [0.45, 0.6, 0.3]             # its extents, bucket frame [m]
      publish_period: 0.01               # [s] sim time between payload samples
      hold_elevation: 0.35               # plant: all held while the opening faces >= this up [rad]
      empty_elevation: -0.17             # plant: none held at or below this [rad]
      swing_threshold: 0.05              # observer: weigh while the swing rate exceeds this [rad/s]
      tare_model: links                  # links | arm | motion: the tare on any motion (docs/payload.md)
    hydraulics:                          # actuation hydraulic only (docs/hydraulics.md)
      bore: [0.05, 0.04, 0.04]           # cylinder bores: boom, stick, bucket [m]
      rod: [0.028, 0.022, 0.022]         # rod diameters [m]
      boom_pins: [0.25, 0.62, 0.45, -0.04]    # a (turret frame), b (boom_link) x, z [m]
      stick_pins: [0.85, 0.14, -0.12, 0.08]   # a (boom_link), b (stick_link) [m]
      bucket_pins: [0.12, 0.15, -0.08, 0.07]  # a (stick_link), b (bucket_link) [m]
      dead_volume_fraction: 0.005        # of the swept volume, per chamber
      hose_volume: 7.9e-05               # per chamber [m^3] (1 m of 10 mm hose)
      bulk_modulus: 1000000000.0         # effective [Pa]
      oil_density: 850.0                 # [kg/m^3]
      supply: constant                   # constant | load_sensing
      supply_pressure: 16000000.0        # [Pa]
      load_sensing_margin: 2000000.0     # load_sensing only [Pa]
      tank_pressure: 100000.0            # [Pa]
      relief_pressure: 20000000.0        # port reliefs crack here [Pa]
      relief_override: 500000.0          # ... and pass relief_flow this much above [Pa]
      relief_flow: 0.00016667            # [m^3/s] (10 L/min)
      discharge_coefficient: 0.62
      valve_area: [7.41e-06, 4.74e-06, 4.74e-06]   # full opening per edge [m^2]
      laminar_pressure: 200000.0         # [Pa]
      valve_model: first_order           # first_order | second_order
      valve_time_constant: 0.0045        # first_order [s]
      valve_frequency: 80.0              # second_order [Hz]
      valve_damping: 0.7                 # second_order
      deadband: 0.0                      # spool overlap (0: critically centred)
      leakage: 0.0                       # across each piston [m^3/(s Pa)]
      coulomb_friction: [110.0, 90.0, 90.0]     # [N]
      static_friction: [150.0, 120.0, 120.0]    # [N]
      stribeck_velocity: 0.005           # [m/s]
      viscous_friction: [300.0, 250.0, 250.0]   # [N s/m]
      coulomb_smoothing: 0.0005          # [m/s]
      swing_displacement: 2.7e-05        # [m^3/rad]
      swing_volume: 0.00016              # per side [m^3]
      swing_valve_area: 1.185e-06        # [m^2]
      swing_coulomb_friction: 8.0        # [N m]
      swing_viscous_friction: 10.0       # [N m s/rad]
      swing_coulomb_smoothing: 0.005     # [rad/s]
      pressure_noise: 0.0                # plant: transducer noise std [Pa]
      pressure_offset: 0.0               # plant: transducer offsets std [Pa]
      pressure_quantization: 0.0         # plant: resolution [Pa]
      pressure_full_scale: 25000000.0    # plant: range [Pa]
      substeps: 0                        # plant: per step; 0 = automatic (>= 10)
      substep_factor: 1                  # plant: substeps times this (2: halved)
      force_gain: 300.0                  # controller: inner force loop [1/s]
      deadband_compensation: true        # controller
      nominal_friction_scale: 1.0        # controller, observer: estimated/true friction
    # -- plant_node
    integrator: rk4                      # rk4 | semi_implicit
    engine: pinocchio                    # pinocchio | mujoco
    duration: 0.0                        # [s]; 0 = dig cycle + settle_time
    settle_time: 0.5                     # [s]
    position_noise: 0.0                  # encoder noise std [rad]
    velocity_noise: 0.0                  # velocity noise std [rad/s]
    seed: 0
    wait_for_subscribers: 0              # start once joint_states has this many readers
    start_gate: false                    # true: hold at t = 0 until set false at run time
    command_timeout: 0.05                # realtime: hydraulic hold after this [s]
    stamp_clock: sim                     # sim | wall: stamps + the epoch at the start
    initial_pose: []                     # x [m], z [m], bucket angle [rad]; [] = cycle start
    soil:                                # eq. (5); see docs/method.md "Chosen parameters"
      k_p: 1.0                           # specific resistance factor [-]
      k_s: 250.0                         # specific cutting resistance [N/m^2]
      width: 0.6                         # cut width b [m] (Table 2: 60 cm)
      mu: 0.1                            # bucket-soil friction (Table 2)
      pressure_force: 1.0                # N [N] (Table 2)
      eps: 250.0                         # filling resistance [N/m^3]
      prism_volume: 0.05                 # v_s [m^3]
      bucket_volume: 0.1                 # v_b [m^3]
      beta: 0.1                          # resultant tilt [rad] (Table/eq. 4: 0.1)
      ground_x: [-1.0, 6.0]              # ground profile z(x), piecewise linear [m]
      ground_z: [0.0, 0.0]
      fade_depth: 0.02                   # load fades in over this cut depth [m]
      v_eps: 0.01                        # load fades out below this tip speed [m/s]
      density: 1300.0                    # retained soil [kg/m^3] (Table 2's "1.3", in t/m^3)
    # -- trajectory_node
    cycle_times: [0.0, 1.5, 2.3, 3.3, 5.0, 6.5, 8.0]
    # x [m], z [m], bucket angle [rad] per waypoint: approach, three points on the 30 deg
    # penetration line (the ground is crossed between the 2nd and 3rd), end of drag, curl,
    # lift out
    cycle_waypoints: [1.90, 0.45, -1.5708,
                      1.95, 0.06, -2.0944,
                      1.75, -0.055, -2.3562,
                      1.50, -0.20, -2.618,
                      1.00, -0.22, -3.0543,
                      0.80, -0.02, -4.0143,
                      0.90, 0.45, -4.1888]
    sample_period: 0.01                  # spacing of reference samples [s]
    cycle_start: at_zero                 # at_zero | on_request (~/start_cycle, ~/stop)
    start:                               # on_request: a start is refused ...
      max_speed: 0.02                    # ... while a joint moves faster [rad/s]
      state_timeout: 0.5                 # ... on a joint_states older than this [s]
    trajectory_mode: cycle               # cycle | teleop (switchable at run time)
    teleop:                              # teleop mode: integrates teleop/bucket_twist
      max_tip_speed: 0.3                 # [m/s]
      max_curl_rate: 0.8                 # [rad/s]
      max_tip_accel: 1.5                 # [m/s^2]
      max_curl_accel: 4.0                # [rad/s^2]
      max_swing_rate: 0.6                # [rad/s] angular.z (a chain with a swing joint)
      max_swing_accel: 1.0               # [rad/s^2]
      deadman_timeout: 0.15              # [s] wall time without a command -> brake to rest
      workspace: [0.6, 2.3, -0.4, 1.4]   # tip box x_min, x_max, z_min, z_max [m]
      phi_range: [-4.5, -1.0]            # absolute bucket angle [rad]
      publish_period: 0.02               # [s] wall time between reference segments
    # -- controller_node
    kp: [900.0]                          # K_p [1/s^2] (preset tuned); 1 value or one per joint
    kd: [60.0]                           # K_d [1/s]
    torque_limit: []                     # [N m]; empty = URDF effort limits
    use_dob: true
    estimate_timeout: 0.05               # [s]
    estimate_fade_time: 0.2              # [s]
    state_timeout: 0.05                  # [s]
    hold_pauses_plan: true               # a hydraulic hold pauses the reference
    start_tolerance: 0.1                 # reference_trajectory: refused starting farther [rad]
    check_velocity_limits: true          # ... and refused faster than the URDF's limits
    command_interface: joint_state       # joint_state | forward_command | topic_based (ros2_control)
    command_controller: effort_controller  # forward_command: <this>/commands
    command_joints: []                   # forward_command/topic_based joint order; [] = joint_names
    joint_commands_topic: joint_commands  # topic_based: its joint_commands_topic
    # -- recorder_node
    bag_path: ''                         # '' = bags/backhoe_<date>_<time>
    record_topics: []                    # [] = every topic of the suite
    compression: none                    # none | lz4 | zstd (MCAP chunks)
    flush_period: 0.1                    # [s] lost at most on a hard kill
    max_bag_size: 0                      # [bytes] split into a new file; 0 = never
    max_bag_duration: 0.0                # [s] split into a new file; 0 = never
    # -- replay_node
    bag: ''                              # bag directory or .mcap to replay
    rate: 1.0                            # speed factor
    loop: false
    replay_topics: []                    # [] = every recorded topic but clock
    remap: []                            # ['joint_states:=/other/joint_states', ...]
    publish_clock: false                 # also replay the recorded clock
    start_delay: 2.0                     # [s] at most, waiting for every topic's reader
    wait_for_readers: 1                  # readers each topic needs before the start
    # -- observer_node
    k0: [150.0]                          # K_0 [1/s]
    observer_form: momentum              # momentum | paper
    # -- haptic_bridge_node
    haptic:                              # bucket_wrench_estimate -> haptic/force_feedback
      axis_map: [0.0, -1.0, 0.0,         # A, row-major: renders -scale A F; default 3D Systems
                 0.0, 0.0, 1.0,          # Touch (x right, y up, z to the operator, who
                 -1.0, 0.0, 0.0]         # faces the bucket)
      scale: 0.02                        # device N per bucket N (70 N of drag: 1.3 N)
      deadband: 5.0                      # [N] of estimated bucket force
      cutoff_hz: 15.0                    # low-pass [Hz]; 0 = none
      rate_limit: 40.0                   # [N/s]; 0 = none
      max_force: 2.0                     # [N] saturation (a Touch renders ~3 N)
      max_input_force: 100000.0          # [N] larger estimates are rejected
      stale_timeout: 0.1                 # [s] without a valid estimate = stale
      stale_ramp_time: 0.25              # [s] ramp to zero once stale
      output_rate: 500.0                 # [Hz] least publishing rate
      joint_scale: [150.0, 150.0, 50.0]  # [N m] reaction shown as -+1 on haptic/joint_feedback
      frame_id: haptic_device
      passivity: guard                   # guard | tdpa | guard+tdpa | off (docs/frontends.md)
      teleop_gain: 1.0                   # bucket m/s per hand m/s of the twist's driver
      tdpa_velocity_threshold: 0.001     # [m/s] no damping below (noise at low speed)
      tdpa_max_damping: 20.0             # [N s/m] cap of the damping that pays a debt
      tdpa_energy_cap: 0.01              # [J] largest credit kept; 0 = unbounded
      tdpa_debt: damp                    # damp | withhold, while the port owes energy
      tdpa_observer: auto                # auto | sample | device: whose energy the controller is credited with
      device: generic                    # generic | forcedimension | geomagic_touch (driver presets)
      device_rate: 1000.0                # [Hz] the device loop (not with generic)
      bilateral: 'off'                   # 'off' | rate | position: the device drives the bucket
      bilateral_gain: 10.0               # rate: [(m/s)/m] tip velocity per device offset
      bilateral_deadband: 0.005          # [m] device offset that commands nothing (rate; swing)
      bilateral_scale: 20.0              # position: [m/m] tip offset per device offset
      bilateral_position_gain: 5.0       # position: [1/s] rate towards the target
      bilateral_swing_gain: 12.0         # [(rad/s)/m] swing rate per sideways offset; 0 = none
      bilateral_radius: 0.05             # [m] device offset clamped to this ball
      bilateral_max_speed: 0.3           # [m/s] largest commanded tip speed
      bilateral_rate: 100.0              # [Hz] teleop/bucket_twist while engaged
      bilateral_timeout: 0.1             # [s] pose or clutch this old = released
    # -- frontend_node
    frontend:                            # backhoe-dob frontend: WebSocket gateway + page
      host: 127.0.0.1                    # listen address (0.0.0.0 = every interface)
      port: 8765                         # Foxglove WebSocket; 0 = any free port
      http_port: 8766                    # web page; 0 = any free port, -1 = none
      rate: 100.0                        # [Hz] streamed messages per topic
      max_message_bytes: 4096            # larger client messages are rejected
      max_tip_speed: 0.3                 # [m/s] client commands clamped to this
      max_curl_rate: 0.8                 # [rad/s]
      max_swing_rate: 0.6                # [rad/s]
