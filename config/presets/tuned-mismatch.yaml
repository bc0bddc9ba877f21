# The tuned gains on an imperfect model and real sensors: the controller and observer
# believe every link is 10 % lighter than it is, and the encoders are noisy.
# Under /** like config/backhoe_dob.yaml, so a later -p still overrides these.
/**:
  ros__parameters:
    nominal_mass_scale: [0.9]            # controller_node, observer_node
    nominal_inertia_scale: [0.9]         # controller_node, observer_node
    position_noise: 1.0e-4               # plant_node
    velocity_noise: 2.0e-3               # plant_node
    kp: [900.0, 900.0, 900.0]            # controller_node
    kd: [60.0, 60.0, 60.0]               # controller_node
    k0: [150.0, 150.0, 150.0]            # observer_node
