# The robust preset on the paper's helix, flown on what the vehicle can measure: a 100 Hz
# Vicon-class pose 10 ms late, a 500 Hz IMU with noise and bias, velocity and Euler rates from
# the onboard estimator, and a 0.3 s mocap dropout at t = 30 s. True vehicle 20 % heavier.
airframe: paper_table1
controller: paper_robust
plant: paper
ground_contact: false
duration_s: 60.0
settle_s: 5.0
plant_step_s: 0.001
control_rate_hz: 500
trajectory:
  type: helix
uncertainty:
  mass: 0.2
  inertia: 0.1
  c_tau: 0.1
true_params:
  mass: 1.2
sensing:
  mode: realistic
  seed: 0
  mocap:
    dropouts:
      - start_s: 30.0
        duration_s: 0.3
