"""Procedural texture images for the built-in objects (numpy + PIL, seeded, no files).

Every function returns an `S x S x 3` uint8 image (S = `size`); row 0 is the top of the
image, which trimesh maps to v = 1. Colours are RGB tuples in 0..255.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

Colour = tuple[int, int, int]
TILE = 256


def solid(colour: Colour, size: int = TILE) -> np.ndarray:
    return np.broadcast_to(np.asarray(colour, dtype=np.uint8), (size, size, 3)).copy()


def noise(seed: int, size: int = TILE, cells: int = 8, octaves: int = 4) -> np.ndarray:
    """Smooth value noise in [0, 1]: `size x size` float32, seeded and periodic in x."""
    rng = np.random.default_rng(seed)
    total = np.zeros((size, size), dtype=np.float32)
    weight = 0.0
    for octave in range(octaves):
        n = cells * 2**octave
        grid = rng.random((n, n + 1), dtype=np.float32)
        grid[:, -1] = grid[:, 0]  # wraps in u, so lathe seams do not show
        layer = Image.fromarray(grid).resize((size, size), Image.Resampling.BICUBIC)
        total += np.asarray(layer, dtype=np.float32) * 0.5**octave
        weight += 0.5**octave
    total /= weight
    return (total - total.min()) / max(float(total.max() - total.min()), 1e-6)


def mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Blend images `a` and `b` with per-pixel weight `t` (`S x S` in [0, 1])."""
    t = t[..., None].astype(np.float32)
    return np.clip(a.astype(np.float32) * (1 - t) + b.astype(np.float32) * t, 0, 255).astype(np.uint8)


def mottled(c1: Colour, c2: Colour, seed: int, size: int = TILE, cells: int = 6) -> np.ndarray:
    """Two colours blended by smooth noise (painted / moulded surfaces)."""
    return mix(solid(c1, size), solid(c2, size), noise(seed, size, cells))


def stripes(
    c1: Colour, c2: Colour, period: int, size: int = TILE, angle_deg: float = 0.0, duty: float = 0.5
) -> np.ndarray:
    """Stripes of width `duty * period` pixels; angle 0 gives vertical stripes (varying in u)."""
    y, x = np.mgrid[:size, :size].astype(np.float32)
    a = np.deg2rad(angle_deg)
    phase = ((x * np.cos(a) + y * np.sin(a)) / period) % 1.0
    return np.where((phase < duty)[..., None], np.asarray(c2, np.uint8), np.asarray(c1, np.uint8))


def checker(c1: Colour, c2: Colour, squares: int, size: int = TILE) -> np.ndarray:
    y, x = np.mgrid[:size, :size] * squares // size
    return np.where(((x + y) % 2 == 0)[..., None], np.asarray(c1, np.uint8), np.asarray(c2, np.uint8))


def bands(rows: Sequence[tuple[float, Colour]], size: int = TILE) -> np.ndarray:
    """Horizontal bands, constant along u: `rows` lists (upper end of the band in v, colour)
    from v = 0 (bottom of the image) upwards. Textures constant in u keep a lathe's rotational
    symmetry."""
    v = 1.0 - (np.arange(size, dtype=np.float32) + 0.5) / size  # image row -> v
    img = np.zeros((size, size, 3), dtype=np.uint8)
    lower = 0.0
    for upper, colour in rows:
        img[(v >= lower) & (v < upper + 1e-6)] = colour
        lower = upper
    return img


def stretched(img: np.ndarray, aspect: float) -> np.ndarray:
    """`img` resized to `aspect` (width / height), for a surface of that aspect: text drawn on
    it keeps its shape once `shapes.assemble` squeezes the tile back into a square."""
    h = img.shape[0]
    return np.asarray(Image.fromarray(img).resize((int(round(h * aspect)), h), Image.Resampling.BICUBIC)).copy()


def rot180_symmetric(img: np.ndarray) -> np.ndarray:
    """Left half of `img` with its 180-degree rotation on the right half: I(u, v) = I(1-u, 1-v)."""
    out = img.copy()
    half = img.shape[1] // 2
    out[:, half:] = img[::-1, ::-1][:, half:]
    return out


def draw_text(
    img: np.ndarray,
    text: str,
    colour: Colour,
    centre: tuple[float, float] = (0.5, 0.5),
    height: float = 0.25,
    outline: Colour | None = None,
    rotate90: bool = False,
) -> np.ndarray:
    """Text centred at `centre` (fractions of the image, x right, y down), `height` of the
    image's height (of its width with `rotate90`, which turns the text to read bottom-up)."""
    h, w = img.shape[:2]
    if rotate90:
        turned = np.ascontiguousarray(np.rot90(img, k=-1))  # draw upright on the turned image, turn back
        turned = draw_text(turned, text, colour, (1 - centre[1], centre[0]), height, outline)
        return np.ascontiguousarray(np.rot90(turned, k=1))
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    font = ImageFont.load_default(size=max(8, int(height * h)))
    x0, y0, x1, y1 = draw.textbbox((0, 0), text, font=font)
    xy = (centre[0] * w - (x1 + x0) / 2, centre[1] * h - (y1 + y0) / 2)
    stroke = max(1, int(0.06 * height * h)) if outline is not None else 0
    draw.text(xy, text, fill=colour, font=font, stroke_width=stroke, stroke_fill=outline)
    return np.asarray(pil).copy()


def draw_logo(img: np.ndarray, centre: tuple[float, float], radius: float, c1: Colour, c2: Colour) -> np.ndarray:
    """A round badge: a disc, a ring and a triangle (an asymmetric mark)."""
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    w, h = img.shape[1], img.shape[0]
    cx, cy, r = centre[0] * w, centre[1] * h, radius * h
    draw.ellipse((cx - r, cy - r, cx + r, cy + r), fill=c1)
    draw.ellipse((cx - 0.75 * r, cy - 0.75 * r, cx + 0.75 * r, cy + 0.75 * r), outline=c2, width=max(1, int(r / 8)))
    triangle = [(cx - 0.45 * r, cy + 0.35 * r), (cx + 0.5 * r, cy + 0.35 * r), (cx - 0.1 * r, cy - 0.5 * r)]
    draw.polygon(triangle, fill=c2)
    return np.asarray(pil).copy()


def hazard(c1: Colour = (250, 200, 20), c2: Colour = (25, 25, 25), size: int = TILE, period: int = 48) -> np.ndarray:
    return stripes(c1, c2, period, size, angle_deg=45.0)


def grip(base: Colour, seed: int, size: int = TILE) -> np.ndarray:
    """Rubber grip: dark diamonds over slightly mottled rubber."""
    dark = tuple(int(c * 0.55) for c in base)
    y, x = np.mgrid[:size, :size].astype(np.float32)
    diamonds = ((np.abs((x % 32) - 16) + np.abs((y % 32) - 16)) < 9).astype(np.float32)
    return mix(mottled(base, dark, seed, size, cells=10), solid(dark, size), diamonds * 0.8)


def ruler(base: Colour, ink: Colour, size: int = TILE) -> np.ndarray:
    """Tick marks along u, every fifth one longer (the puncher's paper guide)."""
    img = solid(base, size)
    for i, x in enumerate(range(8, size - 4, 12)):
        length = 0.3 if i % 5 == 0 else 0.15
        img[: int(length * size), x : x + 2] = ink
    return img
