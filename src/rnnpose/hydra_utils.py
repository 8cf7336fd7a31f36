"""Wiring helpers of `rnnpose.train` and `rnnpose.evaluate`: configs in, objects out.

Nothing here is needed to use the library from Python; it turns composed Hydra configs into
DataModules, callbacks and loggers, and makes Lightning's DDP launcher work under Hydra multirun.
"""

from __future__ import annotations

import logging
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, read_write

log = logging.getLogger(__name__)

INPUTS_KEY = "_inputs_"  # data configs list here the keys that only feed interpolations
# Set by Lightning's DDP launcher in the parent process; left over, they would make the next
# job of a multirun reuse this job's rendezvous port.
_DDP_ENV = ("MASTER_ADDR", "MASTER_PORT", "NODE_RANK", "LOCAL_RANK", "WORLD_SIZE")


def plain(cfg: DictConfig | dict) -> dict[str, Any]:
    """A resolved, plain-container copy of `cfg` without the `hydra` node (checkpoint hparams)."""
    container = OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else dict(cfg)
    container.pop("hydra", None)
    return container


def choice(group: str, default: str = "") -> str:
    """The option chosen for a config group in this run (e.g. `data` -> `synthetic`)."""
    if not HydraConfig.initialized():
        return default
    return str(HydraConfig.get().runtime.choices.get(group, default))


def instantiate_datamodule(cfg: DictConfig):
    """The DataModule of a `data/` config; keys listed in `_inputs_` (e.g. `models_dir`) feed the
    config's interpolations and are not passed to the DataModule. A missing mandatory value
    (`???`, e.g. `data.models_dir`) raises an error naming it."""
    container = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    for key in container.pop(INPUTS_KEY, []):
        container.pop(key, None)
    return instantiate(container)


def instantiate_dict(cfg: DictConfig | None) -> list[Any]:
    """The objects of a `callbacks/` or `logger/` config: one per entry that has a `_target_`."""
    if not cfg:
        return []
    return [instantiate(node) for node in cfg.values() if isinstance(node, DictConfig) and "_target_" in node]


def select_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def resume_path(ckpt_path: str | None, output_dir: str | Path, auto_resume: bool) -> str | None:
    """The checkpoint to resume from: `ckpt_path` ("last": this run's last.ckpt), else with
    `auto_resume` this run directory's `checkpoints/last.ckpt` if it exists (a requeued job).

    An `hpc_ckpt_*.ckpt` in the run directory (Lightning's own SLURM requeue, saved on SIGUSR1)
    is newer than last.ckpt: then None is returned and Lightning resumes from it.
    """
    output_dir = Path(output_dir)
    last = output_dir / "checkpoints" / "last.ckpt"
    if ckpt_path == "last":
        if not last.is_file():
            raise FileNotFoundError(f"ckpt_path=last but there is no {last}")
        return str(last)
    if ckpt_path:
        return str(ckpt_path)
    if auto_resume and last.is_file() and not list(output_dir.glob("hpc_ckpt_*.ckpt")):
        log.info("resuming from %s", last)
        return str(last)
    return None


@contextmanager
def ddp_relaunch_under_multirun() -> Iterator[None]:
    """Make Lightning's DDP launcher start ranks 1.. of *this* job under `-m`.

    Lightning re-runs `sys.argv` with `hydra.run.dir=<HydraConfig run.dir>` for every extra
    rank. Under multirun `sys.argv` holds `-m` and the whole sweep, and `run.dir` is not the
    job's directory, so each child would start the sweep again elsewhere. Inside this context
    `sys.argv` holds the job's own overrides and `run.dir` is the job's output directory. The
    launcher's environment variables are restored afterwards, so that the next job of the sweep
    picks a fresh rendezvous port.
    """
    saved_env = {key: os.environ.get(key) for key in _DDP_ENV}
    multirun = HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN
    if multirun:
        hydra_cfg = HydraConfig.get()
        argv, run_dir = sys.argv, hydra_cfg.run._get_node("dir")._value()
        sys.argv = [argv[0], *hydra_cfg.overrides.task]
        with read_write(hydra_cfg.run):
            hydra_cfg.run.dir = hydra_cfg.runtime.output_dir
    try:
        yield
    finally:
        if multirun:
            sys.argv = argv
            with read_write(hydra_cfg.run):
                hydra_cfg.run.dir = run_dir
        _restore_env(saved_env)


def _restore_env(saved: dict[str, str | None]) -> None:
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def release_process_group() -> None:
    """End this process's process group, so that a following job (multirun) starts its own."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()
