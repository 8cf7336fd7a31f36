"""Photometric augmentation of observed patches (kornia)."""

from __future__ import annotations

import kornia.augmentation as KA
import torch
from torch import nn


class PhotometricAugmentation(nn.Module):
    """Colour jitter, Gaussian blur and Gaussian noise, each applied with its own probability.

    Geometry is left untouched, so the patch keeps its intrinsics, mask and depth. Randomness
    comes from torch's global generator, which Lightning seeds per DataLoader worker.

    Args:
        brightness, contrast, saturation, hue: colour jitter ranges (kornia `ColorJitter`).
        jitter_prob: probability of the colour jitter.
        blur_sigma: range of the Gaussian blur's sigma in pixels.
        blur_prob: probability of the blur.
        noise_std: standard deviation of the additive Gaussian noise.
        noise_prob: probability of the noise.
    """

    def __init__(
        self,
        brightness: float = 0.3,
        contrast: float = 0.3,
        saturation: float = 0.3,
        hue: float = 0.05,
        jitter_prob: float = 0.8,
        blur_sigma: tuple[float, float] = (0.1, 1.5),
        blur_prob: float = 0.3,
        noise_std: float = 0.02,
        noise_prob: float = 0.3,
    ) -> None:
        super().__init__()
        self.pipeline = KA.AugmentationSequential(
            KA.ColorJitter(brightness, contrast, saturation, hue, p=jitter_prob),
            KA.RandomGaussianBlur((5, 5), tuple(blur_sigma), p=blur_prob),
            KA.RandomGaussianNoise(mean=0.0, std=noise_std, p=noise_prob),
        )

    @torch.no_grad()
    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """`B x 3 x H x W` or `3 x H x W` in [0, 1] -> the same shape, in [0, 1]."""
        squeeze = image.dim() == 3
        out = self.pipeline(image[None] if squeeze else image).clamp(0, 1)
        return out[0] if squeeze else out
