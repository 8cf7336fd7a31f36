# Three quarters of the samples with the LM-O coarse estimator's errors (lmo_coarse), one quarter
# with DeepIM's larger training noise (deepim_train), so that a refiner trained for real coarse
# poses still learns to pull in far ones.
_target_: rnnpose.geometry.perturb.NoiseMixture
_convert_: all
components:
  - _target_: rnnpose.geometry.perturb.PoseNoise
    rot_sigma_deg: 3.5
    trans_sigma_m: [0.0054, 0.0054, 0.026]
    max_angle_deg: 45.0
    scale_log_sigma: 0.6
  - _target_: rnnpose.geometry.perturb.PoseNoise
    rot_sigma_deg: 15.0
    trans_sigma_m: [0.01, 0.01, 0.05]
    max_angle_deg: 45.0
weights: [0.75, 0.25]
