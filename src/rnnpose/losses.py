"""Training losses of RNNPose (Xu et al., CVPR 2022, Sec. 3.3), one function per term.

Descriptor loss (Eq. 9): circle loss (Sun et al., "Circle Loss", CVPR 2020) in the distance form
used by D3Feat (Bai et al., CVPR 2020) and the RNNPose code, on distances between unit
descriptors, with log-scale 16, optima 0.1 / 1.4 and margins 0.1 / 1.4.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def descriptor_distance(a: Tensor, b: Tensor) -> Tensor:
    """Euclidean distance between unit descriptors: B x M x C, B x P x C -> B x M x P in [0, 2].

    Uses ||a - b|| = sqrt(2 - 2 a.b); the clamp keeps the gradient finite for identical descriptors.
    """
    cosine = a @ b.transpose(1, 2)  # B x M x P
    return torch.sqrt((2.0 - 2.0 * cosine).clamp_min(1e-12))


def circle_loss(
    feat_dist: Tensor,
    pos_mask: Tensor,
    neg_mask: Tensor,
    *,
    log_scale: float = 16.0,
    pos_optimal: float = 0.1,
    neg_optimal: float = 1.4,
    pos_margin: float = 0.1,
    neg_margin: float = 1.4,
) -> tuple[Tensor, Tensor]:
    """Circle loss per anchor, distance form:

        L_i = 1/g * softplus( logsumexp_{j in P_i} g a_ij (d_ij - m_p) + logsumexp_{k in N_i} g b_ik (m_n - d_ik) )

    with a_ij = [d_ij - o_p]_+ and b_ik = [o_n - d_ik]_+ (detached: they only re-weight pairs,
    so satisfied pairs, d < o_p or d > o_n, get no gradient). Anchors without a positive or
    without a negative are left out (loss 0, valid False).

    Args:
        feat_dist: B x M x P distances between M anchors and P candidates.
        pos_mask, neg_mask: B x M x P bool, positive / negative candidates of each anchor.
    Returns:
        (loss B x M, valid B x M bool).
    """
    assert feat_dist.shape == pos_mask.shape == neg_mask.shape, "feat_dist and masks must have one shape"
    valid = pos_mask.any(dim=-1) & neg_mask.any(dim=-1)  # B x M
    alpha_pos = (feat_dist - pos_optimal).clamp_min(0.0).detach()
    alpha_neg = (neg_optimal - feat_dist).clamp_min(0.0).detach()
    neg_inf = torch.finfo(feat_dist.dtype).min
    pos_logits = (log_scale * alpha_pos * (feat_dist - pos_margin)).masked_fill(~pos_mask, neg_inf)
    neg_logits = (log_scale * alpha_neg * (neg_margin - feat_dist)).masked_fill(~neg_mask, neg_inf)
    # rows that are left out get zero logits so that no NaN or inf reaches the backward pass
    pos_logits = pos_logits.masked_fill(~valid[..., None], 0.0)
    neg_logits = neg_logits.masked_fill(~valid[..., None], 0.0)
    lse = torch.logsumexp(pos_logits, dim=-1) + torch.logsumexp(neg_logits, dim=-1)  # B x M
    loss = F.softplus(lse) / log_scale
    return loss * valid.to(loss.dtype), valid


def _sample_pixels(mask: Tensor, num: int, generator: torch.Generator | None) -> tuple[Tensor, Tensor]:
    """Up to `num` distinct pixels of each mask, uniformly: B x HW bool -> (idx B x num, valid B x num)."""
    num = min(num, mask.shape[1])
    keys = torch.rand(mask.shape, generator=generator, device=mask.device).masked_fill(~mask, -1.0)
    top, idx = torch.topk(keys, num, dim=1)
    return idx, top >= 0


def _gather(values: Tensor, idx: Tensor) -> Tensor:
    """values B x HW x C, idx B x M -> B x M x C."""
    return torch.gather(values, 1, idx[..., None].expand(-1, -1, values.shape[-1]))


def descriptor_loss(
    desc_2d: Tensor,
    desc_3d: Tensor,
    points_model: Tensor,
    fg_points_model: Tensor,
    fg_mask: Tensor,
    diameter: Tensor,
    *,
    bg_mask: Tensor | None = None,
    pos_radius: float = 0.05,
    safe_radius: float = 0.1,
    num_samples: int = 256,
    num_bg_samples: int = 64,
    generator: torch.Generator | None = None,
    log_scale: float = 16.0,
    pos_optimal: float = 0.1,
    neg_optimal: float = 1.4,
    pos_margin: float = 0.1,
    neg_margin: float = 1.4,
) -> tuple[Tensor, dict[str, Tensor]]:
    """Descriptor loss, paper Eq. 9, on sampled pixels of the observed image.

    Foreground anchors (up to `num_samples` pixels): positives are the 3D descriptors of model
    points within `pos_radius` of the pixel's ground-truth model point, negatives those beyond
    `safe_radius`, plus the sampled background pixel descriptors. Background anchors (up to
    `num_bg_samples` pixels): positives are the other sampled background descriptors, negatives
    the sampled foreground ones. The loss is the mean over all valid anchors of a sample, so images
    without foreground or background contribute only the part they have (0 if neither).

    Radii are fractions of the object diameter (scale-free like the normalised KPConv input); the
    defaults correspond to the RNNPose code's 1 cm / 2 cm on LINEMOD objects of 0.1-0.3 m and
    need the model points to be denser than pos_radius (about 2k points per object suffice).

    Args:
        desc_2d: B x C x H x W unit 2D descriptors of the observed image.
        desc_3d: B x N x C unit 3D descriptors of the model points.
        points_model: B x N x 3 model points (metres, model frame).
        fg_points_model: B x H x W x 3 model-frame 3D point of each observed pixel (from the GT
            depth and GT pose; read only where fg_mask).
        fg_mask: B x H x W bool, visible object pixels with valid depth.
        diameter: B object diameters (metres).
        bg_mask: B x H x W bool background pixels; default ~fg_mask.
        generator: makes the pixel sampling deterministic (on the masks' device).
    Returns:
        (loss B, stats) with stats (all detached, B): "loss_fg", "loss_bg" (mean per anchor),
        "num_fg", "num_bg" (valid anchors), "recall" (share of foreground anchors whose nearest
        3D descriptor belongs to a model point within pos_radius).
    """
    batch, channels, height, width = desc_2d.shape
    num_points = desc_3d.shape[1]
    assert desc_3d.shape == (batch, num_points, channels), f"desc_3d must be {batch} x N x {channels}"
    assert points_model.shape == (batch, num_points, 3), f"points_model must be {batch} x {num_points} x 3"
    assert fg_points_model.shape == (batch, height, width, 3), f"fg_points_model must be {batch} x H x W x 3"
    assert fg_mask.shape == (batch, height, width), f"fg_mask must be {batch} x {height} x {width}"
    fg_mask = fg_mask.bool()
    bg_mask = ~fg_mask if bg_mask is None else bg_mask.bool() & ~fg_mask
    circle = dict(log_scale=log_scale, pos_optimal=pos_optimal, neg_optimal=neg_optimal)
    circle.update(pos_margin=pos_margin, neg_margin=neg_margin)

    pixel_desc = desc_2d.flatten(2).transpose(1, 2)  # B x HW x C
    fg_idx, fg_valid = _sample_pixels(fg_mask.flatten(1), num_samples, generator)  # B x Mf
    bg_idx, bg_valid = _sample_pixels(bg_mask.flatten(1), num_bg_samples, generator)  # B x Mb
    fg_desc, bg_desc = _gather(pixel_desc, fg_idx), _gather(pixel_desc, bg_idx)  # B x Mf x C, B x Mb x C
    fg_xyz = _gather(fg_points_model.flatten(1, 2), fg_idx)  # B x Mf x 3

    # foreground anchors against [model points | background pixels]
    d = torch.as_tensor(diameter).to(points_model)
    coord_dist = torch.cdist(fg_xyz.to(points_model), points_model) / d[:, None, None]  # B x Mf x N
    fg_pos = (coord_dist < pos_radius) & fg_valid[..., None]
    fg_neg = torch.cat(
        [(coord_dist > safe_radius) & fg_valid[..., None], fg_valid[..., None] & bg_valid[:, None]], dim=-1
    )  # B x Mf x (N + Mb)
    fg_pos = torch.cat([fg_pos, torch.zeros_like(fg_neg[..., num_points:])], dim=-1)
    fg_dist = descriptor_distance(fg_desc, torch.cat([desc_3d, bg_desc], dim=1))  # B x Mf x (N + Mb)
    loss_fg, valid_fg = circle_loss(fg_dist, fg_pos, fg_neg, **circle)

    # background anchors against [background pixels | foreground pixels]
    not_self = ~torch.eye(bg_idx.shape[1], dtype=torch.bool, device=bg_idx.device)
    bg_pos = bg_valid[..., None] & bg_valid[:, None] & not_self  # B x Mb x Mb
    bg_neg = bg_valid[..., None] & fg_valid[:, None]  # B x Mb x Mf
    bg_pos = torch.cat([bg_pos, torch.zeros_like(bg_neg)], dim=-1)  # B x Mb x (Mb + Mf)
    bg_neg = torch.cat([torch.zeros_like(bg_pos[..., : bg_idx.shape[1]]), bg_neg], dim=-1)
    bg_dist = descriptor_distance(bg_desc, torch.cat([bg_desc, fg_desc], dim=1))  # B x Mb x (Mb + Mf)
    loss_bg, valid_bg = circle_loss(bg_dist, bg_pos, bg_neg, **circle)

    num_fg, num_bg = valid_fg.sum(-1), valid_bg.sum(-1)  # B
    total = (loss_fg.sum(-1) + loss_bg.sum(-1)) / (num_fg + num_bg).clamp_min(1).to(loss_fg.dtype)

    with torch.no_grad():
        nearest = fg_dist[..., :num_points].argmin(dim=-1, keepdim=True)  # B x Mf x 1
        hit = torch.gather(fg_pos[..., :num_points], -1, nearest)[..., 0] & valid_fg
        stats = {
            "loss_fg": loss_fg.sum(-1) / num_fg.clamp_min(1),
            "loss_bg": loss_bg.sum(-1) / num_bg.clamp_min(1),
            "num_fg": num_fg,
            "num_bg": num_bg,
            "recall": hit.sum(-1) / num_fg.clamp_min(1),
        }
    return total, stats
