"""What a resumed run may change: the command's settings against the ones its checkpoint was trained with.

A resume continues one training, so everything that decides what is trained must be the run's:
the network, the loss, the optimiser and its schedule, the seeds, the training data and the
trainer's numerics. What may differ (`MAY_CHANGE`, a key or everything below it):

- where and how the run is recorded: `logger`, `tags`, `task_name`, `paths`, the trainer's
  log cadence, progress bar and model summary;
- when checkpoints are saved and the held-out set is evaluated, and how much of it: `callbacks`
  (except the held-out evaluation's `monitor`, `mode` and `split`, which decide which checkpoint is
  the best), `data.val_size`, `data.test_size`, Lightning's own validation settings;
- `data.num_workers`, the final evaluation (`evaluate`, `eval_split`, `test_noises`,
  `final_baselines`, `num_figures`, `optimized_metric`) and how to resume (`ckpt_path`, `auto_resume`);
- a device of the same kind (`SAME_KIND`: `cuda:0` for `cuda:1`, `auto` for what it picks here;
  `trainer.devices`: the same number of devices).

`trainer.max_steps` and `trainer.max_epochs` may be raised (`MAY_GROW`): the schedule's remaining
part is stretched to the new end (`rnnpose.lightning_modules.schedules.StretchableSchedule`). Any
other difference is a `ResumeError` naming each key with both values. A run's settings written by
earlier code are read in today's spelling first (`upgraded`), so that the same training resumes;
two absolute paths that name the same file or folder (`/data/x` and `/repo/../data/x`) are the same.
"""

from __future__ import annotations

import os
from fnmatch import fnmatchcase
from pathlib import Path
from typing import Any

import torch

from rnnpose.checkpoint import CheckpointError, checkpoint_config

MAY_CHANGE = (
    "logger", "tags", "task_name", "paths", "trainer.default_root_dir", "trainer.log_every_n_steps",
    "trainer.enable_progress_bar", "trainer.enable_model_summary",
    "callbacks", "trainer.check_val_every_n_epoch", "trainer.limit_val_batches", "trainer.num_sanity_val_steps",
    "data.val_size", "data.test_size", "data.num_workers",
    "evaluate", "eval_split", "test_noises", "final_baselines", "num_figures", "optimized_metric",
    "ckpt_path", "auto_resume",
)
MUST_MATCH = ("callbacks.evaluation.monitor", "callbacks.evaluation.mode", "callbacks.evaluation.split")
SAME_KIND = ("device", "trainer.accelerator")
MAY_GROW = ("trainer.max_steps", "trainer.max_epochs")
ABSENT = "(not set)"
# The cosine schedule of runs written before CosineSchedule: torch's, its length filled in from the trainer.
OLD_COSINE, COSINE = "torch.optim.lr_scheduler.CosineAnnealingLR", "rnnpose.lightning_modules.schedules.CosineSchedule"
# Keys added since a run was written, with the value that trains as the code before the key did.
ADDED = {("loss", "corr_shown_only"): False}


class ResumeError(CheckpointError):
    """A command that would resume a run with settings that change what the run trains."""


