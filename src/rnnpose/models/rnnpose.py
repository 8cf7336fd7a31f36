"""RNNPose (Xu et al., CVPR 2022): render, estimate a correspondence field, solve, rectify, repeat.

    for cycle k = 1..K:                                   rendering cycles (paper: 3)
        crop the observed patch around T_k, render the object at T_k in that crop
        encode both crops, build the all-pairs correlation pyramid
        render the 3D context and 3D descriptors into the reference view
        for t = 1..N:                                     recurrent iterations (paper: 4)
            flow_t  = GRU(corr(x + flow), flow, context)   the field C_t
            w_t     = similarity(D_M, D_I(C_t)) * mask    Eq. 3
            T_delta = LM(C_t, w_t, X_ref)                 Eq. 4-6
            flow    = pi(T_delta X_ref) - x               rectification (Sec. 3.2.2)
        T_{k+1} = T_delta @ T_k

The module never builds a renderer nor reads files: objects and the renderer are passed in.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from rnnpose.geometry import Camera, Pose
from rnnpose.geometry.crops import crop_image, zoom_in_window
from rnnpose.geometry.fields import pixel_grid, pose_induced_field
from rnnpose.geometry.symmetry import closest_symmetric_pose
from rnnpose.objects.registry import stack_symmetries
from rnnpose.render.base import Renderer
from rnnpose.render.features import render_features
from rnnpose.solver.damping import Damping
from rnnpose.solver.lm import solve

from .classical_flow import dis_flow
from .context3d import Context3DEncoder, split_context
from .correlation import CorrelationPyramid
from .descriptors import Descriptor2D, Descriptor3D, SimilarityScore
from .encoder import BasicEncoder, ContextEncoder2D
from .outputs import CycleOutput, IterationOutput, RefinerOutput
from .pyramid_cache import PyramidCache, points_digest
from .update import UpdateBlock, upsample_flow

STRIDE = 8  # feature maps are at 1/8 of the crop resolution
MIN_DEPTH = 0.05  # metres: a pose estimate must keep the object's origin in front of this plane
SYMMETRY_POINTS = 256  # model points (a farthest-point prefix) that pick the nearest symmetric pose


class ContextMode(str, enum.Enum):
    THREE_D = "3d"  # KPConv features of the model points, rendered (the paper)
    TWO_D = "2d"  # a RAFT context encoder on the rendered image (ablation)
    NONE = "none"  # no context: zero initial hidden state, no context input (ablation)


class FlowSource(str, enum.Enum):
    LEARNED = "learned"  # the recurrent network
    ORACLE = "oracle"  # the ground-truth field pi(T_gt T_ref^-1 X) replaces the GRU
    CLASSICAL = "classical"  # OpenCV DIS optical flow between the two crops, no learned weights


@dataclass(frozen=True)
class ObjectFeatures:
    """Per-point features of the batch's objects: context `B x N x C` and descriptors `B x N x D` (or None)."""

    context: Tensor | None
    descriptors: Tensor | None


