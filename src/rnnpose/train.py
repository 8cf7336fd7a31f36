"""python -m rnnpose.train: train RNNPose, then evaluate it on the test split.

    python -m rnnpose.train                                   the paper's settings (conf/train.yaml)
    python -m rnnpose.train +experiment=quickstart            a small model on 2 CPU cores, ~13 minutes
    python -m rnnpose.train -m 'ablation=glob(*)'             the ablation table as a multirun
    python -m rnnpose.train ckpt_path=PATH                    resume a run
    python -m rnnpose.train init_from=PATH                    start from a network's weights (fine-tuning)
    python -m rnnpose.train ... hydra.run.dir=DIR             the same command again resumes DIR's run

Wiring only: the configs name every object (`_target_`); `train` builds them, fits and tests (the
comparison with the baselines is `rnnpose.evaluation.compare`).
"""

from __future__ import annotations

import rnnpose.runtime  # noqa: F401  (before torch: chooses OpenMP's wait policy)

import logging
import signal
import warnings
from pathlib import Path

import hydra
import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig

import rnnpose.conf  # noqa: F401  (registers the config resolvers)
from rnnpose.ablation import apply_ablations
from rnnpose.checkpoint import check_resumable, init_weights_from, load_checkpoint, load_settings
from rnnpose.evaluation import compare, split_loader
from rnnpose.hydra_utils import (
    check_training_length,
    choice,
    ddp_relaunch_under_multirun,
    finished_record,
    instantiate_datamodule,
    instantiate_dict,
    instantiate_loggers,
    plain,
    register_slurm_launcher,
    release_process_group,
    resume_path,
    select_device,
)
from rnnpose.lightning_modules.checkpointing import TrainingInterrupted, requeue_on_time_limit_after_training
from rnnpose.refiner import Refiner
from rnnpose.resume import check_resume
from rnnpose.run_folder import hold

log = logging.getLogger(__name__)
register_slurm_launcher()  # before @hydra.main instantiates a launcher
# The held-out split is the EvaluationCallback's (the one evaluation path); Lightning's own val loop is off.
warnings.filterwarnings("ignore", message="You passed in a `val_dataloader` but have no `validation_step`")


def train(cfg: DictConfig) -> dict | None:
    """Fit the module of `cfg`, then (rank 0) evaluate on `cfg.eval_split` and write metrics.json.

    The run directory is held for this process (`rnnpose.run_folder.hold`: one training per folder).
    A run directory that holds a checkpoint (`auto_resume`), or `ckpt_path`, resumes: weights,
    optimiser, scheduler, step, callback states and the loggers' runs, with settings that train the
    same run (`rnnpose.resume.check_resume`); one whose run is finished (`finished_record`) returns
    its result without training again. Otherwise `init_from` (a
    checkpoint or an exported weights file) gives the network its first weights. Returns the metrics.json
    record, or None on other ranks or with `evaluate=false`. Raises `TrainingInterrupted` after
    saving the checkpoint when SIGTERM or SIGINT stopped the training.
    """
    apply_ablations(cfg)
    L.seed_everything(cfg.seed, workers=True)
    output_dir = Path(cfg.paths.output_dir)
    lock = hold(output_dir)  # None where the command line's RunFolderGuard holds it, and on DDP ranks
    try:
        return _train(cfg, output_dir)
    finally:
        if lock is not None:
            lock.release()


