"""The LightningModule of RNNPose: the network, its loss, its optimiser and what is logged.

The module owns the loss (`RNNPoseLoss`, configurable weights), the validation metrics
(`PoseErrorMetric`) and the pictures; the network returns the same `RefinerOutput` in training
and validation. The renderer is passed in or created on first use in each process (its EGL
context is per process and never pickled); the object registry comes from the DataModule
(`trainer.datamodule.objects`) or is passed in for evaluation. Nothing computed in a step is
kept on the module.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Mapping

import lightning as L
import torch
from lightning.pytorch.utilities import rank_zero_info
from torch import Tensor

from rnnpose.evaluation import METRIC_KEYS, table
from rnnpose.geometry import Pose
from rnnpose.losses import RNNPoseLoss
from rnnpose.metrics import PoseErrorMetric
from rnnpose.models.outputs import RefinerOutput
from rnnpose.models.rnnpose import RNNPose
from rnnpose.objects.registry import ObjectRegistry, stack_symmetries
from rnnpose.render.base import Renderer
from rnnpose.render.pyrender_backend import PyrenderRenderer

from .images import log_image, overlay_sheet


class RNNPoseModule(L.LightningModule):
    """Trains an `RNNPose` network.

    Args:
        net: the network.
        loss: the training objective (its weights switch terms off for the ablations).
        optimizer: a partial optimiser, called with the parameters (paper: Adam, lr 1e-4).
        scheduler: a partial LR scheduler, called with the optimiser and stepped every step; a
            `CosineAnnealingLR` without `T_max` anneals over all training steps.
        renderer: the reference renderer; default: a `PyrenderRenderer` made on first use.
        objects: the object registry; default: the DataModule's `objects`, read in `setup`.
        num_images: validation samples drawn in the overlay logged each epoch (0: none).
        config: the composed run configuration as a plain dict, saved as a hyperparameter so
            that a checkpoint can rebuild its network (`rnnpose.evaluate`).
    """

    def __init__(
        self,
        net: RNNPose,
        loss: RNNPoseLoss,
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., Any] | None = None,
        renderer: Renderer | None = None,
        objects: ObjectRegistry | None = None,
        num_images: int = 4,
        config: dict | None = None,
    ) -> None:
        super().__init__()
        if config is not None and type(config) is not dict:
            raise TypeError(f"config must be a plain dict (OmegaConf.to_container), got {type(config).__name__}")
        self.save_hyperparameters(ignore=["net", "loss", "optimizer", "scheduler", "renderer", "objects"])
        self.net = net
        self.loss = loss
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self._renderer = renderer
        self.objects = objects
        self.num_images = int(num_images)
        self.val_metric: PoseErrorMetric | None = None

    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            self._renderer = PyrenderRenderer()
        return self._renderer

    def setup(self, stage: str) -> None:
        if self.objects is None:
            datamodule = getattr(self.trainer, "datamodule", None)
            if datamodule is None or getattr(datamodule, "objects", None) is None:
                raise RuntimeError("RNNPoseModule needs an object registry: pass objects=... or fit with a "
                                   "DataModule that has an `objects` registry")
            self.objects = datamodule.objects
        if self.val_metric is None:
            self.val_metric = PoseErrorMetric.from_registry(self.objects)

    # ------------------------------------------------------------------------------------
    def forward(self, batch: Mapping[str, Tensor], objects: list | None = None) -> RefinerOutput:
        """Refine a batch; `objects`: its object models, looked up from `obj_index` if None."""
        if objects is None:
            objects = [self.objects[i] for i in batch["obj_index"].tolist()]
        return self.net(batch["image"], batch["K"], batch["T_init"], objects, self.renderer)

    def _step(self, batch: Mapping[str, Tensor]) -> tuple[RefinerOutput, Tensor, dict[str, Tensor]]:
        index = batch["obj_index"].cpu()
        objects = [self.objects[i] for i in index.tolist()]
        output = self(batch, objects)
        points = self.objects.points[index].to(self.device)  # B x N x 3
        diameter = self.objects.diameters[index].to(self.device)
        symmetric = self.objects.symmetric[index].to(self.device)
        symmetries = tuple(x.to(self.device) for x in stack_symmetries(objects))
        total, terms = self.loss(output, Pose.from_4x4(batch["T_gt"]), points, diameter, symmetric, batch["K"],
                                 batch.get("depth_gt"), batch.get("mask_gt"), symmetries=symmetries)
        return output, total, terms

    def _log_terms(self, split: str, total: Tensor, terms: dict[str, Tensor], output: RefinerOutput) -> None:
        batch_size = total.shape[0]
        on_step = split == "train"
        self.log(f"{split}/loss", total.mean(), prog_bar=True, on_step=on_step, on_epoch=True,
                 batch_size=batch_size, sync_dist=not on_step)
        failed = torch.stack([it.failed for cycle in output.cycles for it in cycle.iterations]).float().mean()
        values = {f"{split}/{name}": value.mean() for name, value in terms.items()}
        values[f"{split}/lm_failed"] = failed
        self.log_dict(values, on_step=on_step, on_epoch=True, batch_size=batch_size, sync_dist=not on_step)

    def training_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        output, total, terms = self._step(batch)
        self._log_terms("train", total, terms, output)
        return total.mean()

    def validation_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> None:
        output, total, terms = self._step(batch)
        self._log_terms("val", total, terms, output)
        self.val_metric.update(batch["obj_index"], output.T_final.matrix().detach(), batch["T_gt"], K=batch["K"],
                               valid=batch.get("has_init"))
        if batch_idx == 0 and self.num_images > 0 and self.trainer.is_global_zero and not self.trainer.sanity_checking:
            log_image(self.trainer, "val/overlays", overlay_sheet(batch, output, self.objects, self.num_images))

    def on_validation_epoch_end(self) -> None:
        result = self.val_metric.compute()
        self.val_metric.reset()
        if not result["per_object"]:
            return
        for key in METRIC_KEYS:
            self.log(f"val/{key}", float(result["mean"][key]), sync_dist=True)
        if not self.trainer.sanity_checking:
            rank_zero_info(f"validation, epoch {self.current_epoch}:\n{table(result)}")

    # ------------------------------------------------------------------------------------
    def configure_optimizers(self) -> Any:
        optimizer = self.optimizer_factory(params=self.parameters())
        if self.scheduler_factory is None:
            return optimizer
        kwargs = {}
        factory = self.scheduler_factory
        if (isinstance(factory, functools.partial) and factory.func is torch.optim.lr_scheduler.CosineAnnealingLR
                and "T_max" not in factory.keywords):
            kwargs["T_max"] = max(1, int(self.trainer.estimated_stepping_batches))
        scheduler = factory(optimizer, **kwargs)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
