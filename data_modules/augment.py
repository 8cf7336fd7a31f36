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
        brightness, contrast, saturation, hue: colour jitter ranges (kornia `ColorJitter`: a value
            `v` for factors in `1 +- v` (hue: `+- v`), or the range `(lo, hi)` itself).
        jitter_prob: probability of the colour jitter.
        blur_sigma: range of the Gaussian blur's sigma in pixels.
        blur_prob: probability of the blur.
        blur_kernel: side of the blur's kernel in pixels (odd; about 4 sigma or more).
        noise_std: standard deviation of the additive Gaussian noise, or a range `(lo, hi)` from
            which each image draws its own (sensor noise differs between exposures).
        noise_prob: probability of the noise.
    """

    def __init__(
        self,
        brightness: float | tuple[float, float] = 0.3,
        contrast: float | tuple[float, float] = 0.3,
        saturation: float | tuple[float, float] = 0.3,
        hue: float | tuple[float, float] = 0.05,
        jitter_prob: float = 0.8,
        blur_sigma: tuple[float, float] = (0.1, 1.5),
        blur_prob: float = 0.3,
        noise_std: float | tuple[float, float] = 0.02,
        noise_prob: float = 0.3,
        blur_kernel: int = 5,
    ) -> None:
        super().__init__()
        if blur_kernel < 3 or blur_kernel % 2 == 0:
            raise ValueError(f"blur_kernel must be odd and >= 3, got {blur_kernel}")
        jitter = [v if isinstance(v, (int, float)) else tuple(v) for v in (brightness, contrast, saturation, hue)]
        stages = [KA.ColorJitter(*jitter, p=jitter_prob),
                  KA.RandomGaussianBlur((blur_kernel, blur_kernel), tuple(blur_sigma), p=blur_prob)]
        self.noise_range = None
        if not isinstance(noise_std, (int, float)):
            lo, hi = (float(v) for v in noise_std)
            if not 0 <= lo <= hi:
                raise ValueError(f"noise_std must be a value or a range 0 <= lo <= hi, got {noise_std!r}")
            self.noise_range, self.noise_prob = (lo, hi), float(noise_prob)
        else:
            stages.append(KA.RandomGaussianNoise(mean=0.0, std=noise_std, p=noise_prob))
        self.pipeline = KA.AugmentationSequential(*stages)

    @torch.no_grad()
    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """`B x 3 x H x W` or `3 x H x W` in [0, 1] -> the same shape, in [0, 1]."""
        squeeze = image.dim() == 3
        out = self.pipeline(image[None] if squeeze else image)
        if self.noise_range is not None:
            lo, hi = self.noise_range
            B = out.shape[0]
            std = (lo + (hi - lo) * torch.rand(B, 1, 1, 1)) * (torch.rand(B, 1, 1, 1) < self.noise_prob)
            out = out + std * torch.randn_like(out)
        out = out.clamp(0, 1)
        return out[0] if squeeze else out
