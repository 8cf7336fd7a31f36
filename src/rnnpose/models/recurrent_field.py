"""The learned field estimator of RNNPose (Xu et al., CVPR 2022, Sec. 3.1-3.2).

Per rendering cycle: one shared image encoder on the reference and the observed crop, the
all-pairs correlation pyramid, the GRU's hidden state and context input (rendered 3D context,
the 2D ablation or none), the 2D descriptors of the observed crop and the 3D descriptors rendered
into the reference view. Per iteration:

    flow_t = GRU(corr(x + flow), flow, context)      the field C_t, at 1/8, convex-upsampled
    w_t    = similarity(D_M(x), D_I(C_t(x))) * mask  Eq. 3
    (after the solve) flow = pi(T_delta X_ref) - x   rectification (Sec. 3.2.2)

The rectified field replaces the GRU's 1/8 field before the next iteration (`CoarseReset`).
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from rnnpose.geometry import Pose
from rnnpose.geometry.fields import pixel_grid
from rnnpose.objects.batch import ObjectBatch
from rnnpose.render.features import render_features

from .context3d import Context3DEncoder, split_context
from .correlation import CorrelationPyramid
from .descriptors import Descriptor2D, Descriptor3D, SimilarityScore
from .encoder import STRIDE, BasicEncoder, ContextEncoder2D
from .field import CycleField, Field, FieldEstimator, ReferenceView
from .pyramid_cache import PyramidCache
from .record import recorded
from .update import UpdateBlock, upsample_flow


class ContextMode(str, enum.Enum):
    THREE_D = "3d"  # KPConv features of the model points, rendered (the paper)
    TWO_D = "2d"  # a RAFT context encoder on the rendered image (ablation)
    NONE = "none"  # no context: zero initial hidden state, no context input (ablation)


class CoarseReset(str, enum.Enum):
    """How the rectified field becomes the GRU's 1/8 field before the next iteration."""

    RESIZED = "resized"  # the public code's: the full-resolution rectified flow, zero off the object, resized to 1/8
    CELLS = "cells"  # the rectified flow at the pixel nearest each cell's centre; cells off the object keep the GRU's


@dataclass(frozen=True)
class ObjectFeatures:
    """Per-point features of B objects: 3D context `B x N x C` and descriptors `B x N x D` (or None)."""

    context: Tensor | None = None
    descriptors: Tensor | None = None

    def select(self, index: Tensor | Sequence[int]) -> "ObjectFeatures":
        """The features of the samples `index`."""
        return ObjectFeatures(*(None if x is None else x[index] for x in (self.context, self.descriptors)))

    @staticmethod
    def cat(parts: Sequence["ObjectFeatures"]) -> "ObjectFeatures":
        """One batch from several (in order)."""
        def join(name: str) -> Tensor | None:
            values = [getattr(p, name) for p in parts]
            return None if values[0] is None else torch.cat(values)
        return ObjectFeatures(join("context"), join("descriptors"))


