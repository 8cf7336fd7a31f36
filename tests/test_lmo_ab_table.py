"""sweeps/lmo_ab_table.py: the held-out curves and the first iteration's figures of A/B runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch

SCRIPT = Path(__file__).resolve().parents[1] / "sweeps" / "lmo_ab_table.py"
FIT = {"slope": 0.046, "correlation": 0.327, "pixels": 10.0, "radial_slope": 0.059, "radial_correlation": 0.3,
       "radial_bias_px": 0.172, "radial_rms_px": 1.8, "radial_pred_rms_px": 0.31, "radial_true_rms_px": 1.79,
       "instances": 4.0, "depth_step_mm": 7.76}


def _run(folder: Path, curve: dict[int, tuple[float, float]]) -> Path:
    (folder / "checkpoints").mkdir(parents=True)
    for step, (add, auc) in curve.items():
        (folder / "checkpoints" / f"eval_step{step:06d}.json").write_text(
            json.dumps({"step": step, "mean": {"add_s_0.1d": add, "auc_add_s": auc}}))
    (folder / "train.log").write_text("[...][INFO] - held-out baseline identity (val split): add_s_0.1d 54.69, "
                                      "auc_add_s 81.19\n")
    return folder


def _table(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=120)


def test_curves_and_first_iterations(tmp_path):
    a = _run(tmp_path / "ab_a", {250: (54.69, 81.27), 500: (33.59, 76.88)})
    b = _run(tmp_path / "ab_b", {250: (32.03, 68.35)})
    torch.save({"global_step": 500}, a / "checkpoints" / "last.ckpt")
    (tmp_path / "diag" / "ab_a_last").mkdir(parents=True)
    (tmp_path / "diag" / "ab_a_last" / "first_iteration.json").write_text(json.dumps({"learned": FIT}))
    rows = ["refiner,scene_id,im_id,object,iteration,cycle,rot_deg,lateral_mm,depth_mm,add_s_d,failed,reason"]
    for obj, errors in (("duck", (0.05, 0.2, 0.3)), ("ape", (0.02, 0.01, 0.01))):  # iterations 0, 1, 2
        rows += [f"learned,-1,{k},{obj},{i},{i},1,1,1,{e},False," for k in range(2) for i, e in enumerate(errors)]
    rows[-1] = rows[-1].replace("0.01,False", "0.5,False")  # the second ape lost at the last iteration
    (tmp_path / "diag" / "ab_a_last" / "per_iteration.csv").write_text("\n".join(rows) + "\n")
    result = _table("--diagnosed", tmp_path / "diag", "--figure", tmp_path / "curves.png", a, b)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == "| run | identity | step 250 | step 500 |"
    assert "| ab_a | 54.69 / 81.19 | 54.69 / 81.27 | 33.59 / 76.88 |" in lines
    assert "| ab_b | 54.69 / 81.19 | 32.03 / 68.35 | - |" in lines  # a run evaluated fewer times
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert ("| ab_a | last (500) | 100.00 / 25.00 | 0.046 | 0.327 | 0.059 | 0.300 | +0.172 | 1.800 | 0.310 | 1.790 | 7.76 |"
            in lines)


def test_a_folder_that_is_not_a_run_is_named(tmp_path):
    result = _table(tmp_path)
    assert result.returncode == 2 and f"not a training run (no checkpoints/ folder): {tmp_path}" in result.stderr
