"""The weighted LM solver: Jacobians, exact recovery, outliers, agreement with scipy, failures, gradients."""

import math

import numpy as np
import pytest
import torch
from scipy.optimize import least_squares

from rnnpose.geometry import Camera, Pose, se3_exp, so3_exp
from rnnpose.solver import Damping, DampingMode, build_system, damped_step, residuals_and_jacobians, solve

F64 = torch.float64
jacobian = torch.autograd.functional.jacobian
TOL = 1e-6  # rad and m
STEPS = {DampingMode.ADAPTIVE: 15, DampingMode.CONSTANT: 10, DampingMode.PUBLIC: 20, DampingMode.SCALED: 10}
MODES = [Damping.adaptive(), Damping.constant(1.0), Damping.public(), Damping.scaled()]


def _camera(B=None, dtype=F64):
    """LINEMOD-like intrinsics, 640 x 480."""
    K = torch.tensor([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]], dtype=dtype)
    return Camera.from_K(K if B is None else K.expand(B, 3, 3), (640, 480))


def _problem(B, N, seed=0, max_angle=math.radians(45), max_tz=0.15, dtype=F64):
    """A ~15 cm object at ~1 m and relative poses rotating about its centre by up to ``max_angle``
    (angles spread over (0, max_angle]) and moving up to ``max_tz`` along z (and 2 cm in x, y).
    Returns (X_ref B x N x 3, T_gt Pose B, exact target B x N x 2, camera)."""
    g = torch.Generator().manual_seed(seed)
    size = torch.tensor([0.15, 0.10, 0.12], dtype=F64)
    X = (torch.rand(B, N, 3, generator=g, dtype=F64) - 0.5) * size
    centre = torch.tensor([0.03, -0.02, 1.0], dtype=F64)
    X = X + centre
    axis = torch.nn.functional.normalize(torch.randn(B, 3, generator=g, dtype=F64), dim=-1)
    angle = torch.linspace(max_angle / B, max_angle, B, dtype=F64)
    R = so3_exp(axis * angle[:, None])
    tz = torch.linspace(-max_tz, max_tz, B, dtype=F64) if B > 1 else torch.full((1,), max_tz, dtype=F64)
    dt = torch.cat([(torch.rand(B, 2, generator=g, dtype=F64) - 0.5) * 0.04, tz[:, None]], -1)
    T_gt = Pose.from_Rt(R, centre - (R @ centre[:, None])[..., 0] + dt)
    cam = _camera(B)
    target, _ = cam.project(T_gt.transform(X))
    return X.to(dtype), T_gt, target.to(dtype), cam.to(dtype)


def _errors(T, T_gt):
    rot, dist = (T.double().inv() @ T_gt.double()).magnitude()
    return rot.max().item(), dist.max().item()


@pytest.mark.parametrize("B", [1, 3])
def test_jacobian_matches_autograd(B):
    X, T_gt, target, cam = _problem(B, 5, seed=1, max_angle=0.3)
    T = Pose.exp(torch.randn(B, 6, dtype=F64) * 0.02) @ T_gt
    r, J = residuals_and_jacobians(target, X, cam, T)
    assert r.shape == (B, 5, 2) and J.shape == (B, 5, 2, 6)
    for b in range(B):

        sl = slice(b, b + 1)

        def res(xi, sl=sl):
            return residuals_and_jacobians(target[sl], X[sl], cam[sl], Pose.exp(xi) @ T[sl])[0][0]

        ref = -jacobian(res, torch.zeros(1, 6, dtype=F64))[:, :, 0]  # J = -dr/dxi
        torch.testing.assert_close(J[b], ref, atol=1e-8, rtol=1e-9)


