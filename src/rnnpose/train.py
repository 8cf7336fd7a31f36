"""python -m rnnpose.train: train RNNPose, then evaluate it on the test split.

    python -m rnnpose.train                                   the paper's settings (conf/train.yaml)
    python -m rnnpose.train +experiment=quickstart            a small model on 2 CPU cores, ~13 minutes
    python -m rnnpose.train -m ablation=full,no_rect,...      the ablation table as a multirun
    python -m rnnpose.train ckpt_path=PATH                    resume a run
    python -m rnnpose.train ... hydra.run.dir=DIR             the same command again resumes DIR's run

Wiring only: the configs name every object (`_target_`), `train` builds and connects them.
"""

from __future__ import annotations

from rnnpose.runtime import choose_openmp_wait_policy

choose_openmp_wait_policy()  # before torch: spin on idle cores, sleep on busy ones

import logging  # noqa: E402
import signal  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import hydra  # noqa: E402
import lightning as L  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

import rnnpose.conf  # noqa: E402,F401  (registers the config resolvers)
from rnnpose.ablation import apply_ablations  # noqa: E402
from rnnpose.checkpoint import check_resumable, load_checkpoint, network_state_dict  # noqa: E402
from rnnpose.evaluation import evaluate, evaluate_split, metrics_record, table, write_metrics  # noqa: E402
from rnnpose.hydra_utils import (  # noqa: E402
    check_split,
    check_training_length,
    choice,
    ddp_relaunch_under_multirun,
    instantiate_datamodule,
    instantiate_dict,
    instantiate_loggers,
    plain,
    release_process_group,
    resume_path,
    select_device,
)
from rnnpose.lightning_modules.checkpointing import TrainingInterrupted  # noqa: E402
from rnnpose.refiner import Refiner  # noqa: E402

log = logging.getLogger(__name__)
# The held-out split is the EvaluationCallback's (the one evaluation path); Lightning's own val loop is off.
warnings.filterwarnings("ignore", message="You passed in a `val_dataloader` but have no `validation_step`")


def train(cfg: DictConfig) -> dict | None:
    """Fit the module of `cfg`, then (rank 0) evaluate on `cfg.eval_split` and write metrics.json.

    A run directory that holds a checkpoint (`auto_resume`), or `ckpt_path`, resumes: weights,
    optimiser, scheduler, step, callback states and the loggers' runs. Returns the metrics.json
    record, or None on other ranks or with `evaluate=false`. Raises `TrainingInterrupted` after
    saving the checkpoint when SIGTERM or SIGINT stopped the training.
    """
    apply_ablations(cfg)
    L.seed_everything(cfg.seed, workers=True)
    output_dir = Path(cfg.paths.output_dir)
    if cfg.evaluate:
        select_device(cfg.device)  # fail now, not after the training
    ckpt_path = resume_path(cfg.get("ckpt_path"), output_dir, cfg.get("auto_resume", False))
    checkpoint = load_checkpoint(ckpt_path) if ckpt_path is not None else None  # a bad file fails here, naming it
    datamodule = instantiate_datamodule(cfg.data)
    if cfg.evaluate:
        check_split(datamodule, cfg.eval_split, key="eval_split")
    net = instantiate(cfg.model)
    renderer = instantiate(cfg.renderer)
    config = plain(cfg)
    module = instantiate(cfg.module, _partial_=True)(net=net, loss=instantiate(cfg.loss), renderer=renderer,
                                                     config=config)
    if checkpoint is not None:
        check_resumable(checkpoint, ckpt_path, config, module.state_dict())
        log.info("resuming from %s at step %d", ckpt_path, checkpoint["global_step"])
        if hasattr(datamodule, "resume_at"):
            datamodule.resume_at(checkpoint["global_step"])
        del checkpoint
    callbacks = instantiate_dict(cfg.get("callbacks"))
    loggers = instantiate_loggers(cfg.get("logger"), output_dir, resuming=ckpt_path is not None)
    trainer: L.Trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    check_training_length(cfg, trainer.world_size)
    try:
        with ddp_relaunch_under_multirun():
            trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path, weights_only=True)
        record = None
        if cfg.evaluate and trainer.is_global_zero:
            record = final_evaluation(trainer, module, datamodule, cfg, output_dir)
    finally:
        _finish_loggers(loggers)
        release_process_group()
    return record


