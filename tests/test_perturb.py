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