def test_build_system_is_weighted_normal_equations():
    J, r, w = torch.randn(2, 7, 2, 6, dtype=F64), torch.randn(2, 7, 2, dtype=F64), torch.rand(2, 7, dtype=F64)
    H, g = build_system(J.float(), r.float(), w.float())
    assert H.dtype == F64 and H.shape == (2, 6, 6) and g.shape == (2, 6)
    Js, rs = J.reshape(2, 14, 6), r.reshape(2, 14)
    W = torch.diag_embed(w.repeat_interleave(2, -1))
    torch.testing.assert_close(H, Js.mT @ W @ Js, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(g, (Js.mT @ W @ rs[..., None])[..., 0], atol=1e-5, rtol=1e-5)
    r_nan = r.clone()
    r_nan[0, 3] = float("nan")
    w0 = w.clone()
    w0[0, 3] = 0
    H0, g0 = build_system(J, r_nan, w0)
    assert torch.isfinite(H0).all() and torch.isfinite(g0).all()


def test_damped_step_solves_and_falls_back():
    A = torch.randn(4, 8, 6, dtype=F64)
    H = A.mT @ A
    g = torch.randn(4, 6, dtype=F64)
    H[1] = 0  # singular and undamped: fails
    H[2, :, 0] = H[2, 0, :] = 0  # rank deficient: fallback damping solves it
    H[3] = -torch.eye(6, dtype=F64)  # indefinite: fails
    delta, failed = damped_step(H, g, 0.0)
    assert failed.tolist() == [False, True, False, True]
    torch.testing.assert_close(delta[0], torch.linalg.solve(H[0], g[0]))
    assert torch.isfinite(delta).all() and (delta[[1, 3]] == 0).all()
    d = torch.rand(4, 6, dtype=F64)
    delta, failed = damped_step(H[:1].expand(4, 6, 6), g, d)
    torch.testing.assert_close(delta[2], torch.linalg.solve(H[0] + torch.diag(d[2]), g[2]))
    H_nan = H.clone()
    H_nan[0, 0, 0] = float("nan")
    delta, failed = damped_step(H_nan, g, 1.0)
    assert failed[0] and (delta[0] == 0).all() and torch.isfinite(delta).all()


@pytest.mark.parametrize("damping", MODES, ids=lambda d: d.mode.value)
def test_recovers_exact_pose(damping):
    """Exact field, rotations up to 45 deg and t_z up to 15 cm at 1 m: error < 1e-6 in STEPS steps."""
    X, T_gt, target, cam = _problem(8, 100)
    T, info = solve(target, X, torch.ones(8, 100, dtype=F64), cam, num_steps=STEPS[damping.mode], damping=damping)
    rot, dist = _errors(T, T_gt)
    assert not info.failed.any() and rot < TOL and dist < TOL, (rot, dist)


@pytest.mark.parametrize("damping", MODES, ids=lambda d: d.mode.value)
def test_outliers_with_zero_weight(damping):
    """30% of the correspondences replaced by outliers of weight 0 (or masked out, with NaN targets)."""
    B, N = 8, 100
    X, T_gt, target, cam = _problem(B, N, seed=2)
    g = torch.Generator().manual_seed(3)
    out = torch.rand(B, N, generator=g).argsort(-1) < int(0.3 * N)  # exactly 30% per sample
    noisy = torch.where(out[..., None], torch.rand(B, N, 2, generator=g, dtype=F64) * 640, target)
    steps = STEPS[damping.mode]
    T, info = solve(noisy, X, (~out).to(F64), cam, num_steps=steps, damping=damping)
    rot, dist = _errors(T, T_gt)
    assert not info.failed.any() and rot < TOL and dist < TOL, (rot, dist)
    masked = torch.where(out[..., None], float("nan"), target)
    T2, info = solve(masked, X, torch.ones(B, N, dtype=F64), cam, num_steps=steps, damping=damping, mask=~out)
    rot, dist = _errors(T2, T_gt)
    assert not info.failed.any() and rot < TOL and dist < TOL, (rot, dist)


def test_noisy_field_matches_scipy():
    """With Gaussian pixel noise and random weights, LM reaches scipy's optimum of the same cost."""
    B, N = 3, 40
    X, T_gt, target, cam = _problem(B, N, seed=4, max_angle=math.radians(30))
    g = torch.Generator().manual_seed(5)
    target = target + torch.randn(B, N, 2, generator=g, dtype=F64) * 1.0
    w = torch.rand(B, N, generator=g, dtype=F64) * 0.8 + 0.2
    T, info = solve(target, X, w, cam, num_steps=STEPS[DampingMode.ADAPTIVE])
    assert not info.failed.any()
    for b in range(B):
        sw, K = w[b].sqrt()[:, None], cam.K[b]

        def fun(xi, b=b, sw=sw, K=K):  # the same cost, written independently: exp(xi) @ I, pinhole K
            T = se3_exp(xi)
            p = (X[b] @ T[:3, :3].T + T[:3, 3]) @ K.T
            return (sw * (target[b] - p[:, :2] / p[:, 2:])).reshape(-1)

        sol = least_squares(
            lambda x: fun(torch.from_numpy(x)).numpy(),
            np.zeros(6),
            jac=lambda x: jacobian(fun, torch.from_numpy(x), vectorize=True).numpy(),  # autograd, not the solver J
            method="lm",
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
        )
        assert sol.success
        rot, dist = _errors(T[b], Pose.exp(torch.from_numpy(sol.x)))
        assert rot < TOL and dist < TOL, (b, rot, dist)
        assert _errors(T[b], T_gt[b])[0] > 1e-5  # the noise moved the optimum: the test is not trivial


def test_failed_samples_keep_their_pose():
    """All-zero weights, < 3 valid points, or a NaN target on a weighted point: failed, unchanged, no NaN."""
    B, N = 4, 30
    X, T_gt, target, cam = _problem(B, N, seed=6, max_angle=0.5)
    T_init = Pose.exp(torch.randn(B, 6, dtype=F64) * 0.01)
    w = torch.ones(B, N, dtype=F64, requires_grad=True)
    mask = torch.ones(B, N, dtype=torch.bool)
    mask[2, 2:] = False
    target = target.clone().requires_grad_()
    nan = torch.zeros(B, N, 2, dtype=torch.bool)
    nan[3, 5, 0] = True
    for damping in MODES:
        weights = w * torch.tensor([1.0, 0.0, 1.0, 1.0], dtype=F64)[:, None]
        tgt = torch.where(nan, float("nan"), target)
        T, info = solve(tgt, X, weights, cam, T_init, num_steps=10, damping=damping, mask=mask)
        assert info.failed.tolist() == [False, True, True, True]
        assert torch.isfinite(T.data).all()
        assert torch.equal(T.data[1:], T_init.data[1:])
        rot, dist = _errors(T[0], T_gt[0])
        assert rot < TOL and dist < TOL
        gw, gt = torch.autograd.grad(T.data.sum(), [w, target])
        assert torch.isfinite(gw).all() and torch.isfinite(gt).all()


def test_dtype_and_unbatched_camera():
    X, T_gt, target, cam = _problem(2, 40, seed=7, dtype=torch.float32)
    T, info = solve(target, X, torch.ones(2, 40), cam[0], num_steps=15)
    assert T.dtype == torch.float32 and T.shape == (2,) and not info.failed.any()
    rot, dist = _errors(T, T_gt)
    assert rot < 1e-3 and dist < 1e-3


@pytest.mark.parametrize("damping", MODES, ids=lambda d: d.mode.value)
def test_gradcheck_target_and_weights(damping):
    B, N = 2, 6
    X, T_gt, target, cam = _problem(B, N, seed=8, max_angle=0.2, max_tz=0.03)
    T_init = Pose.identity((B,), F64)
    target = target.clone().requires_grad_()
    w = (torch.rand(B, N, dtype=F64) * 0.5 + 0.5).requires_grad_()

    def f(tgt, weights):
        return solve(tgt, X, weights, cam, T_init, num_steps=3, damping=damping)[0].data

    assert torch.autograd.gradcheck(f, (target, w), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_input_validation():
    X, _, target, cam = _problem(1, 5)
    with pytest.raises(ValueError, match="weights"):
        solve(target, X, torch.ones(1, 4, dtype=F64), cam)
    with pytest.raises(ValueError, match="B x N x 2"):
        solve(target[..., :1], X, torch.ones(1, 5, dtype=F64), cam)
    assert Damping.parse("public") == Damping.public() and Damping.parse(2.0).lam == 2.0
    assert Damping.public().lam == 100.0 and Damping.public().mu == 1e-4


def test_solver_reports_cost_and_accepted_steps():
    X, T_gt, target, cam = _problem(4, 60, seed=9)
    _, info = solve(target, X, torch.ones(4, 60, dtype=F64), cam, num_steps=6, damping=Damping.adaptive())
    assert info.cost.shape == info.accepted.shape == (4, 6) and info.failed.shape == (4,)
    assert (info.cost[:, -1] < 1e-6 * info.cost[:, 0]).all()  # the exact field is fitted
    accepted_cost = torch.where(info.accepted, info.cost, float("inf"))
    assert (info.cost[:, 1:] <= info.cost[:, :-1] + 1e-12).all() and torch.isfinite(accepted_cost).any()
    _, constant = solve(target, X, torch.ones(4, 60, dtype=F64), cam, num_steps=3, damping=100.0)
    assert constant.accepted.all()


def test_scaled_damping_is_the_public_one_at_its_crops_and_follows_points_and_width():
    """`scaled`: 100 I at 23,000 points in a 240 px crop (the public code's), and a damping that
    keeps its weight against H = J^T W J, which grows with the points and the square of the width."""
    H = torch.diag(torch.arange(1.0, 7.0, dtype=F64)).expand(3, 6, 6)
    mu = torch.full((3,), 1e-4, dtype=F64)
    count = torch.tensor([23_000, 1_150, 23_000])
    width = torch.tensor([240.0, 240.0, 96.0])
    D = Damping.scaled().diagonal(H, mu, count=count, width=width)
    public = Damping.public().diagonal(H, mu)
    assert torch.allclose(D[0], public[0])
    assert torch.allclose(D[1] - 1e-4 * H[1].diagonal(), torch.full((6,), 5.0, dtype=F64))  # 100 * 1150 / 23000
    assert torch.allclose(D[2] - 1e-4 * H[2].diagonal(), torch.full((6,), 16.0, dtype=F64))  # 100 * (96 / 240)^2
    assert Damping.parse("scaled") == Damping.scaled()
    with pytest.raises(ValueError, match="number of solver points"):
        Damping.scaled().diagonal(H, mu)


def test_scaled_damping_step_is_the_same_at_every_crop_size():
    """The same relative pose seen in a crop twice as wide with four times the points: the scaled
    damping's first step is the same; a fixed lambda damps the small crop's step more."""
    X, T_gt, _, _ = _problem(1, 400, seed=3)
    K = torch.tensor([[300.0, 0, 48.0], [0, 300.0, 48.0], [0, 0, 1]], dtype=F64)
    small = Camera.from_K(K, (96, 96))
    large = small.scale(2.0)
    X_large = X.repeat(1, 4, 1)  # four times the points on the same surface
    steps = {}
    for name, damping in (("scaled", Damping.scaled()), ("fixed", 1.0e4)):
        for cam, points in ((small, X), (large, X_large)):
            target, _ = cam.project(T_gt.transform(points))
            T, _ = solve(target, points, torch.full(points.shape[:-1], 1e-3, dtype=F64), cam, num_steps=1,
                         damping=damping)
            steps[name, cam.size[0].item()] = T.log()
    assert torch.allclose(steps["scaled", 96.0], steps["scaled", 192.0], atol=1e-4)
    assert (steps["fixed", 96.0].norm() < 0.9 * steps["fixed", 192.0].norm()).all()
