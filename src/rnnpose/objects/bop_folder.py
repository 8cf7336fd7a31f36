"""A BOP dataset folder, read in one place: its models, the scenes of a split, their cameras,
ground truth and images, and the results files named relative to it. `rnnpose.refine` and the
BOP DataModule both read through it.

    <root>/models/obj_000001.ply, models_info.json      <root>/models_eval/  (optional)
    <root>/<split>/<scene_id:06d>/rgb/<im_id:06d>.png, scene_gt.json, scene_camera.json
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from rnnpose.objects.bop import load_bop_models
from rnnpose.objects.bop_format import GtInstance, read_scene_camera, read_scene_gt
from rnnpose.objects.model import DEFAULT_NUM_POINTS
from rnnpose.objects.registry import ObjectRegistry

RGB_SUFFIXES = (".png", ".jpg", ".jpeg")
SCENE_FILES = ("scene_gt.json", "scene_camera.json", "rgb")


class BopFolder:
    """The folder `root` of a BOP dataset and its split `split` (`test`, `test_primesense`...).

    `models_dir`, `eval_models_dir`: model folders relative to `root` (eval: the vertices the
    metrics use; left out where the folder does not exist). Scene files are read once and kept.
    """

    def __init__(self, root: str | Path, split: str = "test", models_dir: str = "models",
                 eval_models_dir: str | None = "models_eval") -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"BOP dataset folder {self.root} does not exist")
        self.split_dir = self.root / split
        self.models_dir, self.eval_models_dir = models_dir, eval_models_dir
        self._cameras: dict[int, dict[int, np.ndarray]] = {}
        self._gts: dict[int, dict[int, list[GtInstance]]] = {}

    def objects(self, num_points: int = DEFAULT_NUM_POINTS) -> ObjectRegistry:
        """The dataset's object models (metres), with the evaluation vertices where there are some."""
        eval_dir = self.root / self.eval_models_dir if self.eval_models_dir else None
        return load_bop_models(self.root / self.models_dir, num_points=num_points,
                               eval_models_dir=eval_dir if eval_dir is not None and eval_dir.is_dir() else None)

    def file(self, path: str | Path) -> Path:
        """A file of the dataset (e.g. a results CSV): `path` itself where absolute, else under `root`."""
        path = Path(path)
        return path if path.is_absolute() else self.root / path

    # --- scenes ---------------------------------------------------------------------------
    def scene_ids(self) -> list[int]:
        """The split's scenes (its six-digit folders), sorted."""
        if not self.split_dir.is_dir():
            raise FileNotFoundError(f"BOP split folder {self.split_dir} does not exist")
        return sorted(int(p.name) for p in self.split_dir.iterdir() if p.is_dir() and p.name.isdigit())

    def scene_dir(self, scene_id: int) -> Path:
        """The folder of a scene, checked to hold the files of a BOP scene."""
        scene = self.split_dir / f"{int(scene_id):06d}"
        if not scene.is_dir():
            raise FileNotFoundError(f"scene {scene_id} is not in the dataset: no folder {scene}")
        for required in SCENE_FILES:
            if not (scene / required).exists():
                raise FileNotFoundError(f"{scene} is not a BOP scene folder: {required} is missing")
        return scene

    def cameras(self, scene_id: int) -> dict[int, np.ndarray]:
        """`K` (3 x 3) of every image of a scene, by image id."""
        if scene_id not in self._cameras:
            self._cameras[scene_id] = read_scene_camera(self.scene_dir(scene_id) / "scene_camera.json")
        return self._cameras[scene_id]

    def ground_truth(self, scene_id: int) -> dict[int, list[GtInstance]]:
        """The annotated instances of every image of a scene, by image id."""
        if scene_id not in self._gts:
            self._gts[scene_id] = read_scene_gt(self.scene_dir(scene_id) / "scene_gt.json")
        return self._gts[scene_id]

    # --- images ---------------------------------------------------------------------------
    def camera(self, scene_id: int, im_id: int) -> np.ndarray:
        """`K` of one image; KeyError naming the file where it has none."""
        cameras = self.cameras(scene_id)
        if im_id not in cameras:
            raise KeyError(f"{self.scene_dir(scene_id)}/scene_camera.json has no camera for image {im_id}")
        return cameras[im_id]

    def rgb_path(self, scene_id: int, im_id: int) -> Path:
        """The colour image of one image id (PNG or JPEG)."""
        folder = self.scene_dir(scene_id) / "rgb"
        for suffix in RGB_SUFFIXES:
            path = folder / f"{im_id:06d}{suffix}"
            if path.is_file():
                return path
        raise FileNotFoundError(f"image {im_id} not found in {folder} (expected {im_id:06d}.png or .jpg)")

    def read_rgb(self, scene_id: int, im_id: int) -> np.ndarray:
        """One colour image, `H x W x 3` uint8."""
        path = self.rgb_path(scene_id, im_id)
        try:
            return np.asarray(Image.open(path).convert("RGB"))
        except OSError as error:
            raise ValueError(f"cannot read {path}: {error}") from error

    def has_image(self, scene_id: int, im_id: int) -> str | None:
        """None where the split has image `im_id` of scene `scene_id` with its camera, else why not."""
        try:
            self.camera(scene_id, im_id)
            self.rgb_path(scene_id, im_id)
        except (FileNotFoundError, KeyError) as err:
            return str(err).strip("'\"")
        return None
