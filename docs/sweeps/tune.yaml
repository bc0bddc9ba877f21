# Gains for the worst case of the study's grid (docs/sweeps.md), with no more actuator
# chatter than the tuned preset's (its torque rate is ~42 kN m/s RMS on the boom):
#   backhoe-dob tune docs/sweeps/tune.yaml --out out/tune/robust
name: robust
base:
  preset: tuned
  set: {position_noise: 1.0e-4, velocity_noise: 2.0e-3}
tune:
  trials: 120
  seed: 1
  params:
    kp: {low: 100, high: 10000, log: true}
    kd: {low: 5, high: 400, log: true}
    k0: {low: 10, high: 1000, log: true}
  objective: pos_rms_true_max      # tracking against the true angle, not the noisy encoder
  reduce: max                      # the worst of the nine cases
  constraints:
    sat_max: {max: 0.0}            # never clip at the actuators' torque limits
    tau_rate_rms_max: {max: 45000} # command chatter [N m/s], worst joint and case
  robustness:
    vary:
      nominal_mass_scale: [0.8, 1.0, 1.2]
      soil.k_p: [0.5, 1.0, 2.0]
