"""KPConv ops, layer, blocks and U-Net: shapes, neighbourhoods against brute force, invariances,
gradients."""

import math

import pytest
import torch
from torch.func import functional_call

from rnnpose.models.kpconv import KPConv, NormKind, PointNorm, ResnetBlock, kernel_points
from rnnpose.models.kpconv_unet import KPConvUNet, ObjectPointNet, normalize_object_points, object_diameter
from rnnpose.models.point_ops import (
    farthest_point_sample,
    max_pool,
    nearest_neighbor,
    nearest_upsample,
    radius_neighbors,
)


def _surface_points(batch: int, num: int, seed: int = 0, dtype=torch.float32) -> torch.Tensor:
    """Points on an ellipsoid surface, extent about 1: B x N x 3."""
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(batch, num, 3, generator=g, dtype=torch.float64)
    p = p / p.norm(dim=-1, keepdim=True) * torch.tensor([0.5, 0.35, 0.25], dtype=torch.float64)
    return p.to(dtype)


def _small_unet(**kw) -> KPConvUNet:
    args = dict(in_dim=1, out_dim=8, widths=(8, 16, 16), first_radius=0.15, max_neighbors=16)
    args.update(kw)
    return KPConvUNet(**args)


@pytest.mark.parametrize("num", [1, 2, 5, 15])
def test_kernel_points_deterministic_centre_and_shell(num):
    kp = kernel_points(num, radius=2.0)
    assert kp.shape == (num, 3)
    assert torch.equal(kp, kernel_points(num, radius=2.0))
    assert torch.allclose(kp[0], torch.zeros(3))
    assert torch.allclose(kp[1:].norm(dim=-1), torch.full((num - 1,), 0.66 * 2.0), atol=1e-5)
    if num == 15:
        # Thomson problem optimum for 14 unit charges: 69.3064
        unit = kp[1:].double() / 1.32
        d = torch.cdist(unit, unit)[torch.triu(torch.ones(14, 14, dtype=torch.bool), 1)]
        assert (1.0 / d).sum() < 69.5


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("max_neighbors", [4, 64])
def test_radius_neighbors_matches_brute_force(batch, max_neighbors):
    supports = _surface_points(batch, 60, seed=1)
    queries = _surface_points(batch, 25, seed=2)
    radius = 0.3
    idx = radius_neighbors(queries, supports, radius, max_neighbors)
    assert idx.shape == (batch, 25, min(max_neighbors, 60))
    for b in range(batch):
        for m in range(25):
            d = (supports[b] - queries[b, m]).norm(dim=-1)
            inside = torch.nonzero(d < radius).flatten()
            expected = inside[d[inside].argsort()][:max_neighbors]
            got = idx[b, m]
            assert torch.equal(got[: len(expected)], expected)
            assert (got[len(expected) :] == 60).all()


def test_farthest_point_sample_matches_greedy_reference():
    points = _surface_points(2, 40, seed=3)
    idx = farthest_point_sample(points, 10)
    assert idx.shape == (2, 10)
    assert torch.equal(idx, farthest_point_sample(points, 10))
    for b in range(2):
        p = points[b]
        chosen = [int(((p - p.mean(0)) ** 2).sum(-1).argmax())]
        while len(chosen) < 10:
            d = torch.cdist(p, p[chosen]).amin(dim=1)
            chosen.append(int(d.argmax()))
        assert idx[b].tolist() == chosen


def test_max_pool_and_nearest_upsample():
    feats = torch.tensor([[[1.0, -5.0], [3.0, -1.0], [-2.0, 0.5]]])  # 1 x 3 x 2
    neighbors = torch.tensor([[[0, 1, 3], [2, 3, 3], [3, 3, 3]]])  # 3 = shadow
    pooled = max_pool(feats, neighbors)
    assert torch.equal(pooled, torch.tensor([[[3.0, -1.0], [-2.0, 0.5], [0.0, 0.0]]]))
    fine = torch.tensor([[[0.0, 0, 0], [0.9, 0, 0], [2.2, 0, 0]]])
    coarse = torch.tensor([[[1.0, 0, 0], [2.0, 0, 0]]])
    up = nearest_neighbor(fine, coarse)
    assert up.tolist() == [[0, 0, 1]]
    assert torch.equal(nearest_upsample(torch.tensor([[[5.0], [7.0]]]), up), torch.tensor([[[5.0], [5.0], [7.0]]]))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("batch", [1, 2])
def test_kpconv_shape_finite_and_translation_invariant(dtype, batch):
    conv = KPConv(in_dim=4, out_dim=6, radius=0.3).to(dtype)
    pts = _surface_points(batch, 128, dtype=dtype)
    feats = torch.randn(batch, 128, 4, dtype=dtype)
    out = conv(pts, pts, feats)
    assert out.shape == (batch, 128, 6) and out.dtype == dtype
    assert torch.isfinite(out).all()
    shift = torch.tensor([3.0, -2.0, 0.5], dtype=dtype)
    tol = 1e-4 if dtype == torch.float32 else 1e-10
    assert torch.allclose(conv(pts + shift, pts + shift, feats), out, atol=tol)


