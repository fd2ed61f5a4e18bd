# The paper's law, eq. (11) with sign(s), with Table 1's λ and β synthesized from the corrected
# eq. (13) (errata item 5) for ±20 % mass and ±10 % inertia and c_τ on the Pelican.
name: pelican_synth
lambdas: [0.5, 0.5, 1.0, 0.3, 0.3, 0.3]   # λ1 … λ6, Table 1
gains: synthesize
synthesis:
  beta0: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05]
  velocity_error_m_s: 0.1
  rate_error_rad_s: 0.1
  rate_rad_s: 0.2
  angle_accel_rad_s2: 0.5
reaching_law: sign
command_filter:
  natural_frequency_rad_s: 20.0
  damping: 1.0
