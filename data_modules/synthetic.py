"""Synthetic training samples rendered on the fly (the sample keys of docs/architecture.md).

Each sample places one object of the registry at a random ground-truth pose in a virtual
LINEMOD-like camera, disturbs that pose into `T_init`, and renders the observed patch
`P x P` around `T_init` directly at the patch intrinsics: the same window and `K` that a
real-data loader cuts out of a full frame with :func:`rnnpose.geometry.crops.crop_image`. Parts of the window outside the virtual frame
are black, as they are in a real crop.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from rnnpose.geometry import Camera, Pose
from rnnpose.geometry.crops import PATCH_PADDING, PATCH_SIZE, crop_affine, crop_camera, zoom_in_window
from rnnpose.geometry.perturb import DEEPIM_TRAIN, PoseNoise, perturb_pose
from rnnpose.objects.model import ObjectModel
from rnnpose.objects.registry import ObjectRegistry
from rnnpose.render.base import Renderer

from .appearance import SurfaceJitter
from .augment import PhotometricAugmentation
from .backgrounds import BackgroundSampler
from .clutter import Clutter, Layer, clutter_poses, composite, render_clutter, simplified
from .gt_poses import RotationSampling, TabletopViews, sample_gt_pose, uniform_rotation

# LINEMOD's intrinsics (BOP `camera.json`), 640 x 480.
LINEMOD_K = ((572.4114, 0.0, 325.2611), (0.0, 573.57043, 242.04899), (0.0, 0.0, 1.0))
LINEMOD_SIZE = (640, 480)


class Split(str, enum.Enum):
    TRAIN = "train"  # a stream without end: sample i of the stream is a function of (seed, i)
    VAL = "val"  # sample i is a function of (seed, i) alone
    TEST = "test"


@dataclass(frozen=True)
class NoiseCurriculum:
    """Smaller initial-pose errors first: the training noise's sigmas are scaled by `start` at the
    stream's first sample, rising linearly to 1 at sample `samples` (a step-for-step function of
    the stream index, so resumes and DataLoader workers agree)."""

    start: float = 0.3
    samples: int = 2000

    def __post_init__(self):
        if not 0 < self.start <= 1 or self.samples < 1:
            raise ValueError(f"a noise curriculum needs 0 < start <= 1 and samples >= 1, got {self}")

    def scale(self, index: int) -> float:
        return self.start + (1.0 - self.start) * min(1.0, index / self.samples)


@dataclass(frozen=True)
class Occlusion:
    """Occluders in front of the object.

    prob: probability that a sample has an occluder; object_prob: probability that it is
    another object of the registry (else a random textured polygon); max_coverage: the largest
    fraction of the object's silhouette an occluder may hide (a larger one is dropped);
    min_visible: samples whose visible silhouette is smaller than this fraction are redrawn.
    """

    prob: float = 0.5
    object_prob: float = 0.5
    max_coverage: float = 0.6
    min_visible: float = 0.3


@dataclass(frozen=True)
class SampleSettings:
    """How a synthetic sample is drawn, the same in every split of a `SyntheticPoseDataset`.

    seed: base seed of all splits.
    patch_size: P, side of the observed patch in pixels (a positive multiple of 8).
    patch_padding: padding of the patch window around the object's projection at `T_init`
        (fraction of the projected bounding-box side, on each side).
    image_size: (w, h) of the virtual full frame; K: its intrinsics.
    distance: range of the object's depth in metres.
    rotation: `uniform` on SO(3), `upper_hemisphere` viewpoints, or `TabletopViews`.
    backgrounds: background sampler (None: a default `BackgroundSampler`).
    occlusion: occluder settings, or None for none.
    colour_jitter: range of a per-channel gain on the object's colours, `1 +- colour_jitter`.
    max_tries: draws before a sample gives up with `SampleError`.
    clutter: other objects of the registry standing around the target (`Clutter`), or None.
        With clutter all objects of a sample are lit by the same lights.
    surface: brightness, gamma and saturation changes of each object's colours (`SurfaceJitter`), or None.
    """

    seed: int = 0
    patch_size: int = PATCH_SIZE
    patch_padding: float = PATCH_PADDING
    image_size: tuple[int, int] = LINEMOD_SIZE
    K: tuple[tuple[float, ...], ...] | torch.Tensor = LINEMOD_K
    distance: tuple[float, float] = (0.5, 1.5)
    rotation: RotationSampling | str | TabletopViews = RotationSampling.UNIFORM
    backgrounds: BackgroundSampler | None = None
    occlusion: Occlusion | None = Occlusion()
    colour_jitter: float = 0.2
    max_tries: int = 20
    clutter: Clutter | None = None
    surface: SurfaceJitter | None = None

    def __post_init__(self):
        if self.patch_size <= 0 or self.patch_size % 8:
            raise ValueError(f"need a patch size that is a positive multiple of 8, got patch_size={self.patch_size}")
        for name, kind in (("seed", int), ("patch_size", int), ("patch_padding", float), ("image_size", tuple),
                           ("distance", tuple), ("colour_jitter", float), ("max_tries", int)):
            object.__setattr__(self, name, kind(getattr(self, name)))  # Hydra's lists and numbers as plain ones
        if not isinstance(self.rotation, TabletopViews):
            object.__setattr__(self, "rotation", RotationSampling(self.rotation))


class SampleError(RuntimeError):
    """No valid sample could be drawn (the object never came into view)."""


class SyntheticPoseDataset(Dataset):
    """On-the-fly samples of `objects` with the sample keys of docs/architecture.md.

    Args:
        objects: the object registry.
        renderer: renders the observed images (its lighting may be random; each sample passes its
            own generator, so validation and test samples stay fixed).
        length: samples per epoch.
        split: `train` is a stream: any index >= 0 is a sample, a function of (`seed`, index) and
            of nothing else (the training sampler makes the index follow the global step and the
            rank: `data_modules.synthetic_datamodule.StreamSampler`); `val` / `test` hold `length`
            samples, deterministic in `seed` and the index. Either way the worker count and the
            global RNG change nothing.
        settings: how each sample is drawn (`SampleSettings`).
        noise: initial-pose noise (`DEEPIM_TRAIN` or `PAPER_ROBUST`).
        curriculum: training split only: the noise scaled along the stream (`NoiseCurriculum`).
        augmentation: photometric augmentation, or None.
    """

    def __init__(
        self,
        objects: ObjectRegistry,
        renderer: Renderer,
        length: int,
        split: Split | str = Split.TRAIN,
        settings: SampleSettings = SampleSettings(),
        noise: PoseNoise = DEEPIM_TRAIN,
        curriculum: NoiseCurriculum | None = None,
        augmentation: PhotometricAugmentation | None = None,
    ) -> None:
        if len(objects) == 0:
            raise ValueError("SyntheticPoseDataset needs at least one object")
        if length <= 0:
            raise ValueError(f"need length > 0, got length={length}")
        self.objects = objects
        self.renderer = renderer
        self.length = int(length)
        self.split = Split(split)
        self.settings = settings
        self.camera = Camera.from_K(torch.as_tensor(settings.K, dtype=torch.float64), settings.image_size)
        self.backgrounds = settings.backgrounds or BackgroundSampler()
        self.noise = noise
        self.curriculum = curriculum if self.split is Split.TRAIN else None
        self.augmentation = augmentation
        self._clutter_models: dict[int, ObjectModel] = {}  # object index -> its simplified model, made on first use

    def __len__(self) -> int:
        return self.length

    def generator(self, index: int) -> torch.Generator:
        """The source of all of sample `index`'s randomness."""
        if self.split is Split.TRAIN:
            seed = int(np.random.SeedSequence([self.settings.seed, index]).generate_state(1, np.uint64)[0])
        else:
            seed = (self.settings.seed * 1_000_003 + index * 7_919 + (self.split is Split.TEST)) % 2**62
        return torch.Generator().manual_seed(seed)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if index < 0 or (index >= self.length and self.split is not Split.TRAIN):
            raise IndexError(f"index {index} out of range for {self.length} samples")
        generator = self.generator(index)
        if self.split is Split.TRAIN:
            obj_index = int(torch.randint(len(self.objects), (1,), generator=generator))
        else:
            obj_index = index % len(self.objects)  # balanced, fixed evaluation sets
        noise = self.noise if self.curriculum is None else self.noise.scaled(self.curriculum.scale(index))
        for _ in range(self.settings.max_tries):
            sample = self._draw(obj_index, generator, noise)
            if sample is not None:
                return sample
        raise SampleError(f"no sample of object {self.objects[obj_index].name!r} came into view in "
                          f"{self.settings.max_tries} draws; check the distance range and the camera")

    # ------------------------------------------------------------------------------------
    def _draw(self, obj_index: int, generator: torch.Generator, noise: PoseNoise) -> dict[str, torch.Tensor] | None:
        settings, obj = self.settings, self.objects[obj_index]
        T_gt = sample_gt_pose(self.camera, obj.diameter, generator, settings.distance, settings.rotation)
        T_init = perturb_pose(T_gt, noise, generator)
        points = obj.points.to(torch.float64)
        try:
            box = zoom_in_window(T_init.unsqueeze(0), self.camera, points[None], padding=settings.patch_padding)
        except ValueError:  # T_init behind the camera: draw again
            return None
        P = settings.patch_size
        patch_camera = crop_camera(self.camera, box, P)[0]
        K = patch_camera.K
        lights = self._scene_lights(generator)
        render = self.renderer.render([obj], T_gt.matrix()[None], K[None], (P, P),
                                      generator=generator if lights is None else lights())
        mask_full = render.mask[0]
        if not mask_full.any():
            return None

        rgb = self._colours(render.rgb[0], generator)
        depth = render.depth[0]
        image = self.backgrounds((P, P), generator)
        if settings.clutter is None:
            image = torch.where(mask_full, rgb, image)
            mask = mask_full.clone()
        else:
            others = [i for i in range(len(self.objects)) if i != obj_index]
            poses = clutter_poses(settings.clutter, obj, [self.objects[i] for i in others], T_gt, patch_camera,
                                  generator)
            layers = render_clutter(self.renderer, [(self._clutter_model(others[i]), T) for i, T in poses], K,
                                    (P, P), lights, lambda rgb: self._colours(rgb, generator))
            image, mask = composite(image, Layer(rgb, depth), layers, settings.clutter.max_coverage)
        if settings.occlusion is not None and float(torch.rand(1, generator=generator)) < settings.occlusion.prob:
            image, mask = self._occlude(image, mask, depth, obj_index, T_gt, patch_camera, generator)
        if mask.sum() < (settings.occlusion.min_visible if settings.occlusion else 0.0) * mask_full.sum():
            return None

        inside = self._inside_frame(box[0], P)
        image, mask = image * inside, mask & inside
        if not mask.any():
            return None
        if self.augmentation is not None:
            image = self._augment(image, generator)
        return {
            "image": image.float().contiguous(),
            "K": K.float(),
            "T_init": T_init.matrix().float(),
            "T_gt": T_gt.matrix().float(),
            "obj_index": torch.tensor(obj_index, dtype=torch.long),
            "mask_gt": mask,
            "depth_gt": torch.where(mask, depth, torch.zeros_like(depth)).float(),
        }

    def _augment(self, image: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """The photometric augmentation, its draws (kornia's, from the global RNG) seeded by `generator`."""
        with torch.random.fork_rng(devices=[]):  # the global RNG is left as it was
            torch.manual_seed(int(torch.randint(0, 2**62, (1,), generator=generator)))
            return self.augmentation(image)

    def _colours(self, rgb: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """An object's rendered colours, varied (`colour_jitter`, `surface`), in [0, 1]."""
        rgb = (rgb * self._colour_gain(generator)).clamp(0, 1)
        return rgb if self.settings.surface is None else self.settings.surface(rgb, generator)

    def _colour_gain(self, generator: torch.Generator) -> torch.Tensor:
        if self.settings.colour_jitter <= 0:
            return torch.ones(3, 1, 1)
        return 1 + self.settings.colour_jitter * (2 * torch.rand(3, 1, 1, generator=generator) - 1)

    def _clutter_model(self, index: int) -> ObjectModel:
        if index not in self._clutter_models:
            self._clutter_models[index] = simplified(self.objects[index], self.settings.clutter.max_faces)
        return self._clutter_models[index]

    def _scene_lights(self, generator: torch.Generator):
        """With clutter: a function giving every render of the sample a generator that draws the
        same lights; without: None (the sample's generator lights the one render)."""
        if self.settings.clutter is None:
            return None
        seed = int(torch.randint(0, 2**62, (1,), generator=generator))
        return lambda: torch.Generator().manual_seed(seed)

    def _inside_frame(self, box: torch.Tensor, P: int) -> torch.Tensor:
        """`P x P` bool: patch pixels whose centre falls inside the virtual full frame."""
        M = crop_affine(box, P)  # full -> patch: u' = s u + o
        scale, offset = M[[0, 1], [0, 1]], M[:, 2]
        coords = (torch.arange(P, dtype=torch.float64)[:, None] - offset) / scale  # P x 2: (u, v) per index
        w, h = (float(v) for v in self.camera.size)
        in_x = (coords[:, 0] >= -0.5) & (coords[:, 0] <= w - 0.5)
        in_y = (coords[:, 1] >= -0.5) & (coords[:, 1] <= h - 0.5)
        return in_y[:, None] & in_x[None, :]

    def _occlude(self, image, mask, depth, obj_index, T_gt: Pose, camera: Camera, generator):
        """Paint one occluder in front of the object; drop it where it hides too much."""
        others = [i for i in range(len(self.objects)) if i != obj_index]
        use_object = others and float(torch.rand(1, generator=generator)) < self.settings.occlusion.object_prob
        if use_object:
            occ_rgb, occ_mask = self._occluding_object(others, T_gt, camera, depth, generator)
        else:
            occ_rgb, occ_mask = self._occluding_polygon(mask, generator)
        visible = mask & ~occ_mask
        if mask.sum() == 0 or 1 - visible.sum() / mask.sum() > self.settings.occlusion.max_coverage:
            return image, mask
        return torch.where(occ_mask, occ_rgb, image), visible

    def _occluding_object(self, others, T_gt: Pose, camera: Camera, depth, generator):
        P = self.settings.patch_size
        index = others[int(torch.randint(len(others), (1,), generator=generator))]
        occluder = self.objects[index]
        z = float(T_gt.t[2]) * (0.6 + 0.3 * float(torch.rand(1, generator=generator)))
        centre, _ = camera.project(T_gt.t[None, None])  # 1 x 1 x 2: the object's centre in the patch
        offset = (2 * torch.rand(2, generator=generator, dtype=torch.float64) - 1) * 0.35 * P
        position = camera.unproject((centre[0, 0] + offset)[None], torch.tensor([z], dtype=torch.float64))[0]
        T_occ = Pose.from_Rt(uniform_rotation(generator), position)
        render = self.renderer.render([occluder], T_occ.matrix()[None], camera.K[None], (P, P), generator=generator)
        in_front = render.mask[0] & ((depth == 0) | (render.depth[0] < depth))
        return render.rgb[0], in_front

    def _occluding_polygon(self, mask, generator):
        P = self.settings.patch_size
        ys, xs = torch.nonzero(mask, as_tuple=True)
        rng = np.random.default_rng(int(torch.randint(0, 2**31 - 1, (1,), generator=generator)))
        centre = np.array([float(xs.float().mean()), float(ys.float().mean())])
        extent = max(float(xs.max() - xs.min()), float(ys.max() - ys.min()), 8.0)
        centre = centre + rng.uniform(-0.5, 0.5, 2) * extent
        count = int(rng.integers(3, 8))
        angles = np.sort(rng.uniform(0, 2 * math.pi, count))
        radii = rng.uniform(0.15, 0.45, count) * extent
        corners = centre + np.stack([np.cos(angles), np.sin(angles)], 1) * radii[:, None]
        canvas = np.zeros((P, P), np.uint8)
        cv2.fillPoly(canvas, [np.round(corners).astype(np.int32)], 1)
        occ_mask = torch.from_numpy(canvas.astype(bool))
        return self.backgrounds((P, P), generator), occ_mask
