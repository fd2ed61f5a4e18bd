# Section 3 reproduced: Table 1 vehicle and gains, the paper's eq. (1) plant, the helix (14).
airframe: paper_table1
controller: paper_table1
plant: paper
ground_contact: false        # eq. (1) has no ground
duration_s: 60.0
settle_s: 5.0
plant_step_s: 0.001
control_rate_hz: 500
trajectory:
  type: helix                # eq. (14) with the paper's constants
sensing: ideal
