"""python -m rnnpose.evaluate: the paper's metrics of a refiner on a DataModule's test split.

    python -m rnnpose.evaluate refiner=learned ckpt_path=PATH    a trained network (config from the checkpoint)
    python -m rnnpose.evaluate refiner=identity                  the initial poses
    python -m rnnpose.evaluate refiner=oracle                    ground-truth field + the LM solver
    python -m rnnpose.evaluate refiner=classical                 OpenCV DIS flow + the LM solver
    python -m rnnpose.evaluate data=lmo_sample results=PATH      a BOP results CSV, scored as it is

Prints the per-object table and writes metrics.json, per_instance.csv and overlays/ in the run
directory. A checkpoint's patch settings (`data.patch_size`, `data.patch_padding`) are those it
was trained with unless given on the command line.
"""

from __future__ import annotations

import rnnpose.runtime  # noqa: F401  (before torch: chooses OpenMP's wait policy)

import logging
from pathlib import Path

import hydra
import lightning as L
from omegaconf import DictConfig

import rnnpose.conf  # noqa: F401  (registers the config resolvers)
from rnnpose.evaluation import evaluate_split, table
from rnnpose.hydra_utils import (
    build_refiner,
    build_scorer,
    choice,
    instantiate_datamodule,
    overridden,
    select_device,
    trained_patch_settings,
)
from rnnpose.refiner import Refiner

log = logging.getLogger(__name__)


def results_refiner(cfg: DictConfig, device) -> tuple[Refiner, dict]:
    """`results=PATH`: score a BOP results CSV as it is, the identity refiner on its poses; and the
    data setting that reads them."""
    if overridden("refiner") and choice("refiner") != "identity":
        raise ValueError(f"results={cfg.results} scores a results file as it is; drop refiner={choice('refiner')}")
    if overridden("data.init_poses"):
        raise ValueError(f"results={cfg.results} and data.init_poses={cfg.data.init_poses}: results= is the file "
                         "scored (it takes data.init_poses' place); give one of them")
    if "init_poses" not in cfg.data:
        raise ValueError(f"results= needs a BOP dataset (data=lmo_sample or a BOP data config), not data={choice('data')}")
    if build_scorer(cfg) is not None:
        raise ValueError(f"results={cfg.results} scores the file's poses as they are: there is no refined pose for "
                         f"scorer={choice('scorer')} to accept or reject; drop scorer= (to rescore the file's "
                         "hypotheses and keep the best-scoring one, run rnnpose.refine refiner=identity "
                         f"scorer={choice('scorer')} hypotheses=scored output=PATH, then evaluate results=PATH)")
    refiner = Refiner.identity(device, name=f"results:{Path(cfg.results).name}")
    return refiner, {"init_poses": cfg.results}


def check_scorer(refiner: Refiner) -> None:
    """Fail where a scorer would accept or reject refinements of a refiner that refines nothing."""
    if refiner.scorer is not None and refiner.loop is None:
        raise ValueError(f"scorer={choice('scorer')} accepts or rejects refined poses, and refiner={refiner.name} "
                         "refines none (its acceptance would count nothing): drop scorer=, or choose a refiner that "
                         "refines (refiner=classical, oracle or learned)")


def run(cfg: DictConfig) -> dict:
    """Evaluate the refiner of `cfg`; returns the metrics.json record (also written to the run dir)."""
    L.seed_everything(cfg.seed, workers=True)
    device = select_device(cfg.device)
    if cfg.get("results"):
        refiner, data = results_refiner(cfg, device)
    else:  # a trained network's data is cut with its patch settings
        refiner = build_refiner(cfg, device)
        check_scorer(refiner)
        data = trained_patch_settings(refiner, cfg.data)
    datamodule = instantiate_datamodule(cfg.data, **data)
    output_dir = Path(cfg.paths.output_dir)
    result, record = evaluate_split(refiner, datamodule, cfg.split, output_dir, data=choice("data", "synthetic"),
                                    figures=cfg.num_figures)
    log.info("refiner=%s, data=%s (%s split):\n%s\nwritten to %s", record["refiner"], record["data"], cfg.split,
             table(result.metrics), output_dir / "metrics.json")
    return record


@hydra.main(version_base="1.3", config_path="pkg://rnnpose.conf", config_name="evaluate")
def main(cfg: DictConfig) -> float | None:
    return run(cfg)["mean"].get(cfg.optimized_metric)


if __name__ == "__main__":
    main()
