# Baseline: a PX4-style cascaded PID (quad_smc/pid.py) tuned for the Pelican
# (config/airframes/pelican.yaml: 1.63 kg, I = 0.0163/0.0163/0.0326 kg·m², 20 ms motor lag),
# at the 500 Hz control rate. The rate loop crossover (≈ rate_p) stays at half the motor lag's
# 50 rad/s; the other gains came from a grid search on the 4.7 N x impulse in hover (position P
# 1.5–2.5, velocity P 3–7, I 1–3, attitude P 5–8, rate P 16–25): these give 67 mm peak and
# 0.57 s back within 5 cm on ideal sensing; velocity P 7 gives 58 mm but 60 % more voltage
# total variation, so the middle value was kept.
type: pid
name: pelican_pid
position_p: [2.5, 2.5, 2.0]          # 1/s (PX4 MPC_XY_P 0.95, MPC_Z_P 1.0)
velocity_max_m_s: [5.0, 5.0, 3.0]    # m/s (MPC_XY_VEL_MAX 12, MPC_Z_VEL_MAX_UP 3)
velocity_p: [5.0, 5.0, 5.0]          # 1/s (MPC_XY_VEL_P_ACC 1.8, MPC_Z_VEL_P_ACC 4.0)
velocity_i: [1.0, 1.0, 2.0]          # 1/s² (MPC_XY_VEL_I_ACC 0.4, MPC_Z_VEL_I_ACC 2.0)
velocity_d: [0.1, 0.1, 0.0]          # (MPC_XY_VEL_D_ACC 0.2)
velocity_integral_max_m_s2: [3.0, 3.0, 5.0]
velocity_derivative_cutoff_hz: 5.0   # MPC_VELD_LP 5 Hz
tilt_max_rad: 0.6
min_vertical_force: 0.1
attitude_p: [8.0, 8.0, 2.8]          # 1/s (MC_ROLL_P 6.5, MC_YAW_P 2.8)
rate_max_rad_s: [3.8, 3.8, 3.5]      # rad/s (MC_ROLLRATE_MAX 220°/s)
rate_p: [25.0, 25.0, 8.0]            # 1/s, on Î·α (PX4's are on normalized torque)
rate_i: [8.0, 8.0, 4.0]              # 1/s²
rate_d: [0.05, 0.05, 0.0]
rate_integral_max_rad_s2: [20.0, 20.0, 10.0]
rate_derivative_cutoff_hz: 30.0      # MC_DTERM_CUTOFF 30 Hz
