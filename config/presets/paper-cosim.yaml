# Paper section 4.2 (Adams co-simulation): K_p = 2 I, K_d = 0.5 I, K_0 = 5 I.
controller_node:
  ros__parameters:
    kp: [2.0, 2.0, 2.0]
    kd: [0.5, 0.5, 0.5]
observer_node:
  ros__parameters:
    k0: [5.0, 5.0, 5.0]
