"""Training runs: every ablation for 2 steps in-process, checkpoints, resuming, and the CLI
(a single run, a 2-job multirun, DDP on the CPU with 2 processes)."""

from __future__ import annotations

import json
import math

import pytest
import torch

from hydra_helpers import TINY, composed, group_options, run_cli
from rnnpose.checkpoint import CheckpointError, checkpoint_config, load_checkpoint
from rnnpose.evaluation import METRIC_KEYS
from rnnpose.train import train

EXPERIMENTS = ["quickstart"] + [f"[quickstart,ablation_{a}]" for a in group_options("ablation") if a != "full"]


def _train(tmp_path, *overrides):
    with composed("train", ["+experiment=quickstart", *TINY, "logger=csv", *overrides], tmp_path) as cfg:
        return train(cfg)


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiment_trains_two_steps(experiment, tmp_path):
    with composed("train", [f"+experiment={experiment}", *TINY, "logger=csv"], tmp_path) as cfg:
        record = train(cfg)
    assert set(record["mean"]) == set(METRIC_KEYS) and record["refiner"] == "learned"
    assert json.loads((tmp_path / "metrics.json").read_text()) == record
    losses = (tmp_path / "csv" / "version_0" / "metrics.csv").read_text().splitlines()
    header = losses[0].split(",")
    rows = [dict(zip(header, line.split(","))) for line in losses[1:]]
    steps = [r for r in rows if r.get("train/loss_step")]
    assert len(steps) == 2 and all(math.isfinite(float(r["train/loss_step"])) for r in steps)
    for term in ("loss_ma", "loss_corr", "loss_desc"):
        assert f"train/{term}_step" in header
    assert "eval/add_s_0.1d" in header and not any(h.startswith("val/") for h in header)  # one evaluation path
    assert (tmp_path / "checkpoints" / "last.ckpt").is_file() and (tmp_path / "checkpoints" / "best.ckpt").is_file()
    assert list((tmp_path / "images").glob("eval_refinements_*.png")) and (tmp_path / "curves.png").is_file()
    assert record["weights"] == {"checkpoint": "last", "step": 2}


def test_checkpoint_loads_weights_only_resumes_and_evaluates(tmp_path):
    first = tmp_path / "first"
    _train(first)
    checkpoint = load_checkpoint(first / "checkpoints" / "last.ckpt")  # weights_only=True
    assert checkpoint["global_step"] == 2
    config = checkpoint_config(checkpoint)
    assert config["model"]["field"]["update_block"]["hidden_dim"] == 64 and config["loss"]["w_corr"] == 0.5
    assert checkpoint["rnnpose_format"] == 2 and checkpoint["network"]["settings"]["num_cycles"] == 2

    resumed = tmp_path / "resumed"
    _train(resumed, "trainer.max_steps=4", f"ckpt_path={first / 'checkpoints' / 'last.ckpt'}")
    assert load_checkpoint(resumed / "checkpoints" / "last.ckpt")["global_step"] == 4

    from rnnpose.evaluate import run

    with composed("evaluate", ["refiner=learned", f"ckpt_path={resumed / 'checkpoints' / 'last.ckpt'}",
                               "data.test_size=2", "data.patch_size=64", "data.objects.num_points=128",
                               "data.num_workers=0"], tmp_path / "eval") as cfg:
        record = run(cfg)
    assert record["refiner"] == "learned" and record["num_samples"] == 2


def test_init_from_starts_a_new_run_from_exported_weights(tmp_path):
    from rnnpose.checkpoint import export_weights
    from rnnpose.refiner import Refiner

    _train(tmp_path / "first")
    weights = export_weights(tmp_path / "first" / "checkpoints" / "last.ckpt", tmp_path / "weights" / "small.ckpt")
    exported = torch.load(weights, weights_only=True)
    assert "optimizer_states" not in exported and "callbacks" not in exported and "network" in exported
    assert weights.stat().st_size < (tmp_path / "first" / "checkpoints" / "last.ckpt").stat().st_size
    assert Refiner.from_checkpoint(weights).loop.num_cycles == 2  # a shipped file is a checkpoint to the refiner

    # lr 0: the new run's weights stay those it started from; its step and optimiser start afresh
    _train(tmp_path / "second", f"init_from={weights}", "module.optimizer.lr=0.0")
    second = load_checkpoint(tmp_path / "second" / "checkpoints" / "last.ckpt")
    assert second["global_step"] == 2
    for key, value in exported["state_dict"].items():
        assert torch.equal(second["state_dict"][key], value), key

    with pytest.raises(CheckpointError, match="hidden_dim=64, this run has 32"):
        _train(tmp_path / "third", f"init_from={weights}", "model.field.update_block.hidden_dim=32",
               "model.field.context_encoder.out_dim=96")
    with pytest.raises(FileNotFoundError, match="missing.ckpt"):
        _train(tmp_path / "fourth", f"init_from={tmp_path / 'missing.ckpt'}")


def test_auto_resume_continues_in_the_same_run_directory(tmp_path):
    _train(tmp_path)
    _train(tmp_path, "trainer.max_steps=4")  # a requeued job: same directory, no ckpt_path
    assert load_checkpoint(tmp_path / "checkpoints" / "last.ckpt")["global_step"] == 4


@pytest.mark.parametrize("content", [b"", b"not a checkpoint", b"PK\x03\x04 truncated zip"])
def test_corrupt_checkpoint_fails_naming_the_file(content, tmp_path):
    path = tmp_path / "broken.ckpt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match="broken.ckpt"):
        _train(tmp_path / "run", f"ckpt_path={path}")


