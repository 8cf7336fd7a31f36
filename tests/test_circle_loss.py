"""Circle loss and the descriptor loss of Eq. 8."""

import math

import pytest
import torch
import torch.nn.functional as F

from rnnpose.losses import DescriptorSampling, circle_loss, descriptor_distance, descriptor_loss


def _reference_circle(dist, pos, neg, g=16.0, op=0.1, on=1.4, mp=0.1, mn=1.4):
    """Loop implementation of the distance-form circle loss for one anchor row."""
    sp = sum(math.exp(g * max(d - op, 0.0) * (d - mp)) for d, p in zip(dist, pos) if p)
    sn = sum(math.exp(g * max(on - d, 0.0) * (mn - d)) for d, n in zip(dist, neg) if n)
    return math.log1p(sp * sn) / g


def test_descriptor_distance():
    a = F.normalize(torch.randn(2, 5, 8, dtype=torch.float64), dim=-1)
    b = F.normalize(torch.randn(2, 7, 8, dtype=torch.float64), dim=-1)
    assert torch.allclose(descriptor_distance(a, b), torch.cdist(a, b), atol=1e-6)
    d = descriptor_distance(a, a.clone().requires_grad_(True))
    d.sum().backward()


def test_circle_loss_matches_reference():
    g = torch.Generator().manual_seed(0)
    dist = 2 * torch.rand(3, 4, 9, generator=g, dtype=torch.float64)
    pos = torch.rand(3, 4, 9, generator=g) < 0.3
    neg = ~pos & (torch.rand(3, 4, 9, generator=g) < 0.8)
    loss, valid = circle_loss(dist, pos, neg)
    for b in range(3):
        for m in range(4):
            if valid[b, m]:
                ref = _reference_circle(dist[b, m].tolist(), pos[b, m].tolist(), neg[b, m].tolist())
                assert math.isclose(loss[b, m].item(), ref, rel_tol=1e-9)
            else:
                assert loss[b, m] == 0


def test_circle_loss_orders_closer_positives_and_farther_negatives():
    pos = torch.tensor([[[True, True, False, False]]])
    neg = ~pos

    def loss(p, n):
        return circle_loss(torch.tensor([[[p, p, n, n]]]), pos, neg)[0].item()

    assert loss(0.3, 1.0) < loss(0.8, 1.0)  # positives closer
    assert loss(0.5, 1.2) < loss(0.5, 0.6)  # negatives farther


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_circle_loss_no_gradient_when_satisfied(dtype):
    dist = torch.tensor([[[0.05, 0.08, 1.5, 1.9]]], dtype=dtype, requires_grad=True)
    pos = torch.tensor([[[True, True, False, False]]])
    loss, valid = circle_loss(dist, pos, ~pos)
    loss.sum().backward()
    assert valid.all()
    assert dist.grad.abs().max() < 1e-8


@pytest.mark.parametrize("case", ["no_pos", "no_neg", "empty"])
def test_circle_loss_finite_without_positives_or_negatives(case):
    dist = torch.rand(2, 3, 5, requires_grad=True)
    pos = torch.zeros(2, 3, 5, dtype=torch.bool)
    neg = torch.ones(2, 3, 5, dtype=torch.bool)
    if case == "no_neg":
        pos, neg = neg, pos
    if case == "empty":
        neg = pos.clone()
    loss, valid = circle_loss(dist, pos, neg)
    loss.sum().backward()
    assert not valid.any() and torch.equal(loss, torch.zeros(2, 3))
    assert torch.isfinite(dist.grad).all() and (dist.grad == 0).all()


