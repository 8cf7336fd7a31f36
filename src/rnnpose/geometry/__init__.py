"""Rigid-body geometry: SE(3), poses, cameras, correspondence fields, crops, pose noise."""

from .camera import Camera, checked_K
from .crops import crop_affine, crop_camera, crop_image, zoom_in_window
from .fields import field_to_flow, flow_to_field, ground_truth_flow, pixel_grid, pose_induced_field
from .perturb import DEEPIM_TRAIN, LMO_COARSE, PAPER_ROBUST, NoiseMixture, PoseNoise, perturb_pose, sample_pose_noise
from .pose import Pose
from .se3 import (
    euler_to_matrix,
    rotation_angle,
    se3_exp,
    se3_log,
    skew,
    so3_exp,
    so3_left_jacobian,
    so3_left_jacobian_inv,
    so3_log,
    transform_jacobian,
)
from .wrapper import TensorWrapper

__all__ = [
    "Camera",
    "checked_K",
    "Pose",
    "TensorWrapper",
    "crop_affine",
    "crop_camera",
    "crop_image",
    "zoom_in_window",
    "field_to_flow",
    "flow_to_field",
    "ground_truth_flow",
    "pixel_grid",
    "pose_induced_field",
    "DEEPIM_TRAIN",
    "LMO_COARSE",
    "PAPER_ROBUST",
    "NoiseMixture",
    "PoseNoise",
    "perturb_pose",
    "sample_pose_noise",
    "euler_to_matrix",
    "rotation_angle",
    "se3_exp",
    "se3_log",
    "skew",
    "so3_exp",
    "so3_left_jacobian",
    "so3_left_jacobian_inv",
    "so3_log",
    "transform_jacobian",
]
