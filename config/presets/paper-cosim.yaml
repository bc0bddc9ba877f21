# Paper section 4.2 (Adams co-simulation): K_p = 2 I, K_d = 0.5 I, K_0 = 5 I.
# Under /** like config/backhoe_dob.yaml, so a later -p still overrides these.
/**:
  ros__parameters:
    kp: [2.0, 2.0, 2.0]                  # controller_node
    kd: [0.5, 0.5, 0.5]                  # controller_node
    k0: [5.0, 5.0, 5.0]                  # observer_node
