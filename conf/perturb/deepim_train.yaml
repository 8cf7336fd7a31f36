# Training noise of the initial poses (DeepIM's protocol, RNNPose's training setting):
# Euler angles N(0, 15 deg) per axis, t_xy N(0, 1 cm), t_z N(0, 5 cm), total angle <= 45 deg.
_target_: rnnpose.geometry.perturb.PoseNoise
_convert_: all
rot_sigma_deg: 15.0
trans_sigma_m: [0.01, 0.01, 0.05]
max_angle_deg: 45.0
