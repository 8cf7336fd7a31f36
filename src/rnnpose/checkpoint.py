"""Reading RNNPose checkpoints: plain containers only (`torch.load(weights_only=True)`).

A Lightning checkpoint of `RNNPoseModule` holds the network weights under `state_dict`
(prefix `net.`), the run's composed configuration, as a plain dict, under
`hyper_parameters["config"]` (`rnnpose.Refiner.from_checkpoint` rebuilds the network and its patch
settings from it), and the layout version `rnnpose_format`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

NET_PREFIX = "net."
# 2: the network is a RefinementLoop around a field estimator (weights under `net.field.`).
# Format 1 (no `rnnpose_format` entry) held a single RNNPose module; it does not load.
CHECKPOINT_FORMAT = 2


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


def checkpoint_config(checkpoint: dict[str, Any]) -> dict[str, Any] | None:
    """The composed run configuration saved with the checkpoint (a plain dict), or None."""
    config = checkpoint.get("hyper_parameters", {}).get("config")
    return config if isinstance(config, dict) else None


def network_state_dict(checkpoint: dict[str, Any], prefix: str = NET_PREFIX) -> dict[str, torch.Tensor]:
    """The network's weights: the `state_dict` entries under `prefix`, with the prefix removed."""
    state = {k[len(prefix):]: v for k, v in checkpoint["state_dict"].items() if k.startswith(prefix)}
    if not state:
        raise CheckpointError(f"the checkpoint's state_dict has no entries under {prefix!r}")
    return state
