# The robustness campaign of Section 4: the Pelican hovering at 1 m on realistic sensing
# (pelican_disturbance_x: 100 Hz mocap 10 ms late, noisy biased IMU, the onboard estimator,
# 20 ms motor lag, the 11.1 V limit), pushed by one half-sine impulse of up to 8 N on any axis
# (the paper's pushes peak at 4.7 N in x and 7.6 N in z). Each sample draws its own true
# vehicle; each batch of 64 samples shares one impulse and one sensor noise scale and latency.
# Success: no divergence and the paper's 0.45 m X-impulse peak error never exceeded.
scenario: pelican_disturbance_x
controllers:
  - pelican_table1           # the paper's law, Table 1 gains
  - pelican_synth            # the paper's law, β synthesized from eq. (13)
  - pelican_robust           # synthesized β with impulse margin, boundary layer
  - pelican_pid              # PX4-style cascaded PID
  - name: pelican_se3        # RotorPy's SE3Control: one vehicle at a time (about 1 ms per
    max_samples: 64          # vehicle-step here), so 2 samples of each batch
samples: 2048
seed: 0
batch_size: 64
success:
  max_error_m: 0.45          # after settle (5 s), the impulse response included
  rmse_m: 0.1
sweep:
  mass: 0.2
  inertia: 0.1
  c_tau: 0.1
  drag: 0.5
  thrust_coefficient: 0.05
  kv: 0.02
  motor_time_constant: 0.25  # 15-25 ms
  impulse:
    axes: [x, y, z]
    peak_n: [-8.0, 8.0]
    t_s: [8.0, 14.0]         # at least 6 s left to recover in the 20 s run
    width_s: 0.2             # as the scenario's push
  noise_scale: [0.5, 2.0]
  mocap_latency_s: [0.0, 0.04]
worst: 5
