# Section 3's robustness claim, tested: ±20 % mass and ±10 % stiffness (inertia and c_τ) with the
# Table 1 gains. The true vehicle is 20 % heavier. Errata item 6: β_z = 0.1 N is far below its
# eq. (13) bound, so the gain check fails for z and the vehicle sinks away: the run diverges.
airframe: paper_table1
controller: paper_table1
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
