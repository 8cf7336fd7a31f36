"""Hydra configs of RNNPose, importable as ``rnnpose.conf`` (``config_path="pkg://rnnpose.conf"``).

Importing the package registers the resolvers the configs use:
``${sum:a,b}``, ``${corr_channels:levels,radius}`` (the GRU's correlation input size),
``${project_root:}`` (the repository of an editable install, else the working directory),
``${product:a,b}``, ``${devices_per_node:devices,accelerator}`` and
``${gpus_per_node:devices,accelerator}`` (a SLURM job's request, from the trainer's settings),
``${local_gpus:devices,accelerator}`` (the GPUs submitit's local executor makes visible to a job),
``${sweep_batch:array_parallelism}`` (a sweep's batch: one array job under SLURM, else one job) and
``${default:}``: the default, in the code, of the argument the key names, of the `_target_` of
the node the key is in (a default is written once, in the signature; the config names the key
so that the command line can set it).
"""

import enum
import inspect
import math
from pathlib import Path

from omegaconf import OmegaConf


def _project_root() -> str:
    repo = Path(__file__).resolve().parent.parent  # conf/ sits in the repository root
    return str(repo if (repo / "pyproject.toml").is_file() else Path.cwd())


def _corr_channels(levels: int, radius: int) -> int:
    return int(levels) * (2 * int(radius) + 1) ** 2


def _devices_per_node(devices, accelerator: str) -> int:
    """Lightning's `devices` as a count: a number, a list of indices (or "0,1"), or `auto` / -1: the
    CUDA GPUs of this machine where the accelerator may be a GPU and there are some, else 1."""
    if devices in ("auto", -1, "-1"):
        import torch

        return (torch.cuda.device_count() if str(accelerator) != "cpu" else 0) or 1
    if isinstance(devices, str):
        return len([d for d in devices.split(",") if d.strip()]) if "," in devices else int(devices)
    return int(devices) if isinstance(devices, int) else len(devices)


def cluster_has_gpus() -> bool | None:
    """Whether the nodes of the SLURM cluster that `sinfo` reaches have GPUs (GRES gpu); None where
    there is no answer (no `sinfo`, no cluster)."""
    import shutil
    import subprocess

    if shutil.which("sinfo") is None:
        return None
    try:
        result = subprocess.run(["sinfo", "-h", "-o", "%G"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return "gpu" in result.stdout if result.returncode == 0 else None


def _gpus_per_node(devices, accelerator: str) -> int | None:
    """The GPUs a SLURM job asks for on each node: none for `cpu`, one per device for `gpu` /
    `cuda`, and for `auto` one per device where the cluster's nodes have GPUs (or the cluster cannot
    be asked), none where they have none."""
    accelerator = str(accelerator)
    if accelerator == "cpu" or accelerator == "auto" and cluster_has_gpus() is False:
        return None
    return _devices_per_node(devices, accelerator)


def _local_gpus(devices, accelerator: str) -> int:
    """The GPUs submitit's local executor gives a job (its CUDA_VISIBLE_DEVICES): none for `cpu`,
    one per device for `gpu` / `cuda`, and for `auto` one per device where this machine has CUDA
    GPUs, none where it has none."""
    import torch

    accelerator = str(accelerator)
    if accelerator == "cpu" or accelerator == "auto" and not torch.cuda.is_available():
        return 0
    return _devices_per_node(devices, accelerator)


def _default(*, _node_, _parent_):
    from hydra.utils import get_object

    target, key = _parent_.get("_target_"), _node_._key()
    if target is None:
        raise ValueError(f"${{default:}} at {key}: the node has no _target_ to take the default from")
    parameter = inspect.signature(get_object(target)).parameters.get(key)
    if parameter is None or parameter.default is inspect.Parameter.empty:
        raise ValueError(f"${{default:}} at {key}: {target} has no argument {key!r} with a default")
    value = parameter.default
    return value.value if isinstance(value, enum.Enum) else value


OmegaConf.register_new_resolver("default", _default, replace=True)
OmegaConf.register_new_resolver("sum", lambda *values: sum(values), replace=True)
OmegaConf.register_new_resolver("corr_channels", _corr_channels, replace=True)
OmegaConf.register_new_resolver("project_root", _project_root, replace=True)
OmegaConf.register_new_resolver("product", lambda *values: math.prod(values), replace=True)
OmegaConf.register_new_resolver("sweep_batch", lambda parallelism: None if parallelism else 1, replace=True)
OmegaConf.register_new_resolver("devices_per_node", _devices_per_node, replace=True)
OmegaConf.register_new_resolver("gpus_per_node", lambda devices, accelerator: _gpus_per_node(devices, accelerator),
                                replace=True)
OmegaConf.register_new_resolver("local_gpus", _local_gpus, replace=True)
