"""RAFT's recurrent update operator and flow upsampling (Teed & Deng 2020, Sec. 3.3).

One step reads the looked-up correlations, the current (rectified) flow and the context
features, updates the GRU hidden state and predicts a flow increment at 1/8 resolution plus
the weights of a convex 8x upsampling (RNNPose Sec. 3.2.1). The context input may be the
rendered 3D KPConv context, RAFT's 2D context or zeros (ablations); only its width matters.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .record import recorded


def _conv_relu(in_channels: int, out_channels: int, kernel: int) -> list[nn.Module]:
    return [nn.Conv2d(in_channels, out_channels, kernel, padding=kernel // 2), nn.ReLU(inplace=True)]


class MotionEncoder(nn.Module):
    """RAFT `BasicMotionEncoder`: correlations and flow -> motion features.

    corr `B x corr_channels x h x w`, flow `B x 2 x h x w` -> `B x out_dim x h x w`, whose last
    two channels are the flow itself. The correlation branch starts with a 1x1 conv, the flow
    branch with a 7x7 one; later layers are 3x3.
    """

    def __init__(
        self,
        corr_channels: int,
        corr_hidden: Sequence[int] = (256, 192),
        flow_hidden: Sequence[int] = (128, 64),
        out_dim: int = 128,
    ):
        super().__init__()
        if not corr_hidden or not flow_hidden or out_dim <= 2:
            raise ValueError("motion encoder needs >= 1 corr and flow layer and out_dim > 2")
        layers: list[nn.Module] = []
        for i, (c_in, c_out) in enumerate(zip([corr_channels, *corr_hidden[:-1]], corr_hidden)):
            layers += _conv_relu(c_in, c_out, 1 if i == 0 else 3)
        self.corr_branch = nn.Sequential(*layers)
        layers = []
        for i, (c_in, c_out) in enumerate(zip([2, *flow_hidden[:-1]], flow_hidden)):
            layers += _conv_relu(c_in, c_out, 7 if i == 0 else 3)
        self.flow_branch = nn.Sequential(*layers)
        self.fuse = nn.Sequential(*_conv_relu(corr_hidden[-1] + flow_hidden[-1], out_dim - 2, 3))
        self.corr_channels = corr_channels
        self.out_dim = out_dim

    def forward(self, corr: Tensor, flow: Tensor) -> Tensor:
        motion = self.fuse(torch.cat([self.corr_branch(corr), self.flow_branch(flow)], dim=1))
        return torch.cat([motion, flow], dim=1)


class SepConvGRU(nn.Module):
    """Convolutional GRU with separable kernels: a 1 x k pass, then a k x 1 pass (RAFT Sec. 3.3).

    hidden `B x hidden_dim x h x w`, x `B x input_dim x h x w` -> new hidden `B x hidden_dim x h x w`.
    """

    def __init__(self, hidden_dim: int = 128, input_dim: int = 256, kernel: int = 5):
        super().__init__()
        self.passes = nn.ModuleList()
        for size, pad in (((1, kernel), (0, kernel // 2)), ((kernel, 1), (kernel // 2, 0))):
            gates = nn.ModuleDict(
                {g: nn.Conv2d(hidden_dim + input_dim, hidden_dim, size, padding=pad) for g in "zrq"}
            )
            self.passes.append(gates)

    def forward(self, hidden: Tensor, x: Tensor) -> Tensor:
        h = hidden
        for gates in self.passes:
            hx = torch.cat([h, x], dim=1)
            z = torch.sigmoid(gates["z"](hx))
            r = torch.sigmoid(gates["r"](hx))
            q = torch.tanh(gates["q"](torch.cat([r * h, x], dim=1)))
            h = (1 - z) * h + z * q
        return h


class FlowHead(nn.Module):
    """Two 3x3 convs: hidden `B x input_dim x h x w` -> flow increment `B x 2 x h x w`."""

    def __init__(self, input_dim: int = 128, hidden_dim: int = 256):
        super().__init__()
        self.net = nn.Sequential(*_conv_relu(input_dim, hidden_dim, 3), nn.Conv2d(hidden_dim, 2, 3, padding=1))

    def forward(self, hidden: Tensor) -> Tensor:
        return self.net(hidden)


class UpdateOutput(NamedTuple):
    hidden: Tensor  # B x hidden_dim x h x w
    delta_flow: Tensor  # B x 2 x h x w, in 1/8-resolution pixels
    mask: Tensor | None  # B x (factor^2 * 9) x h x w convex upsampling logits; None without the mask head


@recorded
class UpdateBlock(nn.Module):
    """RAFT `BasicUpdateBlock` with a context input of any width (`context_dim` may be 0).

    Args:
        corr_channels: channels of a correlation lookup, `CorrelationPyramid.num_channels(L, r)`.
        hidden_dim: GRU hidden state width (paper 128).
        context_dim: width of the context input (paper 128).
        motion_dim, corr_hidden, flow_hidden: `MotionEncoder` widths (RAFT: 128, (256, 192), (128, 64)).
        head_dim: hidden width of the flow head and the mask head (RAFT 256).
        upsample_factor: resolution ratio the convex upsampling mask is predicted for (8).
        convex_upsampling: predict the mask; otherwise `mask` is None and flows are upsampled bilinearly.
    """

    def __init__(
        self,
        corr_channels: int,
        hidden_dim: int = 128,
        context_dim: int = 128,
        motion_dim: int = 128,
        corr_hidden: Sequence[int] = (256, 192),
        flow_hidden: Sequence[int] = (128, 64),
        head_dim: int = 256,
        upsample_factor: int = 8,
        convex_upsampling: bool = True,
    ):
        super().__init__()
        self.hidden_dim = hidden_dim
        self.context_dim = context_dim
        self.upsample_factor = upsample_factor
        self.motion_encoder = MotionEncoder(corr_channels, corr_hidden, flow_hidden, motion_dim)
        self.gru = SepConvGRU(hidden_dim, context_dim + motion_dim)
        self.flow_head = FlowHead(hidden_dim, head_dim)
        self.mask_head = (
            nn.Sequential(*_conv_relu(hidden_dim, head_dim, 3), nn.Conv2d(head_dim, upsample_factor**2 * 9, 1))
            if convex_upsampling
            else None
        )

    def forward(self, hidden: Tensor, context: Tensor | None, corr: Tensor, flow: Tensor) -> UpdateOutput:
        """One recurrent step.

        hidden `B x hidden_dim x h x w`, context `B x context_dim x h x w` (None if context_dim
        is 0), corr `B x corr_channels x h x w`, flow `B x 2 x h x w` (1/8-resolution pixels)
        -> `UpdateOutput(hidden, delta_flow, mask)`.
        """
        B, _, h, w = hidden.shape
        assert hidden.shape[1] == self.hidden_dim, f"hidden: {hidden.shape[1]} channels, not {self.hidden_dim}"
        assert flow.shape == (B, 2, h, w), f"flow {tuple(flow.shape)} does not match hidden {tuple(hidden.shape)}"
        corr_channels = self.motion_encoder.corr_channels
        assert corr.shape == (B, corr_channels, h, w), f"corr {tuple(corr.shape)}, expected {corr_channels} channels"
        if context is None:
            assert self.context_dim == 0, f"context required: context_dim is {self.context_dim}"
            context = hidden.new_zeros(B, 0, h, w)
        assert context.shape == (B, self.context_dim, h, w), f"unexpected context {tuple(context.shape)}"
        motion = self.motion_encoder(corr, flow)
        hidden = self.gru(hidden, torch.cat([context, motion], dim=1))
        delta_flow = self.flow_head(hidden)
        # RAFT scales the mask logits by 0.25 to balance their gradients against the flow's.
        mask = 0.25 * self.mask_head(hidden) if self.mask_head is not None else None
        return UpdateOutput(hidden, delta_flow, mask)


def convex_upsample(flow: Tensor, mask: Tensor, factor: int = 8) -> Tensor:
    """Convex upsampling (RAFT Sec. 3.3): each fine pixel is a convex combination of the 3x3
    coarse neighbours of its coarse pixel, weights = softmax of the mask over the 9 neighbours.

    flow `B x D x h x w` (D = 2 for flow, in coarse pixels), mask `B x (9 factor^2) x h x w`
    ordered (neighbour, sub-row, sub-column) as RAFT -> `B x D x factor h x factor w`, values
    times `factor`. Borders replicate the flow where RAFT zero-pads, so the result stays inside
    the hull of actual flow values there too.
    """
    B, D, h, w = flow.shape
    assert mask.shape == (B, 9 * factor**2, h, w), (
        f"mask {tuple(mask.shape)} does not fit flow {tuple(flow.shape)} at factor {factor}"
    )
    weights = torch.softmax(mask.reshape(B, 1, 9, factor, factor, h, w), dim=2)  # B x 1 x 9 x f x f x h x w
    padded = F.pad(factor * flow, (1, 1, 1, 1), mode="replicate")
    neighbours = F.unfold(padded, 3).reshape(B, D, 9, 1, 1, h, w)  # 3x3 neighbours, row-major
    up = (weights * neighbours).sum(dim=2)  # B x D x f x f x h x w
    up = up.permute(0, 1, 4, 2, 5, 3)  # B x D x h x f x w x f
    return up.reshape(B, D, factor * h, factor * w)  # fine row = factor * i + sub-row


def bilinear_upsample(flow: Tensor, factor: int = 8) -> Tensor:
    """Bilinear upsampling, the fallback without a mask head: `B x D x h x w -> B x D x fh x fw`.

    align_corners=False puts coarse pixel i at fine pixel `factor (i + 0.5) - 0.5`, the centre
    of its block under the pixel-centre convention (RAFT's `upflow8` uses align_corners=True).
    """
    assert flow.dim() == 4, f"expected B x D x h x w, got {tuple(flow.shape)}"
    return factor * F.interpolate(flow, scale_factor=factor, mode="bilinear", align_corners=False)


def upsample_flow(flow: Tensor, mask: Tensor | None, factor: int = 8) -> Tensor:
    """`convex_upsample` where the update block predicted a mask, `bilinear_upsample` otherwise."""
    return bilinear_upsample(flow, factor) if mask is None else convex_upsample(flow, mask, factor)
