"""python -m rnnpose.diagnose: the errors of a refiner after every iteration and rendering cycle,
beside the initial poses (identity) and the oracle with the same loop.

    python -m rnnpose.diagnose refiner=classical data=lmo_sample
    python -m rnnpose.diagnose refiner=learned ckpt_path=PATH data=lmo_sample
    python -m rnnpose.diagnose refiner=learned ckpt_path=PATH data=synthetic_bop \\
        data.models_dir=PATH/models split=val perturb@data.eval_noise=NOISE      # a synthetic held-out set

Prints and writes in the run directory `iterations.md` (per object at the end of each cycle, and
every iteration with the signs of the depth steps), `iterations.png` (the mean over objects),
`iterations_per_object.png` and `per_iteration.csv` (every instance's errors after every
iteration). `beside=[...]` names the refiners run beside it (identity, oracle, classical).
"""

from __future__ import annotations

from rnnpose.runtime import choose_openmp_wait_policy

choose_openmp_wait_policy()  # before torch: spin on idle cores, sleep on busy ones

import logging  # noqa: E402
from pathlib import Path  # noqa: E402

import hydra  # noqa: E402
import lightning as L  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

import rnnpose.conf  # noqa: E402,F401  (registers the config resolvers)
from rnnpose.diagnostics import Trajectories, collect, iteration_figure, report, write_instances  # noqa: E402
from rnnpose.hydra_utils import (  # noqa: E402
    build_refiner,
    check_split,
    choice,
    instantiate_datamodule,
    select_device,
    use_trained_patch,
)
from rnnpose.models.classical_flow import DISField  # noqa: E402
from rnnpose.models.oracle_field import OracleField  # noqa: E402
from rnnpose.refiner import Refiner  # noqa: E402

log = logging.getLogger(__name__)
FIELDS = {"oracle": OracleField, "classical": DISField}


def loop_config(cfg: DictConfig) -> dict:
    """The refinement loop's configuration: the checkpoint's for `refiner=learned`, else `cfg.model`."""
    if cfg.refiner.name == "learned":
        from rnnpose.checkpoint import checkpoint_config, load_checkpoint

        return dict(checkpoint_config(load_checkpoint(cfg.ckpt_path))["model"])
    return OmegaConf.to_container(cfg.model, resolve=True)


def beside_refiner(name: str, loop: dict, like: Refiner) -> Refiner:
    """The `identity`, `oracle` or `classical` refiner with the loop `loop` (its field replaced)."""
    if name == "identity":
        return Refiner.identity()
    if name not in FIELDS:
        raise ValueError(f"beside: unknown refiner {name!r}; choose among identity, {', '.join(FIELDS)}")
    make_loop = instantiate({k: v for k, v in loop.items() if k != "field"}, _partial_=True)
    return Refiner(make_loop(field=FIELDS[name]()), renderer=like.renderer, device=like.device, name=name)


def run(cfg: DictConfig) -> list[Trajectories]:
    """Diagnose the refiner of `cfg` beside `cfg.beside`; returns their trajectories (also written)."""
    if cfg.get("results"):
        raise ValueError("rnnpose.diagnose refines; results= scores a results file (use rnnpose.evaluate)")
    L.seed_everything(cfg.seed, workers=True)
    device = select_device(cfg.device)
    if cfg.refiner.name == "learned" and cfg.get("ckpt_path"):
        use_trained_patch(cfg, cfg.data)
    refiner = build_refiner(cfg, device)
    loop = loop_config(cfg)
    refiners = [refiner] + [beside_refiner(name, loop, refiner) for name in dict.fromkeys(cfg.beside)
                            if name != refiner.name]
    datamodule = instantiate_datamodule(cfg.data)
    check_split(datamodule, cfg.split)
    datamodule.setup("test")
    runs = collect(refiners, getattr(datamodule, f"{cfg.split}_dataloader")(), datamodule.objects)
    output_dir = Path(cfg.paths.output_dir)
    title = f"{refiner.name} on {choice('data', 'synthetic')} ({cfg.split})"
    text = report(runs, title)
    output_dir.mkdir(parents=True, exist_ok=True)
    (output_dir / "iterations.md").write_text(text)
    write_instances(output_dir / "per_iteration.csv", runs)
    iteration_figure(runs, output_dir / "iterations.png", title=title)
    iteration_figure(runs, output_dir / "iterations_per_object.png", per_object=True, title=title)
    log.info("%s\nwritten to %s", text, output_dir)
    return runs


@hydra.main(version_base="1.3", config_path="pkg://rnnpose.conf", config_name="diagnose")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
