# Paper section 4.1 (simulation study): K_p = 100 I, K_d = 20 I, K_0 = 2 I.
controller_node:
  ros__parameters:
    kp: [100.0, 100.0, 100.0]
    kd: [20.0, 20.0, 20.0]
observer_node:
  ros__parameters:
    k0: [2.0, 2.0, 2.0]
