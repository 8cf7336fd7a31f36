"""The ablation study: its config, finished runs returned without training, the rerun of a multirun
(finished jobs skipped, unfinished ones resumed), submitit's local executor running jobs in turn,
and the tables and figure of sweeps/ablation_table.py and sweeps/occluded_test.py on real jobs."""

from __future__ import annotations

import json
import pickle
import re
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from hydra.types import RunMode
from omegaconf import OmegaConf

import rnnpose.train
from hydra_helpers import REPO, TINY, composed, group_options, run_cli
from rnnpose.hydra_utils import finished_record
from rnnpose.train import train

STUDY = ["+experiment=ablation_study", *TINY, "logger=csv"]
ONE_JOB = [*STUDY, "hydra.mode=RUN"]  # one job of it, in-process


def _hydra_config(overrides: list[str]):
    """The composed config with its `hydra` node (for the sweep settings it holds)."""
    GlobalHydra.instance().clear()
    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        return compose("train", overrides=overrides, return_hydra_config=True)


def _swept(override: str) -> list[str]:
    """The values a sweep override takes (a `glob(*)` expanded over its config group)."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra._internal.utils import create_config_search_path
    from hydra.core.override_parser.overrides_parser import OverridesParser

    loader = ConfigLoaderImpl(config_search_path=create_config_search_path("pkg://rnnpose.conf"))
    return sorted(OverridesParser.create(config_loader=loader).parse_overrides([override])[0].sweep_string_iterator())


def test_study_config_is_budgeted_by_steps_over_every_ablation_and_two_seeds():
    cfg = _hydra_config(["+experiment=ablation_study"])
    assert cfg.trainer.max_steps == 400 and cfg.trainer.max_time is None and cfg.trainer.max_epochs == -1
    assert cfg.callbacks.evaluation.every_n_train_steps == 100 and cfg.callbacks.evaluation.every_n_minutes is None
    assert cfg.data.seed == 0 and list(cfg.data.objects.names) == ["duck"]
    assert cfg.model.field.update_block.hidden_dim == 64  # the main job's small network
    assert cfg.hydra.mode == RunMode.MULTIRUN
    params = cfg.hydra.sweeper.params
    assert _swept(f"ablation={params.ablation}") == group_options("ablation") and params.seed == "0,1"
    assert cfg.hydra.sweeper.max_batch_size == 1  # the basic launcher: one job after the other anyway
    job = _hydra_config(["+experiment=ablation_study", "ablation=no_rect", "seed=1"])
    assert OmegaConf.select(job, "hydra.sweep.subdir") == "no_rect_seed1"


@pytest.mark.parametrize("launcher, batch", [("local", 1), ("slurm", None)])  # SLURM: one array of all jobs
def test_study_launches_as_many_jobs_at_once_as_the_launcher_runs(launcher, batch):
    cfg = _hydra_config(["+experiment=ablation_study", f"hydra/launcher={launcher}"])
    assert cfg.hydra.sweeper.max_batch_size == batch


def test_local_launcher_settings_are_those_submitits_local_executor_takes(tmp_path):
    import submitit

    cfg = _hydra_config(["+experiment=ablation_study", "hydra/launcher=local"])
    launcher = OmegaConf.to_container(cfg.hydra.launcher, resolve=True)
    assert launcher.pop("_target_").endswith("submitit_launcher.LocalLauncher")
    slurm = _hydra_config(["hydra/launcher=slurm"]).hydra.launcher
    assert launcher["timeout_min"] == slurm.timeout_min and launcher["tasks_per_node"] == 1
    # As hydra-submitit-launcher hands them on: shared keys as they are, others prefixed by the executor.
    launcher.pop("submitit_folder")
    executor = submitit.AutoExecutor(folder=tmp_path, cluster="local")
    executor.update_parameters(**launcher)  # an unknown key raises NameError
    parameters = executor._executor.parameters
    assert parameters["timeout_min"] == slurm.timeout_min and parameters["tasks_per_node"] == 1


def test_a_finished_run_returns_its_result_without_training(tmp_path, monkeypatch):
    with composed("train", ONE_JOB, tmp_path) as cfg:
        record = train(cfg)
        assert finished_record(cfg, tmp_path) == record

    def no_training(*args, **kwargs):
        raise AssertionError("a finished run was built again")

    monkeypatch.setattr(rnnpose.train, "instantiate_datamodule", no_training)
    with composed("train", ONE_JOB, tmp_path) as cfg:
        assert train(cfg) == record
    for more in (["trainer.max_steps=3"], ["ckpt_path=last"], ["auto_resume=false"],
                 ["final_baselines=[identity,classical,oracle]"]):
        with composed("train", [*ONE_JOB, *more], tmp_path) as cfg:
            assert finished_record(cfg, tmp_path) is None, more
    metrics = tmp_path / "metrics.json"
    (tmp_path / "metrics_paper_robust.json").unlink()  # a run stopped during its final evaluation
    with composed("train", ONE_JOB, tmp_path) as cfg:
        assert finished_record(cfg, tmp_path) is None
        metrics.write_text(metrics.read_text()[:50])  # ... or while writing metrics.json
        assert finished_record(cfg, tmp_path) is None


# --- real multiruns (slow: each job is a 2-step training and its evaluations) -----------------------


def _study(sweep_dir, *overrides):
    return run_cli("rnnpose.train", [*STUDY, *overrides, f"hydra.sweep.dir={sweep_dir}"], sweep_dir)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A real multirun of the study: two ablations x two seeds, 2 steps each."""
    sweep_dir = tmp_path_factory.mktemp("study")
    result = _study(sweep_dir, "ablation=full,no_sim_score", "seed=0,1")
    assert result.returncode == 0, result.stderr[-3000:]
    return sweep_dir