def test_kpconv_isolated_query_reads_zero():
    conv = KPConv(in_dim=2, out_dim=3, radius=0.1)
    supports = _surface_points(1, 32)
    far = torch.full((1, 1, 3), 10.0)
    out = conv(far, supports, torch.randn(1, 32, 2))
    assert torch.equal(out, torch.zeros(1, 1, 3))


def test_kpconv_permutation_equivariant():
    conv = KPConv(in_dim=3, out_dim=5, radius=0.35, max_neighbors=256).double()
    pts = _surface_points(2, 96, dtype=torch.float64)
    feats = torch.randn(2, 96, 3, dtype=torch.float64)
    perm = torch.randperm(96, generator=torch.Generator().manual_seed(0))
    out = conv(pts, pts, feats)
    out_perm = conv(pts[:, perm], pts[:, perm], feats[:, perm])
    assert torch.allclose(out_perm, out[:, perm], atol=1e-12)


def test_kpconv_gradcheck():
    """float64 gradients w.r.t. point coordinates, features and kernel weights."""
    torch.manual_seed(0)
    conv = KPConv(in_dim=2, out_dim=2, radius=0.5, num_kernel_points=5, max_neighbors=8).double()
    pts = _surface_points(1, 12, seed=4, dtype=torch.float64).requires_grad_(True)
    feats = torch.randn(1, 12, 2, dtype=torch.float64, requires_grad=True)
    weight = conv.weight.detach().clone().requires_grad_(True)
    neighbors = radius_neighbors(pts, pts, conv.radius, conv.max_neighbors)

    def f(p, x, w):
        return functional_call(conv, {"weight": w, "kernel_points": conv.kernel_points}, (p, p, x, neighbors))

    assert torch.autograd.gradcheck(f, (pts, feats, weight))


@pytest.mark.parametrize("kind", list(NormKind))
def test_point_norm_layout(kind):
    norm = PointNorm(8, kind)
    x = torch.randn(2, 50, 8)
    y = norm(x)
    assert y.shape == x.shape
    if kind is not NormKind.NONE:
        assert torch.allclose(y.mean(dim=1).mean(0), torch.zeros(8), atol=1e-5)


def test_strided_resnet_block():
    pts = _surface_points(2, 128)
    sub = torch.gather(pts, 1, farthest_point_sample(pts, 32)[..., None].expand(-1, -1, 3))
    pools = radius_neighbors(sub, pts, 0.2, 16)
    block = ResnetBlock(in_dim=4, out_dim=8, radius=0.2, strided=True)
    out = block(torch.randn(2, 128, 4), sub, pts, pools)
    assert out.shape == (2, 32, 8) and torch.isfinite(out).all()


@pytest.mark.parametrize("widths", [(8,), (8, 16), (8, 16, 16)])
@pytest.mark.parametrize("norm", ["group", "batch"])
def test_unet_shapes_and_batch_independence(widths, norm):
    torch.manual_seed(0)
    net = _small_unet(widths=widths, norm=norm).eval()
    pts = _surface_points(2, 256)
    out = net(pts, torch.ones(2, 256, 1))
    assert out.shape == (2, 256, 8) and torch.isfinite(out).all()
    single = net(pts[1:], torch.ones(1, 256, 1))
    assert torch.allclose(out[1:], single, atol=1e-5)
    pyramid = net.build_pyramid(pts)
    assert [p.shape[1] for p in pyramid.points] == [256 // 4**i for i in range(len(widths))]
    assert torch.equal(net(pts, torch.ones(2, 256, 1), pyramid), out)


def test_unet_backward_reaches_all_parameters():
    net = _small_unet(in_dim=3)
    pts = _surface_points(1, 256)
    net(pts, torch.rand(1, 256, 3)).square().mean().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name


def test_object_point_net_normalisation_invariances():
    torch.manual_seed(0)
    net = ObjectPointNet(out_dim=8, widths=(8, 16), first_radius=0.15, max_neighbors=16).eval()
    pts_m = 0.2 * _surface_points(2, 256, dtype=torch.float64).float()  # metres, diameter about 0.2
    diameter = object_diameter(pts_m)
    assert torch.allclose(diameter, torch.full((2,), 0.2), atol=0.01)
    normed = normalize_object_points(pts_m)
    assert torch.allclose(torch.cdist(normed, normed).amax(dim=(1, 2)), torch.ones(2), atol=1e-5)
    out = net(pts_m)
    shift = torch.tensor([0.3, -1.2, 0.7])
    assert torch.allclose(net(pts_m + shift, diameter=diameter), net(pts_m, diameter=diameter), atol=1e-4)
    assert torch.allclose(net(pts_m + shift), out, atol=1e-4)
    assert torch.allclose(net(3.0 * pts_m), out, atol=1e-4)
    # a rigid kernel is not rotation invariant: rotated input gives different features
    c, s = math.cos(0.7), math.sin(0.7)
    rot = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    assert not torch.allclose(net(pts_m @ rot.T), out, atol=1e-3)


def test_unet_blocks_per_level():
    net = _small_unet(blocks_per_level=(0, 2, 1))
    assert [len(level) for level in net.encoder] == [1, 3, 2]
    out = net(_surface_points(1, 256), torch.ones(1, 256, 1))
    assert out.shape == (1, 256, 8)
    with pytest.raises(AssertionError, match="one entry per level"):
        _small_unet(blocks_per_level=(1, 1))
