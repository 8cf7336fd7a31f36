"""The ablation study: finished runs returned without training."""

from __future__ import annotations

import rnnpose.train
from hydra_helpers import TINY, composed
from rnnpose.hydra_utils import finished_record
from rnnpose.train import train

STUDY = ["+experiment=quickstart", *TINY, "logger=csv"]
ONE_JOB = STUDY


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