def _train(cfg: DictConfig, output_dir: Path) -> dict | None:
    ckpt_path = resume_path(cfg.get("ckpt_path"), output_dir, cfg.get("auto_resume", False))
    if ckpt_path is not None:  # the same run, or an error naming what differs
        for key, old, new in check_resume(load_settings(ckpt_path), ckpt_path, plain(cfg), output_dir):
            log.info("resuming with %s=%s (the run had %s)", key, new, old)
    if (finished := finished_record(cfg, output_dir)) is not None:
        log.info("%s holds a finished run (metrics.json): its result, without training again", output_dir)
        return finished
    if cfg.evaluate:
        select_device(cfg.device)  # fail now, not after the training
    checkpoint = load_checkpoint(ckpt_path) if ckpt_path is not None else None  # a bad file fails here, naming it
    datamodule = instantiate_datamodule(cfg.data)
    if cfg.evaluate:
        split_loader(datamodule, cfg.eval_split, key="eval_split")  # fail now, not after the training
    net = instantiate(cfg.model)
    renderer = instantiate(cfg.renderer)
    config = plain(cfg)
    module = instantiate(cfg.module, _partial_=True)(net=net, loss=instantiate(cfg.loss), renderer=renderer,
                                                     config=config, patch_size=datamodule.patch_size,
                                                     patch_padding=datamodule.patch_padding)
    if checkpoint is not None:
        check_resumable(checkpoint, ckpt_path, config, module.state_dict())
        log.info("resuming from %s at step %d", ckpt_path, checkpoint["global_step"])
        if hasattr(datamodule, "resume_at"):
            datamodule.resume_at(checkpoint["global_step"])
        del checkpoint
    elif cfg.get("init_from"):
        step = init_weights_from(module.net, cfg.init_from, config)
        log.info("network weights from %s (written at step %d); optimiser, schedule and step start afresh",
                 cfg.init_from, step)
    callbacks = instantiate_dict(cfg.get("callbacks"))
    loggers = instantiate_loggers(cfg.get("logger"), resuming=ckpt_path is not None)
    trainer: L.Trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    check_training_length(cfg, trainer.world_size)
    try:
        with ddp_relaunch_under_multirun():
            trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path, weights_only=True)
        requeue_on_time_limit_after_training(trainer.is_global_zero)
        record = None
        if cfg.evaluate and trainer.is_global_zero:
            record = final_comparison(trainer, module, datamodule, cfg, output_dir)
    finally:
        for logger in loggers:
            logger.finish()
        release_process_group()
    return record


def final_comparison(trainer: L.Trainer, module, datamodule, cfg: DictConfig, output_dir: Path) -> dict:
    """The test-set evaluation at the end of training: `rnnpose.evaluation.compare` of the trained
    weights (`trained_refiners`) with `final_baselines` under the data's evaluation noise and each of
    `test_noises`; the mean metrics are logged as `test/<metric>` (what a wandb sweep optimises)."""
    noises = {name: instantiate(noise) for name, noise in (cfg.get("test_noises") or {}).items()}
    record = compare(trained_refiners(trainer, module, select_device(cfg.device)), datamodule, cfg.eval_split,
                     output_dir, data=choice("data", "synthetic"), baselines=cfg.get("final_baselines") or (),
                     noises=noises, figures=cfg.get("num_figures", 8))
    for logger in trainer.loggers:
        logger.log_metrics({f"test/{k}": v for k, v in record["mean"].items() if v is not None},
                           step=trainer.global_step)
        logger.save()
    return record


def trained_refiners(trainer: L.Trainer, module, device) -> dict[str, tuple[Refiner, dict]]:
    """The weights a training ends with, as refiners with their `weights` entry: the best held-out
    checkpoint's (read from it) where that is not the last step, then the last weights (the
    module's network)."""
    step = trainer.global_step
    refiners = {}
    callback = next((cb for cb in trainer.callbacks if getattr(cb, "best_path", None)), None)
    if callback is not None and Path(callback.best_path).is_file() and callback.best_step != step:
        refiners["best"] = (Refiner.from_checkpoint(callback.best_path, device, renderer=module.renderer),
                            {"checkpoint": "best", "step": int(callback.best_step)})
    last = Refiner(module.net, renderer=module.renderer, device=device, patch_size=module.hparams.patch_size,
                   patch_padding=module.hparams.patch_padding)
    refiners["last"] = (last, {"checkpoint": "last", "step": int(step)})
    return refiners


@hydra.main(version_base="1.3", config_path="pkg://rnnpose.conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    try:
        record = train(cfg)
    except TrainingInterrupted as stop:
        log.warning("%s; the same command (in this run directory, %s) resumes from it", stop, cfg.paths.output_dir)
        raise SystemExit(128 + (stop.signum or signal.SIGTERM)) from None
    if record is None:
        return None
    return record["mean"].get(cfg.optimized_metric)


if __name__ == "__main__":
    main()
