"""The scorer's view of an image: a window around the object at a canonical scale.

A score must not depend on how large the object appears (a patch of 320 px, a full frame, a
near or far object), so the scorer resamples the window around the projected object to a fixed
object size before it looks at edges. The window covers every pose being compared, so that all
of them are scored on the same pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import Tensor

MIN_DEPTH = 1e-4  # metres: model points closer to (or behind) the camera do not project


@dataclass(frozen=True)
class ScoringWindow:
    """image: `h x w x 3` float32 in [0, 1], the window resampled; K: its `3 x 3` intrinsics;
    inside: `h x w` bool, window pixels that fall inside the input image; scale: window pixels
    per input pixel; object_px: the object's mean projected size in window pixels."""

    image: np.ndarray
    K: np.ndarray
    inside: np.ndarray
    scale: float
    object_px: float


def as_float_image(image: np.ndarray | Tensor) -> np.ndarray:
    """An `H x W x 3` image (uint8, or float in [0, 1]; numpy, or a torch `H x W x 3` / `3 x H x W`
    tensor) as contiguous float32 `H x W x 3` in [0, 1]."""
    if isinstance(image, Tensor):
        image = image.detach().cpu()
        if image.ndim == 3 and image.shape[0] == 3 and image.shape[-1] != 3:
            image = image.permute(1, 2, 0)
        image = image.numpy()
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected an H x W x 3 RGB image, got shape {image.shape}")
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image, dtype=np.float32) / np.float32(255.0)
    if not np.isfinite(image).all():
        raise ValueError("the image has non-finite values")
    return np.ascontiguousarray(np.clip(image, 0.0, 1.0), dtype=np.float32)


def projected_boxes(points: np.ndarray, K: np.ndarray, T_m2c: np.ndarray) -> np.ndarray:
    """`P x 4` boxes (x0, y0, x1, y1, pixel centres) of `points N x 3` projected at each pose of
    `T_m2c P x 4 x 4`; NaN where no point is in front of the camera."""
    p = np.einsum("pij,nj->pni", T_m2c[:, :3, :3], points) + T_m2c[:, None, :3, 3]  # P x N x 3
    front = p[..., 2] > MIN_DEPTH
    uv = (p @ K.T)[..., :2] / np.where(front, p[..., 2], 1.0)[..., None]
    lo = np.where(front[..., None], uv, np.inf).min(1)
    hi = np.where(front[..., None], uv, -np.inf).max(1)
    boxes = np.concatenate([lo, hi], 1)
    return np.where(front.any(1)[:, None], boxes, np.nan)


def scoring_window(image: np.ndarray, K: np.ndarray, boxes: np.ndarray, object_size: int, padding: float,
                   max_side: int) -> ScoringWindow | None:
    """The window around the union of `boxes` (P x 4, NaN rows ignored), padded by `padding` of
    the mean box side on each side and resampled so that the mean box side is `object_size`
    pixels (at most `max_side` pixels a side). None where no box is usable."""
    usable = np.isfinite(boxes).all(1) & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
    if not usable.any():
        return None
    boxes = boxes[usable]
    side = float(np.mean(np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])))
    lo, hi = boxes[:, :2].min(0) - padding * side, boxes[:, 2:].max(0) + padding * side
    scale = object_size / side
    size = np.ceil((hi - lo) * scale).astype(int) + 1
    if size.max() > max_side:  # the poses are far apart: keep the window, at a coarser scale
        scale *= max_side / size.max()
        size = np.minimum(np.ceil((hi - lo) * scale).astype(int) + 1, max_side)
    w, h = int(size[0]), int(size[1])
    M = np.array([[scale, 0.0, -lo[0] * scale], [0.0, scale, -lo[1] * scale]])  # input -> window pixels
    window = cv2.warpAffine(image, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    H, W = image.shape[:2]
    inside = cv2.warpAffine(np.ones((H, W), np.uint8), M, (w, h), flags=cv2.INTER_NEAREST,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    K_window = np.diag([scale, scale, 1.0]) @ K
    K_window[0, 2] -= lo[0] * scale
    K_window[1, 2] -= lo[1] * scale
    return ScoringWindow(window, K_window, inside, scale, side * scale)


def as_poses(T_m2c: np.ndarray | Tensor) -> np.ndarray:
    """`P x 4 x 4` (or one `4 x 4`) poses as float64 numpy, checked finite."""
    T = T_m2c.detach().cpu().double().numpy() if isinstance(T_m2c, torch.Tensor) else np.asarray(T_m2c, np.float64)
    if T.shape == (4, 4):
        T = T[None]
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"poses must be P x 4 x 4 (or 4 x 4), got shape {T.shape}")
    return T