def differences(saved: Any, current: Any, key: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted key, saved value, current value) of every leaf where two plain config trees differ;
    a key that only one side has is `ABSENT` on the other."""
    if isinstance(saved, dict) and isinstance(current, dict):
        found = []
        for name in sorted(saved.keys() | current.keys(), key=str):
            found += differences(saved.get(name, ABSENT), current.get(name, ABSENT), f"{key}.{name}" if key else name)
        return found
    return [] if saved == current or _same_path(saved, current) else [(key, saved, current)]


def _same_path(a: Any, b: Any) -> bool:
    return (isinstance(a, str) and isinstance(b, str) and a.startswith("/") and b.startswith("/")
            and os.path.realpath(a) == os.path.realpath(b))


def upgraded(saved: dict[str, Any]) -> dict[str, Any]:
    """A run's settings as this code spells the same training: `data._inputs_` (the wiring-only keys
    of synthetic_bop / synthetic_meshes, whose values the `data.objects` node holds too) dropped with
    the keys it names, torch's cosine schedule sized by the trainer as `CosineSchedule`, and the
    keys added since (`ADDED`) with the value that trains as the code before them did."""
    saved = dict(saved)
    for (node, key), value in ADDED.items():
        if isinstance(saved.get(node), dict) and key not in saved[node]:
            saved[node] = {**saved[node], key: value}
    data = saved.get("data")
    if isinstance(data, dict) and "_inputs_" in data:
        saved["data"] = {k: v for k, v in data.items() if k != "_inputs_" and k not in data["_inputs_"]}
    scheduler = saved.get("module", {}).get("scheduler") if isinstance(saved.get("module"), dict) else None
    if isinstance(scheduler, dict) and scheduler.get("_target_") == OLD_COSINE and "T_max" not in scheduler:
        saved["module"] = {**saved["module"], "scheduler": {**scheduler, "_target_": COSINE}}
    return saved


def _matches(key: str, patterns: tuple[str, ...]) -> bool:
    return any(key == p or key.startswith(p + ".") or fnmatchcase(key, p) for p in patterns)


def _kind(device: Any) -> str:
    name = str(device).split(":")[0]
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return "cuda" if name == "gpu" else name


def _device_count(devices: Any, kind: str) -> Any:
    if isinstance(devices, (list, tuple)):
        return len(devices)
    if isinstance(devices, str) and "," in devices:
        return len([d for d in devices.split(",") if d.strip()])
    if devices in ("auto", -1, "-1"):
        return torch.cuda.device_count() if kind == "cuda" else 1 if devices == "auto" else devices
    return int(devices) if str(devices).isdigit() else devices


def _allowed(key: str, old: Any, new: Any, saved: dict, current: dict) -> bool:
    if _matches(key, MUST_MATCH):
        return False
    if key in SAME_KIND:
        return _kind(old) == _kind(new)
    if key == "trainer.devices":
        kinds = (_kind(saved.get("trainer", {}).get("accelerator", "auto")),
                 _kind(current.get("trainer", {}).get("accelerator", "auto")))
        return _device_count(old, kinds[0]) == _device_count(new, kinds[1])
    if key in MAY_GROW:
        return _longer(old, new)
    return _matches(key, MAY_CHANGE)


def _longer(old: Any, new: Any) -> bool:
    unlimited = (None, -1)
    if new in unlimited:
        return old not in unlimited or new == old
    return isinstance(new, int) and isinstance(old, int) and old not in unlimited and new > old


def _brief(value: Any) -> str:
    if isinstance(value, dict):
        return f"{{_target_: {value['_target_']}, ...}}" if "_target_" in value else "{...}"
    return "null" if value is None else str(value)


def check_resume(checkpoint: dict[str, Any], path: str | Path, config: dict[str, Any], output_dir: str | Path) -> \
        list[tuple[str, Any, Any]]:
    """Fail where resuming the run of `checkpoint` (the file at `path`) with `config` (this command's
    composed settings, a plain dict) would train something else than the run; returns the
    differences that are allowed (to be logged). Nothing to compare where the checkpoint holds no
    settings (`rnnpose.checkpoint.check_resumable` then compares the weights).

    Raises ResumeError naming each key with the run's value and this command's, and how to start a
    new run or fine-tune from this one instead.
    """
    saved = checkpoint_config(checkpoint)
    if saved is None:
        return []
    saved = upgraded(saved)
    step = int(checkpoint.get("global_step", 0))
    found = differences(saved, config)
    refused = [d for d in found if not _allowed(d[0], d[1], d[2], saved, config)]
    where = _where(path, output_dir, step)
    if refused:
        lines = "\n".join(f"  {key}: {_brief(old)} (the run) -> {_brief(new)} (this command)" for key, old, new in refused)
        raise ResumeError(f"cannot resume {where} with this command's settings; they differ from the run's:\n{lines}\n"
                          f"{_what_to_do(refused, path)}")
    return found


def _where(path: str | Path, output_dir: str | Path, step: int) -> str:
    path, output_dir = Path(path).absolute(), Path(output_dir).absolute()
    if path.is_relative_to(output_dir):
        return f"the run in {output_dir} ({path.relative_to(output_dir)}, step {step})"
    return f"the run of {path} (step {step}) in {output_dir}"


def _what_to_do(refused: list[tuple[str, Any, Any]], path: str | Path) -> str:
    keys = {key for key, _, _ in refused}
    allowed = ("A resume may change only the logger, the checkpoint and held-out evaluation cadence and sizes, "
               "data.num_workers, the final evaluation (evaluate, test_noises, ...), a device of the same kind, and "
               "raise trainer.max_steps or trainer.max_epochs.")
    if "init_from" in keys:
        return (f"{allowed} init_from= starts a new run from a network's weights: give it another folder "
                "(hydra.run.dir=NEW_DIR), or leave init_from out to resume this run.")
    if any(key.startswith(("model.", "ablation")) for key in keys):
        return f"{allowed} To train this network, start a new run in another folder (hydra.run.dir=NEW_DIR)."
    return (f"{allowed} To train with these settings, start a new run in another folder (hydra.run.dir=NEW_DIR), "
            f"or fine-tune from this one: init_from={path} hydra.run.dir=NEW_DIR")

