"""3D context encoder (RNNPose, Xu et al., CVPR 2022, Sec. 3.1): a KPConv U-Net on the object's
model points whose per-point features are rendered into the reference view and initialise the
RAFT-style GRU (hidden state, tanh) and feed it at every iteration (context input, relu).

The features depend only on the object, so they can be computed once per object and reused.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from rnnpose.models.kpconv_unet import ObjectPointNet, PointPyramid

from .record import recorded


@recorded
class Context3DEncoder(ObjectPointNet):
    """Per-point context features of an object model: B x N x 3 metres -> B x N x out_dim.

    Args:
        out_dim: context channels; 256 in the paper (128 hidden + 128 input), e.g. 128 for a small model.
        scale: output multiplier; 0.1 as in the paper code, keeping the initial tanh / relu inputs small.
        **kwargs: the U-Net's settings (`KPConvUNet`: widths, first_radius, subsampling, ...); the
            points are normalised by the object diameter first.
    """

    def __init__(self, *, out_dim: int = 256, scale: float = 0.1, **kwargs) -> None:
        super().__init__(out_dim=out_dim, **kwargs)
        self.scale = scale

    def forward(self, points: Tensor, features: Tensor | None = None, diameter: Tensor | None = None,
                pyramid: PointPyramid | None = None) -> Tensor:
        """points B x N x 3 metres, features B x N x C_in | None (ones), diameter B | None -> B x N x out_dim."""
        return self.scale * super().forward(points, features, diameter, pyramid)


def split_context(
    context: Tensor, hidden_dim: int, size: tuple[int, int] | None = None
) -> tuple[Tensor, Tensor]:
    """Split a rendered context map into the GRU's initial hidden state and its context input (RAFT).

    Args:
        context: B x C x H x W rendered context features (zero on the background).
        hidden_dim: channels of the hidden state; the remaining C - hidden_dim are the input.
        size: (h, w) to resample to first, e.g. the 1/8 feature grid; bilinear with
            align_corners=False so that each output cell samples its own centre in the input.
    Returns:
        (hidden B x hidden_dim x h x w in (-1, 1) via tanh, input B x (C - hidden_dim) x h x w >= 0 via relu).
    """
    assert context.dim() == 4, f"context must be B x C x H x W, got {tuple(context.shape)}"
    assert 0 < hidden_dim < context.shape[1], f"hidden_dim {hidden_dim} must split {context.shape[1]} channels"
    if size is not None and tuple(size) != tuple(context.shape[-2:]):
        context = F.interpolate(context, size=tuple(size), mode="bilinear", align_corners=False)
    hidden, inp = torch.split(context, [hidden_dim, context.shape[1] - hidden_dim], dim=1)
    return torch.tanh(hidden), torch.relu(inp)
