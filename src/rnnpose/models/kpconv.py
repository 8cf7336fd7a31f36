"""Rigid KPConv (Thomas et al., "KPConv: Flexible and Deformable Convolution for Point Clouds",
ICCV 2019) in plain PyTorch: deterministic kernel points, the convolution layer, and the
unary / simple / ResNet-bottleneck blocks built from it.

A KPConv output at query x is  g(x) = 1/|N_x| sum_{y in N_x} sum_k h(y - x, x_k) W_k f(y)  with the
linear influence  h = max(0, 1 - ||y - x - x_k|| / sigma)  (KPConv Eq. 3); the 1/|N_x| density
normalisation follows the public KPConv-PyTorch code. Features are laid out B x N x C throughout.
"""

from __future__ import annotations

import functools
import math
from enum import Enum

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from rnnpose.models.point_ops import gather_features, gather_points, max_pool, radius_neighbors

LEAKY_SLOPE = 0.1  # KPConv's leaky ReLU slope


@functools.lru_cache(maxsize=None)
def _unit_kernel_points(num_points: int) -> Tensor:
    """Centre + (K-1) points on the unit sphere spread by repulsion: K x 3 float64.

    Starts from a Fibonacci lattice and runs projected gradient descent on the Coulomb energy
    sum 1/||p_i - p_j||; there is no randomness, so every run gives the same kernel.
    """
    centre = torch.zeros(1, 3, dtype=torch.float64)
    m = num_points - 1
    if m == 0:
        return centre
    i = torch.arange(m, dtype=torch.float64) + 0.5
    z = 1.0 - 2.0 * i / m
    r = torch.sqrt(1.0 - z**2)
    phi = math.pi * (1.0 + math.sqrt(5.0)) * i
    p = torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], dim=-1)  # m x 3
    for it in range(400):
        diff = p[:, None] - p[None]  # m x m x 3
        dist = diff.norm(dim=-1) + torch.eye(m, dtype=torch.float64)
        force = (diff / dist[..., None] ** 3).sum(dim=1)  # m x 3, minus the energy gradient
        force = force - (force * p).sum(-1, keepdim=True) * p  # tangent to the sphere
        step = 0.5 / (m * (1.0 + it / 100.0))
        p = p + step * force
        p = p / p.norm(dim=-1, keepdim=True)
    return torch.cat([centre, p], dim=0)


def kernel_points(num_points: int, radius: float, shell_ratio: float = 0.66) -> Tensor:
    """Rigid KPConv kernel: the centre and K-1 points on a sphere of radius shell_ratio * radius.

    shell_ratio = 0.66 is the KPConv-PyTorch default (kernel points well inside the neighbourhood).
    Returns K x 3 float32.
    """
    assert num_points >= 1
    return (_unit_kernel_points(num_points) * (shell_ratio * radius)).float()


class NormKind(str, Enum):
    """Normalisation over points of B x C x N features."""

    BATCH = "batch"  # the paper code (momentum 0.02); depends on the batch composition
    GROUP = "group"  # per sample, identical in train and eval
    NONE = "none"


class PointNorm(nn.Module):
    """Batch / group norm over the points of B x N x C features."""

    def __init__(self, channels: int, kind: NormKind | str = NormKind.GROUP, max_groups: int = 32) -> None:
        super().__init__()
        kind = NormKind(kind)
        if kind is NormKind.BATCH:
            self.norm: nn.Module = nn.BatchNorm1d(channels, momentum=0.02)
        elif kind is NormKind.GROUP:
            groups = max(g for g in range(1, min(max_groups, channels) + 1) if channels % g == 0)
            self.norm = nn.GroupNorm(groups, channels)
        else:
            self.norm = nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        """x: B x N x C -> B x N x C."""
        return self.norm(x.transpose(1, 2)).transpose(1, 2)  # via B x C x N


class KPConv(nn.Module):
    """Rigid kernel point convolution with linear influence (KPConv Eq. 3).

    Args:
        in_dim, out_dim: feature channels.
        radius: neighbourhood radius (point units).
        sigma: influence distance of each kernel point; default 0.8 * radius (the RNNPose code's
            KP_extent / conv_radius = 2.0 / 2.5).
        num_kernel_points: K (15 in KPConv and RNNPose).
        shell_ratio: kernel points lie on a sphere of radius shell_ratio * radius around the centre.
        max_neighbors: neighbourhood width used when `forward` is not given neighbours.
    """

    def __init__(
        self,
        *,
        in_dim: int,
        out_dim: int,
        radius: float,
        sigma: float | None = None,
        num_kernel_points: int = 15,
        shell_ratio: float = 0.66,
        max_neighbors: int = 32,
    ) -> None:
        super().__init__()
        self.in_dim, self.out_dim = in_dim, out_dim
        self.radius = float(radius)
        self.sigma = float(sigma) if sigma is not None else 0.8 * self.radius
        self.max_neighbors = max_neighbors
        self.register_buffer("kernel_points", kernel_points(num_kernel_points, self.radius, shell_ratio))
        self.weight = nn.Parameter(torch.empty(num_kernel_points, in_dim, out_dim))
        bound = math.sqrt(3.0 / in_dim)  # unit-variance outputs for unit-variance inputs
        nn.init.uniform_(self.weight, -bound, bound)

    def forward(
        self, query_points: Tensor, support_points: Tensor, features: Tensor, neighbors: Tensor | None = None,
        influence: Tensor | None = None,
    ) -> Tensor:
        """
        Args:
            query_points: B x M x 3.
            support_points: B x N x 3.
            features: B x N x C_in, features of the supports.
            neighbors: B x M x k indices into the supports (N = shadow); computed from `radius` if None.
            influence: `kernel_influence` of these points and neighbours for this layer's kernel
                (geometry only: it can be computed once per point cloud); computed if None.
        Returns:
            B x M x C_out.
        """
        batch, num_supports, _ = support_points.shape
        assert features.shape == (batch, num_supports, self.in_dim), (
            f"features must be {batch} x {num_supports} x {self.in_dim}, got {tuple(features.shape)}"
        )
        if neighbors is None:
            neighbors = radius_neighbors(query_points, support_points, self.radius, self.max_neighbors)
        assert neighbors.shape[:2] == query_points.shape[:2]
        if influence is None:
            influence = kernel_influence(query_points, support_points, neighbors, self.kernel_points, self.sigma)
        neighbor_feats = gather_features(features, neighbors)  # B x M x k x C_in
        weighted = torch.einsum("bmnk,bmnc->bmkc", influence.to(neighbor_feats.dtype), neighbor_feats)  # B x M x K x C_in
        out = torch.einsum("bmkc,kcd->bmd", weighted, self.weight.to(weighted.dtype))  # B x M x C_out
        count = (neighbors < num_supports).sum(-1, keepdim=True).clamp_min(1).to(out.dtype)  # B x M x 1
        return out / count