class RNNPose(nn.Module):
    """The recurrent refiner.

    Args:
        image_encoder: shared encoder of the reference and observed crops (1/8 resolution).
        update_block: the GRU update block (its `context_dim` must match the context input).
        context_mode: where the GRU's context comes from (`3d`, `2d`, `none`).
        context_encoder: `Context3DEncoder` for `3d`, `ContextEncoder2D` for `2d`, None for `none`.
        descriptor_3d, descriptor_2d: the hybrid descriptor networks (None with a disabled similarity).
        similarity: the similarity score of Eq. 3 (`disabled` for the `no_sim_score` ablation).
        hidden_dim: GRU hidden channels; context_dim: channels of the GRU's context input (0 for `none`).
        corr_levels, corr_radius: correlation pyramid levels and lookup radius.
        num_cycles, num_iterations: rendering cycles K and recurrent iterations N per cycle.
        crop_size: S, side of the zoom-in crop (multiple of 8); crop_padding: its padding.
        rectify: rectify the field with the solved pose (off: the `no_rect` ablation).
        lm_steps, lm_damping: LM steps per iteration and their damping (see `Damping.parse`; the
            default is the paper's constant `lambda * I`, lambda = 100: the adaptive schedule wastes
            the first steps of every restart on rejected overshoots).
        solver_stride: the LM uses every `solver_stride`-th pixel in each direction.
        flow_source: `learned`, or the `oracle` / `classical` baselines that use the same solver.
    """

    def __init__(
        self,
        *,
        image_encoder: BasicEncoder | None,
        update_block: UpdateBlock | None,
        context_mode: ContextMode | str = ContextMode.THREE_D,
        context_encoder: Context3DEncoder | ContextEncoder2D | None = None,
        descriptor_3d: Descriptor3D | None = None,
        descriptor_2d: Descriptor2D | None = None,
        similarity: SimilarityScore | None = None,
        hidden_dim: int = 128,
        context_dim: int = 128,
        corr_levels: int = 4,
        corr_radius: int = 4,
        num_cycles: int = 3,
        num_iterations: int = 4,
        crop_size: int = 240,
        crop_padding: float = 0.15,
        rectify: bool = True,
        lm_steps: int = 2,
        lm_damping: Damping | str | float | None = 100.0,
        solver_stride: int = 1,
        flow_source: FlowSource | str = FlowSource.LEARNED,
    ) -> None:
        super().__init__()
        self.context_mode = ContextMode(context_mode)
        self.flow_source = FlowSource(flow_source)
        expected = {ContextMode.THREE_D: Context3DEncoder, ContextMode.TWO_D: ContextEncoder2D}
        if self.flow_source is FlowSource.LEARNED:
            if image_encoder is None or update_block is None:
                raise ValueError("a learned RNNPose needs an image_encoder and an update_block")
            if self.context_mode in expected and not isinstance(context_encoder, expected[self.context_mode]):
                raise ValueError(f"context_mode={self.context_mode.value} needs a "
                                 f"{expected[self.context_mode].__name__}, got {type(context_encoder).__name__}")
            if update_block.hidden_dim != hidden_dim or update_block.context_dim != context_dim:
                raise ValueError(f"update_block has hidden/context dims {update_block.hidden_dim}/"
                                 f"{update_block.context_dim}, the model {hidden_dim}/{context_dim}")
            corr_channels = CorrelationPyramid.num_channels(corr_levels, corr_radius)
            if update_block.motion_encoder.corr_channels != corr_channels:
                raise ValueError(f"update_block expects {update_block.motion_encoder.corr_channels} correlation "
                                 f"channels; {corr_levels} levels of radius {corr_radius} give {corr_channels}")
            if self.context_mode is ContextMode.NONE and context_dim != 0:
                raise ValueError("context_mode=none needs context_dim=0")
        self.similarity = similarity if similarity is not None else SimilarityScore(disabled=True)
        if not self.similarity.disabled and (descriptor_3d is None or descriptor_2d is None):
            raise ValueError("the similarity score needs descriptor_3d and descriptor_2d (or disabled=True)")
        if crop_size % STRIDE:
            raise ValueError(f"crop_size must be a multiple of {STRIDE}, got {crop_size}")
        self.image_encoder = image_encoder
        self.update_block = update_block
        self.context_encoder = context_encoder if self.context_mode is not ContextMode.NONE else None
        self.descriptor_3d, self.descriptor_2d = descriptor_3d, descriptor_2d
        self.hidden_dim, self.context_dim = hidden_dim, context_dim
        self.corr_levels, self.corr_radius = corr_levels, corr_radius
        self.num_cycles, self.num_iterations = num_cycles, num_iterations
        self.crop_size, self.crop_padding = crop_size, crop_padding
        self.rectify = rectify
        self.lm_steps, self.lm_damping = lm_steps, Damping.parse(lm_damping)
        self.solver_stride = solver_stride
        self.pyramids = PyramidCache()  # KPConv neighbourhoods of the objects seen (indices, no graph)

    # ------------------------------------------------------------------------------------
    def encode_objects(self, points: Tensor, diameter: Tensor, objects: Sequence | None = None) -> ObjectFeatures:
        """3D context and descriptors of model points `B x N x 3` (metres), diameters `B`.

        They depend on the object alone: compute them once per object and pass them to
        `forward` for inference (no features are cached on the module). With `objects` (the B
        models the points come from) the KPConv neighbourhoods come from the module's
        `PyramidCache`: geometry only, built the first time an object is seen.
        """
        if self.flow_source is not FlowSource.LEARNED:
            return ObjectFeatures(None, None)
        if objects is not None:
            host_points, diameters = [o.points for o in objects], [o.diameter for o in objects]
            digests = [points_digest(p, d) for p, d in zip(host_points, diameters, strict=True)]

        def encode(net) -> Tensor:  # B x N x C
            pyramid = None if objects is None else self.pyramids.batch(
                net, host_points, diameters, points.device, points.dtype, digests=digests)
            return net(points, diameter=diameter, pyramid=pyramid)

        context = encode(self.context_encoder) if self.context_mode is ContextMode.THREE_D else None
        descriptors = None if self.similarity.disabled else encode(self.descriptor_3d)
        return ObjectFeatures(context, descriptors)

    def forward(
        self,
        image: Tensor,
        K: Tensor,
        T_init: Tensor | Pose,
        objects: Sequence,
        renderer: Renderer,
        T_gt: Tensor | Pose | None = None,
        object_features: ObjectFeatures | None = None,
    ) -> RefinerOutput:
        """Refine `T_init`.

        Args:
            image: `B x 3 x P x P` observed patch in [0, 1]; K: `B x 3 x 3` its intrinsics.
            T_init: `B x 4 x 4` (or a Pose) initial model-to-camera pose.
            objects: B object models (`ObjectModel`: mesh for the renderer, points, diameter).
            renderer: renders the reference images (not differentiable).
            T_gt: ground-truth poses, needed by the `oracle` flow source only.
            object_features: precomputed `encode_objects` output for these objects.
        """
        B, _, P, P2 = image.shape
        assert P == P2 and K.shape == (B, 3, 3) and len(objects) == B, "image B x 3 x P x P, K B x 3 x 3, B objects"
        device, dtype = image.device, image.dtype
        T_k = (T_init if isinstance(T_init, Pose) else Pose.from_4x4(T_init)).to(device=device, dtype=dtype)
        symmetries = None
        if self.flow_source is FlowSource.ORACLE:
            if T_gt is None:
                raise ValueError("the oracle flow source needs T_gt")
            T_gt = (T_gt if isinstance(T_gt, Pose) else Pose.from_4x4(T_gt)).to(device=device, dtype=dtype)
            symmetries = [x.to(device) for x in stack_symmetries(objects)]
        points = torch.stack([obj.points for obj in objects]).to(device=device, dtype=dtype)  # B x N x 3
        diameter = torch.tensor([obj.diameter for obj in objects], device=device, dtype=dtype)
        if object_features is None:
            object_features = self.encode_objects(points, diameter, objects)
        patch_camera = Camera.from_K(K, (P, P))

        cycles = []
        for _ in range(self.num_cycles):
            # the oracle aims at the symmetric twin of the true pose nearest the current estimate
            target = (closest_symmetric_pose(T_gt, T_k, *symmetries, points[:, :SYMMETRY_POINTS])
                      if symmetries is not None else None)
            cycle = self._cycle(image, patch_camera, T_k, objects, points, renderer, object_features, target)
            cycles.append(cycle)
            T_k = cycle.iterations[-1].T_m2c.detach()  # re-render at the new estimate; no gradient across cycles
        return RefinerOutput(cycles=cycles, T_final=cycles[-1].iterations[-1].T_m2c)

    # ------------------------------------------------------------------------------------
    def _cycle(self, image, patch_camera: Camera, T_ref: Pose, objects, points, renderer, features: ObjectFeatures,
               T_gt: Pose | None) -> CycleOutput:
        S = self.crop_size
        box = zoom_in_window(T_ref, patch_camera, points, padding=self.crop_padding)
        obs, camera = crop_image(image, patch_camera, box, S)
        render = renderer.render(list(objects), T_ref.matrix(), camera.K, (S, S))
        render_rgb = render.rgb.to(image)
        depth, mask = render.depth.to(image), render.mask.to(image.device)
        X_ref, valid = camera.unproject_depth(depth)  # B x S x S x 3, B x S x S
        valid = valid & mask

        s = self.solver_stride  # the solver, and so the similarity score, sees every s-th pixel
        X_s, valid_s = X_ref[:, ::s, ::s], valid[:, ::s, ::s]  # B x S/s x S/s (x 3)
        desc_image = desc_model = None
        if features.descriptors is not None:
            desc_model = features.descriptors
            desc_image = self.descriptor_2d(obs)  # B x D x S x S
            d_ref = render_features(desc_model, points, X_s, valid_s, T_ref.matrix())  # B x D x S/s x S/s
            d_ref = F.normalize(d_ref, dim=1)  # interpolated unit vectors, back on the sphere
        cycle = CycleOutput(T_ref=T_ref, box=box, camera=camera, image=obs, render_rgb=render_rgb,
                            render_depth=depth, render_mask=valid, points_ref=X_ref, desc_image=desc_image,
                            desc_model=desc_model)

        grid = pixel_grid(S, S, dtype=image.dtype, device=image.device)  # S x S x 2
        learned = self.flow_source is FlowSource.LEARNED
        if learned:
            pyramid, hidden, context = self._prepare_gru(render_rgb, obs, X_ref, valid, T_ref, points, features)
            h, w = S // STRIDE, S // STRIDE
            grid8 = pixel_grid(h, w, dtype=image.dtype, device=image.device)
            c = STRIDE // 2  # reference pixel nearest each 1/8 cell's centre
            X_c, valid_c, grid_c = X_ref[:, c::STRIDE, c::STRIDE], valid[:, c::STRIDE, c::STRIDE], grid[c::STRIDE, c::STRIDE]
            flow8 = image.new_zeros(image.shape[0], 2, h, w)  # the paper bootstraps with a zero field
        elif self.flow_source is FlowSource.ORACLE:
            corr_gt, _ = pose_induced_field(depth, camera, T_gt @ T_ref.inv())  # Eq. 1 with the true pose
            flow = torch.where(valid[..., None], corr_gt - grid, 0).permute(0, 3, 1, 2)
        else:
            flow = dis_flow(render_rgb, obs)

        T_delta = Pose.identity((image.shape[0],), dtype=image.dtype, device=image.device)
        for _ in range(self.num_iterations):
            if learned:
                flow8 = flow8.detach()  # as RAFT: no gradient through the lookup position
                update = self.update_block(hidden, context, pyramid.lookup(grid8 + flow8.permute(0, 2, 3, 1)), flow8)
                hidden, flow8 = update.hidden, flow8 + update.delta_flow
                flow = upsample_flow(flow8, update.mask, STRIDE)  # B x 2 x S x S
            corr = (grid + flow.permute(0, 2, 3, 1))[:, ::s, ::s]  # B x S/s x S/s x 2, C_t(x) = x + flow(x)
            if learned and desc_model is not None:
                weights = self.similarity(d_ref, desc_image, corr, valid_s)  # Eq. 3
            else:
                weights = valid_s.to(image.dtype)
            # Each iteration's LM starts from the previous pose; its gradient stays within the iteration.
            T_start = T_delta.detach()
            T_delta, failed = solve(corr.flatten(1, 2), X_s.flatten(1, 2), weights.flatten(1, 2), camera,
                                    T_init=T_start, num_steps=self.lm_steps, damping=self.lm_damping,
                                    mask=valid_s.flatten(1, 2))
            # A solve that throws the object behind the camera, or farther than its own distance
            # (a wild field), keeps the previous pose and is reported as failed.
            moved = T_delta @ T_ref
            sane = ((moved.t[..., 2] > MIN_DEPTH) & torch.isfinite(moved.data).all(-1)
                    & ((moved.t - T_ref.t).norm(dim=-1) <= T_ref.t.norm(dim=-1)))
            T_delta = Pose(torch.where(sane[..., None], T_delta.data, T_start.data))
            failed = failed | ~sane
            cycle.iterations.append(IterationOutput(T_m2c=T_delta @ T_ref, T_delta=T_delta, flow=flow,
                                                    weights=weights, failed=failed))
            if learned and self.rectify:
                # C'_t = pi(T_delta X) at the reference pixel nearest each 1/8 cell's centre; cells off
                # the object keep the GRU's field
                proj, _ = camera.project(T_delta.transform(X_c.flatten(1, 2)))  # B x hw x 2
                rectified = (proj.unflatten(1, (h, w)) - grid_c) / STRIDE  # B x h x w x 2, 1/8 pixels
                flow8 = torch.where(valid_c[:, None], rectified.permute(0, 3, 1, 2), flow8)
        return cycle

    def _prepare_gru(self, render_rgb, obs, X_ref, valid, T_ref: Pose, points, features: ObjectFeatures):
        """Correlation pyramid, initial hidden state and context input of one cycle."""
        fmaps = self.image_encoder(torch.cat([render_rgb, obs]))  # 2B x C x h x w, one shared encoder
        f_ref, f_obs = fmaps.chunk(2)
        pyramid = CorrelationPyramid(f_ref, f_obs, num_levels=self.corr_levels, radius=self.corr_radius)
        B, _, h, w = f_ref.shape
        if self.context_mode is ContextMode.THREE_D:
            c = STRIDE // 2  # the reference pixel nearest each 1/8 cell's centre
            X_c, valid_c = X_ref[:, c::STRIDE, c::STRIDE], valid[:, c::STRIDE, c::STRIDE]
            context_map = render_features(features.context, points, X_c, valid_c, T_ref.matrix())  # B x C x h x w
            hidden, context = split_context(context_map, self.hidden_dim)
        elif self.context_mode is ContextMode.TWO_D:
            hidden, context = self.context_encoder(render_rgb)
        else:
            hidden, context = f_ref.new_zeros(B, self.hidden_dim, h, w), None
        return pyramid, hidden, context
