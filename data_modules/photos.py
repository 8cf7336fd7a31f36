"""The natural photographs that installed Python packages ship, for synthetic backgrounds.

Nothing is downloaded: matplotlib (a dependency) ships one photograph; scikit-image's
`skimage.data` ships about fifteen and scikit-learn two (`pip install -e ".[realistic]"`). The
pictures are of everyday scenes and surfaces (a desk with a cup, a garage, a cat on a blanket,
brick, grass, gravel, coins, a printed page, a building, a flower); diagrams, logos, synthetic
test patterns and microscopy are left out.
"""

from __future__ import annotations

import functools
import logging

import numpy as np
from PIL import Image

log = logging.getLogger(__name__)

# skimage.data images stored in the scikit-image wheel itself (the others are fetched on demand).
SKIMAGE_PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "camera", "brick", "grass", "gravel", "coins",
                  "moon", "page")
MIN_PHOTOS = 8  # fewer than this (matplotlib's alone) makes a poor background set


def _skimage_photos() -> dict[str, np.ndarray]:
    try:
        from skimage import data
    except ImportError:
        return {}
    images = {name: getattr(data, name)() for name in SKIMAGE_PHOTOS}
    left, right = data.stereo_motorcycle()[:2]
    images |= {"motorcycle_left": left, "motorcycle_right": right}
    return images


def _sklearn_photos() -> dict[str, np.ndarray]:
    try:
        from sklearn.datasets import load_sample_image
    except ImportError:
        return {}
    return {name: load_sample_image(f"{name}.jpg") for name in ("china", "flower")}


def _matplotlib_photos() -> dict[str, np.ndarray]:
    import matplotlib.cbook

    with matplotlib.cbook.get_sample_data("grace_hopper.jpg") as f:
        return {"grace_hopper": np.asarray(Image.open(f).convert("RGB"))}


def _rgb(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image, dtype=np.uint8)
    return np.repeat(image[..., None], 3, axis=2) if image.ndim == 2 else image[..., :3]


@functools.lru_cache(maxsize=1)
def packaged_photos() -> dict[str, np.ndarray]:
    """name -> H x W x 3 uint8 of every photograph the installed packages ship (read once per process)."""
    images = _matplotlib_photos() | _skimage_photos() | _sklearn_photos()
    return {name: np.ascontiguousarray(_rgb(image)) for name, image in images.items()}


def require_packaged_photos(minimum: int = MIN_PHOTOS) -> dict[str, np.ndarray]:
    """`packaged_photos()`, or a clear error where too few packages that ship photographs are installed."""
    photos = packaged_photos()
    if len(photos) < minimum:
        raise RuntimeError(f"only {len(photos)} packaged photograph(s) found ({', '.join(photos)}); install "
                           "scikit-image and scikit-learn, which ship more: pip install -e \".[realistic]\"")
    return photos
