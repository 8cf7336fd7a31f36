"""Synthetic LM-O training patches beside the real ones: a contact sheet and image statistics.

    python scripts/lmo_look.py --sheet docs/lmo_synthetic_vs_real.png data=lmo_realistic
    python scripts/lmo_look.py data=synthetic_bop          # today's samples, statistics only

The real patches are those the refiner sees on the 20 LM-O sample frames (`data=lmo_sample`,
around the published coarse poses, at the synthetic config's patch size); the synthetic ones
are training samples of `+experiment=lmo_synthetic` with the overrides given. The statistics
(`rnnpose.data_modules.image_stats`) are printed as percentiles, real beside synthetic.
Nothing is trained; the frames are only looked at.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch
from hydra import compose, initialize_config_module
from PIL import Image

import rnnpose.conf  # noqa: F401  (resolvers)
from rnnpose.data_modules.image_stats import STATISTICS, summarise
from rnnpose.hydra_utils import instantiate_datamodule
from rnnpose.visualize import contact_sheet

PERCENTILES = (10, 50, 90)


def synthetic_patches(overrides: list[str], count: int) -> tuple[list[torch.Tensor], int]:
    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        cfg = compose("train", overrides=["+experiment=lmo_synthetic", *overrides])
    dataset = instantiate_datamodule(cfg.data).dataset("train")
    return [dataset[i]["image"] for i in range(count)], dataset.patch_size


def real_patches(patch_size: int) -> list[torch.Tensor]:
    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        cfg = compose("evaluate", overrides=["data=lmo_sample", f"data.patch_size={patch_size}"])
    dataset = instantiate_datamodule(cfg.data).dataset
    samples = (dataset[i] for i in range(len(dataset)))
    return [s["image"] for s in samples if float(s["T_init"][2, 3]) > 0]  # placeholder rows have t = 0


def _tile(image: torch.Tensor) -> np.ndarray:
    return (image.clamp(0, 1).permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)


def _labelled(sheet: np.ndarray, label: str) -> np.ndarray:
    bar = np.full((28, sheet.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, label, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, sheet])


def draw_sheet(real: list[torch.Tensor], synthetic: list[torch.Tensor], path: Path, columns: int, rows: int) -> None:
    step = max(1, len(real) // (columns * rows))
    real_sheet = contact_sheet([_tile(t) for t in real[::step][: columns * rows]], columns)
    synth_sheet = contact_sheet([_tile(t) for t in synthetic[: columns * rows]], columns)
    width = max(real_sheet.shape[1], synth_sheet.shape[1])
    parts = [_labelled(real_sheet, "real: LM-O sample frames around the coarse poses"),
             _labelled(synth_sheet, "synthetic training samples")]
    parts = [np.pad(p, ((0, 0), (0, width - p.shape[1]), (0, 0)), constant_values=255) for p in parts]
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(parts)).save(path)


def print_statistics(real: list[torch.Tensor], synthetic: list[torch.Tensor]) -> None:
    ours, theirs = summarise(synthetic, PERCENTILES), summarise(real, PERCENTILES)
    head = " / ".join(f"p{p}" for p in PERCENTILES)
    print(f"| statistic | real {head} ({len(real)} patches) | synthetic {head} ({len(synthetic)} samples) |")
    print("|---|---|---|")
    for name in STATISTICS:
        print(f"| {name} | {' / '.join(f'{v:.3g}' for v in theirs[name])} | {' / '.join(f'{v:.3g}' for v in ours[name])} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the synthetic training config")
    parser.add_argument("--samples", type=int, default=150, help="synthetic samples for the statistics")
    parser.add_argument("--sheet", type=Path, help="write the contact sheet here")
    parser.add_argument("--columns", type=int, default=8)
    parser.add_argument("--rows", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)  # small images: threads cost more than they give
    synthetic, patch_size = synthetic_patches(args.overrides, args.samples)
    real = real_patches(patch_size)
    print_statistics(real, synthetic)
    if args.sheet:
        draw_sheet(real, synthetic, args.sheet, args.columns, args.rows)
        print(f"wrote {args.sheet}")


if __name__ == "__main__":
    main()
