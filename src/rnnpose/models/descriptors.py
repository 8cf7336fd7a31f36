"""3D-2D hybrid descriptors and the similarity score (RNNPose, Xu et al., CVPR 2022, Sec. 3.2).

- `Descriptor3D`: a KPConv U-Net on the model points, unit descriptors per point.
- `Descriptor2D`: a SuperPoint-like VGG encoder (DeTone et al., CVPRW 2018) to 1/8 resolution and a
  U-Net decoder back to **full** resolution (as in the RNNPose code), unit descriptors per pixel.
- `SimilarityScore`: Eq. 3, w = exp(-|1 - d_M(x)^T d_I(C(x))| / sigma) on foreground reference pixels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import Enum

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from rnnpose.models.kpconv_unet import ObjectPointNet, PointPyramid

from .record import recorded


@recorded
class Descriptor3D(ObjectPointNet):
    """Unit descriptors of object model points: B x N x 3 metres -> B x N x out_dim (L2-normalised).

    Args:
        out_dim: descriptor size (32 in the paper).
        **kwargs: the U-Net's settings (`KPConvUNet`); points are normalised by the object diameter first.
    """

    def __init__(self, *, out_dim: int = 32, **kwargs) -> None:
        super().__init__(out_dim=out_dim, **kwargs)

    def forward(self, points: Tensor, features: Tensor | None = None, diameter: Tensor | None = None,
                pyramid: PointPyramid | None = None) -> Tensor:
        """points B x N x 3 metres, features B x N x C_in | None, diameter B | None -> B x N x out_dim."""
        return F.normalize(super().forward(points, features, diameter, pyramid), dim=-1)


class Norm2dKind(str, Enum):
    """Normalisation of the 2D decoder and head."""

    INSTANCE = "instance"  # the RNNPose code's decoder
    BATCH = "batch"
    NONE = "none"


def _norm2d(channels: int, kind: Norm2dKind) -> nn.Module:
    if kind is Norm2dKind.INSTANCE:
        return nn.InstanceNorm2d(channels)
    if kind is Norm2dKind.BATCH:
        return nn.BatchNorm2d(channels)
    return nn.Identity()


def _vgg_block(in_dim: int, out_dim: int) -> nn.Sequential:
    """Two 3x3 convs with ReLU, as SuperPoint's conv{i}a / conv{i}b (no norm, so its weights fit)."""
    return nn.Sequential(
        nn.Conv2d(in_dim, out_dim, 3, padding=1),
        nn.ReLU(inplace=True),
        nn.Conv2d(out_dim, out_dim, 3, padding=1),
        nn.ReLU(inplace=True),
    )


class _UpBlock(nn.Module):
    """x2 bilinear upsampling, concatenation with the skip, 3x3 conv, norm, ReLU."""

    def __init__(self, in_dim: int, skip_dim: int, out_dim: int, norm: Norm2dKind) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_dim + skip_dim, out_dim, 3, padding=1)
        self.norm = _norm2d(out_dim, norm)

    def forward(self, x: Tensor, skip: Tensor) -> Tensor:
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return F.relu(self.norm(self.conv(torch.cat([x, skip], dim=1))))


@recorded
class Descriptor2D(nn.Module):
    """Dense unit descriptors of an image: B x 3 x H x W in [0, 1] -> B x out_dim x H x W.

    H and W must be multiples of 8. Paper size: widths (64, 64, 128, 128), decoder 128, head 256
    (SuperPoint's c1..c5); e.g. widths (16, 16, 32, 32), decoder 32, head 64 for CPU tests.

    Args:
        out_dim: descriptor size (32 in the paper).
        in_dim: image channels (3; SuperPoint itself uses 1).
        widths: channels of the four VGG stages at 1, 1/2, 1/4 and 1/8 resolution.
        decoder_width: channels of the three up-blocks (1/4, 1/2, 1).
        head_width: channels of the 3x3 conv before the 1x1 descriptor projection.
        norm: norm of the decoder and head ("instance" as in the RNNPose code, "batch", "none").
    """

    def __init__(
        self,
        *,
        out_dim: int = 32,
        in_dim: int = 3,
        widths: Sequence[int] = (64, 64, 128, 128),
        decoder_width: int = 128,
        head_width: int = 256,
        norm: Norm2dKind | str = Norm2dKind.INSTANCE,
    ) -> None:
        super().__init__()
        assert len(widths) == 4, "SuperPoint has four VGG stages"
        norm = Norm2dKind(norm)
        self.in_dim, self.out_dim = in_dim, out_dim
        dims = [in_dim, *widths]
        self.stages = nn.ModuleList(_vgg_block(dims[i], dims[i + 1]) for i in range(4))
        ups = []
        x_dim = widths[3]
        for skip_dim in (widths[2], widths[1], widths[0]):
            ups.append(_UpBlock(x_dim, skip_dim, decoder_width, norm))
            x_dim = decoder_width
        self.ups = nn.ModuleList(ups)
        self.head = nn.Sequential(
            nn.Conv2d(decoder_width, head_width, 3, padding=1),
            _norm2d(head_width, norm),
            nn.ReLU(inplace=True),
            nn.Conv2d(head_width, out_dim, 1),
        )

    def forward(self, image: Tensor) -> Tensor:
        """image B x C_in x H x W in [0, 1] -> B x out_dim x H x W, unit norm over channels."""
        assert image.dim() == 4 and image.shape[1] == self.in_dim, (
            f"image must be B x {self.in_dim} x H x W, got {tuple(image.shape)}"
        )
        assert image.shape[-2] % 8 == 0 and image.shape[-1] % 8 == 0, (
            f"H and W must be multiples of 8, got {tuple(image.shape[-2:])}"
        )
        skips = []
        x = image
        for i, stage in enumerate(self.stages):
            if i > 0:
                x = F.max_pool2d(x, 2)
            x = stage(x)
            skips.append(x)
        for up, skip in zip(self.ups, reversed(skips[:-1]), strict=True):
            x = up(x, skip)
        return F.normalize(self.head(x), dim=1)


