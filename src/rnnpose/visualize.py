"""Pictures of poses: projected 3D bounding boxes and contact sheets (numpy / OpenCV, uint8 RGB)."""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np
import torch

# The 12 edges of a box whose corners are numbered by the bits (x, y, z) of the corner index.
_EDGES = [(0, 1), (0, 2), (1, 3), (2, 3), (4, 5), (4, 6), (5, 7), (6, 7), (0, 4), (1, 5), (2, 6), (3, 7)]

COLOURS = {"init": (255, 255, 255), "pred": (230, 40, 40), "gt": (40, 110, 255)}


def box_corners(points: torch.Tensor | np.ndarray) -> np.ndarray:
    """Corners of the axis-aligned bounding box of `points N x 3` (model frame): `8 x 3`."""
    points = np.asarray(points, dtype=np.float64)
    lo, hi = points.min(0), points.max(0)
    return np.array([[(hi if (i >> k) & 1 else lo)[k] for k in range(3)] for i in range(8)])


def to_uint8(image: torch.Tensor | np.ndarray) -> np.ndarray:
    """`3 x H x W` float in [0, 1] (tensor) or `H x W x 3` uint8 -> contiguous `H x W x 3` uint8."""
    if isinstance(image, torch.Tensor):
        image = (image.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255).round()
    return np.ascontiguousarray(image, dtype=np.uint8)


def draw_box(
    image: np.ndarray,
    T_m2c: torch.Tensor | np.ndarray,
    K: torch.Tensor | np.ndarray,
    corners: np.ndarray,
    colour: tuple[int, int, int],
    thickness: int = 2,
) -> np.ndarray:
    """Draw the projected box `corners 8 x 3` at pose `T_m2c 4 x 4` with intrinsics `K 3 x 3`, in place."""
    T = np.asarray(T_m2c, dtype=np.float64)
    p = corners @ T[:3, :3].T + T[:3, 3]  # 8 x 3, camera frame
    if (p[:, 2] <= 1e-4).any():
        return image  # a corner behind the camera: nothing sensible to draw
    uv = p @ np.asarray(K, dtype=np.float64).T
    uv = uv[:, :2] / uv[:, 2:]
    shift = 4  # sub-pixel precision of cv2.line
    pts = np.round(uv * (1 << shift)).astype(np.int64)  # OpenCV pixel centres are integers, as ours
    for a, b in _EDGES:
        cv2.line(image, tuple(int(v) for v in pts[a]), tuple(int(v) for v in pts[b]), colour, thickness,
                 cv2.LINE_AA, shift)
    return image


def draw_poses(
    image: torch.Tensor | np.ndarray,
    K: torch.Tensor | np.ndarray,
    points: torch.Tensor | np.ndarray,
    poses: dict[str, torch.Tensor | np.ndarray],
) -> np.ndarray:
    """The image with one box per named pose (`init` white, `pred` red, `gt` blue, as in the paper's figures)."""
    canvas = to_uint8(image).copy()
    corners = box_corners(points)
    for name, T in poses.items():
        draw_box(canvas, T, K, corners, COLOURS.get(name, (255, 200, 0)))
    return canvas


def contact_sheet(tiles: Sequence[np.ndarray], columns: int, gap: int = 4) -> np.ndarray:
    """Tiles of equal size `H x W x 3` uint8 in a grid with `columns` columns, white gaps between them."""
    if not tiles:
        raise ValueError("a contact sheet needs at least one tile")
    h, w = tiles[0].shape[:2]
    rows = -(-len(tiles) // columns)
    sheet = np.full((rows * (h + gap) - gap, columns * (w + gap) - gap, 3), 255, np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, columns)
        sheet[r * (h + gap): r * (h + gap) + h, c * (w + gap): c * (w + gap) + w] = tile
    return sheet


def figure_to_array(fig) -> np.ndarray:
    """A matplotlib figure rendered to `H x W x 3` uint8 RGB (the figure is closed)."""
    import matplotlib.pyplot as plt

    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image


def refinement_figure(
    image: torch.Tensor | np.ndarray,
    K: torch.Tensor | np.ndarray,
    points: torch.Tensor | np.ndarray,
    T_init: torch.Tensor | np.ndarray,
    T_pred: torch.Tensor | np.ndarray,
    T_gt: torch.Tensor | np.ndarray | None,
    errors: Sequence[float] | np.ndarray,
    title: str = "",
    failed: bool = False,
    threshold: float = 0.1,
) -> np.ndarray:
    """One refinement as the paper's Fig. 5 draws it (the object's box at the initial pose white,
    refined red, true blue) beside its per-iteration error curve (`errors`: ADD(-S) / diameter
    at the initial pose, then after every iteration). `H x W x 3` uint8."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    as_np = {k: np.asarray(v.detach().cpu() if isinstance(v, torch.Tensor) else v, dtype=np.float64)
             for k, v in {"init": T_init, "pred": T_pred, "gt": T_gt}.items() if v is not None}
    K = np.asarray(K.detach().cpu() if isinstance(K, torch.Tensor) else K, dtype=np.float64)
    points = points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else np.asarray(points)
    drawn = draw_poses(image, K, points, as_np)
    fig, (left, right) = plt.subplots(1, 2, figsize=(8, 4), dpi=100, gridspec_kw={"width_ratios": [1, 1.2]})
    left.imshow(drawn)
    left.set_axis_off()
    left.set_title(f"{title}: init white, refined red, truth blue" + (" (failed)" if failed else ""), fontsize=8)
    errors = np.asarray(errors, dtype=np.float64)
    right.plot(np.arange(len(errors)), errors, "o-", color="tab:red", markersize=3)
    right.axhline(threshold, color="grey", linestyle="--", linewidth=1)
    right.set_xlabel("iteration (0: initial pose)")
    right.set_ylabel("ADD(-S) / diameter")
    right.set_ylim(bottom=0)
    right.grid(alpha=0.3)
    fig.tight_layout()
    return figure_to_array(fig)
