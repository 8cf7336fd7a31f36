"""python -m rnnpose.refine: refine the poses of a coarse estimator with any refiner.

BOP mode: a BOP dataset folder and a results CSV of initial poses in, a BOP results CSV out.

    python -m rnnpose.refine refiner=oracle data=lmo_sample output=refined.csv
    python -m rnnpose.refine refiner=learned ckpt_path=best.ckpt data=lmo_sample data.init_poses=my.csv output=refined.csv

Single mode: one image, its camera (BOP `camera.json`, or a `scene_camera.json` entry), a mesh and
an initial pose (a JSON 4 x 4 in metres, or a BOP row / `cam_R_m2c`, `cam_t_m2c` in mm) in; the
refined pose as JSON and an overlay PNG beside it out.

    python -m rnnpose.refine refiner=learned ckpt_path=best.ckpt image=rgb.png camera=camera.json \\
        mesh=obj.ply init=pose.json output=refined.json

The output CSV has the BOP columns `scene_id,im_id,obj_id,score,R,t,time` (R row-major, t in mm,
score the initial estimate's, time the seconds spent on the image). The rule for failures, the one
`rnnpose.evaluate` applies: an instance whose refinement failed (an object that cannot be seen at
its initial pose among them) and a row whose initial pose is rejected have no estimate, so their
rows are left out (the BOP toolkit then counts them as missed); `<output stem>.failed.csv` beside
the output lists each row left out with its reason.
"""

from __future__ import annotations

import rnnpose.runtime  # noqa: F401  (before torch: chooses OpenMP's wait policy)

import csv
import json
import logging
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig
from PIL import Image
from tqdm import tqdm

import rnnpose.conf  # noqa: F401  (registers the config resolvers)
from rnnpose.hydra_utils import build_refiner, overridden_keys, select_device
from rnnpose.objects import (
    BopEstimate,
    BopFolder,
    best_estimates,
    bop_object_id,
    bop_object_name,
    log_rejected,
    read_bop_results,
)
from rnnpose.objects.bop import MM_TO_M
from rnnpose.objects.bop_format import read_camera, read_init_pose, write_bop_csv
from rnnpose.refiner import Refiner, RefineResult
from rnnpose.scoring.hypotheses import best_scored, scored_rows

log = logging.getLogger(__name__)


