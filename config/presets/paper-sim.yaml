# Paper section 4.1 (simulation study): K_p = 100 I, K_d = 20 I, K_0 = 2 I.
# Under /** like config/backhoe_dob.yaml, so a later -p still overrides these.
/**:
  ros__parameters:
    kp: [100.0, 100.0, 100.0]            # controller_node
    kd: [20.0, 20.0, 20.0]               # controller_node
    k0: [2.0, 2.0, 2.0]                  # observer_node
