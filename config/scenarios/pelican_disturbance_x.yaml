# Section 4, horizontal impulse: the Pelican hovering at 1 m is pushed in x by a 4.7 N peak
# impulse at t = 15 s. The paper saw 0.45 m peak error, back within 1 s.
#
# Not in the paper (errata, Section 4): the hover height (1 m, inside the 3 x 3 x 1.5 m VICON
# volume) and the pulse, a half-sine of width_s 0.2 s (a push by hand on the dynamometer; it
# carries 4.7 N x 0.2 s x 2/pi = 0.60 N·s, 0.37 m/s on 1.63 kg). Realistic sensing with the
# defaults of README "Sensing": 100 Hz Vicon-class pose 10 ms late, 500 Hz ADIS16448-class IMU
# with noise and bias, velocity from the onboard estimator. Motor lag (20 ms) and the 11.1 V
# limit come from config/airframes/pelican.yaml. For wind on top, add to disturbances e.g.
#   - {type: dryden, t_s: 0.0, duration_s: 20.0, seed: 1}
airframe: pelican
controller: pelican_robust
plant: rigid_body
ground_contact: true
duration_s: 20.0
settle_s: 5.0
plant_step_s: 0.001
control_rate_hz: 500
trajectory:
  type: hover
  position: [0.0, 0.0, 1.0]
uncertainty:
  mass: 0.2
  inertia: 0.1
  c_tau: 0.1
disturbances:
  - type: impulse
    t_s: 15.0
    axis: x
    peak_n: 4.7
    width_s: 0.2
sensing:
  mode: realistic
  seed: 0
paper:
  source: 'Section 4, horizontal disturbance (Fig. 11)'
  peak_error_m: 0.45
  recovery_s: 1.0
