"""Hydra configs of RNNPose, importable as ``rnnpose.conf`` (``config_path="pkg://rnnpose.conf"``).

Importing the package registers the resolvers the configs use:
``${sum:a,b}``, ``${corr_channels:levels,radius}`` (the GRU's correlation input size) and
``${project_root:}`` (the repository of an editable install, else the working directory).
"""

from pathlib import Path

from omegaconf import OmegaConf


def _project_root() -> str:
    repo = Path(__file__).resolve().parent.parent  # conf/ sits in the repository root
    return str(repo if (repo / "pyproject.toml").is_file() else Path.cwd())


def _corr_channels(levels: int, radius: int) -> int:
    return int(levels) * (2 * int(radius) + 1) ** 2


OmegaConf.register_new_resolver("sum", lambda *values: sum(values), replace=True)
OmegaConf.register_new_resolver("corr_channels", _corr_channels, replace=True)
OmegaConf.register_new_resolver("project_root", _project_root, replace=True)
