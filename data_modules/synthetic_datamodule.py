"""The synthetic DataModule: training, validation and test samples rendered on the fly."""

from __future__ import annotations

import functools
import logging
import os
import signal
import threading
from typing import Callable, Iterator

import lightning as L
from torch.utils.data import DataLoader, DistributedSampler

from rnnpose.geometry.crops import PATCH_PADDING, PATCH_SIZE
from rnnpose.geometry.perturb import DEEPIM_TRAIN, PAPER_ROBUST, PoseNoise
from rnnpose.objects.registry import ObjectRegistry
from rnnpose.render.base import Lighting
from rnnpose.render.pyrender_backend import PyrenderRenderer

from .appearance import SurfaceJitter
from .augment import PhotometricAugmentation
from .backgrounds import BackgroundSampler
from .clutter import Clutter
from .synthetic import (LINEMOD_K, LINEMOD_SIZE, NoiseCurriculum, Occlusion, SampleSettings, Split,
                        SyntheticPoseDataset)

log = logging.getLogger(__name__)


class StreamSampler(DistributedSampler):
    """The indices of the training stream that one rank trains on, following the global step (a
    DistributedSampler, so that Lightning keeps it under DDP instead of putting its own in).

    The batch of rank r at global step g holds the stream's samples (g * world_size + r) *
    batch_size + j, j < batch_size: what a step trains on depends on the step alone. A run resumed
    in the middle of an epoch (where Lightning starts the epoch's loader again from its beginning,
    its batch count going on from the checkpoint's) therefore trains on what the uninterrupted run
    would have. An epoch is `steps_per_epoch` steps; each `iter()` yields the batches from the
    current step to the end of its epoch.

    Args:
        dataset: the training dataset; `len(dataset)` samples make an epoch of all ranks.
        batch_size, num_replicas, rank: the DataLoader's batch size, the world size and this rank.
        step: returns the global step of the next batch (the trainer's), or None without a
            trainer, when the sampler counts the epochs it gave itself.
    """

    def __init__(self, dataset, batch_size: int, num_replicas: int = 1, rank: int = 0,
                 step: Callable[[], int | None] = lambda: None) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=False, drop_last=True)
        self.batch_size = int(batch_size)
        self.steps_per_epoch = len(dataset) // (self.batch_size * num_replicas)
        if self.steps_per_epoch == 0:
            raise ValueError(f"{len(dataset)} training samples make no batch of {batch_size} on each of "
                             f"{num_replicas} process(es) (an incomplete batch is dropped)")
        self.step = step
        self._next_step = 0

    def __len__(self) -> int:
        return self.steps_per_epoch * self.batch_size

    def __iter__(self) -> Iterator[int]:
        start = self.step()
        start = self._next_step if start is None else start
        end = (start // self.steps_per_epoch + 1) * self.steps_per_epoch
        self._next_step = end
        for g in range(start, end):
            first = (g * self.num_replicas + self.rank) * self.batch_size
            yield from range(first, first + self.batch_size)

    def layout(self) -> dict[str, int]:
        """What, besides the step, decides the samples of a step."""
        return {"seed": self.dataset.settings.seed, "batch_size": self.batch_size, "world_size": self.num_replicas,
                "steps_per_epoch": self.steps_per_epoch}


class StreamLoader(DataLoader):
    """The training DataLoader of a `StreamSampler`. It resumes in the middle of an epoch by
    construction (the sampler follows the trainer's step), which Lightning learns from its
    `state_dict` / `load_state_dict`; the state is the stream's layout, compared on resuming."""

    def state_dict(self) -> dict[str, int]:
        return self.sampler.layout()

    def load_state_dict(self, state: dict[str, int]) -> None:
        if state != self.sampler.layout():
            log.warning("the training stream was laid out as %s and is now %s: from here on the steps train on "
                        "other samples than the uninterrupted run did", state, self.sampler.layout())


def _leave_stop_signals_to_the_trainer(worker_id: int, trainer_pid: int) -> None:
    """DataLoader workers ignore Ctrl-C (sent to the whole process group) and a SIGTERM from anyone
    but the process that loads from them (SLURM signals every process of a job): that process saves
    a checkpoint at the end of the step, stops and ends its workers; a worker that died of the
    signal first would fail the step. A SIGTERM from `trainer_pid` (torch or multiprocessing ending
    the worker) still ends it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if not hasattr(signal, "sigwaitinfo"):  # no sender to tell apart (macOS, Windows): SIGTERM keeps its default
        return
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})  # threads started from here on inherit it

    def wait() -> None:
        while signal.sigwaitinfo({signal.SIGTERM}).si_pid != trainer_pid:
            pass
        os._exit(0)

    threading.Thread(target=wait, name="sigterm", daemon=True).start()


class SyntheticDataModule(L.LightningDataModule):
    """Samples of any object registry (built-in objects, a mesh folder, a BOP models folder).

    The registry is built once, here, and handed to the model as `datamodule.objects`. Each
    DataLoader worker renders with its own EGL context, created on its first render. The training
    loader's `StreamSampler` makes each step's samples a function of (seed, global step, rank).

    Args:
        objects: an `ObjectRegistry`, or a callable returning one (a Hydra `_partial_`).
        train_size, val_size, test_size: samples per epoch of each split.
        batch_size, num_workers: DataLoader settings (validation and test use the same).
        seed: base seed of the training stream and of the validation and test sets.
        patch_size, patch_padding, image_size, K, distance, rotation, colour_jitter, max_tries, clutter,
            surface: see `SampleSettings` (built once here, shared by the splits' datasets).
        train_noise, eval_noise: initial-pose noise of the training and of the evaluation splits.
        test_noise: the test split's noise where it is not `eval_noise` (a data config that fixes
            its test set's noise, `data=lmo_heldout`, whatever `perturb@data.eval_noise` says).
        curriculum: the training noise scaled up along the stream, small errors first (None: none).
        lighting: lighting of the observed renders (random by default).
        background_dir: optional folder of user images mixed into the backgrounds.
        backgrounds: a `BackgroundSampler` (its own settings; `background_dir` is then unused).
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
        patch_size: int = PATCH_SIZE,
        patch_padding: float = PATCH_PADDING,
        image_size: tuple[int, int] = LINEMOD_SIZE,
        K: tuple[tuple[float, ...], ...] = LINEMOD_K,
        distance: tuple[float, float] = (0.5, 1.5),
        rotation: str = "uniform",
        train_noise: PoseNoise = DEEPIM_TRAIN,
        eval_noise: PoseNoise = PAPER_ROBUST,
        test_noise: PoseNoise | None = None,
        curriculum: NoiseCurriculum | None = None,
        lighting: Lighting | None = None,
        background_dir: str | None = None,
        occlusion: Occlusion | None = Occlusion(),
        augmentation: PhotometricAugmentation | None = None,
        colour_jitter: float = 0.2,
        max_tries: int = 20,
        backgrounds: BackgroundSampler | None = None,
        clutter: Clutter | None = None,
        surface: SurfaceJitter | None = None,
    ) -> None:
        super().__init__()
        self.objects = objects if isinstance(objects, ObjectRegistry) else objects()
        self.batch_size, self.num_workers = int(batch_size), int(num_workers)
        self.sizes = {Split.TRAIN: train_size, Split.VAL: val_size, Split.TEST: test_size}
        self.noise = {Split.TRAIN: train_noise, Split.VAL: eval_noise, Split.TEST: test_noise or eval_noise}
        self.curriculum = curriculum
        lighting = lighting or Lighting(ambient=(0.3, 0.7), camera_light=(0.8, 2.0), num_directional=2,
                                        num_point=1)
        self.renderer = PyrenderRenderer(lighting=lighting)
        self.augmentation = augmentation
        backgrounds = backgrounds or BackgroundSampler(image_dir=background_dir)
        self.settings = SampleSettings(
            seed=seed, patch_size=patch_size, patch_padding=patch_padding, image_size=image_size, K=K,
            distance=distance, rotation=rotation, backgrounds=backgrounds, occlusion=occlusion,
            colour_jitter=colour_jitter, max_tries=max_tries, clutter=clutter, surface=surface)
        self.patch_size, self.patch_padding = self.settings.patch_size, self.settings.patch_padding
        self.datasets: dict[Split, SyntheticPoseDataset] = {}
        self.resume_step = 0

    def resume_at(self, step: int) -> None:
        """The run resumes at global step `step`. The training stream starts there even where the
        DataLoader's workers draw their first indices before the trainer has restored its step."""
        self.resume_step = int(step)

    def dataset(self, split: Split | str) -> SyntheticPoseDataset:
        split = Split(split)
        if split not in self.datasets:
            self.datasets[split] = SyntheticPoseDataset(
                self.objects,
                self.renderer,
                length=self.sizes[split],
                split=split,
                settings=self.settings,
                noise=self.noise[split],
                curriculum=self.curriculum if split is Split.TRAIN else None,
                augmentation=self.augmentation if split is Split.TRAIN else None,
            )
        return self.datasets[split]

    def use_eval_noise(self, noise: PoseNoise) -> None:
        """Draw the validation and test sets' initial poses from `noise` from now on (the same
        objects and ground-truth poses; the patches follow the new initial poses)."""
        for split in (Split.VAL, Split.TEST):
            self.noise[split] = noise
            self.datasets.pop(split, None)

    def _loader(self, split: Split, sampler: StreamSampler | None = None) -> DataLoader:
        return (DataLoader if sampler is None else StreamLoader)(
            self.dataset(split),
            batch_size=self.batch_size,
            sampler=sampler,  # None: in order (samples are drawn at random already)
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
            drop_last=split is Split.TRAIN,
            worker_init_fn=(functools.partial(_leave_stop_signals_to_the_trainer, trainer_pid=os.getpid())
                            if self.num_workers > 0 else None),
        )

    def train_dataloader(self) -> DataLoader:
        trainer = self.trainer
        if trainer is not None and trainer.accumulate_grad_batches != 1:
            raise ValueError(f"accumulate_grad_batches={trainer.accumulate_grad_batches}: the training stream follows "
                             "the global step, one batch a step; use a larger batch size instead")
        world, rank = (trainer.world_size, trainer.global_rank) if trainer is not None else (1, 0)
        step = (lambda: max(trainer.global_step, self.resume_step)) if trainer is not None else (lambda: None)
        return self._loader(Split.TRAIN, StreamSampler(self.dataset(Split.TRAIN), self.batch_size, world, rank, step))

    def val_dataloader(self) -> DataLoader:
        return self._loader(Split.VAL)

    def test_dataloader(self) -> DataLoader:
        return self._loader(Split.TEST)
