# Baseline: the geometric SE(3) controller of Lee et al., RotorPy's own SE3Control
# (quad_smc/se3.py; needs `pip install rotorpy==3.0.0`), with RotorPy 3.0.0's default gains,
# which its authors use for the similar AscTec Hummingbird and which fly the Pelican as well
# (bench/rotorpy_compare.py: 4.1 mm RMSE on a 1 m circle).
type: se3
name: pelican_se3
position_p: [6.5, 6.5, 15.0]   # k_x, 1/s²
position_d: [4.0, 4.0, 9.0]    # k_v, 1/s
attitude_p: 310.0              # k_R, 1/s²
attitude_d: 57.0               # k_Ω, 1/s
