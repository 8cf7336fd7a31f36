"""The BOP file formats, read into metres and written from them: what the BOP toolkit and the
datasets of the benchmark (https://bop.felk.cvut.cz) write and read.

- `scene_gt.json`: per image, a list of `{"obj_id", "cam_R_m2c" (row-major 9), "cam_t_m2c" (mm)}`.
- `scene_camera.json`: per image, `cam_K` (row-major 9) and `depth_scale`; a dataset's
  `camera.json`: `fx, fy, cx, cy` (and `width, height`); `read_camera` reads either.
- `test_targets_bop19.json`: a list of `{"scene_id", "im_id", "obj_id", "inst_count"}`.
- results CSV: `scene_id,im_id,obj_id,score,R,t,time` with R row-major and t in mm, separated
  by spaces; several rows per image and object are allowed (the BOP results format): the
  hypotheses or initial poses of a coarse estimator, and the refined poses
  (`write_bop_csv`). Each row is checked on its own (`read_bop_results`): a bad one is rejected
  with its line and reason, never aborting the file.
- an initial pose of single mode (`read_init_pose`): a one-row results CSV, a BOP pose
  (`cam_R_m2c`, `cam_t_m2c` in mm), or a 4 x 4 in metres.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rnnpose.geometry.camera import checked_K
from rnnpose.objects.bop import MM_TO_M
from rnnpose.objects.files import USER_TEXT_ENCODING, read_json
from rnnpose.objects.io import PLAUSIBLE_DISTANCE_M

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


def write_bop_csv(path: Path, rows: list[tuple[BopEstimate, np.ndarray, float]]) -> Path:
    """A BOP results CSV of `(initial row, refined 4 x 4 pose in metres, seconds of its image)`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(RESULTS_HEADER)
        for row, T, seconds in rows:
            R = " ".join(f"{v:.12g}" for v in T[:3, :3].reshape(-1))
            t = " ".join(f"{v / MM_TO_M:.9g}" for v in T[:3, 3])
            writer.writerow([row.scene_id, row.im_id, row.obj_id, f"{row.score:.6g}", R, t, f"{seconds:.4f}"])
    return path


def read_camera(path: Path) -> tuple[np.ndarray, tuple[int, int] | None]:
    """K (3 x 3) from a BOP `camera.json` (`fx, fy, cx, cy`) or a `scene_camera.json` entry (`cam_K`),
    and the image size (width, height) where the file gives it."""
    data = read_json(path, "camera file")
    if isinstance(data, dict) and "cam_K" not in data and data and all(k.isdigit() for k in data):
        raise ValueError(f"{path}: a whole scene_camera.json ({len(data)} images); give camera= one entry of it, "
                         "{\"cam_K\": [...]}, in a file of its own (or a BOP camera.json)")
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not a BOP camera file (a JSON object with fx, fy, cx, cy or cam_K)")
    size = (int(data["width"]), int(data["height"])) if "width" in data and "height" in data else None
    if "cam_K" in data:
        return checked_K(np.asarray(data["cam_K"], dtype=np.float64).reshape(3, 3), f"{path}: cam_K"), size
    try:
        K = np.array([[data["fx"], 0, data["cx"]], [0, data["fy"], data["cy"]], [0, 0, 1]], dtype=np.float64)
    except KeyError as err:
        raise ValueError(f"{path}: not a BOP camera file (needs fx, fy, cx, cy or cam_K; missing {err})") from None
    return checked_K(K, str(path)), size


def read_init_pose(path: Path) -> np.ndarray:
    """An initial pose: JSON 4 x 4 in metres (a list, or {"T_m2c": ...}), a BOP pose in mm (JSON with
    `cam_R_m2c`/`cam_t_m2c` or `R`/`t`), or a one-row BOP results CSV (mm)."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        results = read_bop_results(path)
        if len(results.estimates) != 1:
            raise ValueError(f"{path}: a single-mode initial pose needs exactly one valid row, "
                             f"found {len(results.estimates)} ({len(results.rejected)} rejected)")
        return results.estimates[0].T_m2c
    data = read_json(path, "initial pose file")
    if isinstance(data, dict) and ("cam_R_m2c" in data or "R" in data):
        R, t = data.get("cam_R_m2c", data.get("R")), data.get("cam_t_m2c", data.get("t"))
        return pose_from_bop(np.asarray(R, dtype=np.float64).reshape(-1), np.asarray(t, dtype=np.float64).reshape(-1))
    T = np.asarray(data["T_m2c"] if isinstance(data, dict) else data, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{path}: expected a 4 x 4 pose in metres, got shape {T.shape}")
    distance, (near, far) = float(np.linalg.norm(T[:3, 3])), PLAUSIBLE_DISTANCE_M
    if np.isfinite(distance) and not near <= distance <= far:
        raise ValueError(f"{path}: |t| = {distance:.4g} m is implausible for a pose (expected {near:g} to {far:g} m): "
                         "a 4 x 4 JSON pose is in metres; is its translation in millimetres? (a JSON with "
                         "cam_R_m2c / cam_t_m2c takes millimetres)")
    return T
