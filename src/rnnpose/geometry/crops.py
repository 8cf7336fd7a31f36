"""Zoom-in crop windows and image cropping that agrees exactly with the cropped camera.

Crop convention (pixel centre of the top-left pixel is (0, 0), see :mod:`.camera`):
a box ``(x0, y0, x1, y1)`` uses slicing semantics: for integers it selects
``image[..., y0:y1, x0:x1]``, i.e. its continuous extent is ``[x0 - 0.5, x1 - 0.5] x
[y0 - 0.5, y1 - 0.5]``. Resampling it to ``H_out x W_out`` pixels uses ``sx = W_out / (x1 - x0)``,
``sy = H_out / (y1 - y0)`` and maps a full-image pixel coordinate ``u`` to

    u' = (u - x0 + 0.5) * sx - 0.5,        v' = (v - y0 + 0.5) * sy - 0.5,

which is ``camera.crop((x0, y0), (x1 - x0, y1 - y0)).scale((sx, sy))``: ``f' = s f`` and
``c' = (c - x0 + 0.5) s - 0.5``. :func:`crop_image` warps with exactly this affine map (kornia,
``align_corners=True`` so that kornia's pixel coordinates are pixel centres as well).
"""

from __future__ import annotations

import torch
from kornia.geometry.transform import warp_affine
from torch import Tensor

from .camera import Camera
from .pose import Pose

# The observed patch cut around the initial pose (the paper's): its side in pixels and the
# padding of its window. The one place these defaults are written; a trained network carries its
# own in its checkpoint.
PATCH_SIZE, PATCH_PADDING = 320, 0.5

__all__ = ["zoom_in_window", "zoom_in_windows", "crop_camera", "crop_affine", "crop_image", "observed_patch"]


def _out_hw(out_size: int | tuple[int, int]) -> tuple[int, int]:
    """``S`` or ``(H, W)`` -> ``(H, W)``."""
    h, w = (out_size, out_size) if isinstance(out_size, int) else tuple(out_size)
    if h <= 0 or w <= 0:
        raise ValueError(f"output size must be positive, got {out_size}")
    return int(h), int(w)


def _check_box(box: Tensor) -> None:
    if box.shape[-1] != 4:
        raise ValueError(f"box must be ... x 4 (x0, y0, x1, y1), got shape {tuple(box.shape)}")
    wh = box[..., 2:] - box[..., :2]
    bad = ~(torch.isfinite(box).all(-1) & (wh > 0).all(-1))
    if bad.any():
        first = box[bad][0].tolist()
        raise ValueError(f"degenerate crop box {first}: needs finite x1 > x0 and y1 > y0")


def zoom_in_window(
    T_m2c: Pose, camera: Camera, points: Tensor, padding: float = 0.1, min_size: float = 1.0
) -> Tensor:
    """Square window around the projected model points (the zoom-in crop).

    Args:
        T_m2c: model to camera, batch shape ``B``.
        camera: full-image camera, batch shape ``B`` (or unbatched).
        points: model points ``B x N x 3`` or ``N x 3`` (model frame, metres).
        padding: fraction of the larger bounding-box side added on *each* side, so the window
            side is ``(1 + 2 padding) * max(bw, bh)``.
        min_size: smallest accepted window side in pixels.
    Returns:
        ``box B x 4`` (x0, y0, x1, y1) in the slicing convention of this module, centred on the
        bounding box of the points in front of the camera (points off-image still count).
    Raises:
        ValueError: a sample has no point in front of the camera, or its window is below ``min_size``
            (:func:`zoom_in_windows` marks such samples instead).
    """
    box, front, large = _windows(T_m2c, camera, points, padding, min_size)
    if not front.all():
        idx = torch.nonzero(~front.reshape(-1))[:, 0].tolist()
        raise ValueError(f"object fully behind the camera (no point with z > {camera.eps}) for sample(s) {idx}")
    if not large.all():
        idx = torch.nonzero(~large.reshape(-1))[:, 0].tolist()
        raise ValueError(f"degenerate zoom-in window (side < {min_size} px) for sample(s) {idx}")
    return box


def zoom_in_windows(
    T_m2c: Pose, camera: Camera, points: Tensor, padding: float = 0.1, min_size: float = 1.0
) -> tuple[Tensor, Tensor]:
    """:func:`zoom_in_window` for batches with unusable samples: ``(box B x 4, valid B)``.

    A sample with no model point in front of the camera, a non-finite pose or a window below
    ``min_size`` is not valid; its box is a placeholder (a unit window at the origin) to keep
    the batch together.
    """
    box, front, large = _windows(T_m2c, camera, points, padding, min_size)
    valid = front & large
    placeholder = torch.tensor([0.0, 0.0, 1.0, 1.0], dtype=box.dtype, device=box.device)
    return torch.where(valid[..., None], box, placeholder), valid


