"""k nearest neighbours of batched point sets (no gradient: indices and distances only).

On the CPU a KD-tree per sample (scipy) answers in O(M log N); on a GPU the brute-force
distance matrix (chunked) is faster. Both return the same neighbours (ties aside).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

_MAX_ELEMENTS = 1 << 22  # distances per chunk of the brute-force search


@torch.no_grad()
def knn(queries: Tensor, points: Tensor, k: int = 1, valid: Tensor | None = None, method: str = "auto") -> Tensor:
    """Indices of the `k` points nearest each query: `B x M x 3`, `B x N x 3` -> `B x M x k` (into N).

    `valid` (`B x M` bool) marks the queries to answer; the others get index 0. `method`: `kdtree`,
    `brute`, or `auto` (the KD-tree on the CPU, brute force elsewhere).
    """
    if method not in ("auto", "kdtree", "brute"):
        raise ValueError(f"method must be auto, kdtree or brute, got {method!r}")
    B, M, _ = queries.shape
    k = min(k, points.shape[1])
    if method == "kdtree" or (method == "auto" and queries.device.type == "cpu"):
        queries, points, valid = queries.cpu(), points.cpu(), None if valid is None else valid.cpu()
        out = np.zeros((B, M, k), dtype=np.int64)
        q_all, p_all = queries.detach().double().numpy(), points.detach().double().numpy()
        for b in range(B):
            rows = np.arange(M) if valid is None else valid[b].numpy().nonzero()[0]
            if len(rows):
                _, idx = cKDTree(p_all[b]).query(q_all[b, rows], k=k)
                out[b, rows] = idx.reshape(len(rows), k)
        return torch.from_numpy(out).to(points.device)
    chunk = max(1, _MAX_ELEMENTS // max(B * points.shape[1], 1))
    points_sq = (points * points).sum(-1)[:, None]  # B x 1 x N
    index = []
    for start in range(0, M, chunk):
        # |p|^2 - 2 q.p ranks the points like |q - p|^2 (|q|^2 is constant per query)
        score = torch.baddbmm(points_sq, queries[:, start:start + chunk], points.transpose(1, 2), alpha=-2)
        index.append(score.topk(k, dim=-1, largest=False).indices)  # B x m x k
    index = torch.cat(index, dim=1) if index else queries.new_zeros(B, 0, k, dtype=torch.long)
    return index if valid is None else torch.where(valid[..., None], index, 0)
