"""`EdgeScorer`: the classical, training-free pose scorer (oriented, truncated chamfer).

Each pose renders the object's depth in a window around the object at a canonical scale
(`scoring_window`); its contour (silhouette and self-occluding depth steps, `model_contour`)
is compared with the image's Canny edges of the same orientation (`image_edges`). A contour
pixel is explained by an image edge within `tolerance` (a fraction of the object's size) whose
orientation agrees with the contour's normal to within 1.5 bins; the score is

    score = mean over contour pixels of max(0, 1 - d / tau)         in [0, 1]

with d the oriented distance and tau the tolerance in pixels: 1 where every contour pixel lies on
an image edge, 0 where none is near one. A part of the contour that clutter or an occluder hides
costs each compared pose about the same, so comparisons stay fair; contour pixels outside the
image explain nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from rnnpose.objects.model import ObjectModel
from rnnpose.render.base import Renderer

from .base import PoseScorer
from .edges import Contour, ImageEdges, image_edges, model_contour, orientation_bin
from .window import ScoringWindow, as_float_image, as_poses, projected_boxes, scoring_window


@dataclass(frozen=True)
class EdgeView:
    """What the scorer saw: the window, its image edges, and per pose the contour, the oriented
    distance of each contour pixel (`distances`, pixels, inf outside the image) and the score."""

    window: ScoringWindow | None
    edges: ImageEdges | None
    contours: list[Contour]
    distances: list[np.ndarray]
    scores: np.ndarray
    tolerance_px: float


def chamfer_score(edges: ImageEdges, contour: Contour, inside: np.ndarray, tau: float,
                  shift: int = 0) -> tuple[float, np.ndarray]:
    """(score, distances) of one contour: the mean of max(0, 1 - d / tau) over its pixels, at the
    best image-plane offset of at most `shift` pixels in x and y (0: as rendered)."""
    if not len(contour):
        return 0.0, np.zeros(0, np.float32)
    h, w = inside.shape
    bins = orientation_bin(contour.orientation, edges.bins)
    best, best_d = -1.0, None
    for sx in range(-shift, shift + 1):
        for sy in range(-shift, shift + 1):
            x, y = contour.xy[:, 0] + sx, contour.xy[:, 1] + sy
            ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
            x, y = np.clip(x, 0, w - 1), np.clip(y, 0, h - 1)
            d = np.where(ok & inside[y, x], edges.distance[bins, y, x], np.inf)
            value = float(np.mean(np.clip(1.0 - d / tau, 0.0, None)))
            if value > best:
                best, best_d = value, d
    return best, best_d


# Acceptance's margin, chosen on 200 synthetic renders of the LM-O models (scripts/scorer_study.py
# synthetic): the smallest that lets at most 5 % of the candidates worse than the initial pose by more
# than 0.05 d through (4.8 %; 74.6 % of those better by more than 0.05 d pass).
MARGIN = 0.08


class EdgeScorer(PoseScorer):
    """Oriented truncated chamfer between the rendered contour and the image's edges.

    Args:
        renderer: renders the depth at each pose (default: a `PyrenderRenderer`).
        object_size: the object's projected size in window pixels (the canonical scale).
        padding: window margin around the poses' boxes, fraction of the object's size.
        max_side: largest window side in pixels (poses far apart are seen coarser).
        tolerance: tau, the truncation distance, fraction of the object's size.
        canny_low, canny_high: Canny's hysteresis thresholds (8-bit Sobel units).
        bins: orientation bins of the edges (an edge matches its bin and the two beside it).
        blur_sigma: Gaussian blur (window pixels) before the gradient.
        depth_step: a depth step inside the render that makes a contour, fraction of the diameter.
        shift: image-plane offsets of the contour searched, fraction of the object's size.
        margin: acceptance's margin (`PoseScorer.margin`), in score units.
    """

    name = "edges"
    worst = -1.0  # a pose that shows nothing of the object; shown ones score in [0, 1]

    def __init__(self, renderer: Renderer | None = None, *, object_size: int = 160, padding: float = 0.25,
                 max_side: int = 480, tolerance: float = 0.05, canny_low: float = 20.0, canny_high: float = 50.0,
                 bins: int = 8, blur_sigma: float = 1.0, depth_step: float = 0.05, shift: float = 0.0,
                 margin: float = MARGIN) -> None:
        if not (object_size >= 16 and max_side >= object_size and 0 < tolerance < 1 and bins >= 3
                and 0 <= canny_low <= canny_high and padding >= 0 and depth_step > 0 and blur_sigma >= 0
                and 0 <= shift < 0.5 and 0 <= margin < 1):
            raise ValueError(f"EdgeScorer: invalid settings object_size={object_size}, max_side={max_side}, "
                             f"tolerance={tolerance}, bins={bins}, canny=({canny_low}, {canny_high}), "
                             f"padding={padding}, depth_step={depth_step}, blur_sigma={blur_sigma}, shift={shift}, "
                             f"margin={margin}")
        self._renderer = renderer
        self.object_size, self.padding, self.max_side = int(object_size), float(padding), int(max_side)
        self.tolerance, self.bins, self.blur_sigma = float(tolerance), int(bins), float(blur_sigma)
        self.canny = (float(canny_low), float(canny_high))
        self.depth_step, self.shift, self.margin = float(depth_step), float(shift), float(margin)

    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            from rnnpose.render.pyrender_backend import PyrenderRenderer

            self._renderer = PyrenderRenderer()
        return self._renderer

    def score_poses(self, image, K, obj: ObjectModel, T_m2c) -> np.ndarray:
        return self.view(image, K, obj, T_m2c).scores

    def view(self, image: np.ndarray | Tensor, K: np.ndarray | Tensor, obj: ObjectModel,
             T_m2c: np.ndarray | Tensor) -> EdgeView:
        """Everything the score of each pose of `T_m2c` (`P x 4 x 4`) is made of (see `score_poses`)."""
        frame = as_float_image(image)
        K = np.asarray(K.detach().cpu() if isinstance(K, Tensor) else K, np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise ValueError(f"K must be a finite 3 x 3 matrix, got shape {K.shape}")
        poses = as_poses(T_m2c)
        finite = np.isfinite(poses).all((1, 2))
        boxes = projected_boxes(obj.points.double().numpy(), K, np.where(finite[:, None, None], poses, 0.0))
        boxes[~finite] = np.nan
        scores = np.full(len(poses), self.worst)
        window = scoring_window(frame, K, boxes, self.object_size, self.padding, self.max_side)
        if window is None:
            return EdgeView(None, None, [], [], scores, 0.0)
        edges = image_edges(window.image, low=self.canny[0], high=self.canny[1], bins=self.bins,
                            blur_sigma=self.blur_sigma)
        depth = self._render(obj, poses, finite, window.K, window.inside.shape)
        tau = self.tolerance * window.object_px
        shift = int(round(self.shift * window.object_px))
        contours = [model_contour(d, self.depth_step * obj.diameter) for d in depth]
        distances = []
        for p, contour in enumerate(contours):
            score, d = chamfer_score(edges, contour, window.inside, tau, shift)
            scores[p] = score if len(contour) else self.worst
            distances.append(d)
        return EdgeView(window, edges, contours, distances, scores, tau)

    def _render(self, obj: ObjectModel, poses: np.ndarray, finite: np.ndarray, K: np.ndarray,
                size: tuple[int, int]) -> np.ndarray:
        """`P x h x w` depth of the object at each pose (zero where a pose is not finite)."""
        depth = np.zeros((len(poses),) + tuple(size), np.float32)
        if finite.any():
            T = torch.from_numpy(poses[finite])
            out = self.renderer.render([obj] * len(T), T, torch.from_numpy(K).expand(len(T), 3, 3), tuple(size))
            depth[finite] = out.depth.numpy()
        return depth
