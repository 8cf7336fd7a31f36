"""Feature rendering: per-pixel features from per-point features of the visible surface.

The reference render's depth gives each foreground pixel a 3D point `X_ref`
(camera frame); `T_m2c^-1` moves it into the model frame, where the per-point features (3D
context, 3D descriptors) are interpolated from the k nearest model points with inverse-distance
weights. Only the features carry gradient; geometry and therefore the weights do not.
"""

from __future__ import annotations

import torch
from torch import Tensor

from rnnpose.geometry.nearest import knn


def _matrix(T_m2c) -> Tensor:
    return T_m2c.matrix() if hasattr(T_m2c, "matrix") else T_m2c  # accepts a geometry Pose too


@torch.no_grad()
def knn_weights(queries: Tensor, points: Tensor, valid: Tensor, k: int = 3, eps: float = 1e-8) -> tuple[Tensor, Tensor]:
    """k nearest points of each valid query and their normalised inverse-distance weights.

    queries: B x M x 3, points: B x N x 3, valid: B x M bool.
    Returns (index B x M x k into N, weights B x M x k summing to 1; 0 where not valid).
    """
    B, M, _ = queries.shape
    k = min(k, points.shape[1])
    queries = torch.where(valid[..., None], queries, torch.zeros_like(queries))  # no NaN from holes
    index = knn(queries, points, k, valid).to(queries.device)  # B x M x k
    neighbours = torch.gather(points, 1, index.flatten(1)[..., None].expand(-1, -1, 3))
    dist = (neighbours.view(B, M, k, 3) - queries[:, :, None]).norm(dim=-1)  # B x M x k
    weights = 1.0 / (dist + eps)
    weights = weights / weights.sum(dim=-1, keepdim=True)
    return index, torch.where(valid[..., None], weights, torch.zeros_like(weights))


def render_features(point_feats: Tensor, points_model: Tensor, X_ref: Tensor, valid: Tensor,
                    T_m2c, k: int = 3, eps: float = 1e-8) -> Tensor:
    """Per-pixel features interpolated from per-point features at the visible surface points.

    point_feats: B x N x C (differentiable); points_model: B x N x 3 (model frame, metres);
    X_ref: B x H x W x 3 pixel points in the camera frame (from the rendered depth);
    valid: B x H x W bool (foreground); T_m2c: B x 4 x 4 (or a `Pose`);
    k: neighbours; eps: metres added to the distances (a pixel on a point takes its feature).
    Returns B x C x H x W, zeros where not valid.

    Only valid pixels are searched: each sample's valid pixels are sorted to the front, so the
    search runs over the largest foreground of the batch, not over all H x W pixels.
    """
    B, N, C = point_feats.shape
    H, W = valid.shape[-2:]
    T = _matrix(T_m2c)
    assert points_model.shape == (B, N, 3), f"points_model {tuple(points_model.shape)}, feats {(B, N, C)}"
    assert X_ref.shape == (B, H, W, 3) and valid.shape == (B, H, W), f"{X_ref.shape}, {valid.shape}"
    assert T.shape == (B, 4, 4), f"T_m2c {tuple(T.shape)}"
    with torch.no_grad():
        R, t = T[:, :3, :3].to(X_ref.dtype), T[:, :3, 3].to(X_ref.dtype)
        X_model = torch.einsum("bji,bpj->bpi", R, X_ref.reshape(B, H * W, 3) - t[:, None])  # R^T (X - t)
        flat_valid = valid.reshape(B, H * W)
        order = torch.argsort((~flat_valid).to(torch.uint8), dim=1, stable=True)  # valid first
        M = int(flat_valid.sum(dim=1).max())
        order = order[:, :M]  # B x M pixel indices
        index, weights = knn_weights(
            torch.gather(X_model, 1, order[..., None].expand(-1, -1, 3)),
            points_model.detach().to(X_model.dtype), torch.gather(flat_valid, 1, order), k=k, eps=eps)
    weights = weights.to(point_feats.dtype)
    feats = point_feats.new_zeros(B, M, C)
    for j in range(index.shape[-1]):  # per neighbour, to never hold B x M x k x C
        neighbour = torch.gather(point_feats, 1, index[..., j, None].expand(-1, -1, C))  # B x M x C
        feats = feats + weights[..., j, None] * neighbour
    out = point_feats.new_zeros(B, H * W, C).scatter(1, order[..., None].expand(-1, -1, C), feats)
    return out.transpose(1, 2).reshape(B, C, H, W)
