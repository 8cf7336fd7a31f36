"""Pinhole camera as a value type (OpenCV model, no distortion).

Pixel convention: the centre of the top-left pixel is (0, 0), so an image of width ``w`` spans
the continuous range ``[-0.5, w - 0.5]``. Cropping and scaling follow from it:

- ``crop(top_left, size)`` is a pure translation: ``c' = c - top_left``. With integer values this
  is exactly ``image[..., y0:y0 + h, x0:x0 + w]``.
- ``scale(s)`` resizes the image by ``s`` (``w' = s w``), mapping the continuous image extent onto
  itself: ``u' + 0.5 = s (u + 0.5)``, hence ``f' = s f`` and ``c' = s (c + 0.5) - 0.5``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from .fields import pixel_grid
from .wrapper import TensorWrapper

__all__ = ["Camera", "checked_K"]


def checked_K(K, what: str = "K"):
    """`K` (array-like) as a float64 numpy 3 x 3 pinhole matrix `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`;
    ValueError naming `what` where it is not one (a transposed K has its last row `cx, cy, 1`)."""
    import numpy as np

    K = np.asarray(K.detach().cpu() if isinstance(K, Tensor) else K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"{what} must be a 3 x 3 intrinsics matrix, got shape {K.shape}")
    if not np.isfinite(K).all():
        raise ValueError(f"{what} is not finite: {K.tolist()}")
    if not np.allclose(K[2], (0, 0, 1)):
        raise ValueError(f"{what}: its last row is {K[2].tolist()}, not [0, 0, 1]: is it transposed? (K is "
                         "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]; BOP's cam_K lists it row by row)")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{what}: focal lengths fx = {K[0, 0]:.4g}, fy = {K[1, 1]:.4g} must be positive (pixels)")
    return K


def _as_pair(value, like: Tensor) -> Tensor:
    """A scalar, a pair, ``... x 1`` or ``... x 2`` -> tensor broadcastable to ``like[..., :2]``."""
    v = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    if v.ndim == 0:
        v = v.expand(2)
    if v.shape[-1] == 1:
        v = v.expand(v.shape[:-1] + (2,))
    if v.shape[-1] != 2:
        raise ValueError(f"expected a scalar, a pair, ... x 1 or ... x 2, got shape {tuple(v.shape)}")
    return v


class Camera(TensorWrapper):
    """``data ... x 6`` = (w, h, fx, fy, cx, cy), pixels; batch shape ``data.shape[:-1]``."""

    _dim = 6
    eps = 1e-4  # minimum depth (m) of a point that projects validly

    @classmethod
    def from_K(cls, K: Tensor, size: Sequence[float] | Tensor) -> "Camera":
        """``K ... x 3 x 3`` and ``size`` (w, h), a pair or a ``... x 2`` tensor."""
        if K.shape[-2:] != (3, 3):
            raise ValueError(f"K must be ... x 3 x 3, got {tuple(K.shape)}")
        wh = _as_pair(size, K)
        shape = torch.broadcast_shapes(K.shape[:-2], wh.shape[:-1])
        f = torch.stack([K[..., 0, 0], K[..., 1, 1]], -1)
        c = torch.stack([K[..., 0, 2], K[..., 1, 2]], -1)
        return cls(torch.cat([wh.expand(shape + (2,)), f.expand(shape + (2,)), c.expand(shape + (2,))], -1))

    @property
    def size(self) -> Tensor:
        """``... x 2`` (w, h) in pixels."""
        return self._data[..., 0:2]

    @property
    def f(self) -> Tensor:
        """``... x 2`` (fx, fy)."""
        return self._data[..., 2:4]

    @property
    def c(self) -> Tensor:
        """``... x 2`` (cx, cy)."""
        return self._data[..., 4:6]

    @property
    def K(self) -> Tensor:
        """``... x 3 x 3``."""
        fx, fy, cx, cy = self._data[..., 2:].unbind(-1)
        o, i = torch.zeros_like(fx), torch.ones_like(fx)
        return torch.stack([fx, o, cx, o, fy, cy, o, o, i], -1).unflatten(-1, (3, 3))

    # --- new cameras ----------------------------------------------------------------------
    def crop(self, top_left: Tensor | Sequence[float], size: Tensor | Sequence[float]) -> "Camera":
        """Camera of the window whose top-left pixel is ``top_left ... x 2`` (x0, y0) and size ``... x 2`` (w, h)."""
        tl, wh = _as_pair(top_left, self._data), _as_pair(size, self._data)
        shape = torch.broadcast_shapes(self.shape, tl.shape[:-1], wh.shape[:-1])
        d = self._data.expand(shape + (6,))
        return Camera(torch.cat([wh.expand(shape + (2,)), d[..., 2:4], d[..., 4:6] - tl], -1))

    def scale(self, factor: float | Tensor | Sequence[float]) -> "Camera":
        """Camera of the image resized by ``factor``: scalar, pair (sx, sy), ``... x 1`` or ``... x 2``.

        A per-sample scalar factor must be ``B x 1`` (a ``(2,)`` tensor means (sx, sy)).
        """
        s = _as_pair(factor, self._data)
        shape = torch.broadcast_shapes(self.shape, s.shape[:-1])
        d = self._data.expand(shape + (6,))
        return Camera(torch.cat([d[..., 0:2] * s, d[..., 2:4] * s, (d[..., 4:6] + 0.5) * s - 0.5], -1))

    # --- projection -----------------------------------------------------------------------
    def in_image(self, p2d: Tensor) -> Tensor:
        """``p2d ... x N x 2 -> ... x N`` bool: inside the continuous extent ``[-0.5, size - 0.5]``."""
        size = self.size[..., None, :]
        return ((p2d >= -0.5) & (p2d <= size - 0.5)).all(-1)

    def project(self, p3d: Tensor) -> tuple[Tensor, Tensor]:
        """``p3d ... x N x 3`` (camera frame) -> (``p2d ... x N x 2``, ``valid ... x N``).

        ``valid``: ``z > eps`` and inside the image. Depths are clamped to ``eps`` only to keep
        the arithmetic finite; such points are flagged invalid, not silently used.
        """
        z = p3d[..., 2:]
        front = z[..., 0] > self.eps
        uv = p3d[..., :2] / z.clamp(min=self.eps)
        p2d = uv * self.f[..., None, :] + self.c[..., None, :]
        return p2d, front & self.in_image(p2d)

    def J_project(self, p3d: Tensor) -> Tensor:
        """``d pi(p) / d p`` for ``p3d ... x N x 3`` -> ``... x N x 2 x 3`` (same depth clamp as project)."""
        x, y, z = p3d.unbind(-1)
        z = z.clamp(min=self.eps)
        fx, fy = self.f[..., None, 0], self.f[..., None, 1]
        o = torch.zeros_like(x)
        iz = 1 / z
        row0 = torch.stack([fx * iz, o, -fx * x * iz * iz], -1)
        row1 = torch.stack([o, fy * iz, -fy * y * iz * iz], -1)
        return torch.stack([row0, row1], -2)

    def unproject(self, p2d: Tensor, depth: Tensor) -> Tensor:
        """``p2d ... x N x 2`` with ``depth ... x N`` (z, metres) -> ``p3d ... x N x 3``."""
        uv = (p2d - self.c[..., None, :]) / self.f[..., None, :]
        return torch.cat([uv * depth[..., None], depth[..., None]], -1)

    def unproject_depth(self, depth: Tensor) -> tuple[Tensor, Tensor]:
        """``depth ... x H x W`` (0 = no surface) -> (``points ... x H x W x 3``, ``valid ... x H x W``)."""
        H, W = depth.shape[-2:]
        grid = pixel_grid(H, W, depth.dtype, depth.device).reshape(H * W, 2)  # HW x 2
        p3d = self.unproject(grid, depth.flatten(-2))  # ... x HW x 3
        valid = (depth > 0) & torch.isfinite(depth)
        return p3d.unflatten(-2, (H, W)), valid