def kernel_influence(query_points: Tensor, support_points: Tensor, neighbors: Tensor, kernel_points: Tensor,
                     sigma: float) -> Tensor:
    """The linear influence `h = max(0, 1 - ||y - x - x_k|| / sigma)` of each neighbour y of each query
    x on each kernel point x_k (KPConv Eq. 3): B x M x k x K, zero for shadow neighbours (index N).

    It depends on the geometry alone (points, neighbourhoods, the rigid kernel), not on the weights.
    """
    valid = neighbors < support_points.shape[1]  # B x M x k
    rel = gather_points(support_points, neighbors) - query_points[:, :, None]  # B x M x k x 3
    kp = kernel_points.to(rel.dtype)  # K x 3
    # ||rel - x_k||^2 expanded, so no B x M x k x K x 3 tensor is formed
    sq = (rel**2).sum(-1, keepdim=True) - 2.0 * rel @ kp.T + (kp**2).sum(-1)  # B x M x k x K
    # clamp keeps the gradient finite where a neighbour sits exactly on a kernel point
    dist = torch.sqrt(sq.clamp_min(1e-12))
    return F.relu(1.0 - dist / sigma) * valid[..., None]


class UnaryBlock(nn.Module):
    """Point-wise linear layer, norm and (optionally) leaky ReLU: B x N x C_in -> B x N x C_out."""

    def __init__(
        self, *, in_dim: int, out_dim: int, norm: NormKind | str = NormKind.GROUP, activation: bool = True
    ) -> None:
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim, bias=NormKind(norm) is NormKind.NONE)
        self.norm = PointNorm(out_dim, norm)
        self.activation = activation

    def forward(self, x: Tensor) -> Tensor:
        x = self.norm(self.linear(x))
        return F.leaky_relu(x, LEAKY_SLOPE) if self.activation else x


class SimpleBlock(nn.Module):
    """KPConv, norm, leaky ReLU (KPConv's first layer)."""

    def __init__(
        self,
        *,
        in_dim: int,
        out_dim: int,
        radius: float,
        sigma: float | None = None,
        num_kernel_points: int = 15,
        norm: NormKind | str = NormKind.GROUP,
    ) -> None:
        super().__init__()
        self.conv = KPConv(
            in_dim=in_dim, out_dim=out_dim, radius=radius, sigma=sigma, num_kernel_points=num_kernel_points
        )
        self.norm = PointNorm(out_dim, norm)

    def forward(self, features: Tensor, query_points: Tensor, support_points: Tensor, neighbors: Tensor,
                influence: Tensor | None = None) -> Tensor:
        """features B x N x C_in (on the supports) -> B x M x C_out (on the queries)."""
        x = self.conv(query_points, support_points, features, neighbors, influence)
        return F.leaky_relu(self.norm(x), LEAKY_SLOPE)


class ResnetBlock(nn.Module):
    """KPConv ResNet bottleneck: unary (C_out/4) - KPConv - unary (C_out) plus a shortcut.

    Strided blocks (queries = subsampled points) max-pool the shortcut over the same
    neighbourhoods, as in KPConv-PyTorch.
    """

    def __init__(
        self,
        *,
        in_dim: int,
        out_dim: int,
        radius: float,
        sigma: float | None = None,
        num_kernel_points: int = 15,
        norm: NormKind | str = NormKind.GROUP,
        strided: bool = False,
    ) -> None:
        super().__init__()
        mid = max(out_dim // 4, 1)
        self.strided = strided
        self.unary_in = UnaryBlock(in_dim=in_dim, out_dim=mid, norm=norm)
        self.conv = SimpleBlock(
            in_dim=mid, out_dim=mid, radius=radius, sigma=sigma, num_kernel_points=num_kernel_points, norm=norm
        )
        self.unary_out = UnaryBlock(in_dim=mid, out_dim=out_dim, norm=norm, activation=False)
        self.shortcut: nn.Module = (
            UnaryBlock(in_dim=in_dim, out_dim=out_dim, norm=norm, activation=False)
            if in_dim != out_dim
            else nn.Identity()
        )

    def forward(self, features: Tensor, query_points: Tensor, support_points: Tensor, neighbors: Tensor,
                influence: Tensor | None = None) -> Tensor:
        """features B x N x C_in (on the supports), neighbors B x M x k -> B x M x C_out."""
        x = self.unary_in(features)
        x = self.conv(x, query_points, support_points, neighbors, influence)
        x = self.unary_out(x)
        shortcut = max_pool(features, neighbors) if self.strided else features
        return F.leaky_relu(x + self.shortcut(shortcut), LEAKY_SLOPE)
