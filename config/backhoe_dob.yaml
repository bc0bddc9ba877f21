# backhoe_dob parameters: one ros__parameters block per node, shared values under /**.
# `ros2 run backhoe_dob <node> --ros-args --params-file config/backhoe_dob.yaml`, or
# `backhoe-dob simulate --params config/backhoe_dob.yaml` offline: both read this file.
# The values here are the defaults (a test keeps them equal to the code's); presets in
# presets/ override a few of them.  Units are SI.
/**:
  ros__parameters:
    joint_names: [boom, stick, bucket]   # vector order; messages are mapped by name
    urdf_path: ''                        # '' = the package's config/backhoe.urdf
    locked_joints: [swing]               # planar dig model of the paper's section 4.1
    dt: 0.001                            # plant step and control period [s]
    mode: lockstep                       # lockstep | realtime
    nominal_mass_scale: [1.0]            # controller/observer model: estimated/true mass
    nominal_inertia_scale: [1.0]         # ... and inertia (1 value or one per joint)
plant_node:
  ros__parameters:
    integrator: rk4                      # rk4 | semi_implicit
    engine: pinocchio                    # pinocchio | mujoco
    duration: 0.0                        # [s]; 0 = dig cycle + settle_time
    settle_time: 0.5                     # [s]
    position_noise: 0.0                  # encoder noise std [rad]
    velocity_noise: 0.0                  # velocity noise std [rad/s]
    seed: 0
    command_timeout: 0.05                # realtime: hydraulic hold after this [s]
    soil:                                # eq. (5); see README "Chosen parameters"
      k_p: 1.0                           # specific resistance factor [-]
      k_s: 1000.0                        # specific cutting resistance [N/m^2]
      width: 0.6                         # cut width b [m] (Table 2: 60 cm)
      mu: 0.1                            # bucket-soil friction (Table 2)
      pressure_force: 1.0                # N [N] (Table 2)
      eps: 1000.0                        # filling resistance [N/m^3]
      prism_volume: 0.05                 # v_s [m^3]
      bucket_volume: 0.1                 # v_b [m^3]
      beta: 0.1                          # resultant tilt [rad] (Table/eq. 4: 0.1)
      ground_x: [-1.0, 6.0]              # ground profile z(x), piecewise linear [m]
      ground_z: [0.0, 0.0]
      fade_depth: 0.02                   # load fades in over this cut depth [m]
      v_eps: 0.01                        # load fades out below this tip speed [m/s]
trajectory_node:
  ros__parameters:
    cycle_times: [0.0, 1.5, 3.0, 5.0, 6.5, 8.0]
    # x [m], z [m], bucket angle [rad] per waypoint: approach, ground contact, end of the
    # 30 deg penetration, end of drag, curl, lift out
    cycle_waypoints: [1.90, 0.45, -1.5708,
                      1.85, 0.02, -2.1817,
                      1.47, -0.20, -2.6180,
                      1.00, -0.22, -3.0543,
                      0.80, -0.02, -4.0143,
                      0.90, 0.45, -4.1888]
    sample_period: 0.01                  # spacing of reference samples [s]
controller_node:
  ros__parameters:
    kp: [900.0, 900.0, 900.0]            # K_p [1/s^2] (preset tuned)
    kd: [60.0, 60.0, 60.0]               # K_d [1/s]
    torque_limit: []                     # [N m]; empty = URDF effort limits
    use_dob: true
    estimate_timeout: 0.05               # [s]
    estimate_fade_time: 0.2              # [s]
    state_timeout: 0.05                  # [s]
observer_node:
  ros__parameters:
    k0: [150.0, 150.0, 150.0]            # K_0 [1/s]
    observer_form: momentum              # momentum | paper
