# dig-swing-dump (see dig-swing-dump.yaml) on an imperfect model and real sensors, as
# tuned-mismatch: the controller and observer believe every link is 10 % lighter than it
# is, and the encoders are noisy. The tare swing learns what that puts into the payload.
/**:
  ros__parameters:
    cycle: dig-swing-dump
    locked_joints: []
    joint_names: [swing, boom, stick, bucket]
    nominal_mass_scale: [0.9]
    nominal_inertia_scale: [0.9]
plant_node:
  ros__parameters:
    position_noise: 1.0e-4
    velocity_noise: 2.0e-3
controller_node:
  ros__parameters:
    kp: [900.0]
    kd: [60.0]
observer_node:
  ros__parameters:
    k0: [150.0]