def _toy_scene(batch=2, height=12, width=12, num_points=200, channels=16, seed=0):
    """Model points on a sphere of diameter 0.2 m, smooth 3D descriptors, and an image whose left
    half shows random model points (the right half is background)."""
    g = torch.Generator().manual_seed(seed)
    pts = torch.randn(batch, num_points, 3, generator=g)
    pts = 0.1 * pts / pts.norm(dim=-1, keepdim=True)
    freq = 20.0 * torch.randn(3, channels, generator=g)
    desc_3d = F.normalize(torch.sin(pts @ freq + torch.rand(channels, generator=g)), dim=-1)
    fg_mask = torch.zeros(batch, height, width, dtype=torch.bool)
    fg_mask[..., : width // 2] = True
    pick = torch.randint(num_points, (batch, height * width), generator=g)
    fg_points = torch.gather(pts, 1, pick[..., None].expand(-1, -1, 3)).reshape(batch, height, width, 3)
    fg_points = fg_points + 0.002 * torch.randn(fg_points.shape, generator=g)
    return desc_3d, pts, fg_points, fg_mask, torch.full((batch,), 0.2)


def test_descriptor_loss_shapes_and_determinism():
    desc_3d, pts, fg_points, fg_mask, diameter = _toy_scene()
    desc_2d = F.normalize(torch.randn(2, 16, 12, 12), dim=1)
    kw = dict(sampling=DescriptorSampling(num_samples=32, num_bg_samples=8))
    loss, stats = descriptor_loss(
        desc_2d, desc_3d, pts, fg_points, fg_mask, diameter, generator=torch.Generator().manual_seed(1), **kw
    )
    again, _ = descriptor_loss(
        desc_2d, desc_3d, pts, fg_points, fg_mask, diameter, generator=torch.Generator().manual_seed(1), **kw
    )
    assert loss.shape == (2,) and torch.isfinite(loss).all() and (loss > 0).all()
    assert torch.equal(loss, again)
    assert stats["num_fg"].tolist() == [32, 32] and stats["num_bg"].tolist() == [8, 8]
    assert set(stats) == {"loss_fg", "loss_bg", "num_fg", "num_bg", "recall"}


@pytest.mark.parametrize("case", ["no_fg", "no_bg", "neither"])
def test_descriptor_loss_handles_missing_parts(case):
    desc_3d, pts, fg_points, fg_mask, diameter = _toy_scene()
    desc_2d = F.normalize(torch.randn(2, 16, 12, 12), dim=1).requires_grad_(True)
    bg_mask = None
    if case == "no_fg":
        fg_mask = torch.zeros_like(fg_mask)
    elif case == "no_bg":
        fg_mask = torch.ones_like(fg_mask)
    else:
        fg_mask[1] = False
        bg_mask = torch.zeros_like(fg_mask)
        bg_mask[0] = True
    fg_points = fg_points.masked_fill(~fg_mask[..., None], float("nan"))  # no depth off the object
    loss, stats = descriptor_loss(desc_2d, desc_3d, pts, fg_points, fg_mask, diameter, bg_mask=bg_mask)
    loss.sum().backward()
    assert torch.isfinite(loss).all() and torch.isfinite(desc_2d.grad).all()
    if case == "no_fg":
        assert (stats["num_fg"] == 0).all() and (stats["num_bg"] == 0).all() and (loss == 0).all()
    if case == "no_bg":
        assert (stats["num_bg"] == 0).all() and (stats["num_fg"] > 0).all()
    if case == "neither":
        assert loss[1] == 0 and stats["num_fg"][1] == 0


def test_descriptor_loss_trains_learnable_2d_descriptors():
    desc_3d, pts, fg_points, fg_mask, diameter = _toy_scene()
    raw = torch.nn.Parameter(torch.randn(2, 16, 12, 12, generator=torch.Generator().manual_seed(3)))
    opt = torch.optim.Adam([raw], lr=0.05)
    gen = torch.Generator().manual_seed(0)
    history, recalls = [], []
    for _ in range(40):
        desc_2d = F.normalize(raw, dim=1)
        kw = dict(sampling=DescriptorSampling(num_samples=64, num_bg_samples=16), generator=gen)
        loss, stats = descriptor_loss(desc_2d, desc_3d, pts, fg_points, fg_mask, diameter, **kw)
        opt.zero_grad()
        loss.mean().backward()
        opt.step()
        history.append(loss.mean().item())
        recalls.append(stats["recall"].mean().item())
    assert sum(history[-5:]) < 0.75 * sum(history[:5])
    assert sum(recalls[-5:]) > 5 * 0.4 > sum(recalls[:5])


@pytest.mark.parametrize("paired", [True, False])
def test_matching_descriptors_score_lower_than_random_ones(paired):
    """The 2D descriptors of each pixel's own model point (the ideal) beat random ones, whether the
    anchors are scored against all model points or only against their matched ones (`paired`)."""
    desc_3d, pts, fg_points, fg_mask, diameter = _toy_scene()
    nearest = torch.cdist(fg_points.flatten(1, 2), pts).argmin(-1)  # B x HW
    ideal = torch.gather(desc_3d, 1, nearest[..., None].expand(-1, -1, 16)).transpose(1, 2).reshape(2, 16, 12, 12)
    background = F.normalize(torch.ones(16), dim=0)[None, :, None, None]  # one descriptor off the object
    ideal = torch.where(fg_mask[:, None], ideal, background)
    noise = F.normalize(torch.randn(2, 16, 12, 12, generator=torch.Generator().manual_seed(5)), dim=1)
    kw = dict(sampling=DescriptorSampling(num_samples=48, num_bg_samples=16, paired=paired))
    good, stats = descriptor_loss(ideal, desc_3d, pts, fg_points, fg_mask, diameter,
                                  generator=torch.Generator().manual_seed(2), **kw)
    bad, _ = descriptor_loss(noise, desc_3d, pts, fg_points, fg_mask, diameter,
                             generator=torch.Generator().manual_seed(2), **kw)
    assert (good < 0.5 * bad).all() and (stats["recall"] > 0.9).all()
