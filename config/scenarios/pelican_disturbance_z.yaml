# Section 4, vertical impulse: the Pelican hovering at 0.7 m is pushed in z by a 7.6 N peak
# impulse at t = 41 s. The paper saw 0.3 m peak error, back within 1 s.
#
# Not in the paper (errata, Section 4): the pulse, a half-sine of width_s 0.2 s (0.97 N·s,
# 0.59 m/s on 1.63 kg), upwards (positive peak), as a push from below would be. Sensing, motor
# lag and the voltage limit as in pelican_disturbance_x.yaml.
airframe: pelican
controller: pelican_robust
plant: rigid_body
ground_contact: true
duration_s: 46.0
settle_s: 5.0
plant_step_s: 0.001
control_rate_hz: 500
trajectory:
  type: hover
  position: [0.0, 0.0, 0.7]
uncertainty:
  mass: 0.2
  inertia: 0.1
  c_tau: 0.1
disturbances:
  - type: impulse
    t_s: 41.0
    axis: z
    peak_n: 7.6
    width_s: 0.2
sensing:
  mode: realistic
  seed: 0
paper:
  source: 'Section 4, vertical disturbance (Fig. 12)'
  peak_error_m: 0.3
  recovery_s: 1.0
