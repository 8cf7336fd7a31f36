"""BOP scene annotations and results files, read into metres.

- `scene_gt.json`: per image, a list of `{"obj_id", "cam_R_m2c" (row-major 9), "cam_t_m2c" (mm)}`.
- `scene_camera.json`: per image, `cam_K` (row-major 9) and `depth_scale`.
- `test_targets_bop19.json`: a list of `{"scene_id", "im_id", "obj_id", "inst_count"}`.
- results CSV: `scene_id,im_id,obj_id,score,R,t,time` with R row-major and t in mm, separated
  by spaces; several rows per image and object are allowed (the BOP results format).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rnnpose.objects.bop import MM_TO_M

ImageObjectKey = tuple[int, int, int]  # (scene_id, im_id, obj_id)


@dataclass(frozen=True)
class GtInstance:
    """One annotated object instance. `T_m2c`: 4 x 4 float64, metres."""

    obj_id: int
    T_m2c: np.ndarray


@dataclass(frozen=True)
class BopEstimate:
    """One row of a BOP results file. `T_m2c`: 4 x 4 float64, metres; `time` in s (-1: unknown)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    T_m2c: np.ndarray
    time: float

    @property
    def key(self) -> ImageObjectKey:
        return (self.scene_id, self.im_id, self.obj_id)


@dataclass(frozen=True)
class BopTarget:
    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int

    @property
    def key(self) -> ImageObjectKey:
        return (self.scene_id, self.im_id, self.obj_id)


def pose_from_bop(R: Iterable[float], t_mm: Iterable[float]) -> np.ndarray:
    """4 x 4 float64 model-to-camera pose in metres from BOP's row-major R and t in mm."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(list(R), dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(list(t_mm), dtype=np.float64).reshape(3) * MM_TO_M
    return T


def _read_json(path: str | Path, what: str):
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from err


def read_scene_gt(path: str | Path) -> dict[int, list[GtInstance]]:
    """Ground-truth poses of one scene keyed by image id, in file order per image."""
    data = _read_json(path, "BOP scene_gt.json")
    return {
        int(im_id): [GtInstance(int(g["obj_id"]), pose_from_bop(g["cam_R_m2c"], g["cam_t_m2c"])) for g in gts]
        for im_id, gts in data.items()
    }


def read_scene_camera(path: str | Path) -> dict[int, np.ndarray]:
    """Intrinsics of one scene keyed by image id: 3 x 3 float64 (OpenCV, pixels)."""
    data = _read_json(path, "BOP scene_camera.json")
    return {int(im_id): np.asarray(c["cam_K"], dtype=np.float64).reshape(3, 3) for im_id, c in data.items()}


def read_test_targets(path: str | Path) -> list[BopTarget]:
    """The evaluation targets of a BOP test split (e.g. `test_targets_bop19.json`)."""
    data = _read_json(path, "BOP test targets file")
    return [BopTarget(int(t["scene_id"]), int(t["im_id"]), int(t["obj_id"]), int(t["inst_count"])) for t in data]


def read_bop_results_csv(path: str | Path) -> list[BopEstimate]:
    """All rows of a BOP results CSV, in file order (poses in metres)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"BOP results file not found: {path}")
    expected = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]
    estimates = []
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or [n.strip() for n in reader.fieldnames] != expected:
            raise ValueError(f"{path}: header must be {','.join(expected)}, got {reader.fieldnames}")
        for line, row in enumerate(reader, start=2):
            try:
                estimates.append(
                    BopEstimate(
                        scene_id=int(row["scene_id"]),
                        im_id=int(row["im_id"]),
                        obj_id=int(row["obj_id"]),
                        score=float(row["score"]),
                        T_m2c=pose_from_bop(map(float, row["R"].split()), map(float, row["t"].split())),
                        time=float(row["time"]),
                    )
                )
            except (ValueError, TypeError, AttributeError) as err:
                raise ValueError(f"{path}, line {line}: malformed row ({err})") from err
    return estimates


def best_estimates(estimates: Iterable[BopEstimate]) -> dict[ImageObjectKey, BopEstimate]:
    """The highest-score estimate per (scene, image, object); the first row wins ties."""
    best: dict[ImageObjectKey, BopEstimate] = {}
    for est in estimates:
        if est.key not in best or est.score > best[est.key].score:
            best[est.key] = est
    return best


@dataclass(frozen=True)
class EvalPairs:
    """Ground truth paired with estimates, one row per GT instance (`P` rows).

    `obj_id` P int64; `T_gt`, `T_pred` P x 4 x 4 float64 (identity where missing);
    `valid` P bool (False: no estimate, which counts as wrong); `keys` the (scene, image, object).
    """

    keys: list[ImageObjectKey]
    obj_id: np.ndarray
    T_gt: np.ndarray
    T_pred: np.ndarray
    valid: np.ndarray


def pair_estimates_with_gt(
    scene_gts: Mapping[int, Mapping[int, list[GtInstance]]],
    estimates: Mapping[ImageObjectKey, BopEstimate],
    targets: Iterable[BopTarget] | None = None,
) -> EvalPairs:
    """One row per GT instance to evaluate, with the estimate of its image and object.

    `scene_gts` maps scene id to `read_scene_gt` output. With `targets`, only the targeted
    (scene, image, object) triples are evaluated; otherwise every annotated instance is.
    Objects with one instance per image only (as in LM-O and LINEMOD): several instances of
    one object in an image need a BOP-style matching this function does not do.
    """
    if targets is None:
        keys = [(s, im, g.obj_id) for s, gts in scene_gts.items() for im, inst in gts.items() for g in inst]
    else:
        keys = [t.key for t in targets]
    rows_gt, rows_pred, valid = [], [], []
    for scene_id, im_id, obj_id in keys:
        try:
            instances = [g for g in scene_gts[scene_id][im_id] if g.obj_id == obj_id]
        except KeyError:
            raise KeyError(f"no ground truth for scene {scene_id} image {im_id}") from None
        if len(instances) != 1:
            raise ValueError(
                f"scene {scene_id} image {im_id}: {len(instances)} instances of object {obj_id}; "
                "pairing supports exactly one instance per object"
            )
        rows_gt.append(instances[0].T_m2c)
        est = estimates.get((scene_id, im_id, obj_id))
        rows_pred.append(np.eye(4) if est is None else est.T_m2c)
        valid.append(est is not None)
    return EvalPairs(
        keys=keys,
        obj_id=np.asarray([k[2] for k in keys], dtype=np.int64),
        T_gt=np.asarray(rows_gt, dtype=np.float64).reshape(-1, 4, 4),
        T_pred=np.asarray(rows_pred, dtype=np.float64).reshape(-1, 4, 4),
        valid=np.asarray(valid, dtype=bool),
    )