def fast_bf16(device: torch.device) -> bool:
    """bfloat16 matrix units on this device: a CUDA GPU with bf16 support, or a CPU with AMX / AVX512-BF16."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())
    return False


@recorded
class RecurrentField(FieldEstimator):
    """The recurrent correspondence-field network.

    Args:
        image_encoder: shared encoder of the reference and observed crops (1/8 resolution).
        update_block: the GRU update block; its `hidden_dim` and `context_dim` set the context's.
        context_mode: where the GRU's context comes from (`3d`, `2d`, `none`).
        context_encoder: `Context3DEncoder` (out_dim = hidden + context) for `3d`,
            `ContextEncoder2D` for `2d`, None for `none` (the update block's `context_dim` is 0).
        descriptor_3d, descriptor_2d: the hybrid descriptor networks (None with a disabled similarity).
        similarity: the similarity score of Eq. 3 (`disabled`: the `no_sim_score` ablation).
        corr_levels, corr_radius: correlation pyramid levels and lookup radius.
        rectify: rectify the field with the solved pose (off: the `no_rect` ablation).
        coarse_reset: how the rectified field replaces the GRU's 1/8 field (`CoarseReset`): `resized`,
            the public code's, every iteration the whole coarse field is the full-resolution
            rectified flow, zeroed off the object, bilinearly resized to 1/8 (`align_corners=True`),
            so that no cell carries the GRU's own field across iterations; `cells`, as before, one
            pixel per cell on the object, the GRU's field kept (and updated) in the cells off it.
        mixed_precision: run the image encoder, the 2D descriptors and the GRU update in bfloat16
            (autocast, channels-last; their outputs return to the input dtype); the correlation, the
            feature rendering and the solver stay in float32 / 64. `auto`: where bfloat16 is fast,
            on CUDA GPUs that support it and on CPUs with AMX or AVX512-BF16.
    """

    def __init__(
        self,
        *,
        image_encoder: BasicEncoder,
        update_block: UpdateBlock,
        context_mode: ContextMode | str = ContextMode.THREE_D,
        context_encoder: Context3DEncoder | ContextEncoder2D | None = None,
        descriptor_3d: Descriptor3D | None = None,
        descriptor_2d: Descriptor2D | None = None,
        similarity: SimilarityScore | None = None,
        corr_levels: int = 4,
        corr_radius: int = 4,
        rectify: bool = True,
        coarse_reset: CoarseReset | str = CoarseReset.RESIZED,
        mixed_precision: bool | str = "auto",
    ) -> None:
        super().__init__()
        self.context_mode = ContextMode(context_mode)
        hidden, context = update_block.hidden_dim, update_block.context_dim
        expected = {ContextMode.THREE_D: Context3DEncoder, ContextMode.TWO_D: ContextEncoder2D}
        if self.context_mode in expected and not isinstance(context_encoder, expected[self.context_mode]):
            raise ValueError(f"context_mode={self.context_mode.value} needs a {expected[self.context_mode].__name__}, "
                             f"got {type(context_encoder).__name__}")
        if self.context_mode is ContextMode.THREE_D and context_encoder.out_dim != hidden + context:
            raise ValueError(f"the 3D context encoder gives {context_encoder.out_dim} channels; the update block "
                             f"takes {hidden} hidden + {context} context")
        if self.context_mode is ContextMode.NONE and context != 0:
            raise ValueError("context_mode=none needs an update block with context_dim=0")
        corr_channels = CorrelationPyramid.num_channels(corr_levels, corr_radius)
        if update_block.motion_encoder.corr_channels != corr_channels:
            raise ValueError(f"update_block expects {update_block.motion_encoder.corr_channels} correlation "
                             f"channels; {corr_levels} levels of radius {corr_radius} give {corr_channels}")
        self.similarity = similarity if similarity is not None else SimilarityScore(disabled=True)
        if not self.similarity.disabled and (descriptor_3d is None or descriptor_2d is None):
            raise ValueError("the similarity score needs descriptor_3d and descriptor_2d (or disabled=True)")
        self.image_encoder, self.update_block = image_encoder, update_block
        self.context_encoder = context_encoder if self.context_mode is not ContextMode.NONE else None
        self.descriptor_3d, self.descriptor_2d = descriptor_3d, descriptor_2d
        self.corr_levels, self.corr_radius = corr_levels, corr_radius
        self.rectify, self.coarse_reset = rectify, CoarseReset(coarse_reset)
        if mixed_precision not in (True, False, "auto"):
            raise ValueError(f"mixed_precision must be true, false or auto, got {mixed_precision!r}")
        self.mixed_precision = mixed_precision
        self.pyramids = PyramidCache()  # KPConv neighbourhoods of the objects seen (indices, no graph)

    @property
    def hidden_dim(self) -> int:
        return self.update_block.hidden_dim

    def uses_bf16(self, device: torch.device) -> bool:
        """Whether the CNNs and the GRU run in bfloat16 on `device`."""
        if self.mixed_precision != "auto":
            return bool(self.mixed_precision)
        return fast_bf16(device)

    def amp(self, x: Tensor) -> torch.autocast:
        """bfloat16 autocast on `x`'s device where mixed precision is on."""
        return torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=self.uses_bf16(x.device))

    def conv_layout(self, image: Tensor) -> Tensor:
        """Images for the CNNs: channels-last with mixed precision (oneDNN's and cuDNN's fast layout)."""
        return image.contiguous(memory_format=torch.channels_last) if self.uses_bf16(image.device) else image

    def encode_objects(self, objects: ObjectBatch) -> ObjectFeatures:
        """3D context and descriptors of the objects' model points (they depend on the object
        alone: at inference compute them once per object). KPConv neighbourhoods come from the
        `PyramidCache`, built the first time an object is seen. An object that several samples of
        the batch show is encoded once (the networks treat each cloud on its own)."""
        first: dict[bytes, int] = {}
        inverse = torch.tensor([first.setdefault(key, len(first)) for key in objects.keys], device=objects.device)
        unique = objects.select([objects.keys.index(key) for key in first]) if len(first) < len(objects) else objects

        def encode(net) -> Tensor:  # B x N x C
            pyramid = self.pyramids.batch(net, unique)
            features = net(unique.points, diameter=unique.diameters, pyramid=pyramid)
            return features if unique is objects else features[inverse]

        context = encode(self.context_encoder) if self.context_mode is ContextMode.THREE_D else None
        descriptors = None if self.similarity.disabled else encode(self.descriptor_3d)
        return ObjectFeatures(context, descriptors)

    def begin(self, view: ReferenceView, objects: ObjectBatch, features: ObjectFeatures,
              T_target: Pose | None = None) -> "RecurrentCycle":
        return RecurrentCycle(self, view, objects, features)


