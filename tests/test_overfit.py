"""A real training: the small network overfits one batch of synthetic samples (minutes on a CPU)."""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "overfit_batch.py"


@pytest.mark.slow
def test_small_network_overfits_a_batch():
    spec = importlib.util.spec_from_file_location("overfit_batch", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.overfit(steps=400, batch_size=4, lr=5e-4, overrides=[], verbose=False)
    assert result["loss_drop"] >= 0.9, result
    assert max(result["final_errors"]) < 0.02, result  # ADD(-S) below 0.02 d on every sample
