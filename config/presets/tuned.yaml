# Ours, chosen by measurement (docs/method.md "Results against Table 3"): closed-loop poles at
# 30 rad/s (critically damped, K_p = 900, K_d = 60) and observer at K_0 = 150 1/s
# (K_0 dt = 0.15 at 1 kHz).
# Under /** like config/backhoe_dob.yaml, so a later -p still overrides these.
/**:
  ros__parameters:
    kp: [900.0, 900.0, 900.0]            # controller_node
    kd: [60.0, 60.0, 60.0]               # controller_node
    k0: [150.0, 150.0, 150.0]            # observer_node
