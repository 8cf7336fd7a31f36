"""All-pairs correlation pyramid and its windowed lookup (RAFT, Teed & Deng 2020, Sec. 3.2).

The volume correlates every reference pixel with every observed pixel once per rendering
cycle; each recurrent iteration then reads a `(2r+1) x (2r+1)` window per level around the
current correspondence `x + flow(x)` (RNNPose Sec. 3.2.1).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor


def bilinear_sample(image: Tensor, points: Tensor) -> Tensor:
    """Bilinear samples of `image` at pixel coordinates, zero outside the image.

    image `N x C x H x W`; points `N x P x Q x 2` as (x, y) with the centre of the top-left
    pixel at (0, 0) -> `N x C x P x Q`.
    """
    H, W = image.shape[-2:]
    size = points.new_tensor([W, H])
    # With align_corners=False this normalisation addresses the same pixel centres as RAFT's
    # align_corners=True one, and it stays valid for the 1-pixel levels of small inputs.
    grid = (2.0 * points + 1.0) / size - 1.0
    return F.grid_sample(image, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


class CorrelationPyramid:
    """Correlation volume between reference and observed features, pooled over the observed side.

    Level l holds `<fmap1(x), fmap2_l(y)> / sqrt(C)` for every level-0 reference pixel x and
    every pixel y of the observed features average-pooled (2x2, stride 2) l times; pooling the
    volume equals correlating with pooled features. Not an `nn.Module`: it has no parameters
    and is rebuilt for every render, keeping the graph to both feature maps.

    Args:
        fmap1: reference features `B x C x h x w`.
        fmap2: observed features `B x C x h2 x w2`.
        num_levels: pyramid levels L (paper 4).
        radius: lookup radius r (paper 4).
    """

    def __init__(self, fmap1: Tensor, fmap2: Tensor, num_levels: int = 4, radius: int = 4):
        assert fmap1.dim() == 4 and fmap2.dim() == 4 and fmap1.shape[:2] == fmap2.shape[:2], (
            f"expected B x C x h x w maps with equal B, C; got {tuple(fmap1.shape)}, {tuple(fmap2.shape)}"
        )
        if num_levels < 1 or radius < 0:
            raise ValueError(f"need num_levels >= 1 and radius >= 0, got {num_levels}, {radius}")
        B, C, h, w = fmap1.shape
        h2, w2 = fmap2.shape[-2:]
        if min(h2, w2) < 2 ** (num_levels - 1):
            raise ValueError(
                f"{num_levels} levels need observed features of at least {2 ** (num_levels - 1)} px, got {h2} x {w2}"
            )
        self.num_levels = num_levels
        self.radius = radius
        self.shape = (B, h, w)
        corr = torch.einsum("bchw,bcuv->bhwuv", fmap1, fmap2) / math.sqrt(C)  # B x h x w x h2 x w2
        corr = corr.reshape(B * h * w, 1, h2, w2)  # one single-channel image per reference pixel
        self.levels = [corr]
        for _ in range(num_levels - 1):
            corr = F.avg_pool2d(corr, 2, stride=2)
            self.levels.append(corr)

    @staticmethod
    def num_channels(num_levels: int, radius: int) -> int:
        """Channels of a lookup: `L (2r+1)^2`."""
        return num_levels * (2 * radius + 1) ** 2

    @property
    def channels(self) -> int:
        return self.num_channels(self.num_levels, self.radius)

    def lookup(self, coords: Tensor) -> Tensor:
        """Correlations in a window around each reference pixel's correspondence.

        coords `B x h x w x 2`: (x, y) in level-0 pixel coordinates of fmap2 (top-left pixel
        centre at (0, 0)) -> `B x L(2r+1)^2 x h x w`. The offset (dx, dy) of level l is at channel
        `l (2r+1)^2 + (dx + r)(2r+1) + (dy + r)`: RAFT's order, so that its motion encoder
        weights apply. Level l is read at `coords / 2^l` as in RAFT (a pooled pixel's exact
        centre would be `(coords + 0.5) / 2^l - 0.5`); windows off the image read zeros.
        """
        B, h, w = self.shape
        assert coords.shape == (B, h, w, 2), f"expected coords {(B, h, w, 2)}, got {tuple(coords.shape)}"
        r = self.radius
        offsets = torch.arange(-r, r + 1, dtype=coords.dtype, device=coords.device)
        # (2r+1) x (2r+1) x 2 with delta[i, j] = (dx_i, dy_j)
        delta = torch.stack(torch.meshgrid(offsets, offsets, indexing="ij"), dim=-1)
        centre = coords.reshape(B * h * w, 1, 1, 2)  # one window per reference pixel, as the volume
        windows = []
        for level, corr in enumerate(self.levels):
            points = centre / 2**level + delta  # Bhw x (2r+1) x (2r+1) x 2
            sampled = bilinear_sample(corr, points)  # Bhw x 1 x (2r+1) x (2r+1)
            windows.append(sampled.reshape(B, h, w, -1))  # B x h x w x (2r+1)^2, dx-major
        return torch.cat(windows, dim=-1).permute(0, 3, 1, 2)  # B x L(2r+1)^2 x h x w
