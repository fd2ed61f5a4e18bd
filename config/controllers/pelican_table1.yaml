# The paper's law on the Pelican, as Section 4 flew it: eq. (11) with sign(s) and Table 1's
# λ and β. The command filter is faster than paper_table1's 8 rad/s because the Pelican's
# inertia (0.0163 kg·m²) is 77 times smaller than Table 1's.
name: pelican_table1
lambdas: [0.5, 0.5, 1.0, 0.3, 0.3, 0.3]   # λ1 … λ6, Table 1
gains: fixed
beta: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]      # β_x … β_ψ, Table 1
reaching_law: sign
command_filter:
  natural_frequency_rad_s: 20.0
  damping: 1.0
# Where eq. (13) is evaluated for the gain check: hover, small errors.
synthesis:
  beta0: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05]
  velocity_error_m_s: 0.1
  rate_error_rad_s: 0.1
  rate_rad_s: 0.2
  angle_accel_rad_s2: 0.5
