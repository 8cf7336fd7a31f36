# The paper's robustness study: Euler angles N(0, 10 deg), t_xy N(0, 3 cm), t_z N(0, 15 cm).
_target_: rnnpose.geometry.perturb.PoseNoise
_convert_: all
rot_sigma_deg: 10.0
trans_sigma_m: [0.03, 0.03, 0.15]
max_angle_deg: null
