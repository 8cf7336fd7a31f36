"""Composing the project's Hydra configs in-process for tests (no interpreter start-up per run)."""

from __future__ import annotations

import os
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

import rnnpose.conf  # noqa: F401  (resolvers)

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"

# Tiny sizes on top of +experiment=quickstart: 2 training steps of batch 2 on 64 x 64 patches.
TINY = [
    "trainer.max_steps=2",
    "trainer.max_time=null",
    "trainer.log_every_n_steps=1",
    "trainer.enable_progress_bar=false",
    "trainer.enable_model_summary=false",
    "data.train_size=4",
    "data.val_size=2",
    "data.test_size=2",
    "data.batch_size=2",
    "data.num_workers=0",
    "data.patch_size=64",
    "data.objects.num_points=128",
    "model.crop_size=32",
    "model.field.corr_levels=2",
]


def group_options(group: str) -> list[str]:
    """The option names of a config group folder (`conf/<group>/*.yaml`)."""
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


@contextmanager
def composed(config_name: str, overrides: Sequence[str], output_dir: Path | None = None) -> Iterator[DictConfig]:
    """The composed config, with HydraConfig set as under `@hydra.main` (for `${hydra:...}`)."""
    GlobalHydra.instance().clear()
    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        extra = [f"paths.output_dir={output_dir}"] if output_dir is not None else []
        cfg = compose(config_name, overrides=[*overrides, *extra], return_hydra_config=True)
        HydraConfig.instance().set_config(cfg)
        with open_dict(cfg):
            del cfg["hydra"]
        yield cfg
    HydraConfig.instance().cfg = None


def run_cli(module: str, args: Sequence[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    """`python -m <module> <args>` in `cwd`, with wandb disabled; output captured as text."""
    env = {**os.environ, "WANDB_MODE": "disabled", "PYOPENGL_PLATFORM": "egl", "HYDRA_FULL_ERROR": "1"}
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)