class RecurrentCycle(CycleField):
    """One rendering cycle of the recurrent network: the GRU state and what stays fixed in the cycle."""

    def __init__(self, net: RecurrentField, view: ReferenceView, objects: ObjectBatch,
                 features: ObjectFeatures) -> None:
        self.net, self.view = net, view
        T_ref = view.T_ref.matrix()
        dtype = view.image.dtype
        if features.descriptors is not None:
            self.desc_model = features.descriptors
            with net.amp(view.image):
                self.desc_image = net.descriptor_2d(net.conv_layout(view.image)).to(dtype)  # B x D x S x S
            d_ref = render_features(features.descriptors, objects.points, view.solver_points, view.solver_mask,
                                    T_ref)  # B x D x S/s x S/s
            self.d_ref = F.normalize(d_ref, dim=1)  # interpolated unit vectors, back on the sphere
        with net.amp(view.image):
            fmaps = net.image_encoder(net.conv_layout(torch.cat([view.render_rgb, view.image]))).to(dtype)  # 2B x C x h x w
        f_ref, f_obs = fmaps.chunk(2)
        self.pyramid = CorrelationPyramid(f_ref, f_obs, num_levels=net.corr_levels, radius=net.corr_radius)
        B, _, h, w = f_ref.shape
        c = STRIDE // 2  # the reference pixel nearest each 1/8 cell's centre
        self.X_c = view.points_ref[:, c::STRIDE, c::STRIDE]  # B x h x w x 3
        self.valid_c = view.render_mask[:, c::STRIDE, c::STRIDE]
        self.grid_c = view.grid[c::STRIDE, c::STRIDE]
        if net.context_mode is ContextMode.THREE_D:
            context_map = render_features(features.context, objects.points, self.X_c, self.valid_c, T_ref)
            self.hidden, self.context = split_context(context_map, net.hidden_dim)  # B x C x h x w each
        elif net.context_mode is ContextMode.TWO_D:
            with net.amp(view.image):
                self.hidden, self.context = (x.to(dtype) for x in net.context_encoder(view.render_rgb))
        else:
            self.hidden, self.context = f_ref.new_zeros(B, net.hidden_dim, h, w), None
        self.grid8 = pixel_grid(h, w, dtype=f_ref.dtype, device=f_ref.device)
        self.flow8 = f_ref.new_zeros(B, 2, h, w)  # the paper bootstraps with a zero field
        self.first = True

    def __call__(self, T_delta: Pose) -> Field:
        net, view = self.net, self.view
        if net.rectify and not self.first:
            self.flow8 = self.rectified(T_delta)
        self.first = False
        flow8 = self.flow8.detach()  # as RAFT: no gradient through the lookup position
        corr = self.pyramid.lookup(self.grid8 + flow8.permute(0, 2, 3, 1))
        with net.amp(flow8):
            update = net.update_block(self.hidden, self.context, corr, flow8)
        dtype = flow8.dtype  # the state carried across iterations stays in full precision
        self.hidden, self.flow8 = update.hidden.to(dtype), flow8 + update.delta_flow.to(dtype)
        mask = None if update.mask is None else update.mask.to(dtype)
        flow = upsample_flow(self.flow8, mask, STRIDE)  # B x 2 x S x S
        field = Field.of(view, flow)
        if self.desc_model is not None:
            field.weights = net.similarity(self.d_ref, self.desc_image, field.targets, view.solver_mask)  # Eq. 3
        return field

    def rectified(self, T_delta: Pose) -> Tensor:
        """The GRU's next 1/8 field from the rectified one, C'_t = pi(T_delta X) (`CoarseReset`), `B x 2 x h x w`."""
        view, (h, w) = self.view, self.flow8.shape[-2:]
        if self.net.coarse_reset is CoarseReset.RESIZED:
            proj, _ = view.camera.project(T_delta.transform(view.points_ref.flatten(1, 2)))  # B x SS x 2
            flow = proj.unflatten(1, view.points_ref.shape[1:3]) - view.grid  # B x S x S x 2
            flow = torch.where(view.render_mask[..., None], flow, 0).permute(0, 3, 1, 2)
            return F.interpolate(flow, size=(h, w), mode="bilinear", align_corners=True) / STRIDE
        proj, _ = view.camera.project(T_delta.transform(self.X_c.flatten(1, 2)))  # B x hw x 2
        rectified = (proj.unflatten(1, (h, w)) - self.grid_c) / STRIDE  # B x h x w x 2, 1/8 pixels
        return torch.where(self.valid_c[:, None], rectified.permute(0, 3, 1, 2), self.flow8)
