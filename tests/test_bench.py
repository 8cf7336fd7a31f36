"""python -m rnnpose.bench: every sub-benchmark runs and prints its table and JSON lines (tiny settings;
the figures themselves are for people to read, not for tests to time)."""

from __future__ import annotations

import json

import pytest

from hydra_helpers import REPO, run_cli

TINY_MODEL = ["--", "model.crop_size=64", "model.num_cycles=1", "model.num_iterations=2"]


def _records(output: str, bench: str) -> list[dict]:
    records = [json.loads(line[len("BENCH "):]) for line in output.splitlines() if line.startswith("BENCH ")]
    assert records and all(r["bench"] == bench for r in records)
    return records


@pytest.mark.parametrize("args, bench, keys", [
    (["solver", "--batches", "1", "2", "--points", "256", "--repeats", "1"], "solver", {"ms_per_solve", "points"}),
    (["modules", "--batches", "2", "--repeats", "1", "--patch-size", "96", *TINY_MODEL], "modules",
     {"module", "ms_per_call", "paper_v100_ms_per_object"}),
    pytest.param(["train", "--batch", "2", "--repeats", "1", "--patch-size", "96", *TINY_MODEL], "train",
                 {"config", "batch", "per_sample_s", "peak_mem_MiB", "device", "threads"},
                 marks=pytest.mark.slow),  # a training step of each part; the others show the CLI's output
    (["data", "--workers", "0", "--samples", "4", "--batch", "2", "--patch-size", "64"], "data", {"samples_per_s"}),
])
def test_sub_benchmark_prints_a_table_and_json_lines(args, bench, keys, tmp_path):
    result = run_cli("rnnpose.bench", args, REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    records = _records(result.stdout, bench)
    assert all(keys <= set(r) for r in records)
    if bench == "modules":
        names = {r["module"] for r in records}
        assert {"rendering", "image features", "pose optimisation", "total, K cycles x N iterations"} <= names
        assert "sum of the modules" in result.stdout
