"""Pose perturbation samplers: statistics, angle limit, determinism, composition with T_gt."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from rnnpose.geometry import Pose, euler_to_matrix, rotation_angle
from rnnpose.geometry.perturb import DEEPIM_TRAIN, PAPER_ROBUST, PoseNoise, perturb_pose, sample_pose_noise

F64 = torch.float64
N = 20000


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


def test_reference_settings():
    assert DEEPIM_TRAIN == PoseNoise(15.0, (0.01, 0.01, 0.05), 45.0)
    assert PAPER_ROBUST == PoseNoise(10.0, (0.03, 0.03, 0.15), None)
    with pytest.raises(ValueError):
        PoseNoise(-1.0, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        PoseNoise(1.0, (0.0, 0.0, 0.0), 0.0)


def test_robust_statistics():
    """No angle limit: per-axis Euler std 10 deg, translation std (3, 3, 15) cm, zero mean."""
    euler, dt = sample_pose_noise((N,), PAPER_ROBUST, _gen(1))
    # std of a sample std is sigma / sqrt(2N) ~ 0.5%; allow 3%
    torch.testing.assert_close(euler.std(0), torch.full((3,), math.radians(10), dtype=F64), rtol=0.03, atol=0)
    torch.testing.assert_close(dt.std(0), torch.tensor([0.03, 0.03, 0.15], dtype=F64), rtol=0.03, atol=0)
    assert (euler.mean(0).abs() < 4 * math.radians(10) / math.sqrt(N)).all()
    assert (dt.mean(0).abs() < 4 * torch.tensor([0.03, 0.03, 0.15], dtype=F64) / math.sqrt(N)).all()


def test_train_statistics_and_angle_limit():
    """45 deg limit respected; per-axis std matches the truncated Gaussian (scipy Monte Carlo)."""
    euler, dt = sample_pose_noise((N,), DEEPIM_TRAIN, _gen(2))
    angle = rotation_angle(euler_to_matrix(euler))
    assert angle.max() <= math.radians(45) + 1e-12
    assert angle.max() > math.radians(40)  # the tail is populated up to the limit
    ref = np.random.default_rng(0).normal(0, math.radians(15), (4 * N, 3))
    keep = np.linalg.norm(Rotation.from_euler("xyz", ref).as_rotvec(), axis=-1) <= math.radians(45)
    ref_std = torch.from_numpy(ref[keep].std(0))
    torch.testing.assert_close(euler.std(0), ref_std, rtol=0.03, atol=0)
    assert (euler.std(0) < math.radians(15)).all()  # truncation shrinks the spread
    torch.testing.assert_close(dt.std(0), torch.tensor([0.01, 0.01, 0.05], dtype=F64), rtol=0.03, atol=0)


@pytest.mark.parametrize("shape", [(), (1,), (5,), (2, 3)])
def test_perturb_pose_composition_and_determinism(shape):
    T_gt = Pose.exp(torch.randn(shape + (6,), dtype=F64))
    T1 = perturb_pose(T_gt, DEEPIM_TRAIN, _gen(3))
    T2 = perturb_pose(T_gt, DEEPIM_TRAIN, _gen(3))
    assert T1.shape == shape and T1.dtype == F64
    torch.testing.assert_close(T1.data, T2.data, atol=0, rtol=0)
    euler, dt = sample_pose_noise(shape, DEEPIM_TRAIN, _gen(3))
    # R_init = R_noise @ R_gt (rotation about the object centre, camera frame), t_init = t_gt + dt
    torch.testing.assert_close(T1.R @ T_gt.R.transpose(-1, -2), euler_to_matrix(euler))
    torch.testing.assert_close(T1.t - T_gt.t, dt)
    assert Pose.is_rotation(T1.R, 1e-12).all()


def test_float32_pose_and_unseeded():
    T_gt = Pose.identity((4,))
    T = perturb_pose(T_gt, PAPER_ROBUST)
    assert T.dtype == torch.float32 and T.shape == (4,)
    a, b = perturb_pose(T_gt, PAPER_ROBUST, _gen(0)), perturb_pose(T_gt, PAPER_ROBUST, _gen(1))
    assert not torch.equal(a.data, b.data)


def test_scaled_noise_scales_every_sigma_and_the_limit():
    from rnnpose.geometry.perturb import DEEPIM_TRAIN, PAPER_ROBUST

    half = DEEPIM_TRAIN.scaled(0.5)
    assert half.rot_sigma_deg == 7.5 and half.trans_sigma_m == (0.005, 0.005, 0.025) and half.max_angle_deg == 22.5
    assert PAPER_ROBUST.scaled(2.0).max_angle_deg is None and DEEPIM_TRAIN.scaled(1.0) == DEEPIM_TRAIN
    with pytest.raises(ValueError, match="positive"):
        DEEPIM_TRAIN.scaled(0.0)


def test_heavy_tailed_noise_scales_each_sample_as_a_whole():
    from rnnpose.geometry.perturb import LMO_COARSE

    euler, dt = sample_pose_noise((N,), LMO_COARSE, _gen(4))
    angle, depth = rotation_angle(euler_to_matrix(euler)), dt[:, 2].abs()
    assert angle.max() <= math.radians(45) + 1e-12
    gaussian = sample_pose_noise((N,), PoseNoise(LMO_COARSE.rot_sigma_deg, LMO_COARSE.trans_sigma_m), _gen(4))[1]
    # the same median scale, a heavier tail: the 95th percentile over the median grows
    ratio = lambda x: float(x.quantile(0.95) / x.quantile(0.5))  # noqa: E731
    assert ratio(depth) > 1.3 * ratio(gaussian[:, 2].abs())
    # one factor per sample: large rotation errors come with large translation errors
    assert np.corrcoef(angle.numpy(), depth.numpy())[0, 1] > 0.2
    plain = sample_pose_noise((N,), DEEPIM_TRAIN, _gen(4))
    assert np.corrcoef(rotation_angle(euler_to_matrix(plain[0])).numpy(), plain[1][:, 2].abs().numpy())[0, 1] < 0.05


def test_a_mixture_draws_each_sample_from_one_component():
    from rnnpose.geometry.perturb import NoiseMixture

    small, large = PoseNoise(0.0, (0.0, 0.0, 1e-6)), PoseNoise(0.0, (0.0, 0.0, 0.1))
    mixture = NoiseMixture((small, large), (3.0, 1.0))
    euler, dt = sample_pose_noise((N,), mixture, _gen(5))
    assert torch.equal(euler, torch.zeros_like(euler))
    share_large = float((dt[:, 2].abs() > 1e-4).double().mean())  # misread: 1e-23 (small), 8e-4 (large)
    assert abs(share_large - 0.25) < 0.015  # the weights are normalised; 5 standard deviations
    torch.testing.assert_close(sample_pose_noise((N,), mixture, _gen(5))[1], dt, rtol=0, atol=0)
    assert mixture.scaled(2.0).components[1].trans_sigma_m[2] == 0.2
    with pytest.raises(ValueError, match="one weight per component"):
        NoiseMixture((small,), (1.0, 2.0))
    with pytest.raises(ValueError, match="non-negative"):
        NoiseMixture((small, large), (1.0, -1.0))
    with pytest.raises(ValueError, match="scale_log_sigma"):
        PoseNoise(1.0, (0.0, 0.0, 0.0), scale_log_sigma=-0.1)


def test_the_lmo_preset_matches_the_coarse_errors_of_the_sample(lmo_sample):
    """The fitted preset against the errors it was fitted to: every 10-90th percentile within 30 %."""
    import importlib.util
    from pathlib import Path

    from rnnpose.geometry.perturb import LMO_COARSE

    spec = importlib.util.spec_from_file_location("fit", Path(__file__).parents[1] / "scripts/fit_pose_noise.py")
    fit = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fit)
    real = fit.percentiles(fit.coarse_errors(lmo_sample, Path("init_poses/coarse_lmo-test.csv")))
    model = fit.percentiles(fit.noise_errors(LMO_COARSE, count=20_000))
    for kind in fit.KINDS:
        ratio = model[kind] / real[kind]
        assert ((ratio > 0.7) & (ratio < 1.3)).all(), (kind, real[kind], model[kind])
