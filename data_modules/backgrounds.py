"""Procedural and user-image backgrounds for synthetic training images (domain randomisation)."""

from __future__ import annotations

import enum
import math
from pathlib import Path
from typing import Sequence

import cv2
import kornia
import numpy as np
import torch
from PIL import Image

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class BackgroundKind(str, enum.Enum):
    NOISE = "noise"  # multi-scale value noise in colour
    GRADIENT = "gradient"  # linear gradient between two random colours
    SHAPES = "shapes"  # random filled rectangles, ellipses and polygons
    TEXTURE = "texture"  # stripes or checkerboards at a random frequency and angle
    IMAGES = "images"  # random crops of the user's images


def _rand(generator: torch.Generator, *shape: int) -> torch.Tensor:
    return torch.rand(shape, generator=generator)


def value_noise(size: tuple[int, int], generator: torch.Generator, octaves: int = 4) -> torch.Tensor:
    """Multi-scale colour noise, `3 x H x W` in [0, 1]."""
    height, width = size
    out = torch.zeros(3, height, width)
    amplitude, total = 1.0, 0.0
    for octave in range(octaves):
        cells = 2 ** (octave + 2)
        coarse = _rand(generator, 1, 3, cells, cells)
        out += amplitude * kornia.geometry.transform.resize(coarse, (height, width), interpolation="bicubic")[0]
        total += amplitude
        amplitude *= 0.5
    out = out / total
    lo, hi = out.amin(), out.amax()
    return ((out - lo) / (hi - lo + 1e-6)).clamp(0, 1)


def gradient(size: tuple[int, int], generator: torch.Generator) -> torch.Tensor:
    """A linear gradient between two random colours at a random angle, `3 x H x W`."""
    height, width = size
    angle = float(_rand(generator, 1)) * 2 * math.pi
    ys, xs = torch.meshgrid(torch.linspace(-1, 1, height), torch.linspace(-1, 1, width), indexing="ij")
    ramp = ((math.cos(angle) * xs + math.sin(angle) * ys) * 0.5 + 0.5).clamp(0, 1)  # H x W
    c0, c1 = _rand(generator, 3, 1, 1), _rand(generator, 3, 1, 1)
    return c0 + (c1 - c0) * ramp


def shapes(size: tuple[int, int], generator: torch.Generator, count: int = 12) -> torch.Tensor:
    """Random filled shapes over a gradient, `3 x H x W`."""
    height, width = size
    canvas = np.ascontiguousarray(gradient(size, generator).permute(1, 2, 0).numpy())
    rng = np.random.default_rng(int(torch.randint(0, 2**31 - 1, (1,), generator=generator)))
    for _ in range(count):
        colour = tuple(float(c) for c in rng.random(3))
        kind = rng.integers(3)
        cx, cy = rng.integers(0, width), rng.integers(0, height)
        extent = int(rng.integers(max(4, min(size) // 16), max(8, min(size) // 3)))
        if kind == 0:
            cv2.rectangle(canvas, (cx - extent, cy - extent // 2), (cx + extent, cy + extent // 2), colour, -1)
        elif kind == 1:
            axes = (extent, int(extent * rng.uniform(0.3, 1.0)))
            cv2.ellipse(canvas, (cx, cy), axes, float(rng.uniform(0, 180)), 0, 360, colour, -1)
        else:
            corners = rng.integers(-extent, extent, size=(int(rng.integers(3, 7)), 2)) + np.array([cx, cy])
            cv2.fillPoly(canvas, [corners.astype(np.int32)], colour)
    return torch.from_numpy(canvas).permute(2, 0, 1).clamp(0, 1)


def texture(size: tuple[int, int], generator: torch.Generator) -> torch.Tensor:
    """Stripes or a checkerboard at a random frequency and orientation, `3 x H x W`."""
    height, width = size
    angle = float(_rand(generator, 1)) * math.pi
    period = 4.0 + float(_rand(generator, 1)) * 40.0
    ys, xs = torch.meshgrid(torch.arange(height, dtype=torch.float32), torch.arange(width, dtype=torch.float32), indexing="ij")
    u = math.cos(angle) * xs + math.sin(angle) * ys
    v = -math.sin(angle) * xs + math.cos(angle) * ys
    pattern = torch.sin(2 * math.pi * u / period) > 0
    if float(_rand(generator, 1)) < 0.5:
        pattern = pattern ^ (torch.sin(2 * math.pi * v / period) > 0)
    c0, c1 = _rand(generator, 3, 1, 1), _rand(generator, 3, 1, 1)
    return torch.where(pattern, c1, c0)


class BackgroundSampler:
    """Draws a background of a random kind; user images are used where a folder is given.

    Args:
        kinds: the procedural kinds to draw from (uniformly).
        image_dir: optional folder of images (searched recursively); adds `images` to the kinds.
        image_prob: probability of a user image when `image_dir` is given.
    """

    def __init__(
        self,
        kinds: Sequence[str] = ("noise", "gradient", "shapes", "texture"),
        image_dir: str | Path | None = None,
        image_prob: float = 0.5,
    ) -> None:
        self.kinds = [BackgroundKind(kind) for kind in kinds]
        if not self.kinds:
            raise ValueError("BackgroundSampler needs at least one background kind")
        self.image_prob = image_prob
        self.image_paths: list[Path] = []
        if image_dir is not None:
            folder = Path(image_dir)
            if not folder.is_dir():
                raise FileNotFoundError(f"background image folder {folder} does not exist")
            self.image_paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
            if not self.image_paths:
                raise ValueError(f"background image folder {folder} holds no images ({', '.join(IMAGE_SUFFIXES)})")

    def __call__(self, size: tuple[int, int], generator: torch.Generator) -> torch.Tensor:
        """A background `3 x H x W` in [0, 1] for `size = (H, W)`."""
        if self.image_paths and float(_rand(generator, 1)) < self.image_prob:
            return self._image(size, generator)
        kind = self.kinds[int(torch.randint(len(self.kinds), (1,), generator=generator))]
        return {
            BackgroundKind.NOISE: value_noise,
            BackgroundKind.GRADIENT: gradient,
            BackgroundKind.SHAPES: shapes,
            BackgroundKind.TEXTURE: texture,
        }[kind](size, generator)

    def _image(self, size: tuple[int, int], generator: torch.Generator) -> torch.Tensor:
        path = self.image_paths[int(torch.randint(len(self.image_paths), (1,), generator=generator))]
        try:
            image = np.asarray(Image.open(path).convert("RGB"), dtype=np.float32) / 255.0
        except OSError as error:
            raise ValueError(f"background image {path} cannot be read: {error}") from error
        tensor = torch.from_numpy(image).permute(2, 0, 1)[None]  # 1 x 3 x h x w
        height, width = size
        h, w = tensor.shape[-2:]
        scale = max(height / h, width / w) * (1.0 + float(_rand(generator, 1)))
        side_h, side_w = height / scale, width / scale
        y0 = float(_rand(generator, 1)) * (h - side_h)
        x0 = float(_rand(generator, 1)) * (w - side_w)
        box = torch.tensor([[[x0, y0], [x0 + side_w, y0], [x0 + side_w, y0 + side_h], [x0, y0 + side_h]]])
        return kornia.geometry.transform.crop_and_resize(tensor, box, (height, width))[0].clamp(0, 1)
