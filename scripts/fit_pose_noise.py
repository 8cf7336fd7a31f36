"""Fit the `lmo_coarse` initial-pose noise to a coarse estimator's errors on a BOP dataset.

    python scripts/fit_pose_noise.py [--root ../shared/data/lmo_sample] [--csv init_poses/coarse_lmo-test.csv]

The errors of the best estimate per image and object against the ground truth (rotation to the
nearest symmetric twin, lateral x-y and depth z translation in the camera frame) are matched, on
the log of their 10/25/50/75/90th percentiles, by the `PoseNoise` model of the training data:
Gaussian Euler angles and translations whose sigmas a per-sample log-normal factor multiplies.
It prints the fitted parameters and both sets of percentiles (conf/perturb/lmo_coarse.yaml holds
the rounded result for the LM-O sample).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import minimize

from rnnpose.geometry import Pose
from rnnpose.geometry.perturb import PoseNoise, sample_pose_noise
from rnnpose.geometry.se3 import euler_to_matrix, rotation_angle
from rnnpose.objects import read_bop_results, read_scene_gt
from rnnpose.objects.bop import read_models_info, symmetry_transformations
from rnnpose.objects.bop_scenes import best_estimates, pair_estimates_with_gt

PERCENTILES = (10, 25, 50, 75, 90)
KINDS = ("rotation deg", "lateral mm", "depth mm")


def coarse_errors(root: Path, csv: Path) -> dict[str, np.ndarray]:
    """Rotation (deg, nearest symmetric twin), lateral and |depth| errors (mm) of the estimates."""
    info = read_models_info(root / "models")
    scene_gts = {int(p.name): read_scene_gt(p / "scene_gt.json") for p in sorted((root / "test").iterdir())
                 if p.is_dir() and p.name.isdigit()}
    pairs = pair_estimates_with_gt(scene_gts, best_estimates(read_bop_results(root / csv).estimates))
    rotation, dt = [], []
    for obj_id, T_gt, T_pred in zip(pairs.obj_id[pairs.valid], pairs.T_gt[pairs.valid], pairs.T_pred[pairs.valid]):
        twins = torch.from_numpy(T_gt @ symmetry_transformations(info[int(obj_id)]))
        relative = torch.from_numpy(T_pred[:3, :3]) @ twins[:, :3, :3].transpose(1, 2)
        rotation.append(float(rotation_angle(relative).min()))
        dt.append((T_pred[:3, 3] - T_gt[:3, 3]) * 1000)
    dt = np.asarray(dt)
    return {"rotation deg": np.degrees(rotation), "lateral mm": np.hypot(dt[:, 0], dt[:, 1]),
            "depth mm": np.abs(dt[:, 2])}


def noise_errors(noise: PoseNoise, count: int = 100_000, seed: int = 0) -> dict[str, np.ndarray]:
    """The same three errors of `count` draws of `noise`."""
    euler, dt = sample_pose_noise((count,), noise, torch.Generator().manual_seed(seed))
    dt = dt.numpy() * 1000
    return {"rotation deg": np.degrees(rotation_angle(euler_to_matrix(euler)).numpy()),
            "lateral mm": np.hypot(dt[:, 0], dt[:, 1]), "depth mm": np.abs(dt[:, 2])}


def percentiles(errors: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: np.percentile(errors[k], PERCENTILES) for k in KINDS}


def fit(errors: dict[str, np.ndarray], max_angle_deg: float = 45.0) -> PoseNoise:
    """The `PoseNoise` (sigmas and log-normal scale spread) whose error percentiles match `errors`'."""
    target = {k: np.log(v) for k, v in percentiles(errors).items()}

    def noise(theta: np.ndarray) -> PoseNoise:
        rot, lateral, depth, spread = np.exp(theta)
        return PoseNoise(float(rot), (lateral / 1000, lateral / 1000, depth / 1000), max_angle_deg, float(spread))

    def loss(theta: np.ndarray) -> float:
        fitted = percentiles(noise_errors(noise(theta), count=20_000))
        return float(sum(((np.log(fitted[k]) - target[k]) ** 2).sum() for k in KINDS))

    start = np.log([3.0, 4.0, 20.0, 0.6])
    return noise(minimize(loss, start, method="Nelder-Mead", options=dict(maxiter=300, xatol=1e-3)).x)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1] / "../shared/data/lmo_sample")
    parser.add_argument("--csv", type=Path, default=Path("init_poses/coarse_lmo-test.csv"))
    args = parser.parse_args()
    errors = coarse_errors(args.root, args.csv)
    noise = fit(errors)
    print(f"{len(errors['depth mm'])} estimates; fitted: rot_sigma_deg {noise.rot_sigma_deg:.2f}, trans_sigma_m "
          f"{[round(s, 4) for s in noise.trans_sigma_m]}, scale_log_sigma {noise.scale_log_sigma:.2f}")
    real, model = percentiles(errors), percentiles(noise_errors(noise))
    print("error        | percentiles " + " / ".join(map(str, PERCENTILES)))
    for k in KINDS:
        print(f"{k:12s} | real {' / '.join(f'{v:.1f}' for v in real[k])} | fitted {' / '.join(f'{v:.1f}' for v in model[k])}")


if __name__ == "__main__":
    main()
