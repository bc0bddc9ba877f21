# The study of docs/sweeps.md: the paper's co-simulation gains and ours (tuned), each with
# and without the observer, and the gains `backhoe-dob tune docs/sweeps/tune.yaml` found,
# on a 3 x 3 grid of model mass error x soil resistance, with encoder noise, 3 noise seeds.
#   backhoe-dob sweep docs/sweeps/study.yaml --out out/sweeps/study
name: study
base:
  preset: tuned
  set: {position_noise: 1.0e-4, velocity_noise: 2.0e-3}
cases:
  - {label: paper-cosim, preset: paper-cosim}
  - {label: paper-cosim CTC alone, preset: paper-cosim, use_dob: false}
  - {label: tuned, preset: tuned}
  - {label: tuned CTC alone, preset: tuned, use_dob: false}
  # what `backhoe-dob tune docs/sweeps/tune.yaml` found (out/tune/robust/best.yaml, rounded)
  - {label: robust, kp: [2631.0], kd: [50.34], k0: [97.94]}
vary:
  nominal_mass_scale: [0.8, 1.0, 1.2]   # the controller's and observer's model: masses -20 % .. +20 %
  soil.k_p: [0.5, 1.0, 2.0]             # soil resistance factor of eq. (5): half .. twice as hard
repeats: 3
seed: 1
report:
  metrics: [pos_rms_true_max, pos_rms_max, dis_rms_max, tau_rms_max, lag_bucket]
  pareto: {x: pos_rms_true_max, y: tau_rate_rms_max}   # tracking vs actuator chatter
