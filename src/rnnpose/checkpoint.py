"""Reading RNNPose checkpoints: plain containers only (`torch.load(weights_only=True)`).

A Lightning checkpoint of `RNNPoseModule` holds the network weights under `state_dict`
(prefix `net.`), the network's constructor settings under `network` (`rnnpose.models.record`: the
classes and their arguments as plain values, what `trained_network` builds the network from), the
run's composed configuration, as a plain dict, under `hyper_parameters["config"]` (what a resumed
run is compared with), the patch settings under `hyper_parameters`, and the layout version
`rnnpose_format`. A checkpoint written before the `network` record has its network rebuilt from the
configuration's `model` node, through Hydra.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from rnnpose.models.record import build_network, is_record, network_record

NET_PREFIX = "net."
# 2: the network is a RefinementLoop around a field estimator (weights under `net.field.`).
# Format 1 (no `rnnpose_format` entry) held a single RNNPose module; it does not load.
CHECKPOINT_FORMAT = 2


# Network options added after checkpoints were written without them: (the class, the option, the
# behaviour those checkpoints were trained with).
ADDED_OPTIONS = (("rnnpose.models.recurrent_field.RecurrentField", "coarse_reset", "cells"),)


class CheckpointError(RuntimeError):
    """A checkpoint file exists but is not a readable RNNPose checkpoint."""


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The checkpoint at `path`, loaded with `weights_only=True`.

    Raises FileNotFoundError for a missing file and CheckpointError, naming the file, for one
    that is truncated, corrupt, not a torch file, or holds no `state_dict`.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        checkpoint = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises RuntimeError, UnpicklingError, EOFError, ... for bad files
        raise CheckpointError(f"cannot read checkpoint {path}: {type(err).__name__}: {err}") from err
    if not isinstance(checkpoint, dict) or not isinstance(checkpoint.get("state_dict"), dict):
        raise CheckpointError(f"{path} is not a Lightning checkpoint (it has no state_dict)")
    version = checkpoint.get("rnnpose_format", 1)
    if version != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} was written by {'an earlier' if version < CHECKPOINT_FORMAT else 'a later'} "
                              f"version of RNNPose (checkpoint format {version}; this version reads format "
                              f"{CHECKPOINT_FORMAT}, a refinement loop around a field estimator): retrain it, or "
                              "use the release that wrote it")
    return checkpoint


def load_settings(path: str | Path) -> dict[str, Any]:
    """The run configuration (`hyper_parameters`) and `global_step` of the checkpoint at `path`,
    read without loading its tensors (memory-mapped); errors as `load_checkpoint`."""
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception:
        return load_checkpoint(path)  # names the file and what is wrong with it
    if not isinstance(checkpoint, dict) or not isinstance(checkpoint.get("state_dict"), dict):
        raise CheckpointError(f"{path} is not a Lightning checkpoint (it has no state_dict)")
    return {key: checkpoint[key] for key in ("hyper_parameters", "global_step") if key in checkpoint}


def checkpoint_config(checkpoint: dict[str, Any]) -> dict[str, Any] | None:
    """The composed run configuration saved with the checkpoint (a plain dict), or None."""
    config = checkpoint.get("hyper_parameters", {}).get("config")
    return config if isinstance(config, dict) else None


def trained_network_config(config: dict[str, Any]) -> dict[str, Any]:
    """The network configuration (`config["model"]`) of a checkpoint, with the options added since
    it was written (`ADDED_OPTIONS`) set to the behaviour it was trained with."""
    model = dict(config["model"])
    field = model.get("field")
    if isinstance(field, dict):
        missing = {key: value for target, key, value in ADDED_OPTIONS if field.get("_target_") == target
                   and key not in field}
        model["field"] = {**field, **missing}
    return model


def trained_network(checkpoint: dict[str, Any]) -> torch.nn.Module:
    """The network of a checkpoint, with its weights, in training mode: built from its `network`
    record, or in a checkpoint written before it had one, from its run configuration (through
    Hydra). Raises CheckpointError where it has neither."""
    record = checkpoint.get("network")
    if record is not None:
        net = build_network(_with_added_options(record))
    else:
        config = checkpoint_config(checkpoint)
        if config is None or "model" not in config:
            raise CheckpointError("the checkpoint holds no network record (network) nor configuration "
                                  "(hyper_parameters.config.model): it was not written by rnnpose.train")
        try:
            from hydra.utils import instantiate
        except ImportError:
            raise CheckpointError("the checkpoint was written before network records: reading its network "
                                  "configuration needs Hydra (hydra-core), or export it once with "
                                  "scripts/export_weights.py, which adds the record") from None
        net = instantiate(trained_network_config(config))
    net.load_state_dict(network_state_dict(checkpoint))
    return net


def _with_added_options(record: Any) -> Any:
    """A network record with the options added since it was written (`ADDED_OPTIONS`) set to the
    behaviour it was trained with, in every nested record of their class."""
    if isinstance(record, list):
        return [_with_added_options(value) for value in record]
    if not isinstance(record, dict):
        return record
    record = {key: _with_added_options(value) for key, value in record.items()}
    if is_record(record):
        missing = {key: value for target, key, value in ADDED_OPTIONS
                   if record["class"] == target and key not in record["settings"]}
        record["settings"] = {**record["settings"], **missing}
    return record


def network_state_dict(checkpoint: dict[str, Any], prefix: str = NET_PREFIX) -> dict[str, torch.Tensor]:
    """The network's weights: the `state_dict` entries under `prefix`, with the prefix removed."""
    state = {k[len(prefix):]: v for k, v in checkpoint["state_dict"].items() if k.startswith(prefix)}
    if not state:
        raise CheckpointError(f"the checkpoint's state_dict has no entries under {prefix!r}")
    return state