def test_missing_checkpoint_fails_naming_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.ckpt"):
        _train(tmp_path, f"ckpt_path={tmp_path / 'nowhere.ckpt'}")
    with pytest.raises(FileNotFoundError, match="last.ckpt"):
        _train(tmp_path / "fresh", "ckpt_path=last")


def _graph_tensors(module: torch.nn.Module) -> list[str]:
    """Attributes of `module` and its submodules that hold tensors with an autograd graph."""

    def holds_graph(value, depth=0) -> bool:
        if isinstance(value, torch.Tensor):
            return value.grad_fn is not None
        if depth < 3 and isinstance(value, (list, tuple)):
            return any(holds_graph(v, depth + 1) for v in value)
        if depth < 3 and isinstance(value, dict):
            return any(holds_graph(v, depth + 1) for v in value.values())
        return False

    return [f"{name}.{key}" for name, sub in module.named_modules() for key, value in vars(sub).items()
            if key not in ("_parameters", "_buffers", "_modules") and holds_graph(value)]


def test_module_keeps_no_graph_between_steps(tmp_path):
    with composed("train", ["+experiment=quickstart", *TINY, "logger=csv", "evaluate=false"], tmp_path) as cfg:
        from hydra.utils import instantiate

        from rnnpose.hydra_utils import instantiate_datamodule, plain

        datamodule = instantiate_datamodule(cfg.data)
        module = instantiate(cfg.module, _partial_=True)(net=instantiate(cfg.model), loss=instantiate(cfg.loss),
                                                         config=plain(cfg))
        trainer = instantiate(cfg.trainer, logger=False, enable_checkpointing=False)
        trainer.fit(module, datamodule=datamodule)
    assert _graph_tensors(module) == []


# --- the command line ---------------------------------------------------------------------


@pytest.mark.slow  # the multirun below prints the same table for each of its jobs
def test_cli_quickstart_prints_the_table(tmp_path):
    result = run_cli("rnnpose.train", ["+experiment=quickstart", *TINY, f"paths.log_dir={tmp_path}"], tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    output = result.stdout + result.stderr
    assert "evaluation of the last weights (step 2) on the test split" in output and "add_s_0.1d" in output
    (metrics,) = tmp_path.glob("quickstart/runs/*/metrics.json")
    assert json.loads(metrics.read_text())["refiner"] == "learned"


def test_cli_typo_fails_with_hydras_error(tmp_path):
    result = run_cli("rnnpose.train", ["ablation=no_rectt", f"paths.log_dir={tmp_path}"], tmp_path)
    assert result.returncode != 0 and "Could not find 'ablation/no_rectt'" in result.stderr


def test_cli_multirun_two_jobs(tmp_path):
    result = run_cli("rnnpose.train", ["-m", "ablation=full,no_rect", "+experiment=quickstart", *TINY, "logger=csv",
                                       f"paths.log_dir={tmp_path}"], tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    output = result.stdout + result.stderr
    assert output.count("evaluation of the last weights (step 2) on the test split") == 2 and "add_s_0.1d" in output
    jobs = sorted(tmp_path.glob("quickstart/multiruns/*/*/metrics.json"))
    assert [p.parent.name for p in jobs] == ["0", "1"]
    assert {json.loads(p.read_text())["refiner"] for p in jobs} == {"learned"}


def test_cli_ddp_cpu_two_processes(tmp_path):
    result = run_cli("rnnpose.train", ["+experiment=quickstart", *TINY, "trainer=ddp_cpu", "logger=csv",
                                       "data.train_size=8", f"paths.log_dir={tmp_path}"], tmp_path)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-3000:]
    assert "GLOBAL_RANK: 1, MEMBER: 2/2" in output
    (run_dir,) = tmp_path.glob("quickstart/runs/*")
    assert torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 2
    assert (run_dir / "metrics.json").is_file() and (run_dir / "checkpoints" / "eval_step000002.json").is_file()


@pytest.mark.slow  # DDP and multirun each have their own faster test
def test_cli_multirun_with_ddp_cpu(tmp_path):
    result = run_cli("rnnpose.train", ["-m", "ablation=full,no_rect", "+experiment=quickstart", *TINY,
                                       "trainer=ddp_cpu", "logger=csv", "data.train_size=8",
                                       f"paths.log_dir={tmp_path}"], tmp_path)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-3000:]
    jobs = sorted(tmp_path.glob("quickstart/multiruns/*/*/metrics.json"))
    assert [p.parent.name for p in jobs] == ["0", "1"]
    assert output.count("GLOBAL_RANK: 1, MEMBER: 2/2") == 2
    # Unfixed, each rank-1 child re-ran the whole sweep: a second multirun folder, "Launching" twice.
    assert output.count("Launching 2 jobs") == 1 and len(list(tmp_path.glob("quickstart/multiruns/*"))) == 1
    assert not list(tmp_path.glob("quickstart/runs/*"))  # the children ran in the jobs' directories


@pytest.mark.slow  # two trainings through the Optuna sweeper
def test_cli_optuna_search_two_trials(tmp_path):
    result = run_cli("rnnpose.train", ["+hparams_search=lr_loss", "+experiment=quickstart", *TINY, "logger=csv",
                                       "hydra.sweeper.n_trials=2", f"paths.log_dir={tmp_path}"], tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    (summary,) = tmp_path.glob("quickstart/multiruns/*/optimization_results.yaml")
    assert "best_params" in summary.read_text() and "module.optimizer.lr" in summary.read_text()
