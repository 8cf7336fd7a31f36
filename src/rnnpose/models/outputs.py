"""The prediction structure of the refiner: per rendering cycle, per recurrent iteration.

The network returns the same structure in training and in evaluation; losses and metrics are
computed from it outside the network.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from torch import Tensor

from rnnpose.geometry import Camera, Pose


@dataclass
class IterationOutput:
    """One recurrent iteration t of a cycle.

    T_m2c: pose estimate `T_delta @ T_ref` (batch B); T_delta: reference to target camera;
    flow: `B x 2 x S x S` correspondence field `C_t - x` of the flow estimator at full crop
    resolution; weights: `B x S/s x S/s` LM weights (similarity score times foreground) on the
    solver's grid, every s-th pixel of the crop (`solver_stride`);
    failed: `B` bool, the LM could not solve the sample in this iteration.
    """

    T_m2c: Pose
    T_delta: Pose
    flow: Tensor
    weights: Tensor
    failed: Tensor


@dataclass
class CycleOutput:
    """One rendering cycle k: the zoom-in crop, the reference render and the iterations.

    T_ref: the pose rendered in this cycle (batch B, detached); box: `B x 4` crop window in the
    observed patch (x0, y0, x1, y1); camera: crop camera (batch B), shared by the reference and
    the observed crop; image: `B x 3 x S x S` observed crop; render_rgb, render_depth,
    render_mask: `B x 3 x S x S`, `B x S x S`, `B x S x S` reference render; points_ref:
    `B x S x S x 3` unprojected reference depth (camera frame); desc_image: `B x C x S x S` 2D
    descriptors of the observed crop, or None; desc_model: `B x N x C` 3D descriptors of the
    model points, or None.
    """

    T_ref: Pose
    box: Tensor
    camera: Camera
    image: Tensor
    render_rgb: Tensor
    render_depth: Tensor
    render_mask: Tensor
    points_ref: Tensor
    desc_image: Tensor | None
    desc_model: Tensor | None
    iterations: list[IterationOutput] = field(default_factory=list)


@dataclass
class RefinerOutput:
    """All cycles of one refinement; `T_final` is the last iteration's pose (batch B)."""

    cycles: list[CycleOutput]
    T_final: Pose

    @property
    def poses(self) -> list[Pose]:
        """Every iteration's pose estimate, in order (K * N of them)."""
        return [it.T_m2c for cycle in self.cycles for it in cycle.iterations]
