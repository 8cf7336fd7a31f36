# Initial-pose errors like those of a real coarse estimator on Occlusion-LINEMOD, fitted to the
# coarse poses of the LM-O sample (scripts/fit_pose_noise.py): Euler N(0, 3.5 deg) per axis,
# t_xy N(0, 5.4 mm), t_z N(0, 26 mm), every sigma of a sample times one log-normal factor
# exp(0.6 N(0, 1)): median errors about 5 deg / 6 mm lateral / 16 mm depth, 90 % 13 deg / 17 mm / 56 mm
# (the sample's coarse poses: 5.5 deg / 5.9 mm / 17.0 mm and 11.6 deg / 18.5 mm / 66.0 mm).
_target_: rnnpose.geometry.perturb.PoseNoise
_convert_: all
rot_sigma_deg: 3.5
trans_sigma_m: [0.0054, 0.0054, 0.026]
max_angle_deg: 45.0
scale_log_sigma: 0.6
