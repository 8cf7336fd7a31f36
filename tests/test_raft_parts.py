"""Properties of the RAFT-like parts: encoder, correlation pyramid, update block, upsampling."""

import math

import numpy as np
import pytest
import torch
from torch.autograd import gradcheck

from rnnpose.models.correlation import CorrelationPyramid
from rnnpose.models.encoder import BasicEncoder, ContextEncoder2D, Norm, split_context
from rnnpose.models.update import UpdateBlock, bilinear_upsample, convex_upsample, upsample_flow

# The paper model and the small CPU model, built from the same classes.
SIZES = {
    "rnnpose": dict(
        encoder=dict(channels=(64, 96, 128), output_dim=256),
        corr=dict(num_levels=4, radius=4),
        update=dict(hidden_dim=128, context_dim=128),
    ),
    "rnnpose_small": dict(
        encoder=dict(channels=(32, 48, 64), output_dim=128),
        corr=dict(num_levels=4, radius=3),
        update=dict(
            hidden_dim=64, context_dim=64, motion_dim=80, corr_hidden=(96,), flow_hidden=(64, 32), head_dim=128
        ),
    ),
}
SMALL_ENCODER = SIZES["rnnpose_small"]["encoder"]


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def make_update_block(size: str, **overrides) -> UpdateBlock:
    cfg = SIZES[size]
    corr_channels = CorrelationPyramid.num_channels(**cfg["corr"])
    return UpdateBlock(corr_channels, **{**cfg["update"], **overrides})


