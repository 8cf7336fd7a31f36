"""python -m rnnpose.evaluate: the paper's metrics of a refiner on a DataModule's test split.

    python -m rnnpose.evaluate refiner=learned ckpt_path=PATH    a trained network (config from the checkpoint)
    python -m rnnpose.evaluate refiner=identity                  the initial poses
    python -m rnnpose.evaluate refiner=oracle                    ground-truth field + the LM solver
    python -m rnnpose.evaluate refiner=classical                 OpenCV DIS flow + the LM solver

Prints the per-object table and writes metrics.json in the run directory.
"""

from __future__ import annotations

import os

# See rnnpose.train: sleeping idle OpenMP threads keep shared cores from stalling.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import logging  # noqa: E402
from pathlib import Path  # noqa: E402

import hydra  # noqa: E402
import lightning as L  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

import rnnpose.conf  # noqa: E402,F401  (registers the config resolvers)
from rnnpose.checkpoint import checkpoint_config, load_checkpoint, network_state_dict  # noqa: E402
from rnnpose.evaluation import IdentityRefiner, NetworkRefiner, Refiner, evaluate_split, table  # noqa: E402
from rnnpose.hydra_utils import choice, instantiate_datamodule, select_device  # noqa: E402
from rnnpose.objects.registry import ObjectRegistry  # noqa: E402

log = logging.getLogger(__name__)

REFINERS = ("learned", "identity", "oracle", "classical")


def build_refiner(cfg: DictConfig, objects: ObjectRegistry, device) -> Refiner:
    """The refiner named by `cfg.refiner.name`."""
    name = cfg.refiner.name
    if name not in REFINERS:
        raise ValueError(f"unknown refiner {name!r}; choose one of {REFINERS}")
    if name == "identity":
        return IdentityRefiner()
    if name == "learned":
        if not cfg.get("ckpt_path"):
            raise ValueError("refiner=learned needs ckpt_path=PATH (a checkpoint of rnnpose.train)")
        checkpoint = load_checkpoint(cfg.ckpt_path)
        saved = checkpoint_config(checkpoint)
        model_cfg = OmegaConf.create(saved["model"]) if saved and "model" in saved else cfg.model
        net = instantiate(model_cfg)
        net.load_state_dict(network_state_dict(checkpoint))
    else:
        net = instantiate(cfg.model)
    return NetworkRefiner(net.to(device), instantiate(cfg.renderer), objects)


def run(cfg: DictConfig) -> dict:
    """Evaluate the refiner of `cfg`; returns the metrics.json record (also written to the run dir)."""
    L.seed_everything(cfg.seed, workers=True)
    device = select_device(cfg.device)
    datamodule = instantiate_datamodule(cfg.data)
    refiner = build_refiner(cfg, datamodule.objects, device)
    result, record, path = evaluate_split(refiner, datamodule, cfg.split, Path(cfg.paths.output_dir) / "metrics.json",
                                          data=choice("data", "synthetic"), device=device)
    log.info("refiner=%s, data=%s (%s split):\n%s\nwritten to %s", record["refiner"], record["data"], cfg.split,
             table(result), path)
    return record


@hydra.main(version_base="1.3", config_path="pkg://rnnpose.conf", config_name="evaluate")
def main(cfg: DictConfig) -> float | None:
    return run(cfg)["mean"].get(cfg.optimized_metric)


if __name__ == "__main__":
    main()