def _windows(T_m2c: Pose, camera: Camera, points: Tensor, padding: float, min_size: float):
    p3d = T_m2c.transform(points)  # B x N x 3
    p2d, _ = camera.project(p3d)
    front = p3d[..., 2] > camera.eps  # B x N (False for NaN)
    inf = torch.tensor(float("inf"), dtype=p2d.dtype, device=p2d.device)
    lo = torch.where(front[..., None], p2d, inf).amin(-2)  # B x 2
    hi = torch.where(front[..., None], p2d, -inf).amax(-2)
    centre = (lo + hi) / 2
    side = (hi - lo).amax(-1) * (1 + 2 * padding)  # B
    top_left = centre - side[..., None] / 2 + 0.5  # continuous extent [x0 - 0.5, x1 - 0.5]
    box = torch.cat([top_left, top_left + side[..., None]], -1)
    large = (side >= min_size) & torch.isfinite(box).all(-1)
    return box, front.any(-1), large


def crop_camera(camera: Camera, box: Tensor, out_size: int | tuple[int, int]) -> Camera:
    """Camera of ``box ... x 4`` resampled to ``out_size`` (``S`` or ``(H, W)``); see module doc."""
    _check_box(box)
    H, W = _out_hw(out_size)
    box = box.to(camera.dtype)
    wh = box[..., 2:] - box[..., :2]
    s = torch.tensor([W, H], dtype=box.dtype, device=box.device) / wh
    return camera.crop(box[..., :2], wh).scale(s)


def crop_affine(box: Tensor, out_size: int | tuple[int, int]) -> Tensor:
    """``... x 2 x 3`` affine map from full-image to crop pixel coordinates (module doc formula)."""
    _check_box(box)
    H, W = _out_hw(out_size)
    x0, y0, x1, y1 = box.unbind(-1)
    sx, sy = W / (x1 - x0), H / (y1 - y0)
    o = torch.zeros_like(sx)
    row0 = torch.stack([sx, o, (0.5 - x0) * sx - 0.5], -1)
    row1 = torch.stack([o, sy, (0.5 - y0) * sy - 0.5], -1)
    return torch.stack([row0, row1], -2)


def crop_image(
    image: Tensor,
    camera: Camera,
    box: Tensor,
    out_size: int | tuple[int, int],
    mode: str = "bilinear",
    padding_mode: str = "zeros",
) -> tuple[Tensor, Camera]:
    """Crop and resize ``image B x C x H x W`` to ``box B x 4`` -> (``patch B x C x H' x W'``, Camera).

    ``out_size`` is ``S`` (square) or ``(H', W')``. The returned camera is :func:`crop_camera`;
    a point projecting to ``u`` in ``image`` projects to ``u'`` with the returned camera, and the
    patch holds ``image(u)`` at ``u'`` (bilinear, or nearest for depth / masks).
    """
    if image.ndim != 4:
        raise ValueError(f"image must be B x C x H x W, got shape {tuple(image.shape)}")
    if box.shape[:-1] != image.shape[:1]:
        raise ValueError(f"box must be B x 4 with B = {image.shape[0]}, got shape {tuple(box.shape)}")
    H, W = _out_hw(out_size)
    M = crop_affine(box.to(image.dtype), (H, W))
    patch = warp_affine(image, M, dsize=(H, W), mode=mode, padding_mode=padding_mode, align_corners=True)
    return patch, crop_camera(camera, box, (H, W))


def observed_patch(
    image: Tensor, camera: Camera, T_init: Pose, points: Tensor, size: int, padding: float = PATCH_PADDING
) -> tuple[Tensor, Camera, Tensor]:
    """The observed patch a refinement starts from: the square window around the model points
    projected at the initial pose, padded, cut out of the full frame and resized.

    Args:
        image: ``B x 3 x H x W`` full frames; camera: their cameras (batch ``B``).
        T_init: initial poses (batch ``B``); points: ``B x N x 3`` model points (metres).
        size: P, the patch side; padding: window padding (see :func:`zoom_in_window`).
    Returns:
        ``(patch B x 3 x P x P, patch camera, box B x 4)``.
    Raises:
        ValueError: a sample's object is behind the camera or its window is degenerate.
    """
    box = zoom_in_window(T_init, camera, points, padding=padding)
    patch, patch_camera = crop_image(image, camera, box, size)
    return patch, patch_camera, box
