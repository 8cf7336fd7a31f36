"""BOP scene annotations and results files, read into metres.

- `scene_gt.json`: per image, a list of `{"obj_id", "cam_R_m2c" (row-major 9), "cam_t_m2c" (mm)}`.
- `scene_camera.json`: per image, `cam_K` (row-major 9) and `depth_scale`.
- `test_targets_bop19.json`: a list of `{"scene_id", "im_id", "obj_id", "inst_count"}`.
- results CSV: `scene_id,im_id,obj_id,score,R,t,time` with R row-major and t in mm, separated
  by spaces; several rows per image and object are allowed (the BOP results format). Each row
  is checked on its own (`read_bop_results`): a bad one is rejected with its line and reason,
  never aborting the file.
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rnnpose.geometry.camera import checked_K
from rnnpose.objects.bop import MM_TO_M
from rnnpose.objects.files import USER_TEXT_ENCODING, read_json
from rnnpose.objects.io import PLAUSIBLE_DISTANCE_M

ImageObjectKey = tuple[int, int, int]  # (scene_id, im_id, obj_id)
log = logging.getLogger(__name__)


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


def read_scene_gt(path: str | Path) -> dict[int, list[GtInstance]]:
    """Ground-truth poses of one scene keyed by image id, in file order per image."""
    data = read_json(path, "BOP scene_gt.json")
    return {
        int(im_id): [GtInstance(int(g["obj_id"]), pose_from_bop(g["cam_R_m2c"], g["cam_t_m2c"])) for g in gts]
        for im_id, gts in data.items()
    }


def read_scene_camera(path: str | Path) -> dict[int, np.ndarray]:
    """Intrinsics of one scene keyed by image id: 3 x 3 float64 (OpenCV, pixels)."""
    data = read_json(path, "BOP scene_camera.json")
    return {int(im_id): checked_K(np.asarray(c["cam_K"], dtype=np.float64).reshape(3, 3),
                                  f"{path}: image {im_id}'s cam_K") for im_id, c in data.items()}


def read_test_targets(path: str | Path) -> list[BopTarget]:
    """The evaluation targets of a BOP test split (e.g. `test_targets_bop19.json`)."""
    data = read_json(path, "BOP test targets file")
    return [BopTarget(int(t["scene_id"]), int(t["im_id"]), int(t["obj_id"]), int(t["inst_count"])) for t in data]


RESULTS_HEADER = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")
ROTATION_TOL = 1e-3  # max |R^T R - I|: LM-O's own ground-truth rotations are orthonormal to ~3e-4 only
MIN_DISTANCE_MM = PLAUSIBLE_DISTANCE_M[0] / MM_TO_M  # |t| below it: a translation in metres where BOP wants mm


@dataclass(frozen=True)
class RejectedRow:
    """A row of a results file left out, and why. `key` is None where the ids do not parse."""

    path: Path
    line: int
    key: ImageObjectKey | None
    reason: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.reason}"


@dataclass(frozen=True)
class BopResults:
    """The rows of one BOP results file: the valid `estimates` and the `rejected` ones, in file order."""

    path: Path
    estimates: list[BopEstimate]
    rejected: list[RejectedRow]

    @property
    def rows_read(self) -> int:
        return len(self.estimates) + len(self.rejected)


def read_bop_results(path: str | Path) -> BopResults:
    """Every row of a BOP results CSV, each either a valid estimate or rejected with its reason.

    A row is rejected when it does not parse (not numbers, not 9 + 3 values), holds NaN or inf
    in score, R or t, is the placeholder some estimators write for a missed object (score 0,
    R = I, t = 0), has an R that is not a rotation (`max |R^T R - I| > ROTATION_TOL`, or
    det R < 0), lies behind or on the image plane (t_z <= 0), or lies within `MIN_DISTANCE_MM`
    of the camera centre (|t| < 10 mm: metres written where BOP wants millimetres). Reading
    never stops at a bad row; a wrong header raises (the file is not a results file).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"BOP results file not found: {path}")
    estimates, rejected = [], []
    with path.open(newline="", encoding=USER_TEXT_ENCODING) as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or tuple(n.strip() for n in header) != RESULTS_HEADER:
            raise ValueError(f"{path}: header must be {','.join(RESULTS_HEADER)}, got {header}")
        for row in reader:
            if not any(cell.strip() for cell in row):
                continue  # blank lines are not rows
            key = _row_key(row)
            try:
                estimates.append(_estimate_from_row(row))
            except ValueError as err:
                rejected.append(RejectedRow(path, reader.line_num, key, str(err)))
    return BopResults(path, estimates, rejected)


