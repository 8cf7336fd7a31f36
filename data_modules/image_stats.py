"""Simple image statistics of observed patches, to compare synthetic samples with photographs.

Each is computed on one `3 x H x W` image in [0, 1] (grey levels on the 0-255 scale where a
statistic is the usual one of that scale):

- brightness: mean luma (Rec. 601), 0-1;
- contrast: standard deviation of the luma, 0-1;
- saturation: mean HSV saturation of the pixels that are not black;
- sharpness: variance of the luma's Laplacian (0-255 grey levels; a blurred image has less);
- noise: standard deviation of additive white noise estimated from the luma (Immerkaer 1996,
  "Fast noise variance estimation"; 0-255 grey levels), which texture raises too.
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import cv2
import numpy as np
import torch

STATISTICS = ("brightness", "contrast", "saturation", "sharpness", "noise")
_IMMERKAER = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


def _luma(image: np.ndarray) -> np.ndarray:
    return (0.299 * image[0] + 0.587 * image[1] + 0.114 * image[2]).astype(np.float32)


def image_statistics(image: torch.Tensor) -> dict[str, float]:
    """The `STATISTICS` of one `3 x H x W` image in [0, 1]."""
    if image.dim() != 3 or image.shape[0] != 3:
        raise ValueError(f"image_statistics needs a 3 x H x W image, got {tuple(image.shape)}")
    rgb = image.detach().to("cpu", torch.float32).clamp(0, 1).numpy()
    luma = _luma(rgb)
    grey = luma * 255.0
    high, low = rgb.max(0), rgb.min(0)
    lit = high > 0.05
    saturation = float(((high - low)[lit] / high[lit]).mean()) if lit.any() else 0.0
    h, w = grey.shape
    residual = np.abs(cv2.filter2D(grey, -1, _IMMERKAER, borderType=cv2.BORDER_CONSTANT)[1:-1, 1:-1])
    return {
        "brightness": float(luma.mean()),
        "contrast": float(luma.std()),
        "saturation": saturation,
        "sharpness": float(cv2.Laplacian(grey, cv2.CV_32F).var()),
        "noise": float(math.sqrt(math.pi / 2) * residual.sum() / (6 * (w - 2) * (h - 2))),
    }


def summarise(images: Iterable[torch.Tensor], percentiles: Sequence[float] = (10, 50, 90)) -> dict[str, list[float]]:
    """statistic -> its percentiles over `images`."""
    values = [image_statistics(image) for image in images]
    if not values:
        raise ValueError("summarise needs at least one image")
    return {name: np.percentile([v[name] for v in values], percentiles).tolist() for name in STATISTICS}
