"""Resolving object symmetries: the symmetric twin of a pose that is closest to a reference."""

from __future__ import annotations

import torch
from torch import Tensor

from .pose import Pose

__all__ = ["closest_symmetric_pose"]


def closest_symmetric_pose(T_gt: Pose, T_ref: Pose, symmetries: Tensor, valid: Tensor, points: Tensor) -> Pose:
    """`T_gt @ S_s` for the symmetry `S_s` that brings the model points closest to their place under `T_ref`.

    For a symmetric object every `T_gt @ S_s` is a correct pose; a local refiner (and the
    ground-truth field it is trained on) must aim for the one nearest its current estimate.

    Args:
        T_gt, T_ref: poses, batch B.
        symmetries: `B x S x 4 x 4` model-frame symmetry transformations (the identity among them).
        valid: `B x S` bool, padding marked False.
        points: `B x M x 3` model points, the distance is their mean displacement.
    Returns:
        the resolved ground truth, batch B.
    """
    candidates = T_gt.matrix()[:, None] @ symmetries.to(T_gt.dtype)  # B x S x 4 x 4
    R, t = candidates[..., :3, :3], candidates[..., :3, 3]
    moved = torch.einsum("bsij,bmj->bsmi", R, points.to(T_gt.dtype)) + t[:, :, None]  # B x S x M x 3
    cost = (moved - T_ref.transform(points.to(T_gt.dtype))[:, None]).norm(dim=-1).mean(-1)  # B x S
    best = torch.where(valid, cost, torch.inf).argmin(-1)  # B
    return Pose.from_4x4(candidates[torch.arange(len(best), device=best.device), best])