# --- BOP mode -------------------------------------------------------------------------------
def refine_bop(refiner: Refiner, folder: BopFolder, init_poses: Path, output: Path, *,
               hypotheses: str = "best", batch_size: int = 8) -> dict:
    """Refine the rows of `init_poses` on the images of a BOP dataset; write the BOP CSV `output`.

    `hypotheses`: `best` (the highest-score valid row per image and object), `all` (every valid
    row) or `scored` (every valid row refined, the best-scoring pose per image and object kept;
    needs a scorer). With a scorer the `score` column is the scorer's value of the written pose
    in the frame. Rejected rows are reported with their line and reason, rows of an object without
    a model or of an image that the dataset does not have with the reason, and rows whose
    refinement failed (among them an object that cannot be seen at its initial pose) with the
    refiner's reason; all are left out of `output` and written, with their reasons, to
    `<output stem>.failed.csv` beside it (`failed_path`). Returns counts: rows read, rejected, of
    objects without a model, not in the dataset, refined, failed (with a scorer: accepted).
    """
    if hypotheses not in ("best", "all", "scored"):
        raise ValueError(f"hypotheses must be 'best', 'all' or 'scored', got {hypotheses!r}")
    if hypotheses == "scored" and refiner.scorer is None:
        raise ValueError("hypotheses=scored keeps the best-scoring pose: it needs a scorer (scorer=edges)")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1 (instances refined at once), got {batch_size}")
    check_output(output, input_path=init_poses)
    check_output(failed_path(output), input_path=init_poses)
    results = read_bop_results(init_poses)
    log_rejected(results)
    left_out = [LeftOut(*(r.key or ("", "", "")), "", f"{init_poses}:{r.line}: {r.reason}") for r in results.rejected]
    rows = list(best_estimates(results.estimates).values()) if hypotheses == "best" else list(results.estimates)
    known = {bop_object_id(name) for name in refiner.objects.names}
    unknown = sorted({r.obj_id for r in rows} - known)
    if unknown:
        log.warning("%s: rows of objects %s have no model in the dataset; left out", init_poses, unknown)
    by_image: dict[tuple[int, int], list[BopEstimate]] = defaultdict(list)
    no_model = [LeftOut.of(row, f"object {row.obj_id} has no model in {folder.root / folder.models_dir}")
                for row in rows if row.obj_id not in known]
    left_out += no_model
    for row in rows:
        if row.obj_id in known:
            by_image[(row.scene_id, row.im_id)].append(row)
    outside = _images_outside(folder, by_image, init_poses)
    left_out += outside
    if not by_image:
        raise ValueError(f"{init_poses}: no row to refine (read {results.rows_read}, rejected {len(results.rejected)})")
    written, failed, accepted = [], 0, 0
    for scene_id, im_id in tqdm(sorted(by_image), desc=f"refining ({refiner.name})", unit="image"):
        rgb, K, todo = folder.read_rgb(scene_id, im_id), folder.camera(scene_id, im_id), by_image[(scene_id, im_id)]
        start = time.perf_counter()
        refined: list[RefineResult] = []
        for i in range(0, len(todo), batch_size):
            chunk = todo[i:i + batch_size]
            T_gts = [_ground_truth(folder, r) for r in chunk] if refiner.uses_ground_truth else None
            refined += refiner.refine_batch([rgb] * len(chunk), [K] * len(chunk), [r.T_m2c for r in chunk],
                                            [bop_object_name(r.obj_id) for r in chunk], T_gts=T_gts)
        scored = scored_rows(refiner.scorer, rgb, K, todo, refined)
        seconds = time.perf_counter() - start
        for row, result in zip(scored, refined):
            if result.failed:
                failed += 1
                log.warning("scene %d, image %d, object %d: refinement failed (%s); row left out", scene_id, im_id,
                            row.obj_id, result.reason)
                left_out.append(LeftOut.of(row, f"refinement failed: {result.reason}"))
                continue
            written.append((row, result.T_m2c, seconds))
        accepted += sum(bool(result.accepted) for result in refined)
    if hypotheses == "scored":
        written = best_scored(written)
    write_bop_csv(output, written)
    failed_csv = write_left_out(failed_path(output), left_out)
    counts = {"rows_read": results.rows_read, "rejected": len(results.rejected), "no_model": len(no_model),
              "not_in_dataset": len(outside), "refined": len(written), "failed": failed}
    log.info("%s: %d rows read, %d rejected, %d of objects without a model, %d not in the dataset, %d refined, "
             "%d failed (left out); wrote %s; %d row(s) left out, each with its reason, in %s", init_poses,
             counts["rows_read"], counts["rejected"], counts["no_model"], counts["not_in_dataset"], counts["refined"],
             failed, output, len(left_out), failed_csv)
    if refiner.scorer is not None:
        counts["accepted"] = accepted
    if refiner.scorer is not None and refiner.loop is None:
        log.info("the %s refiner refines nothing: the %s scorer scored the initial poses (the score column%s)",
                 refiner.name, refiner.scorer.name, "; the best-scoring row kept" if hypotheses == "scored" else "")
    elif refiner.scorer is not None:
        log.info("acceptance (%s scorer, margin %g): %d of %d refined poses accepted, the others kept their "
                 "initial pose", refiner.scorer.name, refiner.scorer.margin, accepted,
                 sum(len(todo) for todo in by_image.values()))
    return counts


