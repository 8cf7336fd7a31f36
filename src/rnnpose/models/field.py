"""The field-estimator interface of the refinement loop.

In every rendering cycle the loop hands a field estimator the `ReferenceView` (the zoom-in crop
of the observed patch and the object rendered at the current pose in it) and gets back a
`CycleField`; at every recurrent iteration that gives the correspondence field `C_t` and its LM
weights, after seeing the pose the previous iteration solved for (the rectification hook).

Estimators: `RecurrentField` (the paper's network), `OracleField` (the ground-truth field) and
`DISField` (OpenCV optical flow). A new one is a subclass of `FieldEstimator` and a config file.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import torch
from torch import Tensor, nn

from rnnpose.geometry import Camera, Pose
from rnnpose.geometry.fields import pixel_grid
from rnnpose.objects.batch import ObjectBatch


@dataclass
class ReferenceView:
    """What one rendering cycle sees (batch B, crop side S, solver stride s).

    T_ref: the pose rendered (detached); box: `B x 4` crop window in the observed patch
    (x0, y0, x1, y1); camera: the crop camera, shared by the reference and the observed crop;
    image: `B x 3 x S x S` observed crop; render_rgb, render_depth: `B x 3 x S x S`, `B x S x S`
    reference render; render_mask: `B x S x S` bool, reference pixels with depth; points_ref:
    `B x S x S x 3` the unprojected reference depth (camera frame); stride: the solver (and the
    LM weights) use every `stride`-th pixel of the crop in each direction.
    """

    T_ref: Pose
    box: Tensor
    camera: Camera
    image: Tensor
    render_rgb: Tensor
    render_depth: Tensor
    render_mask: Tensor
    points_ref: Tensor
    stride: int

    @property
    def size(self) -> int:
        return self.image.shape[-1]

    @cached_property
    def grid(self) -> Tensor:
        """`S x S x 2` pixel coordinates (x, y) of the crop."""
        return pixel_grid(self.size, self.size, dtype=self.image.dtype, device=self.image.device)

    @property
    def solver_points(self) -> Tensor:
        """`B x S/s x S/s x 3` reference points the solver uses."""
        return self.points_ref[:, :: self.stride, :: self.stride]

    @property
    def solver_mask(self) -> Tensor:
        """`B x S/s x S/s` bool, those of them on the object."""
        return self.render_mask[:, :: self.stride, :: self.stride]

    @cached_property
    def solver_index(self) -> Tensor:
        """`B x M` indices of the solver-grid pixels on the object, each sample's first (M: the largest
        count of the batch; a sample with fewer repeats masked pixels at the end). The solver reads
        these only: a background pixel has weight 0 and adds nothing to the normal equations."""
        mask = self.solver_mask.flatten(1)  # B x N
        order = torch.argsort((~mask).to(torch.uint8), dim=1, stable=True)  # foreground first
        return order[:, : max(int(mask.sum(1).max()), 1)]

    def solver_targets(self, flow: Tensor) -> Tensor:
        """`C_t(x) = x + flow(x)` on the solver's grid: `B x 2 x S x S` -> `B x S/s x S/s x 2`."""
        return (self.grid + flow.permute(0, 2, 3, 1))[:, :: self.stride, :: self.stride]


@dataclass
class Field:
    """One iteration's correspondence field.

    flow: `B x 2 x S x S`, `C_t(x) - x` at full crop resolution; targets: `B x S/s x S/s x 2`,
    `C_t` on the solver's grid; weights: `B x S/s x S/s` LM weights (Eq. 3 times the mask), or
    None: every foreground pixel weighs the same.
    """

    flow: Tensor
    targets: Tensor
    weights: Tensor | None = None

    @classmethod
    def of(cls, view: ReferenceView, flow: Tensor, weights: Tensor | None = None) -> "Field":
        return cls(flow=flow, targets=view.solver_targets(flow), weights=weights)


class CycleField:
    """The fields of one rendering cycle, one call per recurrent iteration.

    `desc_image` (`B x D x S x S`) and `desc_model` (`B x N x D`) are the 2D and 3D descriptors
    the cycle used, for the descriptor loss (None where the estimator has none).
    """

    desc_image: Tensor | None = None
    desc_model: Tensor | None = None

    def __call__(self, T_delta: Pose) -> Field:
        """The next iteration's field, given the current estimate `T_delta` (reference to target
        camera; the identity before the first iteration)."""
        raise NotImplementedError


class FixedField(CycleField):
    """A field that stays the same through a cycle's iterations (the oracle's, DIS flow)."""

    def __init__(self, field: Field) -> None:
        self.field = field

    def __call__(self, T_delta: Pose) -> Field:
        return self.field


class FieldEstimator(nn.Module):
    """A source of correspondence fields for the refinement loop."""

    #: whether `begin` needs the true pose (the oracle): the loop refuses to run without one
    uses_ground_truth: bool = False

    def encode_objects(self, objects: ObjectBatch) -> Any:
        """What the estimator computes from the objects alone (once per object at inference);
        None if nothing."""
        return None

    def begin(self, view: ReferenceView, objects: ObjectBatch, features: Any, T_target: Pose | None) -> CycleField:
        """Start a rendering cycle. `features`: `encode_objects(objects)`; `T_target`: the true
        pose (its symmetric twin nearest `view.T_ref`), given only to estimators that use it."""
        raise NotImplementedError
