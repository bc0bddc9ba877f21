# dig-swing-dump (see dig-swing-dump.yaml) on an imperfect model and real sensors, as
# tuned-mismatch: the controller and observer believe every link is 10 % lighter than it
# is, and the encoders are noisy. The tare swing learns what that puts into the payload.
# Under /** like config/backhoe_dob.yaml, so a later -p still overrides these.
/**:
  ros__parameters:
    cycle: dig-swing-dump
    locked_joints: []
    joint_names: [swing, boom, stick, bucket]
    nominal_mass_scale: [0.9]            # controller_node, observer_node
    nominal_inertia_scale: [0.9]         # controller_node, observer_node
    position_noise: 1.0e-4               # plant_node
    velocity_noise: 2.0e-3               # plant_node
    kp: [900.0]                          # controller_node
    kd: [60.0]                           # controller_node
    k0: [150.0]                          # observer_node
