"""The LightningModule of RNNPose: the network, its loss, its optimiser and what is logged.

The module owns the loss (`RNNPoseLoss`, configurable weights) and the optimiser; held-out
evaluation is the `EvaluationCallback`'s, through the same `rnnpose.Refiner` as
`rnnpose.evaluate`. The renderer is passed in or created on first use in each process (its EGL
context is per process and never pickled); the object registry comes from the DataModule
(`trainer.datamodule.objects`) or is passed in. Nothing computed in a step is kept on the module.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_warn
from torch import Tensor

from rnnpose.checkpoint import CHECKPOINT_FORMAT
from rnnpose.geometry import Pose
from rnnpose.losses import RNNPoseLoss
from rnnpose.models.loop import RefinementLoop
from rnnpose.models.outputs import RefinerOutput
from rnnpose.models.record import network_record
from rnnpose.objects.batch import ObjectBatch
from rnnpose.objects.registry import ObjectRegistry
from rnnpose.render.base import Renderer
from rnnpose.render.pyrender_backend import PyrenderRenderer

from .schedules import StretchableSchedule, training_steps


class RNNPoseModule(L.LightningModule):
    """Trains the RNNPose network (a `RefinementLoop` with a learned field estimator).

    Args:
        net: the network.
        loss: the training objective (its weights switch terms off for the ablations).
        optimizer: a partial optimiser, called with the parameters (paper: Adam, lr 1e-4).
        scheduler: a partial LR schedule (`CosineSchedule`, `BudgetSchedule`), called with the
            optimiser and the trainer and stepped every step; it runs as a `StretchableSchedule`:
            resumed with more steps, its remaining part is stretched to the new end.
        renderer: the reference renderer; default: a `PyrenderRenderer` made on first use.
        objects: the object registry; default: the DataModule's `objects`, read in `setup`.
        config: the composed run configuration as a plain dict, saved as a hyperparameter (what a
            resumed run is compared with; the network itself is saved as its `network_record`).
        patch_size, patch_padding: the observed patch the network is trained on (the DataModule's),
            saved as hyperparameters: the patch `rnnpose.Refiner.from_checkpoint` cuts.
        seed: seeds each step's random choices (the descriptor loss's pixels) together with the
            global step and the rank, so that a resumed run repeats the uninterrupted one.
    """

    def __init__(
        self,
        net: RefinementLoop,
        loss: RNNPoseLoss,
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., Any] | None = None,
        renderer: Renderer | None = None,
        objects: ObjectRegistry | None = None,
        config: dict | None = None,
        seed: int = 0,
        patch_size: int | None = None,
        patch_padding: float | None = None,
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
        self.seed = int(seed)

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

    # ------------------------------------------------------------------------------------
    def forward(self, batch: Mapping[str, Tensor], objects: ObjectBatch | None = None) -> RefinerOutput:
        """Refine a batch; `objects`: its `ObjectBatch`, looked up from `obj_index` if None."""
        if objects is None:
            objects = self.objects.batch(batch["obj_index"]).to(self.device)
        return self.net(batch["image"], batch["K"], batch["T_init"], objects, self.renderer)

    def training_step(self, batch: Mapping[str, Tensor], batch_idx: int) -> Tensor:
        objects = self.objects.batch(batch["obj_index"]).to(self.device)
        output = self(batch, objects)
        total, terms = self.loss(output, objects, Pose.from_4x4(batch["T_gt"]), batch["K"], batch.get("depth_gt"),
                                 batch.get("mask_gt"), generator=self.step_generator())
        B = total.shape[0]
        self.log("train/loss", total.mean(), prog_bar=True, on_step=True, on_epoch=True, batch_size=B)
        failed = output.iteration_failed.float().mean()
        values = {f"train/{name}": value.mean() for name, value in terms.items()}
        values["train/lm_failed"] = failed
        self.log_dict(values, on_step=True, on_epoch=True, batch_size=B)
        return total.mean()

    def step_generator(self) -> torch.Generator:
        """The generator of this step's random choices: seeded by (seed, global step, rank), not by
        any state a checkpoint would have to carry."""
        seed = np.random.SeedSequence([self.seed, self.global_step, self.global_rank]).generate_state(1, np.uint64)[0]
        return torch.Generator(device=self.device).manual_seed(int(seed))

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["rnnpose_format"] = CHECKPOINT_FORMAT
        try:  # what Refiner.from_checkpoint builds the network from
            checkpoint["network"] = network_record(self.net)
        except TypeError as err:  # a module class not marked @recorded: the run configuration rebuilds it
            rank_zero_warn(f"the checkpoint holds no network record ({err}); it loads through its configuration")

    # ------------------------------------------------------------------------------------
    def configure_optimizers(self) -> Any:
        optimizer = self.optimizer_factory(params=self.parameters())
        if self.scheduler_factory is None:
            return optimizer
        scheduler = StretchableSchedule(self.scheduler_factory(optimizer, trainer=self.trainer),
                                        training_steps(self.trainer))
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
