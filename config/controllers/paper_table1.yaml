# The paper's controller: eq. (11) with sign(), Table 1 gains exactly.
# Errata item 6: β = 0.1 cannot hold the ±20 % mass uncertainty (β_z needs about 3.9 N);
# the gain check reports it, and this preset tracks only a nominal plant.
name: paper_table1
lambdas: [0.5, 0.5, 1.0, 0.3, 0.3, 0.3]   # λ1 … λ6, Table 1
gains: fixed
beta: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]      # β_x … β_ψ, Table 1
reaching_law: sign
# Errata item 8: θ̇_d, θ̈_d, φ̇_d, φ̈_d from a second-order command filter. With Table 1's
# I = 1.25 kg·m², a fast filter turns each switch of sign(s_x) into a torque spike beyond the
# rotors' reach; 8 rad/s keeps the feedforward inside the voltage limits.
command_filter:
  natural_frequency_rad_s: 8.0
  damping: 1.0
# Where eq. (13) is evaluated for the gain check. β0 is the paper's "some 0 < β0"; the error
# bounds are those of the helix (14) tracked from its start.
synthesis:
  beta0: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05]
  velocity_error_m_s: 0.1
  rate_error_rad_s: 0.1
  rate_rad_s: 0.2
  angle_accel_rad_s2: 0.5
