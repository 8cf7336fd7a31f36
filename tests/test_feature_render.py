"""Feature rendering: kNN inverse-distance interpolation of per-point features at the visible
surface points, against a per-sample reference, with gradients to features only."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from rnnpose.geometry import Camera, Pose, so3_exp
from rnnpose.objects import ObjectModel
from rnnpose.render import PyrenderRenderer, render_features
from rnnpose.render.features import knn_weights


def random_pose(B: int, dtype, generator) -> torch.Tensor:
    T = torch.eye(4, dtype=dtype).repeat(B, 1, 1)
    T[:, :3, :3] = so3_exp(torch.randn(B, 3, generator=generator, dtype=torch.float64)).to(dtype)
    T[:, :3, 3] = torch.randn(B, 3, generator=generator, dtype=torch.float64).to(dtype) * 0.05
    T[:, 2, 3] += 0.6
    return T


def random_inputs(B=2, N=40, C=5, H=6, W=7, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    points = torch.randn(B, N, 3, generator=g, dtype=dtype) * 0.05
    feats = torch.randn(B, N, C, generator=g, dtype=dtype)
    T = random_pose(B, dtype, g)
    X_model = torch.randn(B, H, W, 3, generator=g, dtype=dtype) * 0.05
    X_ref = torch.einsum("bij,bhwj->bhwi", T[:, :3, :3], X_model) + T[:, None, None, :3, 3]
    valid = torch.rand(B, H, W, generator=g) > 0.35
    X_ref = torch.where(valid[..., None], X_ref, torch.full_like(X_ref, float("nan")))  # holes may hold NaN
    return feats, points, X_ref, valid, T


def reference(feats, points, X_ref, valid, T, k, eps=1e-8):
    """Per sample and per pixel, written the slow obvious way."""
    B, N, C = feats.shape
    H, W = valid.shape[1:]
    out = torch.zeros(B, C, H, W, dtype=feats.dtype)
    for b in range(B):
        R, t = T[b, :3, :3], T[b, :3, 3]
        for y in range(H):
            for x in range(W):
                if valid[b, y, x]:
                    q = R.T @ (X_ref[b, y, x] - t)
                    d = (points[b] - q).norm(dim=1)
                    nn = d.argsort()[:k]
                    w = 1 / (d[nn] + eps)
                    out[b, :, y, x] = (w[:, None] * feats[b, nn]).sum(0) / w.sum()
    return out


@pytest.mark.parametrize("B", [1, 3])
@pytest.mark.parametrize("k", [1, 3, 4])
def test_matches_per_sample_reference(B, k):
    feats, points, X_ref, valid, T = random_inputs(B=B)
    out = render_features(feats, points, X_ref, valid, T, k=k)
    assert out.shape == (B, feats.shape[2], *valid.shape[1:])
    torch.testing.assert_close(out, reference(feats, points, X_ref, valid, T, k))
    assert (out.permute(0, 2, 3, 1)[~valid] == 0).all()


@pytest.mark.parametrize("k", [1, 3])
def test_gradcheck_wrt_point_features(k):
    feats, points, X_ref, valid, T = random_inputs(B=2, N=12, C=3, H=3, W=4)
    feats.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda f: render_features(f, points, X_ref, valid, T, k=k), (feats,))


def test_geometry_carries_no_gradient():
    feats, points, X_ref, valid, T = random_inputs()
    X_ref = torch.where(valid[..., None], X_ref, 0.0).requires_grad_(True)
    points.requires_grad_(True)
    T.requires_grad_(True)
    assert not render_features(feats, points, X_ref, valid, T).requires_grad
    feats.requires_grad_(True)
    render_features(feats, points, X_ref, valid, T).sum().backward()
    assert X_ref.grad is None and points.grad is None and T.grad is None
    assert feats.grad is not None and torch.isfinite(feats.grad).all()


def test_pixel_on_a_point_takes_its_feature_and_pose_is_accepted():
    feats, points, _, _, T = random_inputs(B=2, N=30, C=4)
    chosen = torch.tensor([[3, 17, 29], [0, 8, 21]])
    X_model = torch.gather(points, 1, chosen[..., None].expand(-1, -1, 3)).view(2, 1, 3, 3)
    X_ref = torch.einsum("bij,bhwj->bhwi", T[:, :3, :3], X_model) + T[:, None, None, :3, 3]
    valid = torch.ones(2, 1, 3, dtype=torch.bool)
    out = render_features(feats, points, X_ref, valid, Pose.from_4x4(T), k=3)
    expected = torch.gather(feats, 1, chosen[..., None].expand(-1, -1, 4)).permute(0, 2, 1)[:, :, None]
    torch.testing.assert_close(out, expected, atol=1e-5, rtol=0)


def test_no_valid_pixel_gives_zeros_that_still_backpropagate():
    feats, points, X_ref, valid, T = random_inputs()
    feats.requires_grad_(True)
    out = render_features(feats, points, X_ref, torch.zeros_like(valid), T)
    assert (out == 0).all()
    out.sum().backward()
    assert (feats.grad == 0).all()


def test_knn_weights_are_normalised_and_nearest_first():
    g = torch.Generator().manual_seed(1)
    points = torch.rand(2, 100, 3, generator=g)
    queries = torch.rand(2, 30, 3, generator=g)
    valid = torch.rand(2, 30, generator=g) > 0.2
    index, weights = knn_weights(queries, points, valid, k=3)
    d = torch.cdist(queries, points, compute_mode="donot_use_mm_for_euclid_dist")
    assert torch.equal(index[valid], d.topk(3, largest=False).indices[valid])
    torch.testing.assert_close(weights.sum(-1), valid.float())
    assert (weights[..., 0] >= weights[..., 1]).all() and (weights[..., 1] >= weights[..., 2]).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_features_rendered_from_a_render_follow_the_surface(dtype):
    """With each point's coordinates as its feature, the rendered features are the pixels'
    model-frame points (to within the point spacing)."""
    mesh = trimesh.creation.torus(major_radius=0.04, minor_radius=0.015)
    points = np.asarray(trimesh.sample.sample_surface_even(mesh, 3000, seed=0)[0], np.float32)
    obj = ObjectModel(name="torus_features", mesh=mesh, points=torch.from_numpy(points),
                      diameter=0.11, symmetric=False)
    T = random_pose(2, torch.float64, torch.Generator().manual_seed(3))
    H = W = 60
    f = 0.7 * W * 0.6 / obj.diameter
    K = torch.tensor([[f, 0, 29.5], [0, f, 29.5], [0, 0, 1]], dtype=torch.float64).expand(2, 3, 3)
    depth = PyrenderRenderer().render([obj, obj], T, K, (H, W)).depth.to(dtype)
    X_ref, valid = Camera.from_K(K.to(dtype), (W, H)).unproject_depth(depth)
    P = obj.points.to(dtype).expand(2, -1, -1)
    out = render_features(P, P, X_ref, valid, T.to(dtype), k=3)
    assert out.dtype == dtype and valid.sum() > 500
    X_model = torch.einsum("bji,bhwj->bhwi", T[:, :3, :3].to(dtype), X_ref - T[:, None, None, :3, 3].to(dtype))
    err = (out.permute(0, 2, 3, 1) - X_model)[valid].norm(dim=-1)
    spacing = float(np.sqrt(mesh.area / len(points)))  # ~ 1.5 mm
    assert err.median() < spacing and err.max() < 2 * spacing


@pytest.mark.parametrize("k", [1, 3])
def test_kdtree_and_brute_force_find_the_same_neighbours(k):
    from rnnpose.geometry.nearest import _MAX_ELEMENTS, knn

    g = torch.Generator().manual_seed(3)
    queries, points = torch.rand(3, 200, 3, generator=g), torch.rand(3, 500, 3, generator=g)
    valid = torch.rand(3, 200, generator=g) > 0.3
    tree, brute = knn(queries, points, k, valid, method="kdtree"), knn(queries, points, k, valid, method="brute")
    assert tree.shape == brute.shape == (3, 200, k)
    assert torch.equal(tree[valid].sort(-1).values, brute[valid].sort(-1).values)
    assert (tree[~valid] == 0).all() and (brute[~valid] == 0).all()
    assert _MAX_ELEMENTS >= 3 * 500
