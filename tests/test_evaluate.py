"""python -m rnnpose.evaluate: the baselines on the synthetic test set (paper_robust noise), the
metrics.json schema, and the shared loop's sharding."""

from __future__ import annotations

import json

import pytest
from torch.utils.data import DataLoader

from hydra_helpers import composed, run_cli
from rnnpose.checkpoint import CheckpointError
from rnnpose.evaluate import run
from rnnpose.evaluation import METRIC_KEYS, shard

# 10 test samples per built-in object; the paper's loop (3 cycles x 4 iterations) on 96 x 96 crops.
SMALL = ["data.test_size=70", "data.batch_size=10", "data.num_workers=0", "data.patch_size=128",
         "model.crop_size=96"]


def _evaluate(tmp_path, *overrides) -> dict:
    with composed("evaluate", [*SMALL, *overrides], tmp_path) as cfg:
        assert cfg.data.eval_noise.trans_sigma_m == [0.03, 0.03, 0.15]  # paper_robust
        return run(cfg)


@pytest.fixture(scope="module")
def identity(tmp_path_factory) -> dict:
    return _evaluate(tmp_path_factory.mktemp("identity"), "refiner=identity")


def test_metrics_json_schema(identity, tmp_path):
    assert identity["refiner"] == "identity" and identity["data"] == "synthetic"
    assert set(identity["mean"]) == set(METRIC_KEYS) and identity["num_samples"] == 70
    assert len(identity["per_object"]) == 7
    assert all(set(values) == set(METRIC_KEYS) for values in identity["per_object"].values())
    assert 0 <= identity["mean"]["add_s_0.1d"] <= 100


def test_oracle_field_and_solver_are_exact(tmp_path):
    record = _evaluate(tmp_path, "refiner=oracle")
    assert record["refiner"] == "oracle"
    assert record["mean"]["add_s_0.02d"] >= 99.0
    assert min(values["add_s_0.02d"] for values in record["per_object"].values()) >= 90.0


def test_classical_beats_identity(identity, tmp_path):
    record = _evaluate(tmp_path, "refiner=classical")
    assert record["refiner"] == "classical"
    assert record["mean"]["add_s_0.1d"] > identity["mean"]["add_s_0.1d"]


def test_learned_needs_a_readable_checkpoint(tmp_path):
    with pytest.raises(ValueError, match="ckpt_path"):
        _evaluate(tmp_path, "refiner=learned")
    with pytest.raises(FileNotFoundError, match="missing.ckpt"):
        _evaluate(tmp_path, "refiner=learned", f"ckpt_path={tmp_path / 'missing.ckpt'}")
    (tmp_path / "garbage.ckpt").write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="garbage.ckpt"):
        _evaluate(tmp_path, "refiner=learned", f"ckpt_path={tmp_path / 'garbage.ckpt'}")


def test_cli_identity_writes_metrics_json(tmp_path):
    result = run_cli("rnnpose.evaluate", ["refiner=identity", "data.test_size=14", "data.num_workers=0",
                                          "data.patch_size=64", f"paths.log_dir={tmp_path}"], tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "refiner=identity" in result.stdout + result.stderr
    (path,) = tmp_path.glob("evaluate/runs/*/metrics.json")
    record = json.loads(path.read_text())
    assert record["refiner"] == "identity" and set(record["per_object"]) == {
        "mug", "drill", "bracket", "duck", "puncher", "eggbox", "can"}


@pytest.mark.parametrize("world_size", [1, 2, 3])
def test_shards_cover_every_sample_once(world_size):
    loader = DataLoader(list(range(10)), batch_size=4)
    seen = [int(i) for rank in range(world_size) for batch in shard(loader, rank, world_size) for i in batch]
    assert sorted(seen) == list(range(10))
    limited = [int(i) for rank in range(world_size) for batch in shard(loader, rank, world_size, 6) for i in batch]
    assert sorted(limited) == list(range(6))
