"""Pictures logged during training: pose overlays and similarity score maps.

Each sample gives two tiles side by side: the observed patch with the initial (white), refined
(red) and ground-truth (blue) poses as projected 3D boxes, and the last iteration's LM weights
(the similarity score of Eq. 7 times the reference mask) as a colour map of the zoom-in crop.
They go to wandb when it is a logger, else to PNG files in `<run dir>/images`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import cv2
import numpy as np
from lightning.pytorch.loggers import WandbLogger
from torch import Tensor

from rnnpose.models.outputs import RefinerOutput
from rnnpose.objects.registry import ObjectRegistry
from rnnpose.visualize import contact_sheet, draw_poses


def score_map(weights: Tensor, size: int) -> np.ndarray:
    """`S x S` weights in [0, 1] -> `size x size x 3` uint8 RGB (viridis)."""
    w = (weights.detach().float().clamp(0, 1).cpu().numpy() * 255).round().astype(np.uint8)
    colour = cv2.cvtColor(cv2.applyColorMap(w, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)
    return cv2.resize(colour, (size, size), interpolation=cv2.INTER_NEAREST)


def overlay_sheet(batch: Mapping[str, Tensor], output: RefinerOutput, objects: ObjectRegistry,
                  num: int) -> np.ndarray:
    """A contact sheet of the first `num` samples: [pose overlay | score map] per row."""
    image, K = batch["image"], batch["K"]
    T_pred = output.T_final.matrix().detach()
    weights = output.cycles[-1].iterations[-1].weights
    tiles = []
    for b in range(min(num, image.shape[0])):
        obj = objects[int(batch["obj_index"][b])]
        poses = {"init": batch["T_init"][b], "pred": T_pred[b], "gt": batch["T_gt"][b]}
        poses = {k: v.detach().double().cpu().numpy() for k, v in poses.items()}
        tiles.append(draw_poses(image[b], K[b].detach().cpu().numpy(), obj.points.cpu().numpy(), poses))
        tiles.append(score_map(weights[b], image.shape[-1]))
    return contact_sheet(tiles, columns=2)


def log_image(trainer, key: str, image: np.ndarray) -> list[Path]:
    """Log an `H x W x 3` uint8 image: to every wandb logger of `trainer`, else as a PNG in
    `<default_root_dir>/images/<key>_epoch<E>_step<S>.png`. Returns the files written."""
    wandb_loggers = [lg for lg in trainer.loggers if isinstance(lg, WandbLogger)]
    for logger in wandb_loggers:
        logger.log_image(key=key, images=[image], step=trainer.global_step)
    if wandb_loggers:
        return []
    folder = Path(trainer.default_root_dir) / "images"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{key.replace('/', '_')}_epoch{trainer.current_epoch:03d}_step{trainer.global_step:06d}.png"
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return [path]

