"""The evaluation loop shared by `rnnpose.evaluate`, the checkpoint evaluation during training and
the end of `rnnpose.train`: refine every batch of a loader with an `rnnpose.Refiner`, accumulate
the paper's metrics, optionally keep per-instance errors and pictures; and the comparison of
trained weights with the baselines (`compare`) that ends a training.

One rule for failures, here and in `rnnpose.refine`: an instance whose refinement failed (its
pose could not be cropped or rendered, every solve failed, or the result is not finite) has no
estimate: it counts as wrong, and `rnnpose.refine` leaves its row out of the results CSV. So does
an instance the initial estimator missed (`has_init` False) and one whose initial pose a loader
says is not refined (`init_problem`, e.g. an object that cannot be seen at it): its
per_instance.csv row says why (a missed one has no error figures).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Mapping

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DataLoader, Subset
from tqdm import tqdm

from rnnpose.geometry.perturb import PoseNoise
from rnnpose.metrics import PoseErrorMetric, format_table, pose_errors
from rnnpose.objects.batch import ObjectBatch
from rnnpose.objects.registry import ObjectRegistry
from rnnpose.refiner import PatchRefinement, Refiner
from rnnpose.scoring.counts import AcceptanceCount, acceptance_columns

log = logging.getLogger(__name__)

# The metrics of metrics.json (accuracies and AUCs in percent).
METRIC_KEYS = (
    "add_s_0.02d",
    "add_s_0.05d",
    "add_s_0.1d",
    "auc_add_s",
    "auc_adds",
    "rot_err_deg_median",
    "trans_err_cm_median",
)
TABLE_KEYS = METRIC_KEYS + ("count",)
SPLITS = ("val", "test")  # what a DataModule evaluates on
INSTANCE_COLUMNS = ("scene_id", "im_id", "object", "add_s_init", "add_s", "add_s_init_d", "add_s_d",
                    "rot_err_deg_init", "rot_err_deg", "trans_err_cm_init", "trans_err_cm", "failed", "reason",
                    "iterations", "iterations_failed", "accepted", "score_init", "score")


@dataclass
class Evaluation:
    """What `evaluate` found: `metrics` (`PoseErrorMetric.compute()`), and where asked for, one
    row per instance (`INSTANCE_COLUMNS`) and pictures (`{object name: H x W x 3 uint8}`)."""

    metrics: dict[str, dict]
    instances: list[dict] = field(default_factory=list)
    figures: dict[str, np.ndarray] = field(default_factory=dict)
    acceptance: dict | None = None


def shard(loader: DataLoader, rank: int, world_size: int, max_samples: int | None = None) -> DataLoader:
    """The samples `rank, rank + world_size, ...` of a map-style loader's dataset (the first
    `max_samples` of them in all), batched as `loader` batches."""
    count = len(loader.dataset) if max_samples is None else min(max_samples, len(loader.dataset))
    subset = Subset(loader.dataset, range(rank, count, world_size))
    return DataLoader(subset, batch_size=loader.batch_size, num_workers=loader.num_workers,
                      collate_fn=loader.collate_fn, pin_memory=loader.pin_memory)


def evaluate(
    refiner: Refiner,
    loader: Iterable[Mapping[str, Tensor]],
    objects: ObjectRegistry,
    *,
    rank: int = 0,
    world_size: int = 1,
    max_samples: int | None = None,
    instances: bool = False,
    figures: int = 0,
    progress: bool = False,
) -> Evaluation:
    """Refine every batch of `loader` (the sample keys of docs/architecture.md) and measure the estimates.

    With `world_size > 1` (inside an initialised process group) rank r refines every
    world_size-th sample (`shard`) and the metrics are gathered over all ranks, which must all
    call this. `max_samples` limits the evaluation to the loader's first samples; `instances`
    keeps one row per instance; `figures` draws the first instance of up to that many objects;
    `progress` shows a progress bar (instances done, rate, time left).
    """
    if world_size > 1 and not isinstance(loader, DataLoader):
        raise ValueError("a distributed evaluation needs a DataLoader of a map-style dataset to shard")
    if isinstance(loader, DataLoader) and (world_size > 1 or max_samples is not None):
        loader = shard(loader, rank, world_size, max_samples)
    refiner.use_objects(objects)
    metric = PoseErrorMetric.from_registry(objects, sync_on_compute=world_size > 1)
    result = Evaluation(metrics={})
    accepted = AcceptanceCount(refiner.scorer, sync_on_compute=world_size > 1)
    total = len(loader.dataset) if isinstance(loader, DataLoader) else None
    bar = tqdm(total=total, desc=f"evaluating ({refiner.name})", unit="instance", disable=not progress)
    for batch in loader:
        bar.update(len(batch["obj_index"]))
        obj_index = batch["obj_index"]
        T_gt = batch["T_gt"]
        out = refiner.refine_patches(batch["image"], batch["K"], batch["T_init"], obj_index,
                                     T_gt=T_gt if refiner.uses_ground_truth else None)
        has_init = batch["has_init"].bool() if "has_init" in batch else torch.ones_like(out.failed.cpu())
        refined = has_init & torch.tensor([not p for p in _init_problems(batch)])  # the refinement started from T_init
        valid = ~out.failed.cpu() & refined
        batch_objects = objects.batch(obj_index)
        metric.update(batch_objects, out.T_m2c, T_gt, K=batch["K"], valid=valid)
        accepted.update(out, refined)
        if (out.failed.cpu() & refined).any():
            _log_failures(batch, batch_objects, out, refined)
        if instances or figures:
            rows = _instance_rows(batch, batch_objects, out, valid, has_init, refined)
            result.instances.extend(rows if instances else [])
            for b, row in enumerate(rows):
                if len(result.figures) < figures and row["object"] not in result.figures:
                    result.figures[row["object"]] = _figure(batch, batch_objects, out, b)
    bar.close()
    result.metrics = metric.compute()
    result.acceptance = accepted.record()
    return result


def split_loader(datamodule, split: str, key: str = "split") -> Callable[[], DataLoader]:
    """The `<split>_dataloader` of `datamodule` for an evaluation split (`SPLITS`); a ValueError
    naming the setting `key` otherwise."""
    loader_of = getattr(datamodule, f"{split}_dataloader", None) if split in SPLITS else None
    if not callable(loader_of):
        raise ValueError(f"{key}={split!r}: choose {' or '.join(SPLITS)} (the splits of {type(datamodule).__name__})")
    return loader_of


def _identity_of(batch: Mapping[str, Tensor], b: int) -> dict:
    scene = int(batch["scene_id"][b]) if "scene_id" in batch else -1
    image = int(batch["im_id"][b]) if "im_id" in batch else -1
    return {"scene_id": scene, "im_id": image}


def _init_problems(batch: Mapping) -> list[str]:
    """Why each sample's initial pose is not refined ("" where it is; a loader without the key
    refines every one)."""
    problems = batch.get("init_problem")
    return [""] * len(batch["obj_index"]) if problems is None else list(problems)


def _log_failures(batch, objects, out: PatchRefinement, refined: Tensor) -> None:
    reasons = out.reasons()
    for b in (out.failed.cpu() & refined).nonzero()[:, 0].tolist():
        where = _identity_of(batch, b)
        log.warning("refinement failed (counted wrong): scene %d, image %d, object %s: %s", where["scene_id"],
                    where["im_id"], objects.models[b].name, reasons[b])


def _instance_rows(batch, objects, out: PatchRefinement, valid: Tensor, has_init: Tensor,
                   refined: Tensor) -> list[dict]:
    """One row per instance: an instance without an initial pose has no error figures; one that was
    not refined (its `init_problem`) or whose refinement failed has its reason."""
    T_gt, K = batch["T_gt"], batch["K"]
    before = pose_errors(objects, batch["T_init"], T_gt, K, has_init)
    after = pose_errors(objects, out.T_m2c, T_gt, K, valid)
    reasons, problems = out.reasons(), _init_problems(batch)
    iterations = out.trajectory.shape[1]
    failed_steps = out.output.iteration_failed.sum(1).tolist()
    rows = []
    for b, model in enumerate(objects.models):
        d = model.diameter
        errors = {"add_s_init": float(before["add_s"][b]), "add_s": float(after["add_s"][b]),
                  "add_s_init_d": float(before["add_s"][b]) / d, "add_s_d": float(after["add_s"][b]) / d,
                  "rot_err_deg_init": float(before["rot_err"][b]), "rot_err_deg": float(after["rot_err"][b]),
                  "trans_err_cm_init": float(before["trans_err"][b]), "trans_err_cm": float(after["trans_err"][b])}
        if not bool(has_init[b]):  # no pose, no error figures
            errors = dict.fromkeys(errors, "")
        elif not bool(refined[b]):  # an initial pose, not refined: no refined figures
            errors.update(dict.fromkeys(("add_s", "add_s_d", "rot_err_deg", "trans_err_cm"), ""))
        reason = problems[b] or (reasons[b] or "" if bool(has_init[b]) else "no initial pose")
        rows.append({**_identity_of(batch, b), "object": model.name, **errors,
                     "failed": bool(out.failed[b]) or not bool(valid[b]), "reason": reason,
                     "iterations": iterations if bool(refined[b]) else 0,
                     "iterations_failed": int(failed_steps[b]) if bool(refined[b]) else 0,
                     **(acceptance_columns(out, b) if bool(refined[b]) else acceptance_columns(None, b))})
    return rows


def _figure(batch, objects, out: PatchRefinement, b: int) -> np.ndarray:
    from rnnpose.visualize import refinement_figure

    model = objects.models[b]
    T_gt = batch["T_gt"][b:b + 1]
    trajectory = torch.cat([batch["T_init"][b:b + 1], out.trajectory[b].cpu()])  # (1 + KN) x 4 x 4
    single = ObjectBatch.of([model] * len(trajectory), keys=(objects.keys[b],) * len(trajectory))
    errors = pose_errors(single, trajectory, T_gt.expand(len(trajectory), 4, 4))["add_s"] / model.diameter
    return refinement_figure(batch["image"][b], batch["K"][b], model.points, batch["T_init"][b], out.T_m2c[b].cpu(),
                             T_gt[0], errors.numpy(), title=f"{model.name}", failed=bool(out.failed[b]))


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def metrics_record(result: Mapping[str, dict], refiner: str, data: str) -> dict:
    """The content of metrics.json: `{"refiner", "data", "per_object": {name: {metric: value}},
    "mean": {metric: value}, "num_samples"}` with the metrics of METRIC_KEYS (NaN -> null)."""

    def pick(values: Mapping[str, float]) -> dict:
        return {k: _finite_or_none(float(values[k])) for k in METRIC_KEYS if k in values}

    per_object = {name: pick(values) for name, values in result["per_object"].items()}
    return {
        "refiner": refiner,
        "data": data,
        "per_object": per_object,
        "mean": pick(result["mean"]),
        "num_samples": int(result["mean"].get("count", 0)),
    }


def write_metrics(path: str | Path, record: Mapping) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path


def evaluate_split(refiner: Refiner, datamodule, split: str, output_dir: str | Path, *, data: str,
                   instances: bool = True, figures: int = 8, extra: Mapping | None = None) -> tuple[Evaluation, dict]:
    """`evaluate` on a DataModule's `<split>_dataloader()`, with a progress bar; writes
    `metrics.json` (its record, plus `extra`, plus `left_out`, the DataModule's ground-truth
    instances per object that it could not evaluate, where there are any), and with `instances` /
    `figures` `per_instance.csv` and `overlays/<object>.png`, into `output_dir`. Returns (the
    evaluation, the record)."""
    loader_of = split_loader(datamodule, split)
    datamodule.setup("test")
    result = evaluate(refiner, loader_of(), datamodule.objects, instances=instances, figures=figures, progress=True)
    record = {**metrics_record(result.metrics, refiner=refiner.name, data=data), **(extra or {})}
    left_out = getattr(datamodule, "left_out", None)
    if left_out:  # ground-truth instances of objects without a model: named, never averaged away
        record["left_out"] = dict(left_out)
        log.warning("NOT in these metrics: %d ground-truth instance(s) of objects without a model (%s); "
                    "metrics.json's left_out names them", sum(left_out.values()),
                    ", ".join(f"{name}: {n}" for name, n in left_out.items()))
    if result.acceptance is not None:
        record["acceptance"] = result.acceptance
        log.info("acceptance (%s scorer, margin %g): %d of %d refined poses accepted, %d rejected (initial pose kept)",
                 result.acceptance["scorer"], result.acceptance["margin"], result.acceptance["accepted"],
                 result.acceptance["instances"], result.acceptance["rejected"])
    output_dir = Path(output_dir)
    write_metrics(output_dir / "metrics.json", record)
    if result.instances:
        write_instances(output_dir / "per_instance.csv", result.instances)
    for name, image in result.figures.items():
        write_image(output_dir / "overlays" / f"{name}.png", image)
    return result, record


def write_instances(path: str | Path, rows: Iterable[Mapping]) -> Path:
    """`per_instance.csv`: one row per instance, the columns of INSTANCE_COLUMNS."""
    import csv

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=INSTANCE_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    return path


def write_image(path: str | Path, image: np.ndarray) -> Path:
    """An `H x W x 3` uint8 RGB image as PNG."""
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return path


def table(result: Mapping[str, dict]) -> str:
    """The per-object table of the metrics of metrics.json and the sample counts."""
    return format_table(result, metrics=TABLE_KEYS)


# --- trained weights beside the baselines ---------------------------------------------------

COMPARED = ("add_s_0.02d", "add_s_0.05d", "add_s_0.1d", "auc_add_s", "auc_adds")


def compare(trained: Mapping[str, tuple[Refiner, dict]], datamodule, split: str, output_dir: str | Path, *,
            data: str, baselines: Iterable[str] = (), noises: Mapping[str, PoseNoise] | None = None,
            figures: int = 8) -> dict:
    """Trained weights beside the baselines on a DataModule's split: the table that ends a training.

    `trained` maps a name to (a refiner, its `weights` entry, e.g. `{"checkpoint": "best",
    "step": 469}`). The first writes `metrics.json` in `output_dir`; each other one its own
    `final_<name>/metrics.json`, and its `weights` and `mean` under `<name>` in metrics.json. The
    `baselines` (`rnnpose.refiner.BASELINES` names, with the crops, cycles and solver of the first
    refiner's loop) are evaluated on the same samples (`baselines` in the record). Under each of
    `noises` (the DataModule's `use_eval_noise`) the first refiner and the baselines again:
    `metrics_<noise>.json` and `noise_<noise>/`. Logs the comparison table; returns the record
    of metrics.json.
    """
    output_dir = Path(output_dir)
    records = {}
    for name, (refiner, weights) in trained.items():
        folder = output_dir if not records else output_dir / f"final_{name}"
        result, records[name] = evaluate_split(refiner, datamodule, split, folder, data=data, figures=figures,
                                               extra={"weights": weights})
        log.info("evaluation of the %s weights (step %d) on the %s split:\n%s\nwritten to %s", weights["checkpoint"],
                 weights["step"], split, table(result.metrics), folder / "metrics.json")
    (first, (refiner, _)), *others = [(name, trained[name]) for name in records]
    record = records[first]
    for name, _ in others:
        record[name] = {"weights": records[name]["weights"], "mean": records[name]["mean"]}
    record["baselines"] = _baseline_means(baselines, refiner, datamodule, split, data)
    comparison = {"": record}
    for noise_name, noise in (noises or {}).items():
        if not hasattr(datamodule, "use_eval_noise"):
            log.warning("noises: %s has no evaluation noise to change; %s left out", type(datamodule).__name__,
                        noise_name)
            continue
        datamodule.use_eval_noise(noise)
        _, extra = evaluate_split(refiner, datamodule, split, output_dir / f"noise_{noise_name}", data=data, figures=0,
                                  extra={"weights": record["weights"], "noise": noise_name})
        extra["baselines"] = _baseline_means(baselines, refiner, datamodule, split, data)
        write_metrics(output_dir / f"metrics_{noise_name}.json", extra)
        comparison[noise_name] = extra
    write_metrics(output_dir / "metrics.json", record)
    log.info("the trained network (%s weights, step %d) beside the baselines, mean over objects:\n%s",
             record["weights"]["checkpoint"], record["weights"]["step"], comparison_table(comparison))
    return record


def _baseline_means(names: Iterable[str], like: Refiner, datamodule, split: str, data: str) -> dict:
    """Mean metrics of the baselines `names` on the split (its current noise), with `like`'s loop
    (and its scorer, if any)."""
    means = {}
    for name in names:
        refiner = Refiner.baseline(name, like.loop, renderer=like.renderer, device=like.device, scorer=like.scorer)
        result = evaluate(refiner, split_loader(datamodule, split)(), datamodule.objects)
        means[name] = metrics_record(result.metrics, refiner=name, data=data)["mean"]
    return means


def comparison_table(comparison: Mapping[str, dict]) -> str:
    """Learned and baselines, one row each per noise (`""`: the data's own eval noise)."""
    lines = ["noise          | refiner   | " + " | ".join(f"{k:>11s}" for k in COMPARED)]
    lines.append("-" * len(lines[0]))
    for noise, record in comparison.items():
        rows = {"learned": record["mean"], **record.get("baselines", {})}
        for name, mean in rows.items():
            cells = " | ".join("          -" if mean.get(k) is None else f"{mean[k]:11.2f}" for k in COMPARED)
            lines.append(f"{(noise or 'eval noise'):14s} | {name:9s} | {cells}")
    return "\n".join(lines)
