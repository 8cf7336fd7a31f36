"""RAFT basic image encoder and the 2D context encoder (Teed & Deng, ECCV 2020, Sec. 3.1).

A 7x7 stride-2 stem, three stages of two residual blocks (strides 1, 2, 2) and a 1x1
projection give features at 1/8 of the input resolution. RNNPose encodes the reference and
observed images with it (paper Sec. 3.1; instance norm, widths 64-96-128, 256-d output);
the same network with batch norm and a `hidden_dim + context_dim` output is RAFT's context
encoder, used by the `2d_context` ablation instead of the rendered 3D context.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum

import torch
from torch import Tensor, nn

from .record import recorded

#: Total downsampling of `BasicEncoder` (three stride-2 layers).
STRIDE = 8


class Norm(str, Enum):
    """Normalisation layer of the encoder's convolutions."""

    INSTANCE = "instance"
    BATCH = "batch"
    GROUP = "group"
    NONE = "none"

    @classmethod
    def resolve(cls, norm: Norm | str) -> Norm:
        try:
            return cls(norm)
        except ValueError:
            choices = ", ".join(m.value for m in cls)
            raise ValueError(f"unknown norm {norm!r}; expected one of {choices}") from None


def make_norm(norm: Norm | str, channels: int) -> nn.Module:
    """The normalisation layer `norm` for `channels` channels (group norm: groups of 8 channels)."""
    norm = Norm.resolve(norm)
    if norm is Norm.INSTANCE:
        return nn.InstanceNorm2d(channels)
    if norm is Norm.BATCH:
        return nn.BatchNorm2d(channels)
    if norm is Norm.GROUP:
        if channels % 8:
            raise ValueError(f"group norm needs a multiple of 8 channels, got {channels}")
        return nn.GroupNorm(channels // 8, channels)
    return nn.Identity()


class ResidualBlock(nn.Module):
    """Two 3x3 conv-norm-ReLU layers with a skip connection (RAFT `ResidualBlock`).

    The skip is a strided 1x1 conv + norm wherever the block changes resolution or width.
    `B x C_in x H x W -> B x C_out x H/stride x W/stride`.
    """

    def __init__(self, in_channels: int, out_channels: int, norm: Norm | str, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1)
        self.norm1 = make_norm(norm, out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1)
        self.norm2 = make_norm(norm, out_channels)
        self.relu = nn.ReLU(inplace=True)
        if stride == 1 and in_channels == out_channels:
            self.skip: nn.Module = nn.Identity()
        else:
            self.skip = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride=stride), make_norm(norm, out_channels)
            )

    def forward(self, x: Tensor) -> Tensor:
        y = self.relu(self.norm1(self.conv1(x)))
        y = self.relu(self.norm2(self.conv2(y)))
        return self.relu(self.skip(x) + y)


@recorded
class BasicEncoder(nn.Module):
    """RAFT's basic encoder: `B x 3 x H x W` image in [0, 1] -> `B x output_dim x H/8 x W/8`.

    Args:
        channels: widths of the stem + first stage, second and third stage (paper 64-96-128).
        output_dim: channels of the 1x1 output projection (paper 256).
        norm: normalisation of every conv but the projection (`Norm` or its name).
        dropout: channel dropout on the output during training (RAFT's `dropout`).
    """

    def __init__(
        self,
        channels: Sequence[int] = (64, 96, 128),
        output_dim: int = 256,
        norm: Norm | str = Norm.INSTANCE,
        dropout: float = 0.0,
    ):
        super().__init__()
        if len(channels) != 3:
            raise ValueError(f"channels must list 3 stage widths, got {tuple(channels)}")
        c1, c2, c3 = (int(c) for c in channels)
        self.norm = Norm.resolve(norm)
        self.output_dim = output_dim
        self.stem = nn.Sequential(
            nn.Conv2d(3, c1, 7, stride=2, padding=3), make_norm(self.norm, c1), nn.ReLU(inplace=True)
        )
        self.layer1 = self._stage(c1, c1, stride=1)
        self.layer2 = self._stage(c1, c2, stride=2)
        self.layer3 = self._stage(c2, c3, stride=2)
        self.proj = nn.Conv2d(c3, output_dim, 1)
        self.dropout = nn.Dropout2d(dropout) if dropout > 0 else nn.Identity()
        self._init_weights()

    def _stage(self, in_channels: int, out_channels: int, stride: int) -> nn.Sequential:
        return nn.Sequential(
            ResidualBlock(in_channels, out_channels, self.norm, stride),
            ResidualBlock(out_channels, out_channels, self.norm, 1),
        )

    def _init_weights(self) -> None:
        # RAFT's initialisation, so that training from scratch behaves like the reference code.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, (nn.BatchNorm2d, nn.InstanceNorm2d, nn.GroupNorm)) and m.weight is not None:
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, image: Tensor) -> Tensor:
        """image `B x 3 x H x W` in [0, 1], H and W multiples of 8 -> `B x output_dim x H/8 x W/8`."""
        assert image.dim() == 4 and image.shape[1] == 3, f"expected B x 3 x H x W, got {tuple(image.shape)}"
        H, W = image.shape[-2:]
        assert H % STRIDE == 0 and W % STRIDE == 0, f"H, W must be multiples of {STRIDE}, got {H} x {W}"
        x = 2.0 * image - 1.0  # RAFT feeds images in [-1, 1]
        x = self.stem(x)
        x = self.layer3(self.layer2(self.layer1(x)))
        return self.dropout(self.proj(x))


def split_context(features: Tensor, hidden_dim: int) -> tuple[Tensor, Tensor]:
    """Split context features into the GRU's initial hidden state and its input (RAFT Sec. 3.3).

    `B x (hidden_dim + context_dim) x h x w -> (hidden B x hidden_dim x h x w in (-1, 1),
    context B x context_dim x h x w >= 0)`. Also used for the rendered 3D context features.
    """
    assert features.dim() == 4 and 0 < hidden_dim <= features.shape[1], (
        f"cannot take {hidden_dim} hidden channels from {tuple(features.shape)}"
    )
    hidden, context = torch.split(features, [hidden_dim, features.shape[1] - hidden_dim], dim=1)
    return torch.tanh(hidden), torch.relu(context)


@recorded
class ContextEncoder2D(nn.Module):
    """RAFT's context network on the reference image, for the `2d_context` ablation.

    `B x 3 x H x W` in [0, 1] -> (hidden `B x hidden_dim x H/8 x W/8` (tanh),
    context `B x context_dim x H/8 x W/8` (relu)).
    """

    def __init__(
        self,
        hidden_dim: int = 128,
        context_dim: int = 128,
        channels: Sequence[int] = (64, 96, 128),
        norm: Norm | str = Norm.BATCH,
        dropout: float = 0.0,
    ):
        super().__init__()
        self.hidden_dim = hidden_dim
        self.context_dim = context_dim
        self.encoder = BasicEncoder(channels, hidden_dim + context_dim, norm, dropout)

    def forward(self, image: Tensor) -> tuple[Tensor, Tensor]:
        return split_context(self.encoder(image), self.hidden_dim)
