"""Real images in BOP format (LINEMOD, Occlusion-LINEMOD, YCB-Video) for refinement.

A BOP split folder holds one folder per scene with `rgb/`, `scene_gt.json` and
`scene_camera.json`. Each sample is one annotated object instance: the observed patch `P x P`
cut out of the full frame around the initial pose (the same window and intrinsics as
:class:`~rnnpose.data_modules.synthetic.SyntheticPoseDataset`), with `T_gt`. Initial poses come
from a BOP results CSV (the highest-score row per image and object), or from the ground truth
disturbed with a `PoseNoise` (the paper's robustness protocol).
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import lightning as L
import numpy as np
import torch
from PIL import Image
from torch.utils.data import DataLoader, Dataset

from rnnpose.geometry import Camera, Pose
from rnnpose.geometry.crops import PATCH_PADDING, PATCH_SIZE, observed_patch
from rnnpose.geometry.perturb import PoseNoise, perturb_pose
from rnnpose.initial_view import initial_view, small_view_note, view_problem
from rnnpose.objects import BopFolder, ObjectRegistry, bop_object_id, bop_object_name, match_estimates, read_bop_results
from rnnpose.objects.model import DEFAULT_NUM_POINTS

log = logging.getLogger(__name__)

# An initial pose for instances the estimator missed: the object 1 m in front of the camera.
# The refiner runs on it like on any other, and the sample counts as wrong (`has_init` False).
_MISSING_INIT = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 1.0], [0, 0, 0, 1.0]])


@dataclass(frozen=True)
class _Instance:
    scene_id: int
    im_id: int
    rgb: Path
    K: np.ndarray
    obj_index: int
    T_gt: np.ndarray
    T_init: np.ndarray | None


def scan_split(split_dir: Path, objects: ObjectRegistry, scene_ids=None, left_out: Counter | None = None
               ) -> list[tuple[int, int, Path, np.ndarray, int, np.ndarray]]:
    """Every annotated instance of a known object: (scene, image, rgb path, K, obj_index, T_gt);
    `left_out` counts, per BOP object id, the instances of objects `objects` does not have."""
    split_dir = Path(split_dir)
    folder = BopFolder(split_dir.parent, split_dir.name)
    scenes = folder.scene_ids()
    if scene_ids is not None:
        scenes = [s for s in scenes if s in set(scene_ids)]
    if not scenes:
        raise ValueError(f"{split_dir} holds no BOP scene folders (six-digit names with scene_gt.json inside)")
    names = set(objects.names)
    rows = []
    for scene_id in scenes:
        for im_id, instances in sorted(folder.ground_truth(scene_id).items()):
            K, rgb = folder.camera(scene_id, im_id), folder.rgb_path(scene_id, im_id)
            for inst in instances:
                name = bop_object_name(inst.obj_id)
                if name in names:
                    rows.append((scene_id, im_id, rgb, K, objects.index(name), inst.T_m2c))
                elif left_out is not None:
                    left_out[inst.obj_id] += 1
    return rows


class BopRefinementDataset(Dataset):
    """Object instances of a BOP split with initial poses.

    Args:
        split_dir: the split folder (e.g. `.../lmo/test`).
        objects: the registry of the split's objects (BOP names `obj_000001`...).
        init_poses: a BOP results CSV of initial poses; instances without a valid row (rejected rows
            are logged with their line) get `has_init` False.
        noise: without `init_poses`, disturb the ground truth with this noise instead (seeded per instance).
        patch_size, patch_padding: the observed patch around the initial pose.
        scene_ids: restrict to these scenes.
        seed: base seed of the noise.
        models_source: where `objects` were read (named where a ground-truth object has no model).

    The instances of an object `objects` does not have are left out, named in a warning and
    counted in `left_out` (`{object name: instances}`). A sample's `init_problem` says why its
    initial pose is not refined ("" where it is): none in `init_poses`, not usable, or the object
    cannot be seen at it (`rnnpose.initial_view`); the evaluation counts such an instance wrong.
    """

    def __init__(self, split_dir: str | Path, objects: ObjectRegistry, init_poses: str | Path | None = None,
                 noise: PoseNoise | None = None, patch_size: int = PATCH_SIZE, patch_padding: float = PATCH_PADDING,
                 scene_ids=None, seed: int = 0, models_source: str = "the object registry") -> None:
        if (init_poses is None) == (noise is None):
            raise ValueError("give exactly one source of initial poses: init_poses (a results CSV) or noise")
        self.objects, self.noise, self.seed = objects, noise, int(seed)
        self.patch_size, self.patch_padding = int(patch_size), float(patch_padding)
        left_out: Counter = Counter()
        rows = scan_split(Path(split_dir), objects, scene_ids, left_out)
        self.left_out = {bop_object_name(obj_id): n for obj_id, n in sorted(left_out.items())}
        for name, n in self.left_out.items():
            log.warning("%s: %d ground-truth instance(s) of %s (object %d) are NOT evaluated: %s has no model of it "
                        "(add its entry and model to evaluate them)", split_dir, n, name, bop_object_id(name),
                        models_source)
        self.init_poses = None if init_poses is None else Path(init_poses)
        keys = [(scene_id, im_id, bop_object_id(objects[obj_index].name)) for scene_id, im_id, _, _, obj_index, _ in rows]
        estimates = {}
        if init_poses is not None:  # rejected rows are dropped first: an instance's valid hypothesis wins
            estimates = match_estimates(read_bop_results(init_poses), keys)
        self.instances = [
            _Instance(scene_id, im_id, rgb, K, obj_index, T_gt, estimates[key].T_m2c if key in estimates else None)
            for key, (scene_id, im_id, rgb, K, obj_index, T_gt) in zip(keys, rows)
        ]
        if not self.instances:
            raise ValueError(f"{split_dir}: no annotated instance of the objects {objects.names}")

    def __len__(self) -> int:
        return len(self.instances)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        inst = self.instances[index]
        T_gt = Pose.from_4x4(torch.from_numpy(inst.T_gt))
        has_init = self.noise is not None or inst.T_init is not None
        name = self.objects[inst.obj_index].name
        problem = "" if has_init else (f"no initial pose: {self.init_poses} has no valid row for scene "
                                       f"{inst.scene_id}, image {inst.im_id}, object {bop_object_id(name)}")
        if self.noise is not None:
            generator = torch.Generator().manual_seed(self.seed * 1_000_003 + index)
            T_init = perturb_pose(T_gt, self.noise, generator)
        else:
            T_init = Pose.from_4x4(torch.from_numpy(inst.T_init if has_init else _MISSING_INIT))
        try:
            image = np.asarray(Image.open(inst.rgb).convert("RGB"), dtype=np.float32) / 255.0
        except OSError as error:
            raise ValueError(f"cannot read {inst.rgb}: {error}") from error
        image_t = torch.from_numpy(image).permute(2, 0, 1)[None].double()  # 1 x 3 x H x W
        camera = Camera.from_K(torch.from_numpy(inst.K), (image.shape[1], image.shape[0]))
        model = self.objects[inst.obj_index]
        points = model.points.double()[None]
        if has_init:
            view = initial_view(model, T_init.matrix(), inst.K, (image.shape[1], image.shape[0]))
            problem = view_problem(model, view, inst.K) or ""
            note = small_view_note(model, view)
            if problem or note:
                log.warning("scene %d, image %d, %s: %s", inst.scene_id, inst.im_id, name,
                            f"{problem}; counted wrong" if problem else note)
        try:
            patch, patch_camera, _ = observed_patch(image_t, camera, T_init.unsqueeze(0), points, self.patch_size,
                                                    self.patch_padding)
        except ValueError as error:  # an estimate that cannot be cropped (behind the camera): a missed instance
            log.warning("scene %d, image %d, %s: initial pose not usable (%s); counted as missed", inst.scene_id,
                        inst.im_id, name, error)
            problem = f"initial pose not usable: {error}"
            has_init, T_init = False, Pose.from_4x4(torch.from_numpy(_MISSING_INIT))
            patch, patch_camera, _ = observed_patch(image_t, camera, T_init.unsqueeze(0), points, self.patch_size,
                                                    self.patch_padding)
        return {
            "image": patch[0].float().clamp(0, 1),
            "K": patch_camera.K[0].float(),
            "T_init": T_init.matrix().float(),
            "T_gt": T_gt.matrix().float(),
            "obj_index": torch.tensor(inst.obj_index, dtype=torch.long),
            "has_init": torch.tensor(has_init),
            "init_problem": problem,
            "scene_id": torch.tensor(inst.scene_id),
            "im_id": torch.tensor(inst.im_id),
        }


class BopDataModule(L.LightningDataModule):
    """Evaluation on a BOP split (`val` and `test` read the same instances).

    Args:
        root: the dataset folder (holding `models/`, and the split folder).
        split: the split folder name under `root` (`test`, `test_primesense`...).
        models_dir, eval_models_dir: model folders relative to `root` (eval: vertices for metrics).
        init_poses: a BOP results CSV (absolute, or relative to `root`); without one the
            ground truth is disturbed with `eval_noise`.
        eval_noise: the noise of the robustness protocol (used without `init_poses`).
        num_points: surface points per object model.
        batch_size, num_workers, patch_size, patch_padding, scene_ids, seed: as the dataset.
    """

    def __init__(self, root: str, split: str = "test", models_dir: str = "models",
                 eval_models_dir: str | None = "models_eval", init_poses: str | None = None,
                 eval_noise: PoseNoise | None = None,
                 num_points: int = DEFAULT_NUM_POINTS, batch_size: int = 8, num_workers: int = 0,
                 patch_size: int = PATCH_SIZE, patch_padding: float = PATCH_PADDING, scene_ids=None,
                 seed: int = 0) -> None:
        super().__init__()
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        folder = BopFolder(root, split, models_dir, eval_models_dir)
        self.objects = folder.objects(num_points)
        csv = None if init_poses is None else folder.file(init_poses)
        self.dataset = BopRefinementDataset(folder.split_dir, self.objects, csv, None if csv else eval_noise,
                                            patch_size, patch_padding, scene_ids, seed,
                                            models_source=str(folder.root / models_dir / "models_info.json"))
        self.left_out = self.dataset.left_out  # {object name: ground-truth instances not evaluated}
        self.batch_size, self.num_workers = int(batch_size), int(num_workers)
        self.patch_size, self.patch_padding = self.dataset.patch_size, self.dataset.patch_padding

    def _loader(self) -> DataLoader:
        return DataLoader(self.dataset, batch_size=self.batch_size, shuffle=False, num_workers=self.num_workers)

    def val_dataloader(self) -> DataLoader:
        return self._loader()

    def test_dataloader(self) -> DataLoader:
        return self._loader()
