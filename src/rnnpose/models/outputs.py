"""The prediction structure of the refinement loop: per rendering cycle, per recurrent iteration.

The loop returns the same structure in training and in evaluation, whatever its field estimator;
losses and metrics are computed from it outside the network.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from rnnpose.geometry import Pose
from rnnpose.solver.lm import SolverInfo

from .field import ReferenceView


@dataclass
class IterationOutput:
    """One recurrent iteration t of a cycle.

    T_m2c: pose estimate `T_delta @ T_ref` (batch B); T_delta: reference to target camera;
    flow: `B x 2 x S x S` correspondence field `C_t - x` of the field estimator at full crop
    resolution; weights: `B x S/s x S/s` LM weights (similarity score times foreground) on the
    solver's grid, every s-th pixel of the crop (`solver_stride`); failed: `B` bool, this
    iteration kept the previous pose (the solve failed or its result was not sane);
    solver: what the LM did (cost per step, accepted steps).
    """

    T_m2c: Pose
    T_delta: Pose
    flow: Tensor
    weights: Tensor
    failed: Tensor
    solver: SolverInfo


@dataclass
class CycleOutput(ReferenceView):
    """One rendering cycle k: its `ReferenceView` (crop, reference render), the descriptors it
    used (`desc_image B x D x S x S`, `desc_model B x N x D`, or None) and its iterations."""

    desc_image: Tensor | None = None
    desc_model: Tensor | None = None
    iterations: list[IterationOutput] = field(default_factory=list)


@dataclass
class RefinerOutput:
    """All cycles of one refinement; `T_final` is the last iteration's pose (batch B);
    `usable`: `B` bool, the sample's inputs could be cropped (finite, in front of the camera).
    No cycle at all (`unrefined`): the initial poses, as the identity refiner returns them."""

    cycles: list[CycleOutput]
    T_final: Pose
    usable: Tensor

    @classmethod
    def unrefined(cls, T_init: Pose) -> "RefinerOutput":
        """The output of a refinement that runs no iteration: `T_init` itself, every sample usable."""
        return cls(cycles=[], T_final=T_init, usable=torch.ones(T_init.shape, dtype=torch.bool, device=T_init.device))

    @property
    def iterations(self) -> list[IterationOutput]:
        """Every iteration of every cycle, in order (K * N of them)."""
        return [it for cycle in self.cycles for it in cycle.iterations]

    @property
    def poses(self) -> list[Pose]:
        """Every iteration's pose estimate, in order."""
        return [it.T_m2c for it in self.iterations]

    @property
    def trajectory(self) -> Tensor:
        """`B x (K N) x 4 x 4`: every iteration's pose estimate as matrices."""
        poses = [T.matrix() for T in self.poses]
        return torch.stack(poses, 1) if poses else self.T_final.matrix()[:, None][:, :0]  # B x 0 x 4 x 4

    @property
    def iteration_failed(self) -> Tensor:
        """`B x (K N)` bool: the iterations that kept the previous pose."""
        failed = [it.failed for it in self.iterations]
        return torch.stack(failed, 1) if failed else self.usable.new_zeros(self.usable.shape[0], 0)

    @property
    def failed(self) -> Tensor:
        """`B` bool: no usable estimate. The inputs were unusable, every iteration's solve failed
        (the pose returned is the initial one), or the final pose is not finite. A refinement of no
        iteration fails only where its pose is not usable."""
        failed = self.iteration_failed
        every = failed.all(1) & (failed.shape[1] > 0)
        return ~self.usable | every | ~torch.isfinite(self.T_final.data).all(-1)
