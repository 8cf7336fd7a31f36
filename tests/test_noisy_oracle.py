"""The oracle field with a known error (the precision budget's): each error has the size it says."""

import math

import pytest
import torch

from rnnpose.geometry import Camera, Pose
from rnnpose.geometry.fields import ground_truth_flow
from rnnpose.models.field import ReferenceView
from rnnpose.models.noisy_oracle import NoisyOracleField

S = 96


def _view(B=2):
    """A 40 px disc at 0.8 m in a 96 px crop, the true pose 1 cm to the right and 2 cm closer."""
    yy, xx = torch.meshgrid(torch.arange(S, dtype=torch.float64), torch.arange(S, dtype=torch.float64), indexing="ij")
    disc = ((xx - 47.5) ** 2 + (yy - 47.5) ** 2) <= 20.0**2
    depth = torch.where(disc, 0.8, 0.0).expand(B, S, S).clone()
    camera = Camera.from_K(torch.tensor([[300.0, 0, 47.5], [0, 300.0, 47.5], [0, 0, 1]], dtype=torch.float64)
                           .expand(B, 3, 3), (S, S))
    T_ref = Pose.from_Rt(torch.eye(3, dtype=torch.float64).expand(B, 3, 3),
                         torch.tensor([0.0, 0.0, 0.8], dtype=torch.float64).expand(B, 3))
    X, valid = camera.unproject_depth(depth)
    view = ReferenceView(T_ref=T_ref, box=torch.zeros(B, 4), camera=camera, image=torch.zeros(B, 3, S, S,
                         dtype=torch.float64), render_rgb=torch.zeros(B, 3, S, S), render_depth=depth,
                         render_mask=valid & disc, points_ref=X, stride=1)
    T_gt = Pose.from_Rt(torch.eye(3, dtype=torch.float64).expand(B, 3, 3),
                        torch.tensor([0.01, 0.0, 0.78], dtype=torch.float64).expand(B, 3))
    return view, T_gt


def _error(error, size, view, T_gt):
    field = NoisyOracleField(error, size, seed=1).begin(view, None, None, T_gt).field
    true, _ = ground_truth_flow(view.render_depth, view.camera, view.T_ref, T_gt)
    mask = view.render_mask[:, None].expand_as(true)
    return field.flow, true, mask


def test_exact_field_is_the_oracles_and_the_error_stays_on_the_object():
    view, T_gt = _view()
    flow, true, mask = _error("none", 0.0, view, T_gt)
    assert torch.equal(flow, true)
    flow, true, mask = _error("noise", 1.0, view, T_gt)
    assert torch.equal(flow[~mask], true[~mask])


@pytest.mark.parametrize("error", ["noise", "smooth"])
def test_noise_has_its_standard_deviation(error):
    view, T_gt = _view(8)
    flow, true, mask = _error(error, 0.5, view, T_gt)
    assert (flow - true)[mask].std().item() == pytest.approx(0.5, rel=0.1 if error == "noise" else 0.35)


def test_radial_bias_is_its_size_at_the_outline_and_points_outward():
    view, T_gt = _view()
    flow, true, mask = _error("radial", 0.5, view, T_gt)
    added = (flow - true)[0]  # 2 x S x S
    assert added[0, 48, 67].item() == pytest.approx(0.5 * 19.5 / 20.0, rel=0.05)  # at the right edge, outward
    assert added[1, 28, 48].item() == pytest.approx(-0.5 * 19.5 / 20.0, rel=0.05)  # at the top, upward
    assert added[:, 48, 48].abs().max().item() < 0.02  # nothing at the centre


def test_radial_noise_is_a_radial_part_of_its_root_mean_square_per_instance():
    """Measured as `rnnpose.diagnose` measures a learned field's radial part."""
    from rnnpose.diagnostics import radial_component

    view, T_gt = _view(400)
    flow, true, mask = _error("radial_noise", 0.4, view, T_gt)
    used = mask[:, 0]
    added = radial_component(flow - true, used)  # B: one size per instance
    assert added.pow(2).mean().sqrt().item() == pytest.approx(0.4, rel=0.1)
    assert abs(added.mean().item()) < 0.06 and added.std().item() > 0.3  # noise, not a bias
    alone, _, _ = _error("radial_noise_alone", 0.4, view, T_gt)  # the same draws, without the true flow
    assert torch.allclose(alone[mask], (flow - true)[mask]) and torch.equal(alone[~mask], true[~mask])


def test_field_like_ours_has_slope_and_correlation_of_the_measured_network():
    view, T_gt = _view(16)
    flow, true, mask = _error("like_ours", 0.0, view, T_gt)
    p, t = flow[mask], true[mask]
    slope = (p * t).sum() / (t * t).sum()
    correlation = torch.corrcoef(torch.stack([p, t]))[0, 1]
    assert slope.item() == pytest.approx(0.12, abs=0.03) and correlation.item() == pytest.approx(0.25, abs=0.03)
    assert not math.isnan(correlation.item())
