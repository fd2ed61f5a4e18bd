# The README's first command, flown by the node suite in lockstep: the paper's helix (14) flown by
# the robust SMC preset on the full rigid-body plant, with the true vehicle 20 % heavier and 10 %
# stiffer than the controller's model, one impulse shock (Section 4 style) in x at t = 30 s, and
# the controller on its onboard estimate from the IMU and the emulated mocap, which the simulator
# sends as a Vicon UDP Object Stream on loopback through the bridge's parser.
airframe: paper_table1
controller: paper_robust
plant: rigid_body
ground_contact: true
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
  inertia: 1.1
  c_tau: 1.1
disturbances:
  - type: impulse
    t_s: 30.0
    axis: x
    peak_n: 4.7
    width_s: 0.2
sensing:
  mode: realistic
  seed: 0
nodes:
  quad_sim:
    mocap_udp_port: 51001
