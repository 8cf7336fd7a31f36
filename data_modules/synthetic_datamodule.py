"""The synthetic DataModule: training, validation and test samples rendered on the fly."""

from __future__ import annotations

from typing import Callable

import lightning as L
from torch.utils.data import DataLoader

from rnnpose.geometry.perturb import DEEPIM_TRAIN, PAPER_ROBUST, PoseNoise
from rnnpose.objects.registry import ObjectRegistry
from rnnpose.render.base import Lighting
from rnnpose.render.pyrender_backend import PyrenderRenderer

from .augment import PhotometricAugmentation
from .backgrounds import BackgroundSampler
from .synthetic import LINEMOD_K, LINEMOD_SIZE, Occlusion, Split, SyntheticPoseDataset


class SyntheticDataModule(L.LightningDataModule):
    """Samples of any object registry (built-in objects, a mesh folder, a BOP models folder).

    The registry is built once, here, and handed to the model as `datamodule.objects`. Each
    DataLoader worker renders with its own EGL context, created on its first render.

    Args:
        objects: an `ObjectRegistry`, or a callable returning one (a Hydra `_partial_`).
        train_size, val_size, test_size: samples per epoch of each split.
        batch_size, num_workers: DataLoader settings (validation and test use the same).
        seed: base seed of the deterministic validation and test sets.
        patch_size, patch_padding, image_size, K, distance, rotation, colour_jitter, max_tries:
            see `SyntheticPoseDataset`.
        train_noise, eval_noise: initial-pose noise of the training and of the evaluation splits.
        lighting: lighting of the observed renders (random by default).
        background_dir: optional folder of user images mixed into the backgrounds.
        occlusion: occluder settings (None disables occluders).
        augmentation: photometric augmentation of training patches (None disables it).
    """

    def __init__(
        self,
        objects: ObjectRegistry | Callable[[], ObjectRegistry],
        train_size: int = 10_000,
        val_size: int = 64,
        test_size: int = 256,
        batch_size: int = 8,
        num_workers: int = 0,
        seed: int = 0,
        patch_size: int = 320,
        patch_padding: float = 0.5,
        image_size: tuple[int, int] = LINEMOD_SIZE,
        K: tuple[tuple[float, ...], ...] = LINEMOD_K,
        distance: tuple[float, float] = (0.5, 1.5),
        rotation: str = "uniform",
        train_noise: PoseNoise = DEEPIM_TRAIN,
        eval_noise: PoseNoise = PAPER_ROBUST,
        lighting: Lighting | None = None,
        background_dir: str | None = None,
        occlusion: Occlusion | None = Occlusion(),
        augmentation: PhotometricAugmentation | None = None,
        colour_jitter: float = 0.2,
        max_tries: int = 20,
    ) -> None:
        super().__init__()
        self.objects = objects if isinstance(objects, ObjectRegistry) else objects()
        self.batch_size, self.num_workers = int(batch_size), int(num_workers)
        self.sizes = {Split.TRAIN: train_size, Split.VAL: val_size, Split.TEST: test_size}
        self.noise = {Split.TRAIN: train_noise, Split.VAL: eval_noise, Split.TEST: eval_noise}
        lighting = lighting or Lighting(ambient=(0.3, 0.7), camera_light=(0.8, 2.0), num_directional=2,
                                        num_point=1)
        self.renderer = PyrenderRenderer(lighting=lighting)
        self.backgrounds = BackgroundSampler(image_dir=background_dir)
        self.augmentation = augmentation
        self.common = dict(
            seed=seed,
            patch_size=patch_size,
            patch_padding=patch_padding,
            image_size=tuple(image_size),
            K=K,
            distance=tuple(distance),
            rotation=rotation,
            backgrounds=self.backgrounds,
            occlusion=occlusion,
            colour_jitter=colour_jitter,
            max_tries=max_tries,
        )
        self.datasets: dict[Split, SyntheticPoseDataset] = {}

    def dataset(self, split: Split | str) -> SyntheticPoseDataset:
        split = Split(split)
        if split not in self.datasets:
            self.datasets[split] = SyntheticPoseDataset(
                self.objects,
                self.renderer,
                length=self.sizes[split],
                split=split,
                noise=self.noise[split],
                augmentation=self.augmentation if split is Split.TRAIN else None,
                **self.common,
            )
        return self.datasets[split]

    def _loader(self, split: Split) -> DataLoader:
        return DataLoader(
            self.dataset(split),
            batch_size=self.batch_size,
            shuffle=False,  # samples are drawn at random already; evaluation sets stay in order
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
            drop_last=split is Split.TRAIN,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader(Split.TRAIN)

    def val_dataloader(self) -> DataLoader:
        return self._loader(Split.VAL)

    def test_dataloader(self) -> DataLoader:
        return self._loader(Split.TEST)
