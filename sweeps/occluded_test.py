"""The similarity-score ablation where it matters: the jobs of a multirun on an occluded test set.

    python sweeps/occluded_test.py logs/ablation_study/steps400                 full and no_sim_score
    python sweeps/occluded_test.py DIR --ablations all                          every job
    python sweeps/occluded_test.py DIR --prob 1 --max-coverage 0.6 --device cpu

The paper tests its similarity score on Occlusion-LINEMOD (`tab:ablation` (b)); here each job's test set
is drawn again with an occluder in front of every object (`data.occlusion.prob`, 1 by default; an
occluder that would hide more than `data.occlusion.max_coverage` of the object, 0.6 by default, is
left out) and refined by the weights the job's metrics.json evaluated (best.ckpt, else last.ckpt),
beside identity and classical on the same samples. Everything else is the job's own training
configuration, read from its checkpoint. Written to <job>/occluded/metrics.json (plus
per_instance.csv); a job whose file is complete is skipped. sweeps/ablation_table.py shows it.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import sys
from pathlib import Path

from ablation_table import OCCLUDED, Job, jobs

log = logging.getLogger("occluded_test")


def chosen_checkpoint(job: Job) -> Path:
    """The weights the job's metrics.json evaluated: best.ckpt (the held-out set's choice) or last.ckpt."""
    checkpoint = job.records["test"].get("weights", {}).get("checkpoint")
    path = job.folder / "checkpoints" / ("best.ckpt" if checkpoint == "best" else "last.ckpt")
    if not path.is_file():
        raise FileNotFoundError(f"{job.folder}: metrics.json evaluated the {checkpoint} weights but {path} is missing")
    return path


def occluded_data(config: dict, prob: float, max_coverage: float | None) -> dict:
    """The job's data configuration with an occluder drawn for every sample."""
    data = copy.deepcopy(config["data"])
    for key in data.pop("_inputs_", []):  # a job saved when synthetic_bop / _meshes kept keys beside `objects`
        data.pop(key, None)
    if not isinstance(data.get("occlusion"), dict):
        raise ValueError(f"data.occlusion is {data.get('occlusion')!r} in this job: its data draws no occluders")
    data["occlusion"]["prob"] = prob
    if max_coverage is not None:
        data["occlusion"]["max_coverage"] = max_coverage
    return data


def evaluate_job(job: Job, prob: float, max_coverage: float | None, device, baselines: dict) -> dict:
    """Evaluate one job on its occluded test set; `baselines` caches identity and classical by data."""
    from omegaconf import OmegaConf

    from rnnpose.checkpoint import checkpoint_config, load_checkpoint
    from rnnpose.evaluation import evaluate, evaluate_split, metrics_record, write_metrics
    from rnnpose.hydra_utils import instantiate_datamodule
    from rnnpose.refiner import Refiner

    path = chosen_checkpoint(job)
    config = checkpoint_config(load_checkpoint(path))
    data = occluded_data(config, prob, max_coverage)
    datamodule = instantiate_datamodule(OmegaConf.create(data))
    refiner = Refiner.from_checkpoint(path, device)
    weights = job.records["test"].get("weights", {})
    folder = job.folder / OCCLUDED
    _, record = evaluate_split(refiner, datamodule, "test", folder, data=job.records["test"].get("data", "synthetic"),
                               figures=0, extra={"weights": weights, "occlusion": data["occlusion"]})
    loop = {k: v for k, v in config["model"].items() if k != "field"}  # what the classical baseline takes
    key = json.dumps({"data": data, "loop": loop}, sort_keys=True, default=str)
    if key not in baselines:
        baselines[key] = {}
        for name in config.get("final_baselines") or ("identity", "classical"):
            baseline = Refiner.baseline(name, refiner.loop, renderer=refiner.renderer, device=device)
            result = evaluate(baseline, datamodule.test_dataloader(), datamodule.objects)
            baselines[key][name] = metrics_record(result.metrics, refiner=name, data=record["data"])["mean"]
    record["baselines"] = baselines[key]
    write_metrics(folder / "metrics.json", record)  # with its baselines: complete
    return record


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("multirun", type=Path, help="the multirun folder (hydra.sweep.dir)")
    parser.add_argument("--ablations", default="full,no_sim_score", help="comma-separated, or 'all'")
    parser.add_argument("--prob", type=float, default=1.0, help="data.occlusion.prob (default 1: every sample)")
    parser.add_argument("--max-coverage", type=float, default=None,
                        help="data.occlusion.max_coverage (default: the job's, 0.6)")
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N")
    args = parser.parse_args(argv)
    if not 0.0 <= args.prob <= 1.0:
        parser.error(f"--prob {args.prob}: a probability, in [0, 1]")
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s] %(message)s")

    from rnnpose.hydra_utils import select_device

    device = select_device(args.device)
    wanted = None if args.ablations == "all" else set(args.ablations.split(","))
    found = [j for j in jobs(args.multirun) if wanted is None or j.ablation in wanted]
    if not found:
        raise SystemExit(f"{args.multirun}: no finished job of the ablations {args.ablations}")
    baselines: dict = {}
    for job in found:
        if OCCLUDED in job.records:
            log.info("%s: occluded/metrics.json is complete already", job.folder.name)
            continue
        record = evaluate_job(job, args.prob, args.max_coverage, device, baselines)
        mean = record["mean"]
        log.info("%s (%s, seed %d): ADD(-S) 0.1d %.2f, AUC %.2f on %d occluded samples", job.folder.name,
                 job.ablation, job.seed, mean["add_s_0.1d"], mean["auc_add_s"], record["num_samples"])


if __name__ == "__main__":
    sys.exit(main())
