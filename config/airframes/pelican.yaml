# The AscTec Pelican of the paper's Section 4. The paper gives the mass, the arm, the motors
# (X2212 KV980 on 3S, 0–11.1 V, speed linear in voltage), "thrust efficiency 3.6e-2" and
# "drag efficiency 1.8e-2" (units not given). Everything else is chosen here, with its source
# (docs/errata.md, Section 4).
name: pelican
mass_kg: 1.63                      # Section 4: total weight
gravity_m_s2: 9.81
arm_m: 0.225                       # Section 4: centre-to-rotor distance
# Not given. RotorS rotors_description/urdf/pelican.xacro has ixx = iyy = 0.01, izz = 0.02
# kg·m² for a 1.0 kg Pelican; scaled by the mass ratio 1.63 for the same geometry.
inertia_kg_m2: [0.0163, 0.0163, 0.0326]
# Not given. A small isotropic linear drag, as eq. (1) models it; 0.1 N·s/m costs 0.2 N at
# 2 m/s, within the controller's β margin.
drag_n_s_m: [0.1, 0.1, 0.1]
# Section 4's "drag efficiency 1.8e-2", read as the yaw moment per unit lift c_τ in m
# (RotorS pelican.xacro moment_constant is 0.016 m, which agrees).
torque_coefficient_m: 0.018
propulsion:
  # RotorS pelican.xacro motor_constant 9.9865e-6 N/(rad/s)^2 for the 10x4.5 propeller.
  thrust_coefficient: 9.9865e-6
  # The no-load 980 rpm/V x 11.1 V = 1139 rad/s is not reached under load. The loaded top
  # speed is RotorS' max_rot_velocity 838 rad/s at 11.1 V, so KV = 838 / 11.1 = 75.5 rad/s/V.
  # That is 7.0 N per rotor, 28 N in all (QRSim's identified Pelican: about 29 N).
  kv_rad_s_per_v: 75.5
  voltage_max_v: 11.1
  # RotorS time constants are 12.5 ms up and 25 ms down; one first-order lag of 20 ms.
  time_constant_s: 0.02
# "Thrust efficiency 3.6e-2" has no stated unit and maps onto none of the above; it is unused.
