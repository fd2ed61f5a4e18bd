# The vehicle of the paper's Section 3, Table 1 exactly (units as corrected in errata item 4).
# Table 1 gives no propeller data; those values are chosen below, with their sources.
name: paper_table1
mass_kg: 2.0                 # m̂, Table 1
gravity_m_s2: 9.8            # g, Table 1
inertia_kg_m2: [1.25, 1.25, 2.5]   # Îx, Îy, Îz, Table 1 (unusually large: errata item 9)
drag_n_s_m: [0.012, 0.012, 0.012]  # k̂x, k̂y, k̂z, Table 1
arm_m: 0.35                  # l, Table 1
torque_coefficient_m: 0.035  # c_τ, Table 1
propulsion:
  # Section 3: X2212 KV980 motors, speed linear in voltage, voltage limited to 0–11.1 V.
  kv_rad_s_per_v: 102.6      # 980 rpm/V = 102.6 rad/s/V
  voltage_max_v: 11.1
  # Not in the paper: k_f of a 10x4.5 propeller, as RotorS pelican.xacro (1.0e-5 N/(rad/s)^2).
  # With the paper's linear speed law it gives 13 N per rotor at 11.1 V, 2.6x the hover lift.
  thrust_coefficient: 1.0e-5
  # Eq. (2) neglects the rotors' inertia ("if we neglect the inertia of the screws"), so the
  # motor lag is kept negligible: 2 ms, against the 1-10 s dynamics of Section 3.
  time_constant_s: 0.002
