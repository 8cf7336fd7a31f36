"""Pictures logged during training: to wandb when it is a logger, else PNG files in `<run dir>/images`."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from lightning.pytorch.loggers import WandbLogger


def log_image(trainer, key: str, image: np.ndarray) -> list[Path]:
    """Log an `H x W x 3` uint8 image: to every wandb logger of `trainer`, else as a PNG in
    `<default_root_dir>/images/<key>_step<S>.png`. Returns the files written."""
    wandb_loggers = [lg for lg in trainer.loggers if isinstance(lg, WandbLogger)]
    for logger in wandb_loggers:
        logger.log_image(key=key, images=[image], step=trainer.global_step)
    if wandb_loggers:
        return []
    folder = Path(trainer.default_root_dir) / "images"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{key.replace('/', '_')}_step{trainer.global_step:06d}.png"
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return [path]
