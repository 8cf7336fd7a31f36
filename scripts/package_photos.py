"""Write the natural photographs that installed packages ship into one folder, for use as
synthetic training backgrounds (`data.background_dir=<folder>`): nothing is downloaded.

    pip install -e ".[realistic]"   # scikit-image and scikit-learn; matplotlib ships one more
    python scripts/package_photos.py photos/

The same photographs are used without a folder by `data.backgrounds.photos=true` (the
`lmo_realistic` data config); `rnnpose.data_modules.photos` says which are taken.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from PIL import Image

from rnnpose.data_modules.photos import packaged_photos


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path)
    args = parser.parse_args()
    args.folder.mkdir(parents=True, exist_ok=True)
    images = packaged_photos()
    for name, image in images.items():
        Image.fromarray(image).save(args.folder / f"{name}.png")
    print(f"wrote {len(images)} photographs to {args.folder}")


if __name__ == "__main__":
    main()