# ---------------------------------------------------------------------------- encoder


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("batch", [1, 3])
def test_encoder_shapes(size, batch):
    encoder = BasicEncoder(**SIZES[size]["encoder"])
    out = encoder(torch.rand(batch, 3, 32, 48))
    assert out.shape == (batch, SIZES[size]["encoder"]["output_dim"], 4, 6)
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("hw", [(24, 8), (16, 40), (64, 24)])
def test_encoder_resolution_agnostic(hw):
    H, W = hw
    out = BasicEncoder(**SMALL_ENCODER)(torch.rand(2, 3, H, W))
    assert out.shape == (2, SMALL_ENCODER["output_dim"], H // 8, W // 8)


def test_encoder_rejects_sizes_not_multiple_of_8():
    with pytest.raises(AssertionError, match="multiples of 8"):
        BasicEncoder(**SMALL_ENCODER)(torch.rand(1, 3, 30, 32))


@pytest.mark.parametrize("norm", [*Norm, "group"])
@pytest.mark.parametrize("train", [True, False])
def test_encoder_norms_and_batch_independence(norm, train):
    encoder = BasicEncoder(**SMALL_ENCODER, norm=norm).train(train).double()
    images = torch.rand(3, 3, 16, 24, dtype=torch.float64)
    out = encoder(images)
    assert out.shape == (3, 128, 2, 3) and torch.isfinite(out).all()
    if Norm.resolve(norm) is Norm.BATCH and train:
        return  # batch statistics couple the samples by design
    single = torch.cat([encoder(images[i : i + 1]) for i in range(3)])
    torch.testing.assert_close(out, single)


def test_norm_errors():
    with pytest.raises(ValueError, match="unknown norm 'layer'"):
        BasicEncoder(norm="layer")
    with pytest.raises(ValueError, match="multiple of 8"):
        BasicEncoder(channels=(36, 48, 64), norm=Norm.GROUP)


@pytest.mark.parametrize("batch", [1, 3])
def test_context_encoder_split(batch):
    net = ContextEncoder2D(hidden_dim=64, context_dim=32, channels=(32, 48, 64))
    hidden, context = net(torch.rand(batch, 3, 24, 32))
    assert hidden.shape == (batch, 64, 3, 4) and context.shape == (batch, 32, 3, 4)
    assert hidden.abs().max() < 1 and context.min() >= 0
    features = torch.randn(batch, 10, 2, 2)
    h, c = split_context(features, 4)
    torch.testing.assert_close(h, torch.tanh(features[:, :4]))
    torch.testing.assert_close(c, torch.relu(features[:, 4:]))


# ---------------------------------------------------------------------------- correlation


def _avg_pool(f: np.ndarray) -> np.ndarray:
    B, C, H, W = f.shape
    return f[..., : H // 2 * 2, : W // 2 * 2].reshape(B, C, H // 2, 2, W // 2, 2).mean(axis=(3, 5))


def _bilinear(img: np.ndarray, x: float, y: float) -> np.ndarray:
    """C x H x W image at pixel (x, y), zero outside."""
    C, H, W = img.shape
    x0, y0 = math.floor(x), math.floor(y)
    value = np.zeros(C)
    for xi, wx in ((x0, 1 - (x - x0)), (x0 + 1, x - x0)):
        for yi, wy in ((y0, 1 - (y - y0)), (y0 + 1, y - y0)):
            if 0 <= xi < W and 0 <= yi < H:
                value += wx * wy * img[:, yi, xi]
    return value


def brute_force_lookup(fmap1, fmap2, coords, num_levels, radius):
    """Per-pixel dot products with bilinearly interpolated observed features, level by level."""
    f1, f2, xy = fmap1.double().numpy(), fmap2.double().numpy(), coords.double().numpy()
    B, C, h, w = f1.shape
    pyramid = [f2]
    for _ in range(num_levels - 1):
        pyramid.append(_avg_pool(pyramid[-1]))
    k = 2 * radius + 1
    out = np.zeros((B, num_levels * k * k, h, w))
    for b in range(B):
        for i in range(h):
            for j in range(w):
                for level, f2_l in enumerate(pyramid):
                    cx, cy = xy[b, i, j] / 2**level
                    for dx in range(-radius, radius + 1):
                        for dy in range(-radius, radius + 1):
                            v = _bilinear(f2_l[b], cx + dx, cy + dy)
                            channel = level * k * k + (dx + radius) * k + dy + radius
                            out[b, channel, i, j] = f1[b, :, i, j] @ v / math.sqrt(C)
    return torch.from_numpy(out)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("integer", [True, False])
def test_lookup_matches_brute_force(dtype, integer):
    B, C, num_levels, radius = 2, 5, 3, 2
    fmap1 = torch.randn(B, C, 3, 4, dtype=dtype)
    fmap2 = torch.randn(B, C, 8, 6, dtype=dtype)  # other size than fmap1, non-square
    if integer:
        coords = torch.randint(-2, 10, (B, 3, 4, 2)).to(dtype)
    else:
        coords = torch.rand(B, 3, 4, 2, dtype=dtype) * 12 - 2
    pyramid = CorrelationPyramid(fmap1, fmap2, num_levels, radius)
    out = pyramid.lookup(coords)
    assert out.shape == (B, pyramid.channels, 3, 4) and pyramid.channels == 75 and out.dtype == dtype
    expected = brute_force_lookup(fmap1, fmap2, coords, num_levels, radius)
    torch.testing.assert_close(out.double(), expected, atol=1e-5, rtol=1e-5)


def test_lookup_centre_is_scaled_dot_product():
    fmap = torch.randn(1, 7, 5, 6, dtype=torch.float64)
    ys, xs = torch.meshgrid(torch.arange(5.0), torch.arange(6.0), indexing="ij")
    coords = torch.stack([xs, ys], dim=-1)[None].double()  # 1 x 5 x 6 x 2 identity correspondences
    out = CorrelationPyramid(fmap, fmap, num_levels=1, radius=1).lookup(coords)
    torch.testing.assert_close(out[:, 4], (fmap * fmap).sum(1) / math.sqrt(7))


def test_pyramid_errors():
    f = torch.randn(1, 4, 4, 4)
    with pytest.raises(ValueError, match="at least 8 px"):
        CorrelationPyramid(f, f, num_levels=4)
    with pytest.raises(AssertionError, match="coords"):
        CorrelationPyramid(f, f, num_levels=2, radius=1).lookup(torch.zeros(1, 4, 4, 3))


def test_lookup_gradcheck():
    fmap1 = torch.randn(1, 3, 3, 4, dtype=torch.float64, requires_grad=True)
    fmap2 = torch.randn(1, 3, 4, 5, dtype=torch.float64, requires_grad=True)
    # Fractional parts in [0.2, 0.8] keep every level's samples off the kinks of bilinear interpolation.
    base = torch.randint(-1, 5, (1, 3, 4, 2)).double() + 0.2 + 0.6 * torch.rand(1, 3, 4, 2, dtype=torch.float64)
    coords = base.requires_grad_()

    def fn(f1, f2, xy):
        return CorrelationPyramid(f1, f2, num_levels=2, radius=1).lookup(xy)

    assert gradcheck(fn, (fmap1, fmap2, coords), eps=1e-6, atol=1e-6)


# ---------------------------------------------------------------------------- upsampling


@pytest.mark.parametrize("factor", [2, 8])
@pytest.mark.parametrize("batch", [1, 3])
def test_convex_upsample_constant_field(factor, batch):
    value = torch.tensor([1.5, -2.25], dtype=torch.float64)
    flow = value.view(1, 2, 1, 1).expand(batch, 2, 3, 4).contiguous()
    mask = 10 * torch.randn(batch, 9 * factor**2, 3, 4, dtype=torch.float64)
    up = convex_upsample(flow, mask, factor)
    assert up.shape == (batch, 2, 3 * factor, 4 * factor)
    torch.testing.assert_close(up, factor * value.view(1, 2, 1, 1).expand_as(up))


@pytest.mark.parametrize("factor", [2, 8])
def test_convex_upsample_one_hot_picks_neighbour(factor):
    B, h, w = 2, 3, 4
    flow = torch.randn(B, 2, h, w, dtype=torch.float64)
    choice = torch.randint(0, 9, (B, factor, factor, h, w))  # neighbour per sub-pixel of each coarse pixel
    one_hot = torch.nn.functional.one_hot(choice, 9).permute(0, 5, 1, 2, 3, 4)  # B x 9 x f x f x h x w
    mask = 100.0 * one_hot.reshape(B, 9 * factor**2, h, w).double()
    up = convex_upsample(flow, mask, factor)
    b, sy, sx, i, j = torch.meshgrid(*(torch.arange(n) for n in choice.shape), indexing="ij")
    ni = (i + choice // 3 - 1).clamp(0, h - 1)  # neighbours off the border replicate it
    nj = (j + choice % 3 - 1).clamp(0, w - 1)
    expected = factor * flow[b, :, ni, nj]  # B x f x f x h x w x 2
    torch.testing.assert_close(up[b, :, factor * i + sy, factor * j + sx], expected)


def test_convex_upsample_gradcheck():
    flow = torch.randn(1, 2, 3, 4, dtype=torch.float64, requires_grad=True)
    mask = torch.randn(1, 9 * 4, 3, 4, dtype=torch.float64, requires_grad=True)
    assert gradcheck(lambda f, m: convex_upsample(f, m, 2), (flow, mask), eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("factor", [2, 8])
def test_bilinear_upsample(factor):
    h, w = 4, 5
    ys, xs = torch.meshgrid(torch.arange(h * factor), torch.arange(w * factor), indexing="ij")
    # A field linear in the coarse pixel centres: coarse pixel i sits at fine pixel factor (i + 0.5) - 0.5.
    coarse_x = torch.arange(w, dtype=torch.float64).expand(h, w)
    flow = torch.stack([0.5 * coarse_x + 1, torch.full((h, w), -3.0, dtype=torch.float64)])[None]
    up = bilinear_upsample(flow, factor)
    assert up.shape == (1, 2, h * factor, w * factor)
    interior = (xs >= factor // 2) & (xs <= factor * w - factor // 2 - 1)
    fine_x = (xs.double() + 0.5) / factor - 0.5
    torch.testing.assert_close(up[0, 0][interior], (factor * (0.5 * fine_x + 1))[interior])
    torch.testing.assert_close(up[0, 1], torch.full_like(up[0, 1], -3.0 * factor))
    torch.testing.assert_close(upsample_flow(flow, None, factor), up)


# ---------------------------------------------------------------------------- update block


def _update_inputs(block: UpdateBlock, batch: int, h: int = 4, w: int = 5):
    hidden = torch.tanh(torch.randn(batch, block.hidden_dim, h, w))
    context = torch.relu(torch.randn(batch, block.context_dim, h, w)) if block.context_dim else None
    corr = torch.randn(batch, block.motion_encoder.corr_channels, h, w)
    flow = 2 * torch.randn(batch, 2, h, w)
    return hidden, context, corr, flow


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("convex", [True, False])
def test_update_block_shapes(size, batch, convex):
    block = make_update_block(size, convex_upsampling=convex)
    hidden, context, corr, flow = _update_inputs(block, batch)
    out = block(hidden, context, corr, flow)
    assert out.hidden.shape == hidden.shape and out.delta_flow.shape == (batch, 2, 4, 5)
    if convex:
        assert out.mask.shape == (batch, 64 * 9, 4, 5)
    else:
        assert out.mask is None
    assert upsample_flow(flow + out.delta_flow, out.mask).shape == (batch, 2, 32, 40)


@pytest.mark.parametrize("size", SIZES)
def test_update_block_finite_and_gradients_reach_all_parameters(size):
    block = make_update_block(size)
    hidden, context, corr, flow = _update_inputs(block, 2)
    out = block(hidden, context, corr, flow)
    loss = sum((t * torch.randn_like(t)).sum() for t in out)
    assert all(torch.isfinite(t).all() for t in out)
    loss.backward()
    for name, p in block.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("context_dim", [0, 32, 256])
def test_update_block_context_width(context_dim):
    block = make_update_block("rnnpose_small", context_dim=context_dim)
    hidden, context, corr, flow = _update_inputs(block, 2)
    out = block(hidden, context, corr, flow)
    assert out.hidden.shape == hidden.shape and torch.isfinite(out.delta_flow).all()
    zeros = torch.zeros(2, context_dim, 4, 5)  # the no-context ablation feeds zeros of the same width
    assert block(hidden, zeros, corr, flow).hidden.shape == hidden.shape
    if context_dim:
        with pytest.raises(AssertionError, match="context"):
            block(hidden, None, corr, flow)


@pytest.mark.parametrize("size", SIZES)
def test_parts_compose(size):
    """Encoder -> pyramid -> lookup -> update -> full-resolution flow, as one iteration of the loop."""
    cfg = SIZES[size]
    encoder = BasicEncoder(**cfg["encoder"])
    hidden_dim, context_dim = cfg["update"]["hidden_dim"], cfg["update"]["context_dim"]
    context_net = ContextEncoder2D(hidden_dim, context_dim, cfg["encoder"]["channels"])
    block = make_update_block(size)
    image_ref, image_obs = torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)
    features = encoder(torch.cat([image_ref, image_obs]))
    pyramid = CorrelationPyramid(*features.split(2), **cfg["corr"])
    hidden, context = context_net(image_ref)
    ys, xs = torch.meshgrid(torch.arange(8.0), torch.arange(8.0), indexing="ij")
    grid = torch.stack([xs, ys], dim=-1).expand(2, 8, 8, 2)
    flow = torch.zeros(2, 2, 8, 8)
    out = block(hidden, context, pyramid.lookup(grid + flow.permute(0, 2, 3, 1)), flow)
    up = upsample_flow(flow + out.delta_flow, out.mask)
    assert up.shape == (2, 2, 64, 64) and torch.isfinite(up).all()
