# The improved SMC for the Pelican (Section 4): β synthesized from the corrected eq. (13)
# (errata item 5) for ±20 % mass and ±10 % inertia and c_τ, with β0, the guaranteed reaching
# margin, raised to cover the impulses as matched disturbances (5 N in x, y; 8 N in z; the
# paper's pushes peak at 4.7 N and 7.6 N), and a boundary-layer sat(s/Φ) law (errata item 7) so
# that β does not chatter. Inside the layer the law is linear with gain β/Φ: on x that is
# ≈ 5.2 N / 0.3 m/s = 17 N·s/m, a 10 rad/s pole beside λ1 = 3 rad/s.
# The attitude margins (0.6 N·m roll and pitch, 0.2 N·m yaw) cover one rotor at 70 % (0.27 N·m
# at the 0.225 m arm, the fault matrix's row): at half of them the torque saturated at β and
# the vehicle pitched away. Φ was doubled with them, so the linear gain in the layer, and the
# noise it passes to the motors, stay as tuned (X impulse 29.8 mm, voltage variation 31 V/s).
# Tuned on the X impulse with realistic sensing (grid: λ1,2 2–3, λ4,5 8–12, Φ 0.3–0.6 and
# 0.5–1.0, ω_n 20–30 rad/s): the fastest corner gives 30 mm peak; the slowest 55 mm, and the
# voltage total variation (120–133 V/s per motor) is mostly sensor noise in every corner.
type: smc
name: pelican_robust
lambdas: [3.0, 3.0, 4.0, 12.0, 12.0, 6.0]   # 1/s
gains: synthesize
synthesis:
  beta0: [5.0, 5.0, 8.0, 0.6, 0.6, 0.2]
  velocity_error_m_s: 0.5
  rate_error_rad_s: 0.5
  rate_rad_s: 1.0
  angle_accel_rad_s2: 20.0     # |θ̈_c| bound of the 30 rad/s command filter in these tests
reaching_law: sat
law_shape: [0.3, 0.3, 0.3, 1.0, 1.0, 1.0]   # Φ: m/s for x, y, z; rad/s for θ, φ, ψ
command_filter:
  natural_frequency_rad_s: 30.0
  damping: 1.0
