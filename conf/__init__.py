"""Hydra configs of RNNPose, importable as ``rnnpose.conf`` (``config_path="pkg://rnnpose.conf"``).

Importing the package registers the resolvers the configs use:
``${sum:a,b}`` and ``${corr_channels:levels,radius}`` (the GRU's correlation input size).
"""

from omegaconf import OmegaConf


def _corr_channels(levels: int, radius: int) -> int:
    return int(levels) * (2 * int(radius) + 1) ** 2


OmegaConf.register_new_resolver("sum", lambda *values: sum(values), replace=True)
OmegaConf.register_new_resolver("corr_channels", _corr_channels, replace=True)
