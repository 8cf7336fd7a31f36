"""Pose-induced correspondence fields (paper Eq. 1).

The field lives on the reference (rendered) pixel grid and holds absolute pixel coordinates
in the target image: ``C(x) = pi(T_delta pi^-1(x, z(x)))``; the flow is ``C(x) - x``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

if TYPE_CHECKING:
    from .camera import Camera
    from .pose import Pose

__all__ = ["pixel_grid", "pose_induced_field", "ground_truth_flow", "field_to_flow", "flow_to_field"]


def pixel_grid(H: int, W: int, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
    """``H x W x 2`` pixel-centre coordinates ``(x, y)``; the top-left pixel is (0, 0)."""
    ys, xs = torch.meshgrid(
        torch.arange(H, dtype=dtype, device=device), torch.arange(W, dtype=dtype, device=device), indexing="ij"
    )
    return torch.stack([xs, ys], -1)


def radial_unit_field(mask: Tensor, dtype: torch.dtype = torch.float32) -> Tensor:
    """``(x - c) / R`` at every pixel, ``B x 2 x S x S``, of a silhouette ``mask`` (``B x S x S`` or
    ``B x 1 x S x S``): ``c`` its centroid, ``R`` its equivalent radius ``sqrt(area / pi)``. ``b`` times
    it is a pure scale change of ``b`` pixels at that radius, outward (what a depth error of the
    rendered pose does to the flow)."""
    weight = mask.reshape(mask.shape[0], 1, *mask.shape[-2:]).to(dtype)
    grid = pixel_grid(*mask.shape[-2:], dtype=dtype, device=mask.device).permute(2, 0, 1)  # 2 x S x S
    area = weight.sum((2, 3), keepdim=True).clamp_min(1)  # B x 1 x 1 x 1
    centre = (grid * weight).sum((2, 3), keepdim=True) / area  # B x 2 x 1 x 1
    return (grid - centre) / torch.sqrt(area / torch.pi)


def pose_induced_field(
    depth: Tensor,
    camera: "Camera",
    T_delta: "Pose",
    camera_target: "Camera | None" = None,
    require_inside: bool = False,
) -> tuple[Tensor, Tensor]:
    """Eq. 1: correspondence field of the reference depth under the relative pose.

    Args:
        depth: ``B x H x W`` reference depth (metres, 0 = background).
        camera: reference camera, batch shape ``B`` (or unbatched).
        T_delta: reference camera to target camera, batch shape ``B`` (or unbatched).
        camera_target: target camera; defaults to ``camera`` (shared crop intrinsics).
        require_inside: also mark invalid where ``C(x)`` falls outside the target image.
    Returns:
        ``corr B x H x W x 2`` absolute target pixel coordinates and ``valid B x H x W``
        (reference depth > 0 and the moved point in front of the target camera).
    """
    if depth.ndim < 2:
        raise ValueError(f"depth must be ... x H x W, got shape {tuple(depth.shape)}")
    H, W = depth.shape[-2:]
    cam_t = camera if camera_target is None else camera_target
    X_ref, valid = camera.unproject_depth(depth)  # B x H x W x 3
    p = T_delta.transform(X_ref.flatten(-3, -2))  # B x HW x 3
    corr, inside = cam_t.project(p)
    valid = valid & (p[..., 2] > cam_t.eps).unflatten(-1, (H, W))
    if require_inside:
        valid = valid & inside.unflatten(-1, (H, W))
    return corr.unflatten(-2, (H, W)), valid


def ground_truth_flow(depth_ref: Tensor, camera: "Camera", T_ref: "Pose", T_gt: "Pose") -> tuple[Tensor, Tensor]:
    """The field of Eq. 1 under the true pose, as a flow: ``flow_gt B x 2 x S x S`` and ``valid B x S x S``.

    ``pi(T_gt T_ref^-1 X_ref) - x`` at every reference pixel with depth (zero elsewhere): what
    the oracle feeds the solver and what L_corr supervises the estimated fields with.
    """
    corr, valid = pose_induced_field(depth_ref, camera, T_gt @ T_ref.inv())  # B x S x S x 2
    grid = pixel_grid(*depth_ref.shape[-2:], dtype=corr.dtype, device=corr.device)
    flow = torch.where(valid[..., None], corr - grid, 0).permute(0, 3, 1, 2)
    return flow, valid


def field_to_flow(corr: Tensor) -> Tensor:
    """``... x H x W x 2`` absolute coordinates -> flow ``corr - grid``."""
    H, W = corr.shape[-3:-1]
    return corr - pixel_grid(H, W, corr.dtype, corr.device)


def flow_to_field(flow: Tensor) -> Tensor:
    """``... x H x W x 2`` flow -> absolute coordinates ``grid + flow``."""
    H, W = flow.shape[-3:-1]
    return flow + pixel_grid(H, W, flow.dtype, flow.device)