JOBS = ["full_seed0", "full_seed1", "no_sim_score_seed0", "no_sim_score_seed1"]


@pytest.mark.slow
def test_rerun_of_the_study_skips_finished_jobs_and_resumes_unfinished_ones(study):
    assert sorted(p.name for p in study.iterdir() if p.is_dir()) == JOBS
    stamps = {job: (study / job / "metrics.json").stat().st_mtime_ns for job in JOBS}
    (study / "no_sim_score_seed1" / "metrics.json").unlink()  # stopped before its final evaluation
    result = _study(study, "ablation=full,no_sim_score", "seed=0,1")
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-3000:]
    assert output.count("holds a finished run (metrics.json)") == 3
    assert re.search(r"resuming from \S*no_sim_score_seed1/checkpoints/last\.ckpt at step 2", output)
    assert {job: (study / job / "metrics.json").stat().st_mtime_ns for job in JOBS[:3]} == {
        job: stamps[job] for job in JOBS[:3]}
    assert json.loads((study / "no_sim_score_seed1" / "metrics.json").read_text())["weights"]["step"] == 2


def _script(name: str, *args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "sweeps" / name), *map(str, args)], capture_output=True,
                          text=True, timeout=900)


@pytest.mark.slow
def test_occluded_test_and_table_of_the_study(study):
    result = _script("occluded_test.py", study)
    assert result.returncode == 0, result.stderr[-3000:]
    for job in JOBS:
        occluded = json.loads((study / job / "occluded" / "metrics.json").read_text())
        assert occluded["occlusion"]["prob"] == 1.0 and occluded["occlusion"]["max_coverage"] == 0.6
        assert set(occluded["baselines"]) == {"identity", "classical"}
    again = _script("occluded_test.py", study)
    assert again.stderr.count("occluded/metrics.json is complete already") == 4

    table = _script("ablation_table.py", study)
    assert table.returncode == 0, table.stderr[-3000:]
    text = table.stdout
    records = {job: json.loads((study / job / "metrics.json").read_text())["mean"] for job in JOBS}
    for ablation, paper in (("full", "50.39 / 85.56 / 97.37"), ("no_sim_score", "-")):
        values = [records[f"{ablation}_seed{s}"]["add_s_0.1d"] for s in (0, 1)]
        mean, spread = sum(values) / 2, abs(values[0] - values[1]) / 2 ** 0.5
        row = next(line for line in text.splitlines() if f"(`{ablation}`)" in line)
        assert f"| 0,1 |" in row and f"{mean:.2f} ± {spread:.2f}" in row and row.endswith(f"{paper} |")
    assert "### Occluded test set" in text and "5.02 / 31.15 / 60.65" in text
    assert "### Test set under `paper_robust`" in text
    assert sum(1 for line in text.splitlines() if re.match(r"\| (full|no_sim_score)_seed\d \|", line)) == 4
    assert (study / "ablations.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_submitit_local_runs_the_jobs_in_turn_and_collects_their_results(tmp_path):
    result = _study(tmp_path, "hydra/launcher=local", "ablation=full,no_rect", "seed=0")
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-3000:]
    assert output.count(f"Submitit 'local' sweep output dir : {tmp_path}") == 2  # one job per batch
    submitted = sorted((p for p in (tmp_path / ".submitit").iterdir() if p.name.isdigit()),
                       key=lambda p: next(p.glob("*_submitted.pkl")).stat().st_mtime)
    assert len(submitted) == 2
    first_done = next(submitted[0].glob("*_result.pkl")).stat().st_mtime
    assert next(submitted[1].glob("*_submitted.pkl")).stat().st_mtime >= first_done  # in turn
    for folder, job in zip(submitted, ("full_seed0", "no_rect_seed0")):
        status, returned = pickle.loads(next(folder.glob("*_result.pkl")).read_bytes())
        metrics = json.loads((tmp_path / job / "metrics.json").read_text())
        assert status == "success" and returned.return_value == metrics["mean"]["add_s_0.1d"]
        assert "Trainer.fit` stopped: `max_steps=2` reached" in next(folder.glob("*_log.err")).read_text()
    table = _script("ablation_table.py", tmp_path)
    assert table.returncode == 0 and "(`no_rect`)" in table.stdout and "(`full`)" in table.stdout
