# Section 4, Fig. 10: the complete mission, simulated (its 5 m and 10 m circles do not fit the
# VICON volume), from the ground back to the ground, on realistic sensing.
#
# End points (not in the paper; errata, Section 4). Speeds up to 2.8 m/s, accelerations up to
# 1.2 m/s² (the Pelican lifts 28 N for its 16 N weight). Velocity is continuous everywhere.
#   AB  takeoff (0, 0, 0) -> B (0, 0, 15), 10 s
#   B'  from rest along +y to (0, 1, 15), uniformly accelerated to 1 m/s (2 s): BC must be
#       uniform, and a takeoff ends at rest
#   BC  uniform, 1 m/s, to C (0, 4, 15), 3 s
#   CD  uniformly accelerated, 1 -> 2 m/s, to D (0, 10, 15), 4 s; D is on the first circle's
#       rim at its west point, where the clockwise circle heads +y
#   DE  uniform circle about (5, 10, 15), r 5 m, clockwise, 2 m/s, -19π/6 (1.58 laps), to
#       E (9.330, 7.5, 15), where its tangent points at (5, 0)
#   EF  the circles are horizontal at 15 m and 10 m, so one straight line cannot join them
#       with continuous velocity; EF is three lines: along E's tangent to (5, 0, 15), braking
#       uniformly to rest (8.66 s); down to (5, 0, 10), rest to rest (5 s); along +y to
#       F (5, 10, 10), uniformly accelerated to 2 m/s (10 s)
#   FG  uniform circle about (-5, 10, 10), r 10 m, counter-clockwise, 2 m/s, one lap (31.4 s)
#   G'  braking uniformly along +y to rest at (5, 14, 10) (4 s): a landing starts at rest
#   GH  landing to (5, 14, 0), 10 s
airframe: pelican
controller: pelican_robust
plant: rigid_body
ground_contact: true
duration_s: 118.0
settle_s: 0.0
plant_step_s: 0.001
control_rate_hz: 500
start_on_reference: false
start_position: [0.0, 0.0, 0.0]
divergence_m: 3.0
trajectory:
  type: segments
  start: [0.0, 0.0, 0.0]
  yaw_rad: 0.0
  segments:
    - {type: takeoff, altitude_m: 15.0, duration_s: 10.0}                      # AB
    - {type: line, to: [0.0, 1.0, 15.0], duration_s: 2.0, end_speed_m_s: 1.0}    # B'
    - {type: line, to: [0.0, 4.0, 15.0], duration_s: 3.0}                        # BC
    - {type: line, to: [0.0, 10.0, 15.0], duration_s: 4.0, end_speed_m_s: 2.0}   # CD
    - {type: circle, center: [5.0, 10.0, 15.0], radius_m: 5.0,                   # DE
       sweep_rad: -9.948376736367678, duration_s: 24.870941840919198}
    - {type: line, to: [5.0, 0.0, 15.0], duration_s: 8.660254037844387,          # EF 1
       end_speed_m_s: 0.0}
    - {type: line, to: [5.0, 0.0, 10.0], duration_s: 5.0, end_speed_m_s: 0.0}    # EF 2
    - {type: line, to: [5.0, 10.0, 10.0], duration_s: 10.0, end_speed_m_s: 2.0}  # EF 3
    - {type: circle, center: [-5.0, 10.0, 10.0], radius_m: 10.0,                 # FG
       sweep_rad: 6.283185307179586, duration_s: 31.41592653589793}
    - {type: line, to: [5.0, 14.0, 10.0], duration_s: 4.0, end_speed_m_s: 0.0}   # G'
    - {type: landing, duration_s: 10.0}                                          # GH
uncertainty:
  mass: 0.2
  inertia: 0.1
  c_tau: 0.1
sensing:
  mode: realistic
  seed: 0
paper:
  source: 'Section 4, complete mission (Fig. 10); the paper prints no error figure for it'
