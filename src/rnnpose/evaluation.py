"""The evaluation loop shared by `rnnpose.evaluate`, the checkpoint evaluation callback and the
end of `rnnpose.train`: refine every batch of a loader, accumulate the paper's metrics.

A refiner maps a batch (the README's sample keys) to pose estimates `B x 4 x 4` and a validity mask `B`:
`IdentityRefiner` returns the initial poses; `NetworkRefiner` runs an RNNPose network, whose
`flow_source` makes it the learned refiner or the `oracle` / `classical` baselines.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Iterable, Mapping, Protocol

import torch
from torch import Tensor
from torch.utils.data import DataLoader, Subset

from rnnpose.metrics import PoseErrorMetric, format_table
from rnnpose.models.rnnpose import FlowSource, ObjectFeatures, RNNPose
from rnnpose.objects.registry import ObjectRegistry
from rnnpose.render.base import Renderer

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


class Refiner(Protocol):
    name: str

    def __call__(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        """(T_pred B x 4 x 4, valid B bool) for a batch on the refiner's device."""
        ...


class IdentityRefiner:
    """The initial pose, unchanged."""

    name = "identity"

    def __call__(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        T_init = batch["T_init"]
        return T_init, torch.ones(T_init.shape[0], dtype=torch.bool, device=T_init.device)


class NetworkRefiner:
    """An RNNPose network in evaluation mode, without gradients.

    The 3D context and descriptors depend on the object alone; they are computed once for all
    objects of the registry on the first batch, so make a new refiner whenever the weights change.
    Only the `oracle` flow source sees `T_gt`.
    """

    def __init__(self, net: RNNPose, renderer: Renderer, objects: ObjectRegistry) -> None:
        self.net, self.renderer, self.objects = net, renderer, objects
        self.name = net.flow_source.value  # learned, oracle or classical
        self._features: ObjectFeatures | None = None

    def _object_features(self, obj_index: Tensor, device: torch.device, dtype: torch.dtype) -> ObjectFeatures:
        if self._features is None:
            points = self.objects.points.to(device=device, dtype=dtype)  # num_obj x N x 3
            self._features = self.net.encode_objects(points, self.objects.diameters.to(device=device, dtype=dtype))
        context, descriptors = self._features.context, self._features.descriptors
        return ObjectFeatures(None if context is None else context[obj_index],
                              None if descriptors is None else descriptors[obj_index])

    @torch.no_grad()
    def __call__(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        image = batch["image"]
        obj_index = batch["obj_index"]
        objects = [self.objects[i] for i in obj_index.tolist()]
        T_gt = batch["T_gt"] if self.net.flow_source is FlowSource.ORACLE else None
        features = self._object_features(obj_index.to(image.device), image.device, image.dtype)
        output = self.net(image, batch["K"], batch["T_init"], objects, self.renderer, T_gt=T_gt,
                          object_features=features)
        T_pred = output.T_final.matrix()
        return T_pred, torch.isfinite(T_pred).flatten(1).all(1)


def _to_device(batch: Mapping[str, Tensor], device: torch.device) -> dict[str, Tensor]:
    return {k: v.to(device) if isinstance(v, Tensor) else v for k, v in batch.items()}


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
    device: str | torch.device = "cpu",
    rank: int = 0,
    world_size: int = 1,
    max_batches: int | None = None,
) -> dict[str, dict]:
    """Refine every batch of `loader` and return `PoseErrorMetric.compute()` of the estimates.

    With `world_size > 1` (inside an initialised process group) rank r refines every
    world_size-th sample (`shard`) and the result is gathered over all ranks, which must all
    call this. `max_batches` limits the evaluation to the loader's first batches.
    """
    device = torch.device(device)
    if world_size > 1 and not isinstance(loader, DataLoader):
        raise ValueError("a distributed evaluation needs a DataLoader of a map-style dataset to shard")
    if isinstance(loader, DataLoader) and (world_size > 1 or max_batches is not None):
        max_samples = None if max_batches is None else max_batches * loader.batch_size
        loader, max_batches = shard(loader, rank, world_size, max_samples), None
    network = getattr(refiner, "net", None)
    was_training = network.training if network is not None else False
    if network is not None:
        network.eval()
    metric = PoseErrorMetric.from_registry(objects, sync_on_compute=world_size > 1)
    try:
        for i, batch in enumerate(loader):
            if max_batches is not None and i >= max_batches:
                break
            batch = _to_device(batch, device)
            T_pred, valid = refiner(batch)
            if "has_init" in batch:  # an instance the initial estimator missed counts as wrong
                valid = valid & batch["has_init"].bool()
            metric.update(batch["obj_index"], T_pred, batch["T_gt"], K=batch["K"], valid=valid)
        return metric.compute()
    finally:
        if network is not None:
            network.train(was_training)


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


def evaluate_split(refiner: Refiner, datamodule, split: str, output_path: str | Path, *, data: str,
                   device: str | torch.device = "cpu") -> tuple[dict[str, dict], dict, Path]:
    """`evaluate` on a DataModule's `<split>_dataloader()` and write its metrics.json record to
    `output_path`; `data` names the data in the record. Returns (result, record, path)."""
    datamodule.setup("test")
    loader = getattr(datamodule, f"{split}_dataloader")()
    result = evaluate(refiner, loader, datamodule.objects, device=device)
    record = metrics_record(result, refiner=refiner.name, data=data)
    return result, record, write_metrics(output_path, record)


def table(result: Mapping[str, dict]) -> str:
    """The per-object table of the metrics of metrics.json and the sample counts."""
    return format_table(result, metrics=TABLE_KEYS)
