"""Write a contact sheet of synthetic samples with their ground-truth (blue) and initial (white) poses.

    python scripts/contact_sheet.py out.png [--objects builtin|BOP_MODELS_DIR] [--split val] [--count 16]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from PIL import Image

from rnnpose.data_modules.synthetic_datamodule import SyntheticDataModule
from rnnpose.geometry.perturb import DEEPIM_TRAIN, PAPER_ROBUST
from rnnpose.objects import builtin_objects, load_bop_models
from rnnpose.visualize import contact_sheet, draw_poses


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("output", type=Path)
    parser.add_argument("--objects", default="builtin", help="'builtin' or a BOP models folder")
    parser.add_argument("--split", default="val", choices=["train", "val", "test"])
    parser.add_argument("--noise", default="paper_robust", choices=["deepim_train", "paper_robust"])
    parser.add_argument("--count", type=int, default=16)
    parser.add_argument("--columns", type=int, default=4)
    parser.add_argument("--patch-size", type=int, default=320)
    args = parser.parse_args()

    objects = builtin_objects() if args.objects == "builtin" else load_bop_models(args.objects)
    noise = {"deepim_train": DEEPIM_TRAIN, "paper_robust": PAPER_ROBUST}[args.noise]
    data = SyntheticDataModule(objects, train_size=args.count, val_size=args.count, test_size=args.count,
                               patch_size=args.patch_size, train_noise=noise, eval_noise=noise)
    dataset = data.dataset(args.split)
    tiles = []
    for i in range(args.count):
        sample = dataset[i]
        points = objects[int(sample["obj_index"])].points
        tiles.append(draw_poses(sample["image"], sample["K"], points,
                                {"init": sample["T_init"], "gt": sample["T_gt"]}))
    args.output.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(contact_sheet(tiles, args.columns)).save(args.output)
    print(f"wrote {args.output} ({args.count} {args.split} samples of {len(objects)} objects, {args.noise} noise)")


if __name__ == "__main__":
    main()
