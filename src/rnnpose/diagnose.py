"""python -m rnnpose.diagnose: the errors of a refiner after every iteration and rendering cycle,
beside the initial poses (identity) and the oracle with the same loop.

    python -m rnnpose.diagnose refiner=classical data=lmo_sample
    python -m rnnpose.diagnose refiner=learned ckpt_path=PATH data=lmo_sample
    python -m rnnpose.diagnose refiner=learned ckpt_path=PATH data=synthetic_bop \\
        data.objects.models_dir=PATH/models split=val perturb@data.eval_noise=NOISE   # a synthetic held-out set

Prints and writes in the run directory `iterations.md` (per object at the end of each cycle, the
first iteration's flow slope and correlation against the pose-induced flow, its radial part
against the truth's and its median depth step, and every iteration with the signs of the depth
steps), `first_iteration.json` (those figures per refiner), `iterations.png` (the mean over objects),
`iterations_per_object.png` and `per_iteration.csv` (every instance's errors after every
iteration). `beside=[...]` names the refiners run beside it (identity, oracle, classical).
"""

from __future__ import annotations

import rnnpose.runtime  # noqa: F401  (before torch: chooses OpenMP's wait policy)

import json
import logging
from pathlib import Path

import hydra
import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

import rnnpose.conf  # noqa: F401  (registers the config resolvers)
from rnnpose.diagnostics import (
    Trajectories,
    collect,
    first_iteration,
    iteration_figure,
    report,
    write_instances,
)
from rnnpose.evaluate import check_scorer
from rnnpose.evaluation import split_loader
from rnnpose.hydra_utils import (
    build_refiner,
    choice,
    instantiate_datamodule,
    select_device,
    trained_patch_settings,
)
from rnnpose.models.loop import RefinementLoop
from rnnpose.refiner import Refiner, check_baselines

log = logging.getLogger(__name__)


def beside_refiners(cfg: DictConfig, refiner: Refiner) -> list[Refiner]:
    """The `cfg.beside` baselines (`BASELINES`) other than `refiner`, each with `refiner`'s loop
    (the checkpoint's for a trained network; `cfg.model`'s for the identity) around its own field."""
    names = [name for name in dict.fromkeys(check_baselines(cfg.beside, "beside")) if name != refiner.name]
    like = refiner.loop if refiner.loop is not None else _loop_of(cfg.model)
    return [Refiner.baseline(name, like, renderer=refiner.renderer, device=refiner.device) for name in names]


def _loop_of(model: DictConfig) -> RefinementLoop:
    """The loop settings of a model config, without building its field estimator (a template for
    `with_field`)."""
    settings = {k: v for k, v in OmegaConf.to_container(model, resolve=True).items() if k != "field"}
    return instantiate(settings, field=None)


def run(cfg: DictConfig) -> list[Trajectories]:
    """Diagnose the refiner of `cfg` beside `cfg.beside`; returns their trajectories (also written)."""
    if cfg.get("results"):
        raise ValueError("rnnpose.diagnose refines; results= scores a results file (use rnnpose.evaluate)")
    L.seed_everything(cfg.seed, workers=True)
    device = select_device(cfg.device)
    refiner = build_refiner(cfg, device)
    check_scorer(refiner)
    refiners = [refiner, *beside_refiners(cfg, refiner)]
    datamodule = instantiate_datamodule(cfg.data, **trained_patch_settings(refiner, cfg.data))
    loader_of = split_loader(datamodule, cfg.split)
    datamodule.setup("test")
    runs = collect(refiners, loader_of(), datamodule.objects)
    output_dir = Path(cfg.paths.output_dir)
    title = f"{refiner.name} on {choice('data', 'synthetic')} ({cfg.split})"
    text = report(runs, title)
    output_dir.mkdir(parents=True, exist_ok=True)
    (output_dir / "iterations.md").write_text(text)
    write_instances(output_dir / "per_iteration.csv", runs)
    first = {traj.refiner: first_iteration(traj) for traj in runs if traj.num_iterations}
    (output_dir / "first_iteration.json").write_text(json.dumps(first, indent=2) + "\n")
    iteration_figure(runs, output_dir / "iterations.png", title=title)
    iteration_figure(runs, output_dir / "iterations_per_object.png", per_object=True, title=title)
    log.info("%s\nwritten to %s", text, output_dir)
    return runs


@hydra.main(version_base="1.3", config_path="pkg://rnnpose.conf", config_name="diagnose")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