def final_evaluation(trainer: L.Trainer, module, datamodule, cfg: DictConfig, output_dir: Path) -> dict:
    """The test-set evaluation at the end of training.

    The best held-out checkpoint's weights write metrics.json (and, where those are not the last
    weights, the last ones `final_last/`, with a `last` entry in metrics.json); each record says
    which weights it evaluated (`weights`). The `final_baselines` (identity, classical) are
    evaluated on the same test set (`baselines` in the record), and the whole comparison is
    repeated under each of `test_noises` (metrics_<name>.json): the table printed at the end.
    """
    device = select_device(cfg.device)
    last_step = trainer.global_step
    callback = next((cb for cb in trainer.callbacks if getattr(cb, "best_path", None)), None)
    runs = [("last", None, last_step)]
    if callback is not None and Path(callback.best_path).is_file() and callback.best_step != last_step:
        runs = [("best", callback.best_path, callback.best_step), ("last", None, last_step)]
    last_weights = {k: v.detach().clone() for k, v in module.net.state_dict().items()}
    data = choice("data", "synthetic")
    records = {}
    for name, path, step in runs:
        module.net.load_state_dict(last_weights if path is None else network_state_dict(load_checkpoint(path)))
        refiner = Refiner(module.net, renderer=module.renderer, device=device, name="learned")
        folder = output_dir if not records else output_dir / f"final_{name}"
        weights = {"checkpoint": name if path else "last", "step": int(step)}
        result, record = evaluate_split(refiner, datamodule, cfg.eval_split, folder, data=data,
                                        figures=cfg.get("num_figures", 8), extra={"weights": weights})
        log.info("evaluation of the %s weights (step %d) on the %s split:\n%s\nwritten to %s", name, step,
                 cfg.eval_split, table(result.metrics), folder / "metrics.json")
        records[name] = record
    record = next(iter(records.values()))
    if len(records) > 1:
        record["last"] = {"weights": records["last"]["weights"], "mean": records["last"]["mean"]}
    module.net.load_state_dict(network_state_dict(load_checkpoint(runs[0][1])) if runs[0][1] else last_weights)
    comparison = {"": record}
    record["baselines"] = _baselines(cfg, module, datamodule, device, data)
    for noise_name, noise_cfg in (cfg.get("test_noises") or {}).items():
        if not hasattr(datamodule, "use_eval_noise"):
            log.warning("test_noises: %s has no evaluation noise to change; %s left out", type(datamodule).__name__,
                        noise_name)
            continue
        datamodule.use_eval_noise(instantiate(noise_cfg))
        refiner = Refiner(module.net, renderer=module.renderer, device=device, name="learned")
        _, extra = evaluate_split(refiner, datamodule, cfg.eval_split, output_dir / f"noise_{noise_name}", data=data,
                                  figures=0, extra={"weights": record["weights"], "noise": noise_name})
        extra["baselines"] = _baselines(cfg, module, datamodule, device, data)
        write_metrics(output_dir / f"metrics_{noise_name}.json", extra)
        comparison[noise_name] = extra
    write_metrics(output_dir / "metrics.json", record)
    log.info("the trained network (%s weights, step %d) beside the baselines, mean over objects:\n%s",
             record["weights"]["checkpoint"], record["weights"]["step"], comparison_table(comparison))
    module.net.load_state_dict(last_weights)
    for logger in trainer.loggers:  # test/<metric>: what a wandb sweep optimises
        logger.log_metrics({f"test/{k}": v for k, v in record["mean"].items() if v is not None},
                           step=trainer.global_step)
        logger.save()
    return record


def _baselines(cfg: DictConfig, module, datamodule, device, data: str) -> dict:
    """Mean metrics of `cfg.final_baselines` on the test split (its current noise)."""
    means = {}
    for name in cfg.get("final_baselines") or ():
        refiner = Refiner.baseline_like(name, module.net, renderer=module.renderer, device=device)
        result = evaluate(refiner, getattr(datamodule, f"{cfg.eval_split}_dataloader")(), datamodule.objects)
        means[name] = metrics_record(result.metrics, refiner=name, data=data)["mean"]
    return means


COMPARED = ("add_s_0.02d", "add_s_0.05d", "add_s_0.1d", "auc_add_s", "auc_adds")


def comparison_table(comparison: dict[str, dict]) -> str:
    """Learned and baselines, one row each per test noise (`""`: the data's own eval noise)."""
    lines = ["noise          | refiner   | " + " | ".join(f"{k:>11s}" for k in COMPARED)]
    lines.append("-" * len(lines[0]))
    for noise, record in comparison.items():
        rows = {"learned": record["mean"], **record.get("baselines", {})}
        for name, mean in rows.items():
            cells = " | ".join("          -" if mean.get(k) is None else f"{mean[k]:11.2f}" for k in COMPARED)
            lines.append(f"{(noise or 'eval noise'):14s} | {name:9s} | {cells}")
    return "\n".join(lines)


def _finish_loggers(loggers: list) -> None:
    # A multirun trains several times in one process: each job needs its own wandb run.
    for logger in loggers:
        if type(logger).__name__ == "WandbLogger":
            import wandb

            wandb.finish()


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