def _images_outside(folder: BopFolder, by_image: dict[tuple[int, int], list[BopEstimate]],
                    init_poses: Path) -> list["LeftOut"]:
    """Drop from `by_image` the images the dataset does not have, naming each and why; the rows
    dropped. A file none of whose images is in the dataset is an error naming the scenes."""
    asked = sorted({scene for scene, _ in by_image})
    dropped = []
    for key in sorted(by_image):
        reason = folder.has_image(*key)
        if reason is not None:
            rows = by_image.pop(key)
            dropped += [LeftOut.of(row, reason) for row in rows]
            log.warning("%s: %d row(s) of scene %d, image %d left out: %s", init_poses, len(rows), *key, reason)
    if dropped and not by_image:
        present = folder.scene_ids()
        raise ValueError(f"{init_poses}: no row is for an image of {folder.split_dir}: the file's rows are for scenes "
                         f"{asked}, the split holds scenes {present}")
    return dropped


@dataclass(frozen=True)
class LeftOut:
    """A row of the initial poses that is not in the output, and why (`<output>.failed.csv`)."""

    scene_id: int | str
    im_id: int | str
    obj_id: int | str
    score: float | str
    reason: str

    @classmethod
    def of(cls, row: BopEstimate, reason: str) -> "LeftOut":
        return cls(row.scene_id, row.im_id, row.obj_id, row.score, reason)


LEFT_OUT_COLUMNS = ("scene_id", "im_id", "obj_id", "score", "reason")


def failed_path(output: Path) -> Path:
    """Where BOP mode writes the rows it left out of `output` (the BOP format has no column for
    a reason): `refined.csv` -> `refined.failed.csv`."""
    output = Path(output)
    return output.with_name(f"{output.stem}.failed.csv")


def write_left_out(path: Path, rows: list[LeftOut]) -> Path:
    """`<output>.failed.csv`: one row per row of the initial poses left out (LEFT_OUT_COLUMNS; the
    header alone where none was)."""
    with Path(path).open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(LEFT_OUT_COLUMNS)
        for row in rows:
            writer.writerow([row.scene_id, row.im_id, row.obj_id,
                             f"{row.score:.6g}" if isinstance(row.score, float) else row.score, row.reason])
    return Path(path)


def check_output(output: Path, input_path: Path | None = None, key: str = "output") -> None:
    """Fail, naming `key`, where `output` cannot be written: it is the input file, or a folder on
    its way is a file."""
    output = Path(output)
    if input_path is not None and output.resolve() == Path(input_path).resolve():
        raise ValueError(f"{key}={output} is the file of initial poses it would overwrite (data.init_poses): "
                         "write the refined poses elsewhere")
    for parent in output.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{key}={output}: {parent} is a file, not a folder")
            break


def _ground_truth(folder: BopFolder, row: BopEstimate) -> np.ndarray:
    instances = [g for g in folder.ground_truth(row.scene_id).get(row.im_id, []) if g.obj_id == row.obj_id]
    if len(instances) != 1:
        raise ValueError(f"{folder.scene_dir(row.scene_id)}/scene_gt.json: image {row.im_id} has {len(instances)} "
                         f"instances of object {row.obj_id}; the oracle needs exactly one")
    return instances[0].T_m2c


# --- single mode ----------------------------------------------------------------------------
def check_image_size(rgb: np.ndarray, K: np.ndarray, size: tuple[int, int] | None, image: Path, camera: Path) -> None:
    """Fail, naming both files, where the camera does not describe the image: its size where the
    camera file gives one, else (a `scene_camera.json` entry) K's principal point, which lies
    inside the image it was calibrated for."""
    height, width = rgb.shape[:2]
    if size is not None and size != (width, height):
        raise ValueError(f"{image} is {width} x {height} pixels, the camera of {camera} is for "
                         f"{size[0]} x {size[1]}: its K does not describe this image")
    cx, cy = float(K[0, 2]), float(K[1, 2])
    if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
        raise ValueError(f"{image} is {width} x {height} pixels, but the principal point of {camera}'s K, "
                         f"({cx:.4g}, {cy:.4g}), lies outside it: its K is for another image size")


