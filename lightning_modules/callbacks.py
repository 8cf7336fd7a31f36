"""The checkpoint evaluation callback: the evaluation of `rnnpose.evaluate`, during training.

Every `every_n_train_steps` steps and when training ends, the network is evaluated with the
shared loop (`rnnpose.evaluation.evaluate`, through an `rnnpose.Refiner`) on a fixed held-out
split of the DataModule: the mean metrics are logged as `eval/<metric>`, the table is printed and
written as `eval_step<S>.json`, and the checkpoint with the best `monitor` value is kept as
`best.ckpt` (a tie goes to the later checkpoint: with small held-out sets ties are common, and the
later weights have trained longer). The identity and classical refiners are evaluated once on the
same split; `curves.png` in the run directory shows the loss terms and the held-out metrics
against step with those baselines as horizontal lines. Under DDP every rank evaluates a shard.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import lightning as L
import numpy as np
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.loggers import WandbLogger

from rnnpose.evaluation import METRIC_KEYS, evaluate, metrics_record, split_loader, table, write_metrics
from rnnpose.refiner import Refiner, check_baselines
from rnnpose.visualize import contact_sheet

from .curves import plot_curves
from .images import log_image
from .period import Period

log = logging.getLogger(__name__)


class EvaluationCallback(Callback):
    """Evaluate on a held-out split, keep the best checkpoint, draw the learning curves.

    Args:
        split: the DataModule split (`val` or `test`; its `<split>_dataloader()` is used).
        every_n_train_steps: evaluation period in training steps (training's end is always evaluated).
        every_n_minutes: an evaluation period in minutes of training instead (or as well), for runs
            that a time budget ends (rank 0's clock decides, for every rank: a `Period`).
        monitor: the mean metric that selects the best checkpoint (one of METRIC_KEYS).
        mode: `max` or `min`.
        dirpath: folder of `best.ckpt` and the JSON files; default `<default_root_dir>/checkpoints`.
        filename: name of the best checkpoint, without `.ckpt`.
        max_samples: evaluate only the split's first samples.
        baselines: refiners evaluated once on the split for comparison (`BASELINES` names).
        num_figures: refinement figures (one per object) logged per evaluation.
    """

    def __init__(self, split: str = "val", every_n_train_steps: int | None = 1000,
                 every_n_minutes: float | None = None, monitor: str = "add_s_0.1d",
                 mode: str = "max", dirpath: str | None = None, filename: str = "best",
                 max_samples: int | None = None, baselines: tuple[str, ...] = ("identity", "classical"),
                 num_figures: int = 4) -> None:
        if monitor not in METRIC_KEYS:
            raise ValueError(f"monitor must be one of {METRIC_KEYS}, got {monitor!r}")
        if mode not in ("max", "min"):
            raise ValueError(f"mode must be 'max' or 'min', got {mode!r}")
        self.split = split
        self.period = Period(every_n_train_steps, every_n_minutes)
        self.monitor, self.mode = monitor, mode
        self.dirpath, self.filename, self.max_samples = dirpath, filename, max_samples
        self.baselines, self.num_figures = check_baselines(baselines, "baselines"), int(num_figures)
        self.best_score: float | None = None
        self.best_path: str | None = None
        self.best_step: int | None = None
        self.history: list[dict] = []  # {"step", "train/<term>": value} per training step
        self.evaluations: list[dict] = []  # {"step", <metric>: value} per evaluation
        self.baseline_records: dict[str, dict] = {}
        self._loader = None
        self._last_evaluated_step: int | None = None

    # --- state ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"best_score": self.best_score, "best_path": self.best_path, "best_step": self.best_step,
                "history": self.history, "evaluations": self.evaluations, "baselines": self.baseline_records,
                "last_evaluated_step": self._last_evaluated_step}

    def load_state_dict(self, state_dict: dict) -> None:
        self.best_score, self.best_path = state_dict["best_score"], state_dict["best_path"]
        self.best_step = state_dict.get("best_step")
        self.history = list(state_dict.get("history", []))
        self.evaluations = list(state_dict.get("evaluations", []))
        self.baseline_records = dict(state_dict.get("baselines", {}))
        self._last_evaluated_step = state_dict.get("last_evaluated_step")  # a run resumed there evaluates it once

    def folder(self, trainer: L.Trainer) -> Path:
        return Path(self.dirpath) if self.dirpath else Path(trainer.default_root_dir) / "checkpoints"

    # --- hooks ---------------------------------------------------------------------------
    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        for name in self.baselines:
            if name not in self.baseline_records:
                self.baseline_records[name], _, _ = self._evaluate(trainer, pl_module,
                                                                   self._baseline(name, pl_module), figures=0)
                if trainer.is_global_zero:
                    log.info("held-out baseline %s (%s split): add_s_0.1d %.2f, auc_add_s %.2f", name, self.split,
                             self.baseline_records[name]["mean"]["add_s_0.1d"] or 0.0,
                             self.baseline_records[name]["mean"]["auc_add_s"] or 0.0)
        self.period.restart()

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, batch, batch_idx: int) -> None:
        values = {k[: -len("_step")]: float(v) for k, v in trainer.callback_metrics.items()
                  if k.startswith("train/") and k.endswith("_step")}
        if values:
            self.history.append({"step": trainer.global_step, **values})
        if self.period.due(trainer):
            self.run(trainer, pl_module)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._last_evaluated_step != trainer.global_step and trainer.global_step > 0:
            self.run(trainer, pl_module)

    # --- evaluation ----------------------------------------------------------------------
    def run(self, trainer: L.Trainer, pl_module: L.LightningModule) -> dict:
        """Evaluate the network now; returns the metrics.json record of this evaluation."""
        refiner = Refiner(pl_module.net, renderer=pl_module.renderer, device=pl_module.device)
        record, figures, metrics = self._evaluate(trainer, pl_module, refiner, figures=self.num_figures)
        step = trainer.global_step
        self._last_evaluated_step = step
        self.period.restart()
        for logger in trainer.loggers:  # not pl_module.log: this also runs when training ends
            logger.log_metrics({f"eval/{k}": math.nan if v is None else float(v) for k, v in record["mean"].items()},
                               step=step)
        self.evaluations.append({"step": step, **record["mean"]})
        folder = self.folder(trainer)
        if trainer.is_global_zero:
            log.info("held-out evaluation (%s split), step %d:\n%s", self.split, step, table(metrics))
            write_metrics(folder / f"eval_step{step:06d}.json", {**record, "epoch": trainer.current_epoch,
                                                                  "step": step})
            self._log_table(trainer, record)
            if figures:
                log_image(trainer, "eval/refinements", contact_sheet(_same_size(list(figures.values())), columns=2))
            self.draw_curves(Path(trainer.default_root_dir) / "curves.png", trainer)
        score = record["mean"].get(self.monitor)
        if score is not None and self._improves(score):
            self.best_score, self.best_step = float(score), step
            self.best_path = str(folder / f"{self.filename}.ckpt")
            trainer.save_checkpoint(self.best_path, weights_only=False)  # every rank calls it; rank 0 writes
        return record

    def draw_curves(self, path: Path, trainer: L.Trainer | None = None) -> None:
        """`curves.png`: loss terms, held-out metrics and the baselines against step."""
        baselines = {name: rec["mean"] for name, rec in self.baseline_records.items()}
        plot_curves(self.history, self.evaluations, baselines, path, split=self.split)
        if trainer is not None:
            for logger in trainer.loggers:
                if isinstance(logger, WandbLogger):
                    logger.log_image(key="eval/curves", images=[str(path)], step=trainer.global_step)

    def _evaluate(self, trainer: L.Trainer, pl_module: L.LightningModule, refiner: Refiner,
                  figures: int) -> tuple[dict, dict, dict]:
        if self._loader is None:
            self._loader = split_loader(trainer.datamodule, self.split, key="callbacks.evaluation.split")()
        result = evaluate(refiner, self._loader, pl_module.objects, rank=trainer.global_rank,
                          world_size=trainer.world_size, max_samples=self.max_samples, figures=figures)
        record = metrics_record(result.metrics, refiner=refiner.name, data=self.split)
        return record, result.figures, result.metrics

    @staticmethod
    def _baseline(name: str, pl_module: L.LightningModule) -> Refiner:
        return Refiner.baseline(name, pl_module.net, renderer=pl_module.renderer, device=pl_module.device)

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
        return score >= self.best_score if self.mode == "max" else score <= self.best_score


def _same_size(images: list[np.ndarray]) -> list[np.ndarray]:
    """Pad images with white to the largest height and width (for a contact sheet)."""
    h = max(im.shape[0] for im in images)
    w = max(im.shape[1] for im in images)
    out = []
    for im in images:
        canvas = np.full((h, w, 3), 255, np.uint8)
        canvas[: im.shape[0], : im.shape[1]] = im
        out.append(canvas)
    return out
