# The paper's law made robust to its own claimed uncertainty (errata items 5-7):
# β synthesized from eq. (13) for ±20 % mass and ±10 % stiffness, and a boundary layer
# sat(s/Φ) (reference [12]) instead of sign(s) so the larger β does not chatter.
name: paper_robust
lambdas: [1.0, 1.0, 2.0, 2.0, 2.0, 2.0]   # faster surfaces than Table 1, attitude as fast as z
gains: synthesize
synthesis:
  beta0: [0.1, 0.1, 0.1, 0.05, 0.05, 0.05]
  velocity_error_m_s: 0.1
  rate_error_rad_s: 0.1
  rate_rad_s: 0.2
  angle_accel_rad_s2: 0.5
reaching_law: sat
# Boundary layers Φ. Inside it the law is proportional with gain β/Φ; for z, with β_z ≈ 4.2 N,
# a 20 % heavier vehicle settles at s_z ≈ Φ·0.4·m̂·g/β_z ≈ 9 mm/s, i.e. e5 = s_z/λ3 ≈ 5 mm.
law_shape: [0.01, 0.01, 0.01, 0.01, 0.01, 0.01]
command_filter:
  natural_frequency_rad_s: 8.0
  damping: 1.0
