"""Initial-pose perturbation: Euler-angle Gaussian rotation noise and per-axis translation noise.

The two reference settings: ``DEEPIM_TRAIN`` (training, Euler N(0, 15 deg) per axis,
t_xy N(0, 1 cm), t_z N(0, 5 cm), total angle <= 45 deg, rejection-sampled) and ``PAPER_ROBUST``
(the robustness study, Euler N(0, 10 deg), t_xy N(0, 3 cm), t_z N(0, 15 cm), no limit).

Real coarse estimators err in a heavy-tailed way, most poses a little and some a lot, in rotation
and translation together: ``scale_log_sigma`` multiplies all of a sample's sigmas by one
log-normal factor (a Gaussian scale mixture). ``LMO_COARSE`` is fitted that way to the coarse
poses of the LM-O sample (`scripts/fit_pose_noise.py`). ``NoiseMixture`` draws each sample's
noise from one of several models, e.g. the real-looking one and DeepIM's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from .pose import Pose
from .se3 import euler_to_matrix, rotation_angle

__all__ = ["PoseNoise", "NoiseMixture", "DEEPIM_TRAIN", "PAPER_ROBUST", "LMO_COARSE", "sample_pose_noise",
           "perturb_pose"]


@dataclass(frozen=True)
class PoseNoise:
    """Noise model. ``rot_sigma_deg`` per Euler axis (xyz, extrinsic), ``trans_sigma_m`` (x, y, z) in
    the camera frame, ``max_angle_deg``: reject and resample rotations whose total angle exceeds it;
    ``scale_log_sigma``: each sample's sigmas are multiplied by ``exp(scale_log_sigma * N(0, 1))``
    (0: plain Gaussian noise)."""

    rot_sigma_deg: float
    trans_sigma_m: tuple[float, float, float]
    max_angle_deg: float | None = None
    scale_log_sigma: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "trans_sigma_m", tuple(float(s) for s in self.trans_sigma_m))
        if self.rot_sigma_deg < 0 or len(self.trans_sigma_m) != 3 or min(self.trans_sigma_m) < 0:
            raise ValueError(f"noise sigmas must be non-negative with 3 translation axes, got {self}")
        if self.max_angle_deg is not None and self.max_angle_deg <= 0:
            raise ValueError(f"max_angle_deg must be positive or None, got {self.max_angle_deg}")
        if self.scale_log_sigma < 0:
            raise ValueError(f"scale_log_sigma must be >= 0, got {self.scale_log_sigma}")

    def scaled(self, factor: float) -> "PoseNoise":
        """The same noise with every sigma and the angle limit multiplied by `factor` (> 0), e.g. for
        a curriculum that starts with small initial-pose errors."""
        if not factor > 0:
            raise ValueError(f"a noise scale must be positive, got {factor}")
        limit = None if self.max_angle_deg is None else self.max_angle_deg * factor
        return PoseNoise(self.rot_sigma_deg * factor, tuple(s * factor for s in self.trans_sigma_m), limit,
                         self.scale_log_sigma)


@dataclass(frozen=True)
class NoiseMixture:
    """Each sample's noise drawn from one of ``components``, chosen with probabilities ``weights``
    (normalised)."""

    components: tuple[PoseNoise, ...]
    weights: tuple[float, ...]

    def __post_init__(self):
        object.__setattr__(self, "components", tuple(self.components))
        object.__setattr__(self, "weights", tuple(float(w) for w in self.weights))
        if not self.components or len(self.components) != len(self.weights):
            raise ValueError(f"a noise mixture needs one weight per component, got {len(self.components)} "
                             f"components and {len(self.weights)} weights")
        if min(self.weights) < 0 or sum(self.weights) <= 0:
            raise ValueError(f"mixture weights must be non-negative with a positive sum, got {self.weights}")
        if not all(isinstance(c, PoseNoise) for c in self.components):
            raise TypeError("the components of a NoiseMixture must be PoseNoise models")

    def scaled(self, factor: float) -> "NoiseMixture":
        return NoiseMixture(tuple(c.scaled(factor) for c in self.components), self.weights)


DEEPIM_TRAIN = PoseNoise(15.0, (0.01, 0.01, 0.05), 45.0)
PAPER_ROBUST = PoseNoise(10.0, (0.03, 0.03, 0.15), None)
# Fitted to the coarse poses of the LM-O sample (`scripts/fit_pose_noise.py`): median errors
# about 5 deg, 6 mm lateral, 16 mm in depth, with their heavy tail (90 %: 13 deg, 17 mm, 56 mm).
LMO_COARSE = PoseNoise(3.5, (0.0054, 0.0054, 0.026), 45.0, 0.6)

_MAX_ROUNDS = 100  # rejection rounds; the acceptance rate is > 0.9 for DEEPIM_TRAIN


def sample_pose_noise(
    batch_shape: Sequence[int],
    noise: PoseNoise | NoiseMixture,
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
    if isinstance(noise, NoiseMixture):
        euler, dt = _sample_mixture(n, noise, generator, gen_device)
    else:
        euler, dt = _sample_gaussian(n, noise, generator, gen_device)
    to = dict(dtype=dtype, device=device if device is not None else gen_device)
    return euler.reshape(shape + (3,)).to(**to), dt.reshape(shape + (3,)).to(**to)


def _sample_gaussian(n: int, noise: PoseNoise, generator, device) -> tuple[Tensor, Tensor]:
    """n x 3 Euler angles and n x 3 translations of one `PoseNoise`."""
    def randn(*shape: int) -> Tensor:
        return torch.randn(*shape, generator=generator, dtype=torch.float64, device=device)

    sigma_r = math.radians(noise.rot_sigma_deg)
    sigma_t = torch.tensor(noise.trans_sigma_m, dtype=torch.float64, device=device)
    euler = randn(n, 3) * sigma_r
    scale = torch.exp(noise.scale_log_sigma * randn(n, 1)) if noise.scale_log_sigma > 0 else None
    if scale is not None:
        euler = euler * scale
    if noise.max_angle_deg is not None:
        limit = math.radians(noise.max_angle_deg)
        for _ in range(_MAX_ROUNDS):
            bad = rotation_angle(euler_to_matrix(euler)) > limit
            k = int(bad.sum())
            if k == 0:
                break
            euler[bad] = randn(k, 3) * sigma_r * (1.0 if scale is None else scale[bad])
        else:
            raise RuntimeError(
                f"rejection sampling did not reach max_angle_deg={noise.max_angle_deg} in {_MAX_ROUNDS} rounds"
            )
    dt = randn(n, 3) * sigma_t
    return euler, dt if scale is None else dt * scale


def _sample_mixture(n: int, noise: NoiseMixture, generator, device) -> tuple[Tensor, Tensor]:
    weights = torch.tensor(noise.weights, dtype=torch.float64, device=device)
    choice = torch.multinomial(weights, n, replacement=True, generator=generator)
    euler = torch.zeros(n, 3, dtype=torch.float64, device=device)
    dt = torch.zeros_like(euler)
    for i, component in enumerate(noise.components):
        rows = (choice == i).nonzero()[:, 0]
        if len(rows):
            euler[rows], dt[rows] = _sample_gaussian(len(rows), component, generator, device)
    return euler, dt


def perturb_pose(T_gt: Pose, noise: PoseNoise | NoiseMixture, generator: torch.Generator | None = None) -> Pose:
    """``T_init``: rotate about the object centre in the camera frame and shift it.

    ``R_init = R_noise @ R_gt``, ``t_init = t_gt + dt`` with ``R_noise = euler_to_matrix(euler)``.
    """
    euler, dt = sample_pose_noise(T_gt.shape, noise, generator, dtype=T_gt.dtype, device=T_gt.device)
    return Pose.from_Rt(euler_to_matrix(euler) @ T_gt.R, T_gt.t + dt)
