"""Initial-pose perturbation: Euler-angle Gaussian rotation noise and per-axis translation noise.

The two reference settings: ``DEEPIM_TRAIN`` (training, Euler N(0, 15 deg) per axis,
t_xy N(0, 1 cm), t_z N(0, 5 cm), total angle <= 45 deg, rejection-sampled) and ``PAPER_ROBUST``
(the robustness study, Euler N(0, 10 deg), t_xy N(0, 3 cm), t_z N(0, 15 cm), no limit).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from .pose import Pose
from .se3 import euler_to_matrix, rotation_angle

__all__ = ["PoseNoise", "DEEPIM_TRAIN", "PAPER_ROBUST", "sample_pose_noise", "perturb_pose"]


@dataclass(frozen=True)
class PoseNoise:
    """Noise model. ``rot_sigma_deg`` per Euler axis (xyz, extrinsic), ``trans_sigma_m`` (x, y, z) in
    the camera frame, ``max_angle_deg``: reject and resample rotations whose total angle exceeds it."""

    rot_sigma_deg: float
    trans_sigma_m: tuple[float, float, float]
    max_angle_deg: float | None = None

    def __post_init__(self):
        if self.rot_sigma_deg < 0 or len(self.trans_sigma_m) != 3 or min(self.trans_sigma_m) < 0:
            raise ValueError(f"noise sigmas must be non-negative with 3 translation axes, got {self}")
        if self.max_angle_deg is not None and self.max_angle_deg <= 0:
            raise ValueError(f"max_angle_deg must be positive or None, got {self.max_angle_deg}")

    def scaled(self, factor: float) -> "PoseNoise":
        """The same noise with every sigma and the angle limit multiplied by `factor` (> 0), e.g. for
        a curriculum that starts with small initial-pose errors."""
        if not factor > 0:
            raise ValueError(f"a noise scale must be positive, got {factor}")
        limit = None if self.max_angle_deg is None else self.max_angle_deg * factor
        return PoseNoise(self.rot_sigma_deg * factor, tuple(s * factor for s in self.trans_sigma_m), limit)


DEEPIM_TRAIN = PoseNoise(15.0, (0.01, 0.01, 0.05), 45.0)
PAPER_ROBUST = PoseNoise(10.0, (0.03, 0.03, 0.15), None)

_MAX_ROUNDS = 100  # rejection rounds; the acceptance rate is > 0.9 for DEEPIM_TRAIN


def sample_pose_noise(
    batch_shape: Sequence[int],
    noise: PoseNoise,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
    device=None,
) -> tuple[Tensor, Tensor]:
    """Draw ``(euler ... x 3 radians, dt ... x 3 metres)``, rotations within ``max_angle_deg``.

    Sampling happens on the generator's device (CPU by default) so a seeded generator gives the
    same draws everywhere; results are moved to ``device``.
    """
    shape = tuple(batch_shape)
    gen_device = generator.device if generator is not None else torch.device("cpu")
    n = math.prod(shape)
    sigma_r = math.radians(noise.rot_sigma_deg)
    sigma_t = torch.tensor(noise.trans_sigma_m, dtype=torch.float64, device=gen_device)
    euler = torch.randn(n, 3, generator=generator, dtype=torch.float64, device=gen_device) * sigma_r
    if noise.max_angle_deg is not None:
        limit = math.radians(noise.max_angle_deg)
        for _ in range(_MAX_ROUNDS):
            bad = rotation_angle(euler_to_matrix(euler)) > limit
            k = int(bad.sum())
            if k == 0:
                break
            euler[bad] = torch.randn(k, 3, generator=generator, dtype=torch.float64, device=gen_device) * sigma_r
        else:
            raise RuntimeError(
                f"rejection sampling did not reach max_angle_deg={noise.max_angle_deg} in {_MAX_ROUNDS} rounds"
            )
    dt = torch.randn(n, 3, generator=generator, dtype=torch.float64, device=gen_device) * sigma_t
    to = dict(dtype=dtype, device=device if device is not None else gen_device)
    return euler.reshape(shape + (3,)).to(**to), dt.reshape(shape + (3,)).to(**to)


def perturb_pose(T_gt: Pose, noise: PoseNoise, generator: torch.Generator | None = None) -> Pose:
    """``T_init``: rotate about the object centre in the camera frame and shift it.

    ``R_init = R_noise @ R_gt``, ``t_init = t_gt + dt`` with ``R_noise = euler_to_matrix(euler)``.
    """
    euler, dt = sample_pose_noise(T_gt.shape, noise, generator, dtype=T_gt.dtype, device=T_gt.device)
    return Pose.from_Rt(euler_to_matrix(euler) @ T_gt.R, T_gt.t + dt)
