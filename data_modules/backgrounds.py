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

from . import photos as packaged

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class BackgroundKind(str, enum.Enum):
    NOISE = "noise"  # multi-scale value noise in colour
    GRADIENT = "gradient"  # linear gradient between two random colours
    SHAPES = "shapes"  # random filled rectangles, ellipses and polygons
    TEXTURE = "texture"  # stripes or checkerboards at a random frequency and angle
    MARKERS = "markers"  # a board of fiducial (ArUco) markers, as in many pose datasets' scenes
    IMAGES = "images"  # random crops of the user's images or of the packaged photographs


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


def markers(size: tuple[int, int], generator: torch.Generator) -> torch.Tensor:
    """A white board of black ArUco markers, turned, foreshortened and partly off the patch over a
    gradient, `3 x H x W`."""
    height, width = size
    rng = np.random.default_rng(int(torch.randint(0, 2**31 - 1, (1,), generator=generator)))
    period = max(6, int(min(size) * rng.uniform(0.12, 0.4)))
    side = max(6, int(period * rng.uniform(0.65, 0.85)))
    cells = 2 * max(height, width) // period + 2
    board = np.ones((cells * period, cells * period), np.float32)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    for row in range(cells):
        for col in range(cells):
            if rng.random() < 0.7:
                marker = cv2.aruco.generateImageMarker(dictionary, int(rng.integers(50)), side)
                board[row * period:row * period + side, col * period:col * period + side] = marker / 255.0
    angle, squash = rng.uniform(0, 360), rng.uniform(0.55, 1.0)  # turned, seen at a slant
    M = cv2.getRotationMatrix2D((0.0, 0.0), angle, 1.0)
    M[1] *= squash
    target = (rng.uniform(-0.5, 0.5, 2) + 0.5) * (width, height)  # where the board's centre lands
    M[:, 2] = target - M[:, :2] @ (np.array(board.shape[::-1]) / 2)
    inside = np.ones_like(board)
    if rng.random() < 0.5:  # the board ends in the patch
        inside[:, : int(rng.uniform(0.2, 0.5) * board.shape[1])] = 0
    warped = cv2.warpAffine(board, M, (width, height), flags=cv2.INTER_AREA, borderValue=0.0)
    on_board = cv2.warpAffine(inside, M, (width, height), flags=cv2.INTER_NEAREST, borderValue=0.0)
    white = 0.7 + 0.3 * float(_rand(generator, 1)) + 0.04 * (2 * _rand(generator, 3, 1, 1) - 1)  # a tinted white
    paper = torch.from_numpy(warped)[None] * white
    return torch.where(torch.from_numpy(on_board > 0.5)[None], paper, gradient(size, generator))


class BackgroundSampler:
    """Draws a background of a random kind; images are used where a folder or `photos` is given.

    Args:
        kinds: the procedural kinds to draw from (uniformly).
        image_dir: optional folder of images (searched recursively), drawn from with `image_prob`.
        image_prob: probability of an image (of the folder or the packaged photographs) when there are any.
        photos: add the photographs that installed packages ship (`data_modules.photos`; nothing is
            downloaded) to the images.
        zoom: range of an image crop's magnification (1: the largest crop of the patch's shape).
        flip: flip image crops left-right and upside down at random.
        colour_shift: an image crop's colours are scaled per channel and in saturation by
            `1 +- colour_shift` (grey photographs get a tint).
    """

    def __init__(
        self,
        kinds: Sequence[str] = ("noise", "gradient", "shapes", "texture"),
        image_dir: str | Path | None = None,
        image_prob: float = 0.5,
        photos: bool = False,
        zoom: tuple[float, float] = (1.0, 2.0),
        flip: bool = False,
        colour_shift: float = 0.0,
    ) -> None:
        self.kinds = [BackgroundKind(kind) for kind in kinds]
        if not self.kinds or BackgroundKind.IMAGES in self.kinds:
            raise ValueError(f"BackgroundSampler needs procedural kinds (images come from image_dir or photos), "
                             f"got {list(kinds)}")
        if not (0 <= image_prob <= 1 and 1 <= zoom[0] <= zoom[1] and 0 <= colour_shift < 1):
            raise ValueError(f"BackgroundSampler needs 0 <= image_prob <= 1, 1 <= zoom[0] <= zoom[1] and "
                             f"0 <= colour_shift < 1, got {image_prob}, {zoom}, {colour_shift}")
        self.image_prob = image_prob
        self.zoom, self.flip, self.colour_shift = (float(zoom[0]), float(zoom[1])), bool(flip), float(colour_shift)
        self.photo_names = sorted(packaged.require_packaged_photos()) if photos else []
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
        if (self.image_paths or self.photo_names) and float(_rand(generator, 1)) < self.image_prob:
            return self._image(size, generator)
        kind = self.kinds[int(torch.randint(len(self.kinds), (1,), generator=generator))]
        return {
            BackgroundKind.NOISE: value_noise,
            BackgroundKind.GRADIENT: gradient,
            BackgroundKind.SHAPES: shapes,
            BackgroundKind.TEXTURE: texture,
            BackgroundKind.MARKERS: markers,
        }[kind](size, generator)

    def _image(self, size: tuple[int, int], generator: torch.Generator) -> torch.Tensor:
        index = int(torch.randint(len(self.image_paths) + len(self.photo_names), (1,), generator=generator))
        if index < len(self.image_paths):
            image = _read_image(self.image_paths[index])
        else:
            image = packaged.packaged_photos()[self.photo_names[index - len(self.image_paths)]]
        tensor = torch.tensor(image).permute(2, 0, 1)[None].float() / 255.0  # 1 x 3 x h x w
        height, width = size
        h, w = tensor.shape[-2:]
        lo, hi = self.zoom
        scale = max(height / h, width / w) * (lo + (hi - lo) * float(_rand(generator, 1)))
        side_h, side_w = height / scale, width / scale
        y0 = float(_rand(generator, 1)) * (h - side_h)
        x0 = float(_rand(generator, 1)) * (w - side_w)
        box = torch.tensor([[[x0, y0], [x0 + side_w, y0], [x0 + side_w, y0 + side_h], [x0, y0 + side_h]]])
        crop = kornia.geometry.transform.crop_and_resize(tensor, box, (height, width))[0]
        if self.flip:
            flips = _rand(generator, 2) < 0.5
            crop = crop.flip([d for d, f in zip((2, 1), flips.tolist()) if f]) if flips.any() else crop
        if self.colour_shift > 0:
            crop = self._shift_colours(crop, generator)
        return crop.clamp(0, 1)

    def _shift_colours(self, image: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        gain = 1 + self.colour_shift * (2 * _rand(generator, 3, 1, 1) - 1)
        saturation = 1 + self.colour_shift * (2 * float(_rand(generator, 1)) - 1)
        grey = image.mean(0, keepdim=True)
        return (grey + saturation * (image - grey)) * gain


def _read_image(path: Path) -> np.ndarray:
    try:
        return np.asarray(Image.open(path).convert("RGB"))
    except OSError as error:
        raise ValueError(f"background image {path} cannot be read: {error}") from error
