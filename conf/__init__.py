"""Hydra configs of RNNPose, importable as ``rnnpose.conf`` (``config_path="pkg://rnnpose.conf"``).

Importing the package registers the resolvers the configs use:
``${sum:a,b}``, ``${corr_channels:levels,radius}`` (the GRU's correlation input size),
``${project_root:}`` (the repository of an editable install, else the working directory) and
``${default:}``: the default, in the code, of the argument the key names, of the `_target_` of
the node the key is in (a default is written once, in the signature; the config names the key
so that the command line can set it).
"""

import enum
import inspect
from pathlib import Path

from omegaconf import OmegaConf


def _project_root() -> str:
    repo = Path(__file__).resolve().parent.parent  # conf/ sits in the repository root
    return str(repo if (repo / "pyproject.toml").is_file() else Path.cwd())


def _corr_channels(levels: int, radius: int) -> int:
    return int(levels) * (2 * int(radius) + 1) ** 2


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
