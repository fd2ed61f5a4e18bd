# The robustness campaign on the paper's helix (14), flown on realistic sensing
# (paper_helix_sensed: 100 Hz mocap, noisy biased IMU, the onboard estimator, a 0.3 s dropout at
# t = 30 s). Each sample draws its own true vehicle; each batch of 128 samples shares one impulse
# and one sensor noise scale and latency (the batch simulator has one disturbance schedule and
# one sensor configuration per batch). The controllers are designed for the scenario's ±20 %
# mass and ±10 % stiffness; the sweep adds what they were not told about: drag, the motor
# constants and lag, impulses, sensor noise and latency.
scenario: paper_helix_sensed
controllers:
  - paper_table1             # the paper's law with Table 1 gains
  - paper_robust             # β synthesized from the corrected eq. (13), boundary layer
samples: 2048
seed: 0
batch_size: 128
duration_s: 35.0             # covers the impulses and the dropout at 30 s; settle_s stays 5 s
success:
  max_error_m: 0.25          # after settle, impulse response included
  rmse_m: 0.05
sweep:
  mass: 0.2                  # Section 3's claimed uncertainty
  inertia: 0.1
  c_tau: 0.1
  drag: 0.5
  thrust_coefficient: 0.05   # k_f: propeller-to-propeller spread
  kv: 0.02                   # KV: motor-to-motor spread
  motor_time_constant: 0.25
  impulse:                   # Section 4's impulse shocks, any axis and sign
    axes: [x, y, z]
    peak_n: [-8.0, 8.0]
    t_s: [10.0, 25.0]
    width_s: 0.1
  noise_scale: [0.5, 2.0]    # on every IMU and mocap white-noise σ
  mocap_latency_s: [0.0, 0.04]
worst: 5
