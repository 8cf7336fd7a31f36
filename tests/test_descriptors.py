"""3D / 2D descriptor networks, the 3D context encoder and the similarity score of Eq. 3."""

import math

import pytest
import torch
import torch.nn.functional as F

from rnnpose.models.context3d import Context3DEncoder, split_context
from rnnpose.models.descriptors import Descriptor2D, Descriptor3D, SimilarityScore, sample_at

SMALL_3D = dict(widths=(8, 16), first_radius=0.15, max_neighbors=16)
SMALL_2D = dict(widths=(8, 8, 16, 16), decoder_width=16, head_width=16)


def _model_points(batch: int, num: int = 256, seed: int = 0) -> torch.Tensor:
    """Ellipsoid surface in metres (diameter 0.2 m): B x N x 3."""
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(batch, num, 3, generator=g)
    return p / p.norm(dim=-1, keepdim=True) * torch.tensor([0.1, 0.07, 0.05])


def _grid(batch: int, height: int, width: int, dtype=torch.float32) -> torch.Tensor:
    ys, xs = torch.meshgrid(torch.arange(height, dtype=dtype), torch.arange(width, dtype=dtype), indexing="ij")
    return torch.stack([xs, ys], dim=-1).expand(batch, height, width, 2)  # B x H x W x 2 (x, y)


@pytest.mark.parametrize("batch", [1, 2])
def test_descriptor3d_unit_norm(batch):
    net = Descriptor3D(out_dim=16, **SMALL_3D)
    d = net(_model_points(batch))
    assert d.shape == (batch, 256, 16)
    assert torch.allclose(d.norm(dim=-1), torch.ones(batch, 256), atol=1e-5)


def test_context3d_scale_and_split():
    torch.manual_seed(0)
    enc = Context3DEncoder(out_dim=12, scale=0.1, **SMALL_3D).eval()
    pts = _model_points(2)
    ctx = enc(pts, diameter=torch.full((2,), 0.2))
    assert ctx.shape == (2, 256, 12) and torch.isfinite(ctx).all()
    enc.scale = 1.0
    assert torch.allclose(enc(pts, diameter=torch.full((2,), 0.2)), 10.0 * ctx, atol=1e-5)

    maps = torch.randn(2, 12, 16, 24)
    hidden, inp = split_context(maps, hidden_dim=8)
    assert hidden.shape == (2, 8, 16, 24) and inp.shape == (2, 4, 16, 24)
    assert torch.equal(hidden, torch.tanh(maps[:, :8])) and torch.equal(inp, torch.relu(maps[:, 8:]))
    hidden, inp = split_context(maps, hidden_dim=8, size=(2, 3))
    assert hidden.shape == (2, 8, 2, 3) and inp.shape == (2, 4, 2, 3)
    # an 8x8 block samples its own centre: a constant block stays constant
    blocks = torch.arange(6.0).reshape(1, 1, 2, 3).repeat_interleave(8, 2).repeat_interleave(8, 3)
    pooled, _ = split_context(torch.cat([blocks, blocks], dim=1), hidden_dim=1, size=(2, 3))
    assert torch.allclose(pooled, torch.tanh(torch.arange(6.0).reshape(1, 1, 2, 3)))


@pytest.mark.parametrize("size", [(16, 24), (32, 32)])
def test_descriptor2d_full_resolution_unit_norm(size):
    net = Descriptor2D(out_dim=16, **SMALL_2D)
    d = net(torch.rand(2, 3, *size))
    assert d.shape == (2, 16, *size)
    assert torch.allclose(d.norm(dim=1), torch.ones(2, *size), atol=1e-5)
    with pytest.raises(AssertionError, match="multiples of 8"):
        net(torch.rand(1, 3, 20, 24))


def test_sample_at_pixel_centre_convention():
    values = torch.randn(2, 3, 5, 7, dtype=torch.float64)
    grid = _grid(2, 5, 7, torch.float64)
    assert torch.allclose(sample_at(values, grid), values)
    half = grid[:, :, :-1] + torch.tensor([0.5, 0.0], dtype=torch.float64)
    assert torch.allclose(sample_at(values, half), 0.5 * (values[..., :-1] + values[..., 1:]))