def check_resumable(checkpoint: dict[str, Any], path: str | Path, config: dict[str, Any],
                    state_dict: dict[str, torch.Tensor], section: str = "model") -> None:
    """Fail in one line where `checkpoint` cannot continue this run's training.

    With a saved run configuration, its `section` (the network) must equal `config`'s: the
    differences are named (`model.field.update_block.hidden_dim=64, this run has 128`, and the
    values interpolated from it). Keys that only one side has are left out (an option added
    later, with a default). Without one, the checkpoint's weights must have the names and shapes
    of `state_dict` (the LightningModule's).

    Raises CheckpointError.
    """
    saved = checkpoint_config(checkpoint)
    if saved is not None:
        differences = _differences(saved.get(section), config.get(section), section)
        if differences:
            named = "; ".join(f"{key}={_brief(theirs)}, this run has {_brief(ours)}" for key, theirs, ours in
                              differences[:3])
            more = f" (and {len(differences) - 3} more)" if len(differences) > 3 else ""
            raise CheckpointError(f"checkpoint {path} was trained with {named}{more}: resume with the checkpoint's "
                                  "settings, or train in a new run directory")
        return
    weights = checkpoint["state_dict"]
    missing, unexpected = sorted(state_dict.keys() - weights.keys()), sorted(weights.keys() - state_dict.keys())
    reshaped = [k for k in state_dict.keys() & weights.keys() if tuple(weights[k].shape) != tuple(state_dict[k].shape)]
    if missing or unexpected or reshaped:
        if reshaped:
            key = sorted(reshaped)[0]
            first = f"{key} is {_shape(weights[key])} there and {_shape(state_dict[key])} here"
        else:
            first = f"{(missing or unexpected)[0]} is {'missing there' if missing else 'not in this network'}"
        raise CheckpointError(f"checkpoint {path} holds no run configuration and does not fit this run's network: "
                              f"{first} ({len(reshaped)} tensors of other shapes, {len(missing)} missing, "
                              f"{len(unexpected)} unknown)")


def init_weights_from(net: torch.nn.Module, path: str | Path, config: dict[str, Any]) -> int:
    """Load the network weights of the checkpoint at `path` into `net` (weights only: the optimiser,
    schedule and step start afresh), for fine-tuning or for continuing a training on a new machine.

    The checkpoint's network configuration must be this run's (`check_resumable`). Returns the
    step the checkpoint was written at. Raises FileNotFoundError or CheckpointError.
    """
    checkpoint = load_checkpoint(path)
    check_resumable(checkpoint, path, config, {NET_PREFIX + k: v for k, v in net.state_dict().items()})
    net.load_state_dict(network_state_dict(checkpoint))
    return int(checkpoint.get("global_step", 0))


def export_weights(path: str | Path, output: str | Path) -> Path:
    """Write the network weights of the checkpoint at `path`, with its network record, configuration
    and format but without optimiser, schedule or callback states, to `output` (what
    `Refiner.from_checkpoint` and `init_from` read). A checkpoint written before the network record
    gets one. Returns `output`."""
    checkpoint = load_checkpoint(path)
    kept = {key: checkpoint[key] for key in ("rnnpose_format", "network", "hyper_parameters", "global_step",
                                             "epoch", "pytorch-lightning_version") if key in checkpoint}
    if "network" not in kept:
        kept["network"] = network_record(trained_network(checkpoint))
    kept["state_dict"] = {NET_PREFIX + k: v for k, v in network_state_dict(checkpoint).items()}
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    torch.save(kept, output)
    return output


def _differences(saved: Any, current: Any, key: str) -> list[tuple[str, Any, Any]]:
    """(dotted key, saved value, current value) where two plain config trees differ."""
    if isinstance(saved, dict) and isinstance(current, dict):
        found = []
        for name in sorted(saved.keys() & current.keys()):
            found += _differences(saved[name], current[name], f"{key}.{name}")
        return found
    return [] if saved == current else [(key, saved, current)]


def _brief(value: Any) -> str:
    if isinstance(value, dict):
        return value.get("_target_", "{...}")
    return str(value)


def _shape(tensor: torch.Tensor) -> str:
    return " x ".join(map(str, tensor.shape)) or "a scalar"