def refine_single(refiner: Refiner, image: Path, camera: Path, mesh: Path, init: Path, output: Path, *,
                  units: str, T_gt: np.ndarray | None = None) -> RefineResult:
    """Refine one pose; writes `output` (JSON) and `<output stem>_overlay.png` beside it."""
    output = Path(output)
    check_output(output)
    try:
        rgb = np.asarray(Image.open(image).convert("RGB"))
    except OSError as err:  # missing, or not an image PIL reads
        raise ValueError(f"image={image}: cannot be read as an image ({err})") from None
    K, size = read_camera(camera)
    check_image_size(rgb, K, size, image, camera)
    label = Path(mesh).stem
    refiner.add_object(label, mesh, units=units)
    result = refiner.refine(rgb, K, read_init_pose(init), label, T_gt=T_gt)
    output.parent.mkdir(parents=True, exist_ok=True)
    record = {"T_m2c": result.T_m2c.tolist(), "failed": result.failed, "reason": result.reason, "refiner": refiner.name,
              "R": result.T_m2c[:3, :3].reshape(-1).tolist(), "t_mm": (result.T_m2c[:3, 3] / MM_TO_M).tolist(),
              "T_init": result.T_init.tolist(), "trajectory": result.trajectory.tolist(),
              "accepted": result.accepted, "score": result.score}
    output.write_text(json.dumps(record, indent=2) + "\n")
    overlay = output.with_name(f"{output.stem}_overlay.png")
    Image.fromarray(result.overlay(rgb, T_gt)).save(overlay)
    if result.failed:
        log.warning("refinement (%s) FAILED: %s; the initial pose is kept in %s; overlay %s", refiner.name,
                    result.reason, output, overlay)
        return result
    log.info("refined pose (%s)%s written to %s; overlay %s", refiner.name,
             " (rejected by the scorer: initial pose kept)" if result.accepted is False else "", output, overlay)
    return result


# --- wiring ---------------------------------------------------------------------------------
def run(cfg: DictConfig):
    device = select_device(cfg.device)
    refiner = build_refiner(cfg, device, patch_size=cfg.patch_size, patch_padding=cfg.patch_padding)
    if cfg.output is None:
        raise ValueError("output=PATH is required (a .csv in BOP mode, a .json in single mode)")
    single = [cfg.get(k) for k in ("image", "camera", "mesh", "init")]
    if any(v is not None for v in single):
        if any(v is None for v in single):
            raise ValueError("single mode needs image=, camera=, mesh= and init= (got "
                             + ", ".join(f"{k}={v}" for k, v in zip(("image", "camera", "mesh", "init"), single)) + ")")
        _refuse_ignored(BOP_SETTINGS, "single mode (image=, camera=, mesh=, init=)", "BOP mode")
        T_gt = read_init_pose(Path(cfg.gt)) if cfg.get("gt") else None
        return refine_single(refiner, *(Path(v) for v in single), Path(cfg.output), units=cfg.units, T_gt=T_gt)
    _refuse_ignored(SINGLE_SETTINGS, "BOP mode", "single mode (image=, camera=, mesh=, init=)")
    data = cfg.data
    if "init_poses" not in data or "root" not in data:
        raise ValueError("BOP mode needs a BOP data config (data=lmo_sample, or data.root=... for another "
                         "dataset) with data.init_poses=<results CSV>")
    folder = BopFolder(data.root, data.split, data.models_dir, data.get("eval_models_dir"))
    init_poses = folder.file(data.init_poses)
    check_output(Path(cfg.output), input_path=init_poses)  # before the models are read
    refiner.use_objects(folder.objects(data.num_points))
    return refine_bop(refiner, folder, init_poses, Path(cfg.output), hypotheses=cfg.hypotheses,
                      batch_size=data.batch_size)


SINGLE_SETTINGS = ("units", "gt")  # what only single mode reads
BOP_SETTINGS = ("hypotheses", "data")  # and only BOP mode


def _refuse_ignored(keys: tuple[str, ...], mode: str, other: str) -> None:
    """Fail, naming them, where the command line sets keys this mode would ignore."""
    given = overridden_keys(*keys)
    if given:
        it = "it" if len(given) == 1 else "them"
        raise ValueError(f"{', '.join(f'{k}=' for k in given)}: {mode} does not read {it}, {other} does; drop {it}")


@hydra.main(version_base="1.3", config_path="pkg://rnnpose.conf", config_name="refine")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
