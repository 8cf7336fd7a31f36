"""The ablations of the paper's Table 3 as objects: one `ablation=` choice instantiates one
`Ablation`, which sets every config key it implies, so that no key has to be made to agree by hand.

    python -m rnnpose.train ablation=no_3d_context       # context_mode, context_encoder, context_dim
    python -m rnnpose.train ablation=[no_rect,no_lma]    # several at once

`apply_ablations(cfg)`, the first thing `rnnpose.train` does, writes the keys of the chosen
ablations into the composed config, before anything is instantiated (so the order in which
Hydra merged the model, the experiment and the ablation does not matter). A key that two
ablations set to different values, or that the command line sets to another value (or below),
is an error naming the key and both sides.

Each ablation's file also holds its row of the paper's table (`paper`: label and figures, read by
sweeps/ablation_table.py); `apply_ablations` takes it out of the config, so the training never sees it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, open_dict

ABLATION_KEY = "ablation"  # the config node of the chosen ablations, `ablation.<name>` each
PAPER_KEY = "paper"  # `ablation.<name>.paper`: its row of the paper's table, not applied


@dataclass(frozen=True)
class Ablation:
    """One row of the ablation table: `implies`, the config keys (dotted, from the root) it sets
    and their values (a value may be a whole node, e.g. another context encoder)."""

    implies: Mapping[str, Any]

    def __post_init__(self) -> None:
        implies = OmegaConf.to_container(self.implies) if OmegaConf.is_config(self.implies) else dict(self.implies)
        object.__setattr__(self, "implies", implies)


def chosen_ablations(cfg: DictConfig) -> dict[str, Ablation]:
    """The ablations chosen in `cfg` (`ablation.<name>` nodes, their `paper` rows taken out), by name."""
    _drop_paper_rows(cfg)
    node = cfg.get(ABLATION_KEY) or {}
    return {str(name): instantiate(spec, _recursive_=False) for name, spec in node.items()}


def _drop_paper_rows(cfg: DictConfig) -> None:
    """Take the `paper` rows out of the ablation nodes of `cfg` (in place), and the nodes that are nothing
    else (`full`)."""
    node = cfg.get(ABLATION_KEY) or {}
    with open_dict(cfg):
        for name in list(node):
            node[name].pop(PAPER_KEY, None)
            if not node[name]:
                del node[name]


def apply_ablations(cfg: DictConfig) -> dict[str, Ablation]:
    """Set the keys of the chosen ablations in `cfg` (in place) and take their `paper` rows out of it;
    ValueError on a contradiction. Returns the ablations applied."""
    ablations = chosen_ablations(cfg)
    settings: dict[str, tuple[str, Any]] = {}  # key -> (ablation, value)
    for name, ablation in ablations.items():
        for key, value in ablation.implies.items():
            if key in settings and settings[key][1] != value:
                other, theirs = settings[key]
                raise ValueError(f"ablations {other} and {name} contradict each other: {other} sets {key}={theirs}, "
                                 f"{name} sets {key}={value}")
            settings[key] = (name, value)
    for key, (name, value) in settings.items():
        for override, given in _command_line(key):
            if override != key or given != value:
                raise ValueError(f"ablation={name} sets {key}={value}, the command line sets {override}={given}: "
                                 "drop one of them")
    with open_dict(cfg):
        for key, (_, value) in settings.items():
            OmegaConf.update(cfg, key, value, merge=False, force_add=True)
    return ablations


def _command_line(key: str) -> list[tuple[str, Any]]:
    """The command-line overrides of `key` or of a key below it: (key, value) each."""
    if not HydraConfig.initialized():
        return []
    overrides = OverridesParser.create().parse_overrides(list(HydraConfig.get().overrides.task))
    return [(o.key_or_group, o.value()) for o in overrides
            if o.key_or_group == key or o.key_or_group.startswith(key + ".")]
