"""Edges of the photograph and of the rendered object, with their orientations.

Image edges: Canny on the colour gradient (per pixel the channel of largest gradient, as
LINE-MOD takes it), with the gradient's orientation modulo pi (a contour between a dark object
and a bright background, or the reverse, is the same contour). Oriented distance maps: for
each of `bins` orientation bins, the distance of every pixel to the nearest edge whose
orientation lies in that bin or one of its two neighbours (Liu et al., "Fast directional
chamfer matching", CVPR 2010, with a tolerance instead of a cost).

Model contours: the pixels of the rendered object next to the background (the silhouette) or
in front of a depth step (self-occluding edges), with the orientation of the depth gradient.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

GRADIENT_SCALE = 255.0  # image in [0, 1] -> the 8-bit gradient units of OpenCV's Canny thresholds


@dataclass(frozen=True)
class ImageEdges:
    """edges: `h x w` bool; orientation: `h x w` float32 radians in [0, pi) (of the gradient);
    distance: `bins x h x w` float32, pixels to the nearest edge of the bin's orientation."""

    edges: np.ndarray
    orientation: np.ndarray
    distance: np.ndarray

    @property
    def bins(self) -> int:
        return self.distance.shape[0]


@dataclass(frozen=True)
class Contour:
    """The rendered object's contour: `xy M x 2` int pixel coordinates, `orientation M` radians in
    [0, pi) of the contour's normal, `silhouette M` bool (else a depth step inside the object)."""

    xy: np.ndarray
    orientation: np.ndarray
    silhouette: np.ndarray

    def __len__(self) -> int:
        return len(self.xy)


def colour_gradient(image: np.ndarray, blur_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """(dx, dy) `h x w` float32 of `image h x w x 3` (Gaussian-blurred, Sobel 3 x 3), per pixel
    the channel whose gradient is largest."""
    if blur_sigma > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_sigma, borderType=cv2.BORDER_REPLICATE)
    dx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)  # h x w x 3
    dy = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    strongest = np.argmax(dx * dx + dy * dy, axis=2)[..., None]
    return np.take_along_axis(dx, strongest, 2)[..., 0], np.take_along_axis(dy, strongest, 2)[..., 0]


def orientation_bin(orientation: np.ndarray, bins: int) -> np.ndarray:
    """Bin index of orientations in [0, pi), `bins` bins centred on 0, pi / bins, ..."""
    return np.floor(orientation / np.pi * bins + 0.5).astype(np.int64) % bins


def image_edges(image: np.ndarray, *, low: float, high: float, bins: int, blur_sigma: float) -> ImageEdges:
    """Canny edges of `image h x w x 3` (float [0, 1]) with hysteresis thresholds `low`, `high`
    (8-bit Sobel units) and their oriented distance maps."""
    dx, dy = colour_gradient(image, blur_sigma)
    scale = GRADIENT_SCALE
    edges = cv2.Canny(np.clip(dx * scale, -32767, 32767).astype(np.int16),
                      np.clip(dy * scale, -32767, 32767).astype(np.int16), low, high, L2gradient=True) > 0
    orientation = np.mod(np.arctan2(dy, dx), np.pi).astype(np.float32)
    bin_of = orientation_bin(orientation, bins)
    distance = np.empty((bins,) + edges.shape, np.float32)
    for b in range(bins):
        near = edges & ((bin_of == b) | (bin_of == (b + 1) % bins) | (bin_of == (b - 1) % bins))
        distance[b] = _distance_to(near)
    return ImageEdges(edges, orientation, distance)


def _distance_to(points: np.ndarray) -> np.ndarray:
    """Euclidean distance (pixels) of every pixel to the nearest True pixel of `points` (inf without any)."""
    if not points.any():
        return np.full(points.shape, np.inf, np.float32)
    return cv2.distanceTransform((~points).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def model_contour(depth: np.ndarray, depth_step: float) -> Contour:
    """The contour of a rendered object from its depth `h x w` (metres, 0 on the background):
    object pixels with a 4-neighbour on the background or farther than `depth_step` metres."""
    mask = depth > 0
    if not mask.any():
        return Contour(np.zeros((0, 2), np.int64), np.zeros(0, np.float32), np.zeros(0, bool))
    far = float(depth[mask].max()) + 4 * depth_step
    filled = np.where(mask, depth, far).astype(np.float32)  # the background behind everything
    padded = np.pad(filled, 1, mode="edge")
    neighbours = np.stack([padded[:-2, 1:-1], padded[2:, 1:-1], padded[1:-1, :-2], padded[1:-1, 2:]])
    step = (neighbours - filled[None]).max(0)  # how far the farthest 4-neighbour lies behind
    on_silhouette = mask & (neighbours == far).any(0)  # h x w
    on_contour = mask & (step > depth_step)
    ys, xs = np.nonzero(on_contour)
    # The normal: across the silhouette the gradient of the blurred mask, across an inner step
    # the gradient of the depth (the background filled in behind the object).
    soft = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 1.5)
    gx = np.where(on_silhouette, cv2.Sobel(soft, cv2.CV_32F, 1, 0, ksize=3),
                  cv2.Sobel(filled, cv2.CV_32F, 1, 0, ksize=5, borderType=cv2.BORDER_REPLICATE))
    gy = np.where(on_silhouette, cv2.Sobel(soft, cv2.CV_32F, 0, 1, ksize=3),
                  cv2.Sobel(filled, cv2.CV_32F, 0, 1, ksize=5, borderType=cv2.BORDER_REPLICATE))
    orientation = np.mod(np.arctan2(gy[ys, xs], gx[ys, xs]), np.pi).astype(np.float32)
    return Contour(np.stack([xs, ys], 1), orientation, on_silhouette[ys, xs])
