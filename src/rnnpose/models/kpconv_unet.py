"""KPConv U-Net (KP-FCNN of Thomas et al., ICCV 2019) over batched object point clouds, and a
wrapper that takes object points in metres and normalises them by the object size.

RNNPose (Xu et al., CVPR 2022, Sec. 3.1 and 3.2) runs two such networks on the CAD model points:
the 3D context encoder and the 3D descriptor branch. Levels are built by deterministic farthest
point sampling (each level keeps 1/subsample_ratio of the points) so that B clouds of equal size
stay batched, or, for clouds already in farthest-point order (`ObjectModel.points` are), by
taking prefixes, which is the same subsample at no cost; the radius doubles per level because a
surface sampled 4x more sparsely has twice the point spacing. The levels and neighbourhoods depend
on the points alone (`PointPyramid`; `pyramid_cache.PyramidCache` keeps them per object).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import torch
from torch import Tensor, nn

from rnnpose.models.kpconv import NormKind, ResnetBlock, SimpleBlock, UnaryBlock, kernel_influence, kernel_points
from rnnpose.models.point_ops import (
    farthest_point_sample,
    index_points,
    nearest_neighbor,
    nearest_upsample,
    radius_neighbors,
)


@dataclass(frozen=True)
class PointPyramid:
    """Subsampled levels and their neighbourhoods (indices only, no gradient).

    points[l]: B x N_l x 3.  neighbors[l]: B x N_l x k into level l.
    pools[l-1]: B x N_l x k into level l-1 (strided KPConv from l-1 to l), l >= 1.
    upsamples[l-1]: B x N_{l-1} into level l (nearest coarse point of each finer point), l >= 1.
    influences[l], pool_influences[l-1]: B x N_l x k x K kernel influences of those neighbourhoods for
    the KPConvs that use them (`kpconv.kernel_influence`; they too depend on the geometry only).
    """

    points: tuple[Tensor, ...]
    neighbors: tuple[Tensor, ...]
    pools: tuple[Tensor, ...]
    upsamples: tuple[Tensor, ...]
    influences: tuple[Tensor, ...]
    pool_influences: tuple[Tensor, ...]

    @staticmethod
    def cat(pyramids: Sequence["PointPyramid"]) -> "PointPyramid":
        """One batch from pyramids of clouds of equal size (indices are local to each cloud)."""
        def stack(field: str) -> tuple[Tensor, ...]:
            return tuple(torch.cat(level, dim=0) for level in zip(*(getattr(p, field) for p in pyramids), strict=True))
        return PointPyramid(*(stack(f.name) for f in fields(PointPyramid)))


class KPConvUNet(nn.Module):
    """KPConv encoder-decoder with skip connections: B x N x 3 points, B x N x C_in -> B x N x C_out.

    Encoder level 0: SimpleBlock + `blocks_per_level` ResnetBlocks at `first_radius`; level l >= 1: a
    strided ResnetBlock (pooling from level l-1) + `blocks_per_level` ResnetBlocks at
    first_radius * 2^l. Decoder: nearest upsampling, concatenation with the encoder features of
    that level, a UnaryBlock; then a linear head.

    Args:
        in_dim: input feature channels (1 for constant features).
        out_dim: output channels.
        widths: channels of each encoder level (its length is the number of levels).
        decoder_widths: channels of the decoder unary at levels 0..L-2; default widths[:-1].
        first_radius: KPConv radius at level 0 in point units (about 2.5x the point spacing).
        subsample_ratio: N_l = N_{l-1} // subsample_ratio.
        blocks_per_level: ResnetBlocks after the first block of each level, one int for all levels
            or one per level; KP-FCNN and the RNNPose code use (1, 2, 2, 2).
        num_kernel_points: K.
        max_neighbors: neighbourhood width k.
        sigma_ratio: kernel influence distance / radius.
        norm: "group" (default), "batch" (the paper code) or "none".
        subsampling: "fps" runs farthest point sampling per level; "prefix" keeps the first points,
            for clouds given in farthest-point order.
    """

    def __init__(
        self,
        *,
        in_dim: int,
        out_dim: int,
        widths: Sequence[int] = (128, 256, 512, 1024),
        decoder_widths: Sequence[int] | None = None,
        first_radius: float = 0.1,
        subsample_ratio: int = 4,
        blocks_per_level: int | Sequence[int] = 1,
        num_kernel_points: int = 15,
        max_neighbors: int = 32,
        sigma_ratio: float = 0.8,
        norm: NormKind | str = NormKind.GROUP,
        subsampling: str = "fps",
    ) -> None:
        super().__init__()
        if subsampling not in ("fps", "prefix"):
            raise ValueError(f"subsampling must be 'fps' or 'prefix', got {subsampling!r}")
        self.subsampling = subsampling
        widths = tuple(int(w) for w in widths)
        assert len(widths) >= 1, "need at least one level"
        decoder_widths = tuple(decoder_widths) if decoder_widths is not None else widths[:-1]
        if isinstance(blocks_per_level, int):
            blocks_per_level = (blocks_per_level,) * len(widths)
        assert len(blocks_per_level) == len(widths), "blocks_per_level needs one entry per level"
        assert len(decoder_widths) == len(widths) - 1, "decoder_widths needs one entry per level but the last"
        self.in_dim, self.out_dim = in_dim, out_dim
        self.num_levels = len(widths)
        self.radii = tuple(first_radius * 2.0**level for level in range(self.num_levels))
        self.sigmas = tuple(sigma_ratio * r for r in self.radii)
        self.num_kernel_points = num_kernel_points
        self.subsample_ratio = subsample_ratio
        self.max_neighbors = max_neighbors

        def conv_kw(level: int) -> dict:
            r = self.radii[level]
            return dict(radius=r, sigma=sigma_ratio * r, num_kernel_points=num_kernel_points, norm=norm)

        self.encoder = nn.ModuleList()
        for level, width in enumerate(widths):
            if level == 0:
                first: nn.Module = SimpleBlock(in_dim=in_dim, out_dim=width, **conv_kw(0))
            else:
                # the strided conv works on level l-1's neighbourhoods, hence its radius
                first = ResnetBlock(in_dim=widths[level - 1], out_dim=width, strided=True, **conv_kw(level - 1))
            rest = [ResnetBlock(in_dim=width, out_dim=width, **conv_kw(level)) for _ in range(blocks_per_level[level])]
            self.encoder.append(nn.ModuleList([first, *rest]))

        self.decoder = nn.ModuleList()
        coarse = widths[-1]
        for level in reversed(range(self.num_levels - 1)):
            self.decoder.append(UnaryBlock(in_dim=coarse + widths[level], out_dim=decoder_widths[level], norm=norm))
            coarse = decoder_widths[level]
        self.head = nn.Linear(coarse, out_dim)

    @property
    def pyramid_settings(self) -> tuple:
        """What `build_pyramid` depends on besides the points: equal settings, equal pyramids."""
        return (self.num_levels, self.radii, self.sigmas, self.num_kernel_points, self.subsample_ratio,
                self.subsampling, self.max_neighbors)

    def build_pyramid(self, points: Tensor) -> PointPyramid:
        """Levels and neighbourhoods for B x N x 3 points (deterministic; reusable across calls)."""
        levels = [points]
        for _ in range(1, self.num_levels):
            num = max(levels[-1].shape[1] // self.subsample_ratio, 1)
            if self.subsampling == "prefix":
                levels.append(levels[-1][:, :num])  # a prefix of a farthest-point order is one itself
            else:
                levels.append(index_points(levels[-1], farthest_point_sample(levels[-1], num)))  # B x N_l x 3
        neighbors = tuple(
            radius_neighbors(p, p, r, self.max_neighbors) for p, r in zip(levels, self.radii, strict=True)
        )
        pools = tuple(
            radius_neighbors(levels[l], levels[l - 1], self.radii[l - 1], self.max_neighbors)
            for l in range(1, self.num_levels)
        )
        upsamples = tuple(nearest_neighbor(levels[l - 1], levels[l]) for l in range(1, self.num_levels))

        def influence(query: Tensor, support: Tensor, neighbours: Tensor, level: int) -> Tensor:
            kernel = kernel_points(self.num_kernel_points, self.radii[level]).to(query.device)
            return kernel_influence(query, support, neighbours, kernel, self.sigmas[level])

        influences = tuple(influence(p, p, n, l) for l, (p, n) in enumerate(zip(levels, neighbors, strict=True)))
        pool_influences = tuple(influence(levels[l], levels[l - 1], pools[l - 1], l - 1)
                                for l in range(1, self.num_levels))
        return PointPyramid(tuple(levels), neighbors, pools, upsamples, influences, pool_influences)

    def forward(self, points: Tensor, features: Tensor, pyramid: PointPyramid | None = None) -> Tensor:
        """
        Args:
            points: B x N x 3 (normalised units; see `first_radius`).
            features: B x N x C_in.
            pyramid: from `build_pyramid(points)`; built here if None.
        Returns:
            B x N x C_out.
        """
        assert points.dim() == 3 and points.shape[-1] == 3, f"points must be B x N x 3, got {tuple(points.shape)}"
        assert features.shape == (*points.shape[:2], self.in_dim), (
            f"features must be B x N x {self.in_dim}, got {tuple(features.shape)}"
        )
        pyr = pyramid if pyramid is not None else self.build_pyramid(points)
        x = features
        skips = []
        for level, blocks in enumerate(self.encoder):
            p = pyr.points[level]
            if level == 0:
                x = blocks[0](x, p, p, pyr.neighbors[0], pyr.influences[0])
            else:
                skips.append(x)
                x = blocks[0](x, p, pyr.points[level - 1], pyr.pools[level - 1], pyr.pool_influences[level - 1])
            for block in blocks[1:]:
                x = block(x, p, p, pyr.neighbors[level], pyr.influences[level])
        for i, unary in enumerate(self.decoder):
            level = self.num_levels - 2 - i
            x = nearest_upsample(x, pyr.upsamples[level])  # B x N_level x C
            x = unary(torch.cat([x, skips[level]], dim=-1))
        return self.head(x)


def object_diameter(points: Tensor, chunk: int = 2048) -> Tensor:
    """Largest pairwise distance of each cloud: B x N x 3 -> B (chunked to bound memory)."""
    return torch.stack([torch.cdist(q, points).amax(dim=(1, 2)) for q in torch.split(points, chunk, dim=1)]).amax(0)


def normalize_object_points(points: Tensor, diameter: Tensor | None = None) -> Tensor:
    """Centre each cloud on its bounding-box centre and divide by the object diameter.

    Args:
        points: B x N x 3 in metres (model frame).
        diameter: B metres; computed from the points if None (pass the model's value to save time).
    Returns:
        B x N x 3, unitless, extent about 1.
    """
    centre = 0.5 * (points.amin(dim=1, keepdim=True) + points.amax(dim=1, keepdim=True))  # B x 1 x 3
    d = object_diameter(points) if diameter is None else torch.as_tensor(diameter).to(points)
    assert d.shape == points.shape[:1], f"diameter must have shape ({points.shape[0]},), got {tuple(d.shape)}"
    return (points - centre) / d[:, None, None]


class ObjectPointNet(KPConvUNet):
    """KPConv U-Net on object model points given in metres (normalised inside, so the network sees
    every object at unit size, as in the paper: "normalised by the object size").

    Arguments are those of `KPConvUNet`; `in_dim` defaults to 1 (constant features).
    """

    def __init__(self, *, out_dim: int, in_dim: int = 1, **kwargs) -> None:
        super().__init__(in_dim=in_dim, out_dim=out_dim, **kwargs)

    def build_object_pyramid(self, points: Tensor, diameter: Tensor | None = None) -> PointPyramid:
        """The pyramid `forward` builds for these points (B x N x 3 metres, diameters B)."""
        return self.build_pyramid(normalize_object_points(points, diameter))

    def forward(self, points: Tensor, features: Tensor | None = None, diameter: Tensor | None = None,
                pyramid: PointPyramid | None = None) -> Tensor:
        """
        Args:
            points: B x N x 3 metres.
            features: B x N x C_in (e.g. colours); ones if None.
            diameter: B metres; computed from the points if None.
            pyramid: `build_object_pyramid(points, diameter)`, e.g. from a `PyramidCache`; built if None.
        Returns:
            B x N x C_out.
        """
        if features is None:
            features = points.new_ones(*points.shape[:2], self.in_dim)
        return super().forward(normalize_object_points(points, diameter), features, pyramid)
