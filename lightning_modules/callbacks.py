"""The checkpoint evaluation callback: the evaluation of `rnnpose.evaluate`, during training.

Every `every_n_epochs` epochs and after the last one, the network is evaluated with the shared
loop (`rnnpose.evaluation.evaluate`) on a fixed held-out split of the DataModule; the mean
metrics are logged as `eval/<metric>`, the table is printed, logged (a wandb Table) and written
as `eval_epoch<E>.json`, and the checkpoint with the best `monitor` value is kept as `best.ckpt`.
Under DDP every rank evaluates a shard of the batches and the metrics are gathered.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import lightning as L
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.loggers import WandbLogger

from rnnpose.evaluation import METRIC_KEYS, NetworkRefiner, evaluate, metrics_record, table, write_metrics

log = logging.getLogger(__name__)


class EvaluationCallback(Callback):
    """Evaluate on a held-out split and keep the best checkpoint.

    Args:
        split: the DataModule split (`val` or `test`; its `<split>_dataloader()` is used).
        every_n_epochs: evaluation period in epochs (the last epoch is always evaluated).
        monitor: the mean metric that selects the best checkpoint (one of METRIC_KEYS).
        mode: `max` or `min`.
        dirpath: folder of `best.ckpt` and the JSON files; default `<default_root_dir>/checkpoints`.
        filename: name of the best checkpoint, without `.ckpt`.
        max_batches: evaluate only the first batches of the split.
    """

    def __init__(self, split: str = "val", every_n_epochs: int = 1, monitor: str = "add_s_0.1d", mode: str = "max",
                 dirpath: str | None = None, filename: str = "best", max_batches: int | None = None) -> None:
        if monitor not in METRIC_KEYS:
            raise ValueError(f"monitor must be one of {METRIC_KEYS}, got {monitor!r}")
        if mode not in ("max", "min"):
            raise ValueError(f"mode must be 'max' or 'min', got {mode!r}")
        if every_n_epochs < 1:
            raise ValueError(f"every_n_epochs must be >= 1, got {every_n_epochs}")
        self.split, self.every_n_epochs = split, int(every_n_epochs)
        self.monitor, self.mode = monitor, mode
        self.dirpath, self.filename, self.max_batches = dirpath, filename, max_batches
        self.best_score: float | None = None
        self.best_path: str | None = None
        self._loader = None

    def state_dict(self) -> dict:
        return {"best_score": self.best_score, "best_path": self.best_path}

    def load_state_dict(self, state_dict: dict) -> None:
        self.best_score, self.best_path = state_dict["best_score"], state_dict["best_path"]

    def _folder(self, trainer: L.Trainer) -> Path:
        return Path(self.dirpath) if self.dirpath else Path(trainer.default_root_dir) / "checkpoints"

    def _is_last_epoch(self, trainer: L.Trainer) -> bool:
        done_steps = trainer.max_steps not in (None, -1) and trainer.global_step >= trainer.max_steps
        done_epochs = trainer.max_epochs not in (None, -1) and trainer.current_epoch + 1 >= trainer.max_epochs
        return bool(done_steps or done_epochs or trainer.should_stop)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking:
            return
        if (trainer.current_epoch + 1) % self.every_n_epochs and not self._is_last_epoch(trainer):
            return
        self.run(trainer, pl_module)

    def run(self, trainer: L.Trainer, pl_module: L.LightningModule) -> dict:
        """Evaluate now; returns the metrics.json record of this evaluation."""
        if self._loader is None:
            self._loader = getattr(trainer.datamodule, f"{self.split}_dataloader")()
        refiner = NetworkRefiner(pl_module.net, pl_module.renderer, pl_module.objects)
        result = evaluate(refiner, self._loader, pl_module.objects, device=pl_module.device,
                          rank=trainer.global_rank, world_size=trainer.world_size, max_batches=self.max_batches)
        record = metrics_record(result, refiner="learned", data=self.split)
        for key, value in record["mean"].items():
            pl_module.log(f"eval/{key}", math.nan if value is None else float(value), sync_dist=True)
        folder = self._folder(trainer)
        epoch = trainer.current_epoch
        if trainer.is_global_zero:
            log.info("held-out evaluation (%s split), epoch %d, step %d:\n%s", self.split, epoch, trainer.global_step,
                     table(result))
            write_metrics(folder / f"eval_epoch{epoch:03d}.json", {**record, "epoch": epoch,
                                                                   "step": trainer.global_step})
            self._log_table(trainer, record)
        score = record["mean"].get(self.monitor)
        if score is not None and self._improves(score):
            self.best_score = float(score)
            self.best_path = str(folder / f"{self.filename}.ckpt")
            trainer.save_checkpoint(self.best_path, weights_only=False)  # every rank calls it; rank 0 writes
        return record

    @staticmethod
    def _log_table(trainer: L.Trainer, record: dict) -> None:
        """The per-object table as a wandb Table (other loggers have the JSON file)."""
        rows = [[name, *(values.get(k) for k in METRIC_KEYS)] for name, values in record["per_object"].items()]
        rows.append(["mean", *(record["mean"].get(k) for k in METRIC_KEYS)])
        for logger in trainer.loggers:
            if isinstance(logger, WandbLogger):
                logger.log_table(key="eval/table", columns=["object", *METRIC_KEYS], data=rows,
                                 step=trainer.global_step)

    def _improves(self, score: float) -> bool:
        if self.best_score is None:
            return True
        return score > self.best_score if self.mode == "max" else score < self.best_score