def _row_key(row: list[str]) -> ImageObjectKey | None:
    try:
        return (int(row[0]), int(row[1]), int(row[2]))
    except (ValueError, IndexError):
        return None


def _estimate_from_row(row: list[str]) -> BopEstimate:
    """One row as an estimate; ValueError naming what is wrong with it."""
    if len(row) != len(RESULTS_HEADER):
        raise ValueError(f"malformed row: {len(row)} fields, expected {len(RESULTS_HEADER)}")
    fields = dict(zip(RESULTS_HEADER, row))
    try:
        ids = [int(fields[k]) for k in ("scene_id", "im_id", "obj_id")]
        score, time = float(fields["score"]), float(fields["time"])
        R = np.asarray(fields["R"].split(), dtype=np.float64)
        t = np.asarray(fields["t"].split(), dtype=np.float64)
    except ValueError as err:
        raise ValueError(f"malformed row: {err}") from None
    sizes = (("R", R, 9), ("t", t, 3))
    wrong_sizes = [f"{name} has {v.size} values, expected {n}" for name, v, n in sizes if v.size != n]
    if wrong_sizes:
        raise ValueError(f"malformed row: {' and '.join(wrong_sizes)}")
    non_finite = [k for k, v in (("score", score), ("R", R), ("t", t)) if not np.isfinite(v).all()]
    if non_finite:
        raise ValueError(f"non-finite {' and '.join(non_finite)} (NaN or inf)")
    R = R.reshape(3, 3)
    if score == 0 and (R == np.eye(3)).all() and (t == 0).all():
        raise ValueError("placeholder row (score 0, R = I, t = 0): the estimator found no object")
    deviation = float(np.abs(R.T @ R - np.eye(3)).max())
    if deviation > ROTATION_TOL:
        raise ValueError(f"R is not a rotation: max |R^T R - I| = {deviation:.3g} > {ROTATION_TOL:g}")
    if np.linalg.det(R) < 0:
        raise ValueError(f"R is a reflection, not a rotation: det R = {np.linalg.det(R):.3g}")
    if t[2] <= 0:
        raise ValueError(f"t_z = {t[2]:.6g} mm: the object is not in front of the camera")
    distance = float(np.linalg.norm(t))
    if distance < MIN_DISTANCE_MM:
        raise ValueError(f"|t| = {distance:.3g} mm is within {MIN_DISTANCE_MM:g} mm of the camera centre: "
                         "a translation in metres? BOP results give t in millimetres")
    return BopEstimate(*ids, score=score, T_m2c=pose_from_bop(R.reshape(-1), t), time=time)


def best_estimates(estimates: Iterable[BopEstimate]) -> dict[ImageObjectKey, BopEstimate]:
    """The highest-score estimate per (scene, image, object); the first row wins ties."""
    best: dict[ImageObjectKey, BopEstimate] = {}
    for est in estimates:
        if est.key not in best or est.score > best[est.key].score:
            best[est.key] = est
    return best


def match_estimates(results: BopResults, keys: Iterable[ImageObjectKey]) -> dict[ImageObjectKey, BopEstimate]:
    """The best valid estimate (`best_estimates`) of each instance key that has one.

    `keys` holds one (scene, image, object) per instance, repeated for several instances of an
    object in an image. Logs one warning per rejected row (`path:line: reason`) and a summary
    line (rows read, instances matched, rows rejected). Raises ValueError when there are
    instances and no valid row matches any of them, naming the scene and object ids of both.
    """
    keys, best = list(keys), best_estimates(results.estimates)
    matched = {k: best[k] for k in keys if k in best}
    log_rejected(results)
    n_matched = sum(k in matched for k in keys)
    log.info("%s: %d rows read, %d of %d instances matched, %d rows rejected",
             results.path, results.rows_read, n_matched, len(keys), len(results.rejected))
    if keys and not matched:
        rejected = f" ({len(results.rejected)} of {results.rows_read} rows rejected)" if results.rejected else ""
        raise ValueError(
            f"{results.path}: no valid row matches an instance of the dataset{rejected}: the file's rows are for "
            f"scenes {_ids(best, 0)} and objects {_ids(best, 2)}, the dataset's instances for "
            f"scenes {_ids(keys, 0)} and objects {_ids(keys, 2)}"
        )
    return matched


def log_rejected(results: BopResults) -> None:
    """One warning per rejected row of a results file: `path:line: reason`."""
    for row in results.rejected:
        log.warning("%s", row)


def _ids(keys: Iterable[ImageObjectKey], field: int) -> list[int]:
    return sorted({k[field] for k in keys})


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
