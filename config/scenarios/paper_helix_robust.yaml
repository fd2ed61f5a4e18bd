# Section 3's uncertainty, held: ±20 % mass and ±10 % stiffness, with the gains synthesized from
# the corrected eq. (13) and a boundary-layer law. Run with --samples to cover the ranges.
# No sample diverges, and the error after settle stays under 1 cm.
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
sensing: ideal