def sample_at(values: Tensor, coords: Tensor) -> Tensor:
    """Bilinear lookup of B x C x H x W maps at pixel coordinates B x h x w x 2 (x, y) -> B x C x h x w.

    Pixel-centre convention: the top-left pixel centre is (0, 0) and the bottom-right one is
    (W - 1, H - 1), hence align_corners=True with x_n = 2x / (W - 1) - 1. Outside reads zero.
    """
    height, width = values.shape[-2:]
    scale = coords.new_tensor([2.0 / max(width - 1, 1), 2.0 / max(height - 1, 1)])
    grid = coords * scale - 1.0  # B x h x w x 2 in [-1, 1]
    return F.grid_sample(values, grid, mode="bilinear", padding_mode="zeros", align_corners=True)


@recorded
class SimilarityScore(nn.Module):
    """Eq. 3: w(x) = exp(-|1 - <d_M(x), d_I(C(x))>| / sigma) * mask(x), with learnable sigma > 0.

    sigma = min_sigma + softplus(raw): positive for any raw value, initialised to `init_sigma`
    (1 in the paper). Correspondences that land outside the observed crop get weight 0: there is
    no descriptor to check them against. `disabled=True` is the `no_sim_score` ablation (w = mask).
    """

    def __init__(self, init_sigma: float = 1.0, *, min_sigma: float = 1e-4, disabled: bool = False) -> None:
        super().__init__()
        assert init_sigma > min_sigma > 0
        self.min_sigma = min_sigma
        self.disabled = disabled
        s = init_sigma - min_sigma
        self.raw_sigma = nn.Parameter(torch.tensor(s + math.log(-math.expm1(-s))))  # softplus^-1(s)

    @property
    def sigma(self) -> Tensor:
        return self.min_sigma + F.softplus(self.raw_sigma)

    def forward(self, d_model: Tensor, d_image: Tensor, corr: Tensor, mask: Tensor) -> Tensor:
        """
        Args:
            d_model: B x C x H x W rendered 3D descriptors at the reference pixels.
            d_image: B x C x H' x W' 2D descriptors of the observed crop.
            corr: B x H x W x 2 target pixel coordinates (x, y) in the observed crop.
            mask: B x H x W reference foreground (bool or float).
        Returns:
            B x H x W weights in [0, 1].
        """
        batch, channels, height, width = d_model.shape
        assert d_image.shape[:2] == (batch, channels), "descriptor maps need equal batch and channels"
        assert corr.shape == (batch, height, width, 2), f"corr must be {batch} x {height} x {width} x 2"
        assert mask.shape == (batch, height, width), f"mask must be {batch} x {height} x {width}"
        mask = mask.to(d_model.dtype)
        if self.disabled:
            return mask
        d_target = sample_at(d_image, corr)  # B x C x H x W
        cosine = (d_model * d_target).sum(dim=1)  # B x H x W
        w = torch.exp(-(1.0 - cosine).abs() / self.sigma.to(cosine.dtype))
        size = corr.new_tensor([d_image.shape[-1] - 1, d_image.shape[-2] - 1])  # (W' - 1, H' - 1)
        in_image = ((corr >= 0) & (corr <= size)).all(dim=-1)  # B x H x W
        return w * mask * in_image.to(w.dtype)
