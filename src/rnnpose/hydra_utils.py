"""Wiring helpers of `rnnpose.train` and `rnnpose.evaluate`: configs in, objects out.

Nothing here is needed to use the library from Python; it turns composed Hydra configs into
DataModules, callbacks and loggers, and makes Lightning's DDP launcher work under Hydra multirun.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import torch
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from hydra.types import RunMode
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, read_write
from omegaconf.errors import InterpolationToMissingValueError, MissingMandatoryValue

log = logging.getLogger(__name__)

PATCH_KEYS = ("patch_size", "patch_padding")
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


def overridden(key: str) -> bool:
    """Whether this run's command line sets `key` (a dotted key such as `data.patch_size`, or a group)."""
    if not HydraConfig.initialized():
        return False
    return any(o.split("=", 1)[0].lstrip("+~") == key for o in HydraConfig.get().overrides.task)


def overridden_keys(*keys: str) -> list[str]:
    """The keys this run's command line sets that are one of `keys` or under one (`data` ->
    `data.root`), as written."""
    if not HydraConfig.initialized():
        return []
    given = [o.split("=", 1)[0].lstrip("+~") for o in HydraConfig.get().overrides.task]
    return [g for g in given if any(g == k or g.startswith(k + ".") for k in keys)]


def instantiate_datamodule(cfg: DictConfig, **settings):
    """The DataModule of a `data/` config, with `settings` in place of its keys of the same names.
    A missing mandatory value (`???`, e.g. `data.objects.models_dir`) raises an error naming it."""
    container = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    return instantiate({**container, **settings})


def instantiate_dict(cfg: DictConfig | None) -> list[Any]:
    """The objects of a `callbacks/` or `logger/` config: one per entry that has a `_target_`."""
    if not cfg:
        return []
    return [instantiate(node) for node in cfg.values() if isinstance(node, DictConfig) and "_target_" in node]


