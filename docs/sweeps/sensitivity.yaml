# Which inputs the tracking and the estimate depend on: Sobol' indices (Saltelli design,
# 64 x (5 + 2) = 448 dig cycles) around the tuned gains.
#   backhoe-dob sweep docs/sweeps/sensitivity.yaml --out out/sweeps/sensitivity
name: sensitivity
base:
  preset: tuned
  set: {position_noise: 1.0e-4, velocity_noise: 2.0e-3}
sample:
  method: saltelli
  n: 64
  seed: 7
  params:
    kp: {low: 200, high: 4000, log: true}
    k0: {low: 10, high: 1000, log: true}
    nominal_mass_scale: {low: 0.8, high: 1.2}
    soil.k_p: {low: 0.5, high: 2.0}
    soil.beta: {low: 0.1, high: 0.45}
report:
  metrics: [pos_rms_true_max, dis_rms_max, tau_rms_max, lag_bucket]
  sensitivity: {metrics: [pos_rms_true_max, dis_rms_max, tau_rms_max, lag_bucket]}
