"""Training losses of RNNPose (Xu et al., CVPR 2022, Sec. 3.3), one function per term.

Model alignment L_ma: L1 between model points under each iteration's pose and the true pose
(closest points for symmetric objects). Correspondence L_corr: L1 between each estimated field
and the field of Eq. 1 under the true pose, masked and averaged over pixels as in RAFT. The
weighted sum over iterations and cycles is :class:`RNNPoseLoss`.

Descriptor loss (Eq. 8): circle loss (Sun et al., "Circle Loss", CVPR 2020) in the distance form
used by D3Feat (Bai et al., CVPR 2020) and the RNNPose code, on distances between unit
descriptors, with log-scale 16, optima 0.1 / 1.4 and margins 0.1 / 1.4.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from rnnpose.geometry import Camera, Pose
from rnnpose.geometry.crops import crop_image
from rnnpose.geometry.fields import ground_truth_flow, pixel_grid
from rnnpose.geometry.nearest import knn
from rnnpose.objects.batch import ObjectBatch


def descriptor_distance(a: Tensor, b: Tensor) -> Tensor:
    """Euclidean distance between unit descriptors: B x M x C, B x P x C -> B x M x P in [0, 2].

    Uses ||a - b|| = sqrt(2 - 2 a.b); the clamp keeps the gradient finite for identical descriptors.
    """
    cosine = a @ b.transpose(1, 2)  # B x M x P
    return torch.sqrt((2.0 - 2.0 * cosine).clamp_min(1e-12))


@dataclass(frozen=True)
class CircleLoss:
    """The circle loss's settings (distance form): log scale, optima and margins of the positive and
    negative pairs (D3Feat's and the RNNPose code's)."""

    log_scale: float = 16.0
    pos_optimal: float = 0.1
    neg_optimal: float = 1.4
    pos_margin: float = 0.1
    neg_margin: float = 1.4


@dataclass(frozen=True)
class DescriptorSampling:
    """What the descriptor loss scores: foreground anchors (up to `num_samples` pixels) with positives
    within `pos_radius` and negatives beyond `safe_radius` (fractions of the object's diameter),
    background anchors (up to `num_bg_samples`), and with `paired` each anchor against the anchors'
    matched model points only (see `descriptor_loss`)."""

    pos_radius: float = 0.05
    safe_radius: float = 0.1
    num_samples: int = 256
    num_bg_samples: int = 64
    paired: bool = True


def circle_loss(feat_dist: Tensor, pos_mask: Tensor, neg_mask: Tensor,
                settings: CircleLoss = CircleLoss()) -> tuple[Tensor, Tensor]:
    """Circle loss per anchor, distance form:

        L_i = 1/g * softplus( logsumexp_{j in P_i} g a_ij (d_ij - m_p) + logsumexp_{k in N_i} g b_ik (m_n - d_ik) )

    with a_ij = [d_ij - o_p]_+ and b_ik = [o_n - d_ik]_+ (detached: they only re-weight pairs,
    so satisfied pairs, d < o_p or d > o_n, get no gradient). Anchors without a positive or
    without a negative are left out (loss 0, valid False).

    Args:
        feat_dist: B x M x P distances between M anchors and P candidates.
        pos_mask, neg_mask: B x M x P bool, positive / negative candidates of each anchor.
        settings: g (log_scale), o_p, o_n, m_p, m_n.
    Returns:
        (loss B x M, valid B x M bool).
    """
    assert feat_dist.shape == pos_mask.shape == neg_mask.shape, "feat_dist and masks must have one shape"
    g = settings.log_scale
    valid = pos_mask.any(dim=-1) & neg_mask.any(dim=-1)  # B x M
    alpha_pos = (feat_dist - settings.pos_optimal).clamp_min(0.0).detach()
    alpha_neg = (settings.neg_optimal - feat_dist).clamp_min(0.0).detach()
    neg_inf = torch.finfo(feat_dist.dtype).min
    pos_logits = (g * alpha_pos * (feat_dist - settings.pos_margin)).masked_fill(~pos_mask, neg_inf)
    neg_logits = (g * alpha_neg * (settings.neg_margin - feat_dist)).masked_fill(~neg_mask, neg_inf)
    # rows that are left out get zero logits so that no NaN or inf reaches the backward pass
    pos_logits = pos_logits.masked_fill(~valid[..., None], 0.0)
    neg_logits = neg_logits.masked_fill(~valid[..., None], 0.0)
    lse = torch.logsumexp(pos_logits, dim=-1) + torch.logsumexp(neg_logits, dim=-1)  # B x M
    loss = F.softplus(lse) / g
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


@dataclass
class _Anchors:
    """Sampled pixels of one kind: descriptors `B x M x C`, `valid` `B x M` (a mask had that many)."""

    desc: Tensor
    valid: Tensor


def descriptor_loss(
    desc_2d: Tensor,
    desc_3d: Tensor,
    points_model: Tensor,
    fg_points_model: Tensor,
    fg_mask: Tensor,
    diameter: Tensor,
    *,
    bg_mask: Tensor | None = None,
    sampling: DescriptorSampling = DescriptorSampling(),
    circle: CircleLoss = CircleLoss(),
    generator: torch.Generator | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """Descriptor loss, paper Eq. 8, on sampled pixels of the observed image.

    Foreground anchors: positives are the 3D descriptors of model points within `pos_radius` of
    the pixel's ground-truth model point, negatives those beyond `safe_radius`, plus the sampled
    background pixel descriptors. With `paired` (as the RNNPose code, which draws 256 pixel-point
    pairs) the model points scored are the anchors' own matches, each anchor's model point nearest
    its ground-truth point, instead of all N: the loss then costs `M x M` instead of `M x N`
    (measured: 7x less loss time at 2048 points). Background anchors: positives are the other
    sampled background descriptors, negatives the sampled foreground ones. The loss is the mean
    over all valid anchors of a sample, so images without foreground or background contribute
    only the part they have (0 if neither).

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
        sampling, circle: the anchors and pairs scored, the circle loss's settings.
        generator: makes the pixel sampling deterministic (on the masks' device).
    Returns:
        (loss B, stats) with stats (all detached, B): "loss_fg", "loss_bg" (mean per anchor),
        "num_fg", "num_bg" (valid anchors), "recall" (share of foreground anchors whose nearest
        3D descriptor among the model points scored belongs to one within pos_radius).
    """
    batch, channels, height, width = desc_2d.shape
    num_points = desc_3d.shape[1]
    assert desc_3d.shape == (batch, num_points, channels), f"desc_3d must be {batch} x N x {channels}"
    assert points_model.shape == (batch, num_points, 3), f"points_model must be {batch} x {num_points} x 3"
    assert fg_points_model.shape == (batch, height, width, 3), f"fg_points_model must be {batch} x H x W x 3"
    assert fg_mask.shape == (batch, height, width), f"fg_mask must be {batch} x {height} x {width}"
    fg_mask = fg_mask.bool()
    bg_mask = ~fg_mask if bg_mask is None else bg_mask.bool() & ~fg_mask

    pixel_desc = desc_2d.flatten(2).transpose(1, 2)  # B x HW x C
    fg_idx, fg_valid = _sample_pixels(fg_mask.flatten(1), sampling.num_samples, generator)  # B x Mf
    bg_idx, bg_valid = _sample_pixels(bg_mask.flatten(1), sampling.num_bg_samples, generator)  # B x Mb
    fg = _Anchors(_gather(pixel_desc, fg_idx), fg_valid)  # B x Mf x C
    bg = _Anchors(_gather(pixel_desc, bg_idx), bg_valid)  # B x Mb x C
    fg_xyz = _gather(fg_points_model.flatten(1, 2), fg_idx).to(points_model)  # B x Mf x 3
    d = torch.as_tensor(diameter).to(points_model)
    loss_fg, valid_fg, recall = _foreground_term(fg, bg, fg_xyz, desc_3d, points_model, d, sampling, circle)
    loss_bg, valid_bg = _background_term(bg, fg, circle)

    num_fg, num_bg = valid_fg.sum(-1), valid_bg.sum(-1)  # B
    total = (loss_fg.sum(-1) + loss_bg.sum(-1)) / (num_fg + num_bg).clamp_min(1).to(loss_fg.dtype)
    with torch.no_grad():
        stats = {
            "loss_fg": loss_fg.sum(-1) / num_fg.clamp_min(1),
            "loss_bg": loss_bg.sum(-1) / num_bg.clamp_min(1),
            "num_fg": num_fg,
            "num_bg": num_bg,
            "recall": recall.sum(-1) / num_fg.clamp_min(1),
        }
    return total, stats


def _foreground_term(fg: _Anchors, bg: _Anchors, fg_xyz: Tensor, desc_3d: Tensor, points_model: Tensor,
                     diameter: Tensor, sampling: DescriptorSampling,
                     circle: CircleLoss) -> tuple[Tensor, Tensor, Tensor]:
    """Foreground anchors against [model points | background pixels]: (loss B x Mf, valid B x Mf,
    hit B x Mf: the nearest model descriptor is a positive)."""
    if sampling.paired:  # the model points scored: each anchor's nearest model point, its match
        match = knn(fg_xyz, points_model, 1, fg.valid)[..., 0]  # B x Mf
        points_model, desc_3d = _gather(points_model, match), _gather(desc_3d, match)  # B x Mf x 3, B x Mf x C
    num_points = points_model.shape[1]
    coord_dist = torch.cdist(fg_xyz, points_model) / diameter[:, None, None]  # B x Mf x N (paired: Mf)
    pos = (coord_dist < sampling.pos_radius) & fg.valid[..., None]
    neg = torch.cat([(coord_dist > sampling.safe_radius) & fg.valid[..., None],
                     fg.valid[..., None] & bg.valid[:, None]], dim=-1)  # B x Mf x (N + Mb)
    pos = torch.cat([pos, torch.zeros_like(neg[..., num_points:])], dim=-1)
    dist = descriptor_distance(fg.desc, torch.cat([desc_3d, bg.desc], dim=1))  # B x Mf x (N + Mb)
    loss, valid = circle_loss(dist, pos, neg, circle)
    with torch.no_grad():
        nearest = dist[..., :num_points].argmin(dim=-1, keepdim=True)  # B x Mf x 1
        hit = torch.gather(pos[..., :num_points], -1, nearest)[..., 0] & valid
    return loss, valid, hit


def _background_term(bg: _Anchors, fg: _Anchors, circle: CircleLoss) -> tuple[Tensor, Tensor]:
    """Background anchors against [background pixels | foreground pixels]: (loss, valid) B x Mb."""
    Mb = bg.valid.shape[1]
    not_self = ~torch.eye(Mb, dtype=torch.bool, device=bg.valid.device)
    pos = bg.valid[..., None] & bg.valid[:, None] & not_self  # B x Mb x Mb
    neg = bg.valid[..., None] & fg.valid[:, None]  # B x Mb x Mf
    pos = torch.cat([pos, torch.zeros_like(neg)], dim=-1)  # B x Mb x (Mb + Mf)
    neg = torch.cat([torch.zeros_like(pos[..., :Mb]), neg], dim=-1)
    dist = descriptor_distance(bg.desc, torch.cat([bg.desc, fg.desc], dim=1))  # B x Mb x (Mb + Mf)
    return circle_loss(dist, pos, neg, circle)


# --- model alignment and correspondence losses (Sec. 3.3) -------------------------------


def model_alignment_loss(T_pred: Pose, T_gt: Pose, points: Tensor, symmetric: Tensor | None = None) -> Tensor:
    """L_ma (Eq. 7) for one iteration: mean L1 distance of the model points under `T_pred` and `T_gt`.

    Args:
        T_pred, T_gt: poses, batch B. points: B x N x 3 model points (metres).
        symmetric: B bool, or the indices of the True entries (`symmetric.nonzero()[:, 0]`; a
            caller looping over iterations finds them once, as finding them waits for the device).
            For those samples each ground-truth point is matched to its closest predicted point
            (the ADD-S variant), so a symmetric pose is not penalised.
    Returns:
        B losses (metres).
    """
    pred = T_pred.transform(points)  # B x N x 3
    gt = T_gt.transform(points)
    loss = (pred - gt).abs().sum(-1).mean(-1)  # B
    if symmetric is None:
        return loss
    sym = symmetric.nonzero()[:, 0] if symmetric.dtype == torch.bool else symmetric
    if sym.numel():  # the N x N search runs for the symmetric samples only
        pred_s, gt_s = pred[sym], gt[sym]
        nearest = knn(gt_s, pred_s, 1)[..., 0]  # S x N: the closest predicted point of each GT point
        closest = torch.gather(pred_s, 1, nearest[..., None].expand_as(pred_s))
        loss = loss.index_put((sym,), (closest - gt_s).abs().sum(-1).mean(-1))
    return loss


def correspondence_loss(flow: Tensor, flow_gt: Tensor, valid: Tensor) -> Tensor:
    """L_corr for one iteration: RAFT's L1 between `flow` and `flow_gt` (`B x 2 x S x S`, pixels).

    The error is masked by `valid` (`B x S x S`, the foreground with a ground-truth field) and
    averaged over every pixel and both channels, as RAFT's loss (which the paper adopts) and the
    paper's code do, so the loss weights keep the paper's balance: an object covering a smaller
    part of the crop weighs less. 0 for a sample without foreground.
    """
    err = (flow - flow_gt).abs() * valid[:, None].to(flow.dtype)  # B x 2 x S x S
    return err.flatten(1).mean(-1)


def shown_targets(flow_gt: Tensor, shown: Tensor) -> Tensor:
    """Which reference pixels' targets the observed crop shows: ``B x S x S`` bool, true where
    ``x + flow_gt`` (rounded to the nearest pixel) falls inside the crop on a pixel of ``shown``
    (``B x S x S`` bool, the object's visible pixels in the observed crop)."""
    B, _, H, W = flow_gt.shape
    target = (flow_gt.permute(0, 2, 3, 1) + pixel_grid(H, W, flow_gt.dtype, flow_gt.device)).round()
    x, y = target[..., 0], target[..., 1]
    inside = (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
    index = (y.clamp(0, H - 1) * W + x.clamp(0, W - 1)).long().flatten(1)  # B x HW
    return inside & torch.gather(shown.flatten(1), 1, index).view(B, H, W)


# --- the training objective ---------------------------------------------------------------


class RNNPoseLoss:
    """`L = w_ma L_ma + w_corr L_corr + w_desc L_desc` over a whole refinement (paper: 1 / 0.5 / 1).

    L_ma and L_corr are summed over all iterations of all cycles, every iteration weighted
    equally (as the paper's code); L_desc is averaged over the cycles' observed crops. A weight
    of 0 skips its term (the `no_lma`, `no_corr_loss` and `no_sim_score` ablations); L_desc with a
    weight needs a field estimator that gives descriptors.

    Args:
        w_ma, w_corr, w_desc: term weights.
        symmetric_aware: closest-point L_ma for symmetric objects.
        corr_shown_only: L_corr only on the reference pixels whose target the observed image shows
            (`shown_targets` of the visible mask `mask_gt`); off, it also supervises the targets
            that clutter or occluders hide, as the paper's code does.
        pos_radius, safe_radius, num_samples, num_bg_samples, paired: `DescriptorSampling`'s.
    """

    def __init__(self, w_ma: float = 1.0, w_corr: float = 0.5, w_desc: float = 1.0, *, symmetric_aware: bool = True,
                 corr_shown_only: bool = False,
                 pos_radius: float = DescriptorSampling.pos_radius, safe_radius: float = DescriptorSampling.safe_radius,
                 num_samples: int = DescriptorSampling.num_samples,
                 num_bg_samples: int = DescriptorSampling.num_bg_samples,
                 paired: bool = DescriptorSampling.paired) -> None:
        self.w_ma, self.w_corr, self.w_desc = float(w_ma), float(w_corr), float(w_desc)
        self.symmetric_aware = symmetric_aware
        self.corr_shown_only = bool(corr_shown_only)
        self.sampling = DescriptorSampling(pos_radius=pos_radius, safe_radius=safe_radius, num_samples=num_samples,
                                           num_bg_samples=num_bg_samples, paired=paired)

    def __call__(self, output, objects: ObjectBatch, T_gt: Pose, K: Tensor, depth_gt: Tensor | None = None,
                 mask_gt: Tensor | None = None, generator: torch.Generator | None = None
                 ) -> tuple[Tensor, dict[str, Tensor]]:
        """Per-sample total `B` and the per-sample terms.

        Args:
            output: the loop's `RefinerOutput`.
            objects: the batch's objects (`ObjectRegistry.batch`) on the output's device.
            T_gt: true poses (batch B); K: `B x 3 x 3` intrinsics of the observed patch.
            depth_gt, mask_gt: `B x P x P` of the observed patch, needed by L_desc.
            generator: the descriptor loss's pixel sampling (seed it for reproducible steps).
        With `symmetric_aware`, the symmetric samples' L_ma is the closest-point variant and the
        ground-truth field of each cycle aims at the symmetric twin nearest its reference pose.
        """
        points = objects.points
        zero = points.new_zeros(points.shape[0])
        terms = {"loss_ma": zero, "loss_corr": zero, "loss_desc": zero}
        sym = objects.symmetric_index.to(points.device) if self.symmetric_aware else None
        for cycle in output.cycles:
            T_target = objects.nearest_twin(T_gt, cycle.T_ref) if self.symmetric_aware else T_gt
            flow_gt, valid = (ground_truth_flow(cycle.render_depth, cycle.camera, cycle.T_ref, T_target)
                              if self.w_corr else (None, None))
            if self.w_corr and self.corr_shown_only:
                valid = valid & self._shown(flow_gt, cycle, K, mask_gt)
            for it in cycle.iterations:
                if self.w_ma:
                    terms["loss_ma"] = terms["loss_ma"] + model_alignment_loss(it.T_m2c, T_gt, points, sym)
                if self.w_corr:
                    terms["loss_corr"] = terms["loss_corr"] + correspondence_loss(it.flow, flow_gt, valid & cycle.render_mask)
            if self.w_desc:
                if cycle.desc_image is None:
                    raise ValueError(f"loss.w_desc={self.w_desc:g} but the field estimator gives no descriptors "
                                     "(model.field.descriptor_2d / descriptor_3d are null): set loss.w_desc=0, as "
                                     "ablation=no_sim_score does")
                if depth_gt is None or mask_gt is None:
                    raise ValueError("the descriptor loss needs depth_gt and mask_gt of the observed patch")
                loss, _ = self._descriptor_term(cycle, T_gt, objects, K, depth_gt, mask_gt, generator)
                terms["loss_desc"] = terms["loss_desc"] + loss / len(output.cycles)
        total = self.w_ma * terms["loss_ma"] + self.w_corr * terms["loss_corr"] + self.w_desc * terms["loss_desc"]
        return total, terms

    def _shown(self, flow_gt: Tensor, cycle, K: Tensor, mask_gt: Tensor | None) -> Tensor:
        """`shown_targets` of the visible mask cropped as the cycle's observed crop."""
        if mask_gt is None:
            raise ValueError("loss.corr_shown_only=true needs mask_gt, the observed patch's visible mask")
        P, S = mask_gt.shape[-1], flow_gt.shape[-1]
        shown, _ = crop_image(mask_gt[:, None].to(flow_gt.dtype), Camera.from_K(K.to(flow_gt.dtype), (P, P)),
                              cycle.box.to(flow_gt.dtype), S, mode="nearest")
        return shown_targets(flow_gt, shown[:, 0] > 0.5)

    def _descriptor_term(self, cycle, T_gt: Pose, objects: ObjectBatch, K, depth_gt, mask_gt, generator):
        P = depth_gt.shape[-1]
        S = cycle.desc_image.shape[-1]
        patch_camera = Camera.from_K(K, (P, P))
        stacked = torch.stack([depth_gt, mask_gt.to(depth_gt.dtype)], 1)  # B x 2 x P x P
        cropped, camera = crop_image(stacked, patch_camera, cycle.box, S, mode="nearest")
        depth, fg = cropped[:, 0], (cropped[:, 1] > 0.5) & (cropped[:, 0] > 0)
        X_obs, _ = camera.unproject_depth(depth)  # B x S x S x 3, camera frame
        fg_points_model = T_gt.inv().transform(X_obs.flatten(1, 2)).unflatten(1, (S, S))
        return descriptor_loss(cycle.desc_image, cycle.desc_model, objects.points, fg_points_model, fg,
                               objects.diameters, sampling=self.sampling, generator=generator)
