"""Batched point-cloud operations for KPConv: radius neighbourhoods, farthest point sampling,
neighbourhood max-pooling and nearest upsampling.

All functions work on B point clouds of equal size (B x N x 3), in plain PyTorch, and return
integer indices that carry no gradient. Neighbourhoods have a fixed width k and are padded with
the *shadow index* N (one past the last support point), as in KPConv (Thomas et al., ICCV 2019);
`gather_points` / `gather_features` append a shadow row so the padded entries read a sentinel.
"""

from __future__ import annotations

import torch
from torch import Tensor

# Queries are processed in chunks so that the B x chunk x N distance matrix stays small.
_QUERY_CHUNK = 4096


def radius_neighbors(queries: Tensor, supports: Tensor, radius: float, max_neighbors: int) -> Tensor:
    """Indices of the (at most) `max_neighbors` nearest supports within `radius` of each query.

    Args:
        queries: B x M x 3.
        supports: B x N x 3.
        radius: neighbourhood radius (same unit as the points); a support at distance < radius counts.
        max_neighbors: fixed neighbourhood width k (capped at N).
    Returns:
        B x M x k int64, sorted by increasing distance; entries without a neighbour hold N (shadow).
    """
    assert queries.dim() == 3 and queries.shape[-1] == 3, f"queries must be B x M x 3, got {tuple(queries.shape)}"
    assert supports.dim() == 3 and supports.shape[-1] == 3, f"supports must be B x N x 3, got {tuple(supports.shape)}"
    assert queries.shape[0] == supports.shape[0], "queries and supports need the same batch size"
    assert max_neighbors >= 1 and radius > 0
    num_supports = supports.shape[1]
    k = min(max_neighbors, num_supports)
    out = []
    with torch.no_grad():
        for q in torch.split(queries.detach(), _QUERY_CHUNK, dim=1):
            dist = torch.cdist(q, supports.detach())  # B x m x N
            d_k, idx = torch.topk(dist, k, dim=-1, largest=False, sorted=True)  # B x m x k
            out.append(torch.where(d_k < radius, idx, torch.full_like(idx, num_supports)))
    return torch.cat(out, dim=1)


def farthest_point_sample(points: Tensor, num_samples: int) -> Tensor:
    """Deterministic farthest point sampling.

    Starts from the point farthest from the centroid (not a random one, so the result depends only
    on the geometry), then repeatedly adds the point farthest from the selected set.

    Args:
        points: B x N x 3.
        num_samples: S <= N.
    Returns:
        B x S int64 indices into the N points.
    """
    assert points.dim() == 3 and points.shape[-1] == 3, f"points must be B x N x 3, got {tuple(points.shape)}"
    batch, num_points, _ = points.shape
    assert 1 <= num_samples <= num_points, f"cannot sample {num_samples} of {num_points} points"
    with torch.no_grad():
        p = points.detach()
        centroid = p.mean(dim=1, keepdim=True)  # B x 1 x 3
        farthest = ((p - centroid) ** 2).sum(-1).argmax(dim=1)  # B
        min_sq = torch.full((batch, num_points), float("inf"), dtype=p.dtype, device=p.device)
        idx = torch.empty(batch, num_samples, dtype=torch.long, device=p.device)
        rows = torch.arange(batch, device=p.device)
        for i in range(num_samples):
            idx[:, i] = farthest
            sq = ((p - p[rows, farthest][:, None]) ** 2).sum(-1)  # B x N
            min_sq = torch.minimum(min_sq, sq)
            farthest = min_sq.argmax(dim=1)
    return idx


def nearest_neighbor(queries: Tensor, supports: Tensor) -> Tensor:
    """Index of the nearest support for each query: B x M x 3, B x N x 3 -> B x M int64."""
    return radius_neighbors(queries, supports, float("inf"), 1)[..., 0]


def index_points(values: Tensor, idx: Tensor) -> Tensor:
    """Batched gather along the point axis: values B x N x C, idx B x ... -> B x ... x C."""
    batch, _, channels = values.shape
    flat = idx.reshape(batch, -1)  # B x (prod ...)
    out = torch.gather(values, 1, flat[..., None].expand(-1, -1, channels))  # B x (prod ...) x C
    return out.reshape(*idx.shape, channels)


def gather_features(features: Tensor, neighbors: Tensor, fill: float = 0.0) -> Tensor:
    """Neighbour features with the shadow index reading `fill`.

    Args:
        features: B x N x C.
        neighbors: B x M x k, values in [0, N] (N = shadow).
    Returns:
        B x M x k x C.
    """
    shadow = features.new_full((features.shape[0], 1, features.shape[2]), fill)
    return index_points(torch.cat([features, shadow], dim=1), neighbors)  # B x M x k x C


def gather_points(points: Tensor, neighbors: Tensor) -> Tensor:
    """Neighbour coordinates with the shadow index placed far away (its KPConv influence is zero).

    Args:
        points: B x N x 3.
        neighbors: B x M x k, values in [0, N].
    Returns:
        B x M x k x 3.
    """
    return gather_features(points, neighbors, fill=1e6)


def max_pool(features: Tensor, neighbors: Tensor) -> Tensor:
    """Max over each neighbourhood (KPConv's strided shortcut): B x N x C, B x M x k -> B x M x C.

    A query without any valid neighbour gets zeros.
    """
    valid = neighbors < features.shape[1]  # B x M x k
    gathered = gather_features(features, neighbors)  # B x M x k x C
    gathered = gathered.masked_fill(~valid[..., None], float("-inf"))
    pooled = gathered.max(dim=2).values  # B x M x C
    return torch.where(valid.any(dim=2, keepdim=True), pooled, torch.zeros_like(pooled))


def nearest_upsample(features: Tensor, upsample_idx: Tensor) -> Tensor:
    """Copy each fine point the features of its nearest coarse point: B x M x C, B x N -> B x N x C."""
    return index_points(features, upsample_idx)