def select_device(device: str) -> torch.device:
    """`auto` (CUDA where there is a GPU), `cpu`, `cuda`, `cuda:N`; a clear error for a device that is not here."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        chosen = torch.device(device)
    except RuntimeError as err:
        raise ValueError(f"device={device!r} is not a device name (auto, cpu, cuda, cuda:N): {err}") from None
    if chosen.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device} but this machine has no CUDA GPU (torch {torch.__version__}); "
                         "use device=cpu or device=auto")
    if chosen.type == "cuda" and chosen.index is not None and chosen.index >= torch.cuda.device_count():
        raise ValueError(f"device={device} but this machine has {torch.cuda.device_count()} CUDA GPU(s)")
    return chosen


def build_refiner(cfg: DictConfig, device: torch.device, **patch):
    """The `rnnpose.Refiner` of the `refiner/` choice (`cfg.refiner`, which names its constructor:
    a checkpoint's network, a baseline around `cfg.model`'s loop, or the identity), with the
    renderer of `cfg.renderer` and the scorer of `cfg.scorer` (`scorer=<name>`: the refiner accepts
    only refinements that score better; none by default); `patch`: patch settings where not None
    (learned: the checkpoint's otherwise)."""
    try:
        node = OmegaConf.to_container(cfg.refiner, resolve=True, throw_on_missing=True)
    except (MissingMandatoryValue, InterpolationToMissingValueError) as err:  # e.g. refiner=learned, no ckpt_path
        key = str(err.msg).rsplit("Missing mandatory value:", 1)[-1].split()[0]
        raise ValueError(f"refiner={choice('refiner')} needs {key}=... (mandatory, not given)") from None
    patch = {k: v for k, v in patch.items() if v is not None}
    try:
        refiner = instantiate(node, device=device, renderer=instantiate(cfg.renderer), **patch)
    except InstantiationException as err:  # the constructor's own error (a missing or unreadable checkpoint)
        raise (err.__cause__ or err) from None
    refiner.scorer = build_scorer(cfg)  # not through instantiate, which would read a dataclass scorer as a config
    return refiner


def build_scorer(cfg: DictConfig):
    """The `rnnpose.scoring.PoseScorer` of the `scorer/` choice, None for `scorer=none` (or none at all)."""
    return instantiate(cfg.scorer) if cfg.get("scorer") else None


def trained_patch_settings(refiner, data: DictConfig, prefix: str = "data.") -> dict:
    """The patch settings a trained network (`refiner.checkpoint`) was trained with, for the data
    config `data` to cut its patches with where the command line does not set `<prefix><key>`;
    nothing for a refiner that was not trained."""
    if refiner.checkpoint is None:
        return {}
    settings = {}
    for key in PATCH_KEYS:
        if not overridden(prefix + key):
            settings[key] = getattr(refiner, key)
            if data.get(key) != settings[key]:
                log.info("%s%s=%s from the checkpoint (the network was trained with it)", prefix, key, settings[key])
    return settings


def resume_path(ckpt_path: str | None, output_dir: str | Path, auto_resume: bool) -> str | None:
    """The checkpoint to resume from: `ckpt_path` ("last": this run's last.ckpt), else with
    `auto_resume` the furthest checkpoint this run directory holds (a requeued or restarted job):
    `checkpoints/last.ckpt`, or an `hpc_ckpt_*.ckpt` of Lightning's SLURM requeue where that holds a
    later step. At the same step last.ckpt wins: on the time-limit signal it is saved at the end of
    the step, and Lightning's hpc_ckpt only at the start of the next one, from which a resumed run
    logs its steps one further. The path is always given to Lightning, which otherwise takes an
    hpc_ckpt file only under SLURM.
    """
    output_dir = Path(output_dir)
    last = output_dir / "checkpoints" / "last.ckpt"
    if ckpt_path == "last":
        if not last.is_file():
            raise FileNotFoundError(f"ckpt_path=last but there is no {last}")
        return str(last)
    if ckpt_path:
        return str(ckpt_path)
    if not auto_resume:
        return None
    candidates = [p for p in (last, *output_dir.glob("hpc_ckpt_*.ckpt")) if p.is_file()]
    return str(max(candidates, key=lambda p: (_saved_step(p), p == last))) if candidates else None


def _saved_step(path: Path) -> int:
    """The global step a checkpoint file holds; -1 for one that cannot be read (it is then chosen
    only where nothing else is, and loading it names what is wrong)."""
    try:
        return int(torch.load(path, map_location="cpu", mmap=True, weights_only=False)["global_step"])
    except Exception:  # noqa: BLE001  (any unreadable file ranks last)
        return -1


def finished_record(cfg: DictConfig, output_dir: str | Path) -> dict | None:
    """The metrics.json record of a run directory that has done what `cfg` asks, else None.

    With `auto_resume` and no `ckpt_path`, a run is finished when its final evaluation is complete
    (metrics.json holds the `final_baselines`, every `test_noises` record is written: metrics.json
    is written last) and its training reached `trainer.max_steps` (any step where there is no step
    limit). The same command again (a rerun multirun) then returns the record without training; a
    larger `trainer.max_steps` resumes the run instead (where `rnnpose.resume.check_resume` lets it).
    """
    if not cfg.get("auto_resume", False) or cfg.get("ckpt_path") or not cfg.get("evaluate", True):
        return None
    output_dir = Path(output_dir)
    record = _read_json(output_dir / "metrics.json")
    if record is None or "baselines" not in record:  # no final evaluation, or not its last write
        return None
    if not set(cfg.get("final_baselines") or ()) <= set(record["baselines"]):
        return None
    if any(_read_json(output_dir / f"metrics_{name}.json") is None for name in cfg.get("test_noises") or {}):
        return None
    trained = record.get("last", record).get("weights", {}).get("step")
    max_steps = cfg.trainer.get("max_steps", -1)
    if max_steps is not None and max_steps > 0 and (trained is None or trained < max_steps):
        return None
    return record


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text()) if path.is_file() else None
    except json.JSONDecodeError:
        return None  # a run stopped while writing it: not finished


def check_training_length(cfg: DictConfig, world_size: int) -> None:
    """Fail, naming the keys, where a training would run no step and leave an untrained network."""
    for key in ("max_steps", "max_epochs"):
        if cfg.trainer.get(key) == 0:
            raise ValueError(f"trainer.{key}=0 trains nothing; give a positive number (or -1 for no limit)")
    size, batch = cfg.data.get("train_size"), cfg.data.get("batch_size")
    if isinstance(size, int) and isinstance(batch, int) and size < batch * world_size:
        raise ValueError(f"data.train_size={size} holds no training batch of data.batch_size={batch} on each of "
                         f"{world_size} process(es) (an incomplete batch is dropped): make data.train_size at least "
                         f"{batch * world_size}")


def instantiate_loggers(cfg: DictConfig | None, resuming: bool) -> list[Any]:
    """The loggers of a `logger/` config, each called with `resuming` (it continues this run
    directory's record of its kind: `rnnpose.lightning_modules.loggers`)."""
    return [instantiate(node, resuming=resuming) for node in (cfg or {}).values()
            if isinstance(node, DictConfig) and "_target_" in node]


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


def register_slurm_launcher() -> None:
    """Make the launcher of `hydra/launcher=slurm` (`hydra_plugins.rnnpose_launcher`) known to Hydra
    where its plugin scan misses it: an editable install puts the package behind an import hook
    that the scan does not walk. Nothing where hydra-submitit-launcher is not installed."""
    try:
        from hydra_plugins.rnnpose_launcher import SlurmLauncher
    except ImportError:
        return
    from hydra.core.plugins import Plugins

    Plugins.instance()._register(SlurmLauncher)


def release_process_group() -> None:
    """End this process's process group, so that a following job (multirun) starts its own."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()
