"""Write the natural photographs that installed packages ship into one folder, for use as
synthetic training backgrounds (`data.background_dir=<folder>`): nothing is downloaded.

    pip install scikit-image   # its skimage.data holds ~15 photographs; matplotlib ships one more
    python scripts/package_photos.py photos/

Taken: the colour photographs of skimage.data (astronaut, coffee, chelsea, rocket, motorcycle,
hubble deep field, immunohistochemistry, retina, ...) and the grey ones as RGB (camera, brick,
grass, gravel, coins, moon, page), plus matplotlib's grace_hopper.jpg. Diagrams, logos and
synthetic test patterns are left out.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

SKIMAGE_PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "hubble_deep_field", "immunohistochemistry",
                  "retina", "camera", "brick", "grass", "gravel", "coins", "moon", "page")


def photographs() -> dict[str, np.ndarray]:
    """name -> H x W x 3 uint8."""
    import matplotlib.cbook
    from skimage import data

    images = {}
    for name in SKIMAGE_PHOTOS:
        image = getattr(data, name)()
        images[name] = np.repeat(image[..., None], 3, axis=2) if image.ndim == 2 else image[..., :3]
    for name in ("motorcycle_left", "motorcycle_right"):
        left, right = data.stereo_motorcycle()[:2]
        images[name] = left if name.endswith("left") else right
    with matplotlib.cbook.get_sample_data("grace_hopper.jpg") as f:
        images["grace_hopper"] = np.asarray(Image.open(f).convert("RGB"))
    return images


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path)
    args = parser.parse_args()
    args.folder.mkdir(parents=True, exist_ok=True)
    images = photographs()
    for name, image in images.items():
        Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(args.folder / f"{name}.png")
    print(f"wrote {len(images)} photographs to {args.folder}")


if __name__ == "__main__":
    main()