def test_similarity_score_values():
    score = SimilarityScore(init_sigma=1.0)
    assert math.isclose(score.sigma.item(), 1.0, rel_tol=1e-6)
    d = F.normalize(torch.randn(2, 8, 6, 5), dim=1)
    mask = torch.rand(2, 6, 5) > 0.3
    grid = _grid(2, 6, 5)
    w = score(d, d, grid, mask)
    assert torch.allclose(w, mask.float(), atol=1e-5)  # perfect matches get weight 1
    shuffled = torch.roll(grid, shifts=1, dims=2)
    w = score(d, d, shuffled, mask)
    cosine = (d * d[..., torch.roll(torch.arange(5), 1)]).sum(1)
    assert torch.allclose(w, torch.exp(-(1 - cosine).abs()) * mask, atol=1e-5)
    assert ((w >= 0) & (w <= 1)).all()
    outside = grid + torch.tensor([10.0, 0.0])
    assert torch.equal(score(d, d, outside, mask), torch.zeros(2, 6, 5))


def test_similarity_score_disabled_is_mask():
    score = SimilarityScore(disabled=True)
    d = F.normalize(torch.randn(1, 4, 3, 3), dim=1)
    mask = torch.tensor([[[True, False, True], [False, True, True], [True, True, False]]])
    w = score(d, -d, _grid(1, 3, 3) + 0.3, mask)
    assert torch.equal(w, mask.float())


def test_similarity_score_gradcheck():
    torch.manual_seed(0)
    score = SimilarityScore(init_sigma=0.7).double()
    d_model = F.normalize(torch.randn(1, 3, 4, 5, dtype=torch.float64), dim=1).requires_grad_(True)
    d_image = F.normalize(torch.randn(1, 3, 6, 7, dtype=torch.float64), dim=1).requires_grad_(True)
    # non-integer targets well inside the image, away from bilinear kinks
    corr = (_grid(1, 4, 5, torch.float64) + 0.5 + 0.2 * torch.rand(1, 4, 5, 2, dtype=torch.float64))
    corr = corr.requires_grad_(True)
    mask = torch.rand(1, 4, 5) > 0.2
    raw = score.raw_sigma.detach().clone().requires_grad_(True)

    def f(dm, di, c, r):
        return torch.func.functional_call(score, {"raw_sigma": r}, (dm, di, c, mask))

    assert torch.autograd.gradcheck(f, (d_model, d_image, corr, raw))


def test_sigma_stays_positive_under_a_large_step():
    score = SimilarityScore(init_sigma=1.0)
    opt = torch.optim.SGD(score.parameters(), lr=1e4)
    loss = score.sigma  # pushing sigma down as hard as possible
    loss.backward()
    opt.step()
    assert score.sigma.item() > 0
    d = F.normalize(torch.randn(1, 4, 3, 3), dim=1)
    w = score(d, torch.roll(d, 1, dims=-1), _grid(1, 3, 3), torch.ones(1, 3, 3, dtype=torch.bool))
    assert torch.isfinite(w).all()


def test_similarity_score_backprop_reaches_descriptor_networks():
    net3d, net2d = Descriptor3D(out_dim=8, **SMALL_3D), Descriptor2D(out_dim=8, **SMALL_2D)
    d_points = net3d(_model_points(1))  # 1 x N x 8
    d_model = d_points[:, :64].transpose(1, 2).reshape(1, 8, 8, 8)  # stand-in for rendered descriptors
    d_image = net2d(torch.rand(1, 3, 8, 8))
    w = SimilarityScore()(d_model, d_image, _grid(1, 8, 8) + 0.25, torch.ones(1, 8, 8, dtype=torch.bool))
    w.sum().backward()
    for net in (net3d, net2d):
        assert all(p.grad is not None for p in net.parameters())
