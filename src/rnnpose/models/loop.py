"""The refinement loop of RNNPose (Xu et al., CVPR 2022, Sec. 3), whatever estimates the fields:

    for cycle k = 1..K:                                   rendering cycles (paper: 3)
        crop the observed patch around T_k, render the object at T_k in that crop
        start the field estimator on this view
        T_delta = I
        for t = 1..N:                                     recurrent iterations (paper: 4)
            C_t, w_t = field(T_delta)                     the field (rectified by T_delta) and its weights
            T_delta  = LM(C_t, w_t, X_ref)                Eq. 4-6
            keep the previous T_delta where the solve failed or is not sane
        T_{k+1} = T_delta @ T_k

The loop never builds a renderer nor reads files: the objects and the renderer are passed in.
"""

from __future__ import annotations

import enum
import inspect

import torch
from torch import Tensor, nn

from rnnpose.geometry import Camera, Pose
from rnnpose.geometry.crops import crop_image, zoom_in_windows
from rnnpose.objects.batch import ObjectBatch
from rnnpose.render.base import Renderer
from rnnpose.solver.damping import Damping
from rnnpose.solver.lm import solve

from .encoder import STRIDE  # crop sides are multiples of the 1/8 feature grid
from .field import FieldEstimator
from .outputs import CycleOutput, IterationOutput, RefinerOutput
from .record import recorded

MIN_DEPTH = 0.05  # metres: a pose estimate must keep the object's origin in front of this plane


class GradientMode(str, enum.Enum):
    """How gradients pass between the iterations of a cycle (cycles are always cut: a render has none)."""

    PER_ITERATION = "per_iteration"  # each LM starts from the previous estimate, detached (the paper's code)
    THROUGH_CYCLE = "through_cycle"  # the LM starts from the previous estimate with its gradient


@recorded
class RefinementLoop(nn.Module):
    """Render, estimate a field, solve, repeat.

    Args:
        field: the field estimator (`RecurrentField` for RNNPose, `OracleField`, `DISField`).
        num_cycles, num_iterations: rendering cycles K and recurrent iterations N per cycle.
        crop_size: S, side of the zoom-in crop (a multiple of 8); crop_padding: its padding.
        lm_steps, lm_damping: LM steps per iteration and their damping (see `Damping.parse`). The
            default is the public code's solver, one step of `100 I + 1e-4 diag(H)` an iteration, with
            the `I` term scaled to the crop's size and solver points (`scaled`: the same at the paper's
            crops, as strong against the data at smaller ones); before, `lm_steps=2 lm_damping=100` (a
            fixed `100 I`: about 110 times stronger against the data at 96 px crops than at the paper's).
            The adaptive schedule wastes the first steps of every restart on rejected overshoots.
        solver_stride: the LM uses every `solver_stride`-th pixel in each direction.
        gradient_mode: how gradients cross iterations (`GradientMode`).
        eval_cycles, eval_iterations: K and N in evaluation mode (`.eval()`), where they differ from
            training's (None: the same); e.g. train on 1 cycle, refine with 2.
    """

    def __init__(
        self,
        *,
        field: FieldEstimator,
        num_cycles: int = 3,
        num_iterations: int = 4,
        crop_size: int = 240,
        crop_padding: float = 0.15,
        lm_steps: int = 1,
        lm_damping: Damping | str | float | None = "scaled",
        solver_stride: int = 1,
        gradient_mode: GradientMode | str = GradientMode.PER_ITERATION,
        eval_cycles: int | None = None,
        eval_iterations: int | None = None,
    ) -> None:
        super().__init__()
        for name, value in dict(num_cycles=num_cycles, num_iterations=num_iterations, eval_cycles=eval_cycles,
                                eval_iterations=eval_iterations).items():
            if value is not None and value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if crop_size <= 0 or crop_size % STRIDE:
            raise ValueError(f"crop_size must be a positive multiple of {STRIDE}, got {crop_size}")
        if solver_stride < 1:
            raise ValueError(f"solver_stride must be >= 1, got {solver_stride}")
        self.field = field
        self.num_cycles, self.num_iterations = num_cycles, num_iterations
        self.crop_size, self.crop_padding = crop_size, crop_padding
        self.lm_steps, self.lm_damping = lm_steps, Damping.parse(lm_damping)
        self.solver_stride = solver_stride
        self.gradient_mode = GradientMode(gradient_mode)
        self.eval_cycles, self.eval_iterations = eval_cycles, eval_iterations

    def with_field(self, field: FieldEstimator) -> "RefinementLoop":
        """The same loop (crops, cycles, solver: every constructor argument) around another field
        estimator, e.g. the classical baseline of a trained network: `loop.with_field(DISField())`."""
        names = [name for name in inspect.signature(RefinementLoop).parameters if name != "field"]
        return RefinementLoop(field=field, **{name: getattr(self, name) for name in names}).train(self.training)

    @property
    def cycles_and_iterations(self) -> tuple[int, int]:
        """(K, N) of the current mode: training's, or in evaluation mode `eval_cycles` / `eval_iterations`."""
        if self.training:
            return self.num_cycles, self.num_iterations
        return self.eval_cycles or self.num_cycles, self.eval_iterations or self.num_iterations

    def forward(
        self,
        image: Tensor,
        K: Tensor,
        T_init: Tensor | Pose,
        objects: ObjectBatch,
        renderer: Renderer,
        *,
        T_gt: Tensor | Pose | None = None,
        features=None,
    ) -> RefinerOutput:
        """Refine `T_init`.

        Args:
            image: `B x 3 x P x P` observed patch in [0, 1]; K: `B x 3 x 3` its intrinsics.
            T_init: `B x 4 x 4` (or a Pose) initial model-to-camera pose.
            objects: the B objects (`ObjectRegistry.batch`), on the image's device.
            renderer: renders the reference images (not differentiable).
            T_gt: the true poses, for field estimators that use them (the oracle) and only for them.
            features: `field.encode_objects(objects)`, when computed beforehand (once per object).
        """
        B, _, P, P2 = image.shape
        assert P == P2 and K.shape == (B, 3, 3) and len(objects) == B, "image B x 3 x P x P, K B x 3 x 3, B objects"
        device, dtype = image.device, image.dtype
        T_k = (T_init if isinstance(T_init, Pose) else Pose.from_4x4(T_init)).to(device=device, dtype=dtype)
        if self.field.uses_ground_truth:
            if T_gt is None:
                raise ValueError(f"{type(self.field).__name__} needs T_gt (the true poses)")
            T_gt = (T_gt if isinstance(T_gt, Pose) else Pose.from_4x4(T_gt)).to(device=device, dtype=dtype)
        if features is None:
            features = self.field.encode_objects(objects)
        patch_camera = Camera.from_K(K, (P, P))
        usable = torch.ones(B, dtype=torch.bool, device=device)
        num_cycles, num_iterations = self.cycles_and_iterations

        cycles = []
        for _ in range(num_cycles):
            cycle, usable_k = self.reference_view(image, patch_camera, T_k, objects, renderer)
            usable = usable & usable_k
            # the oracle aims at the symmetric twin of the true pose nearest the current estimate
            target = objects.nearest_twin(T_gt, T_k) if self.field.uses_ground_truth else None
            fields = self.field.begin(cycle, objects, features, target)
            cycle.desc_image, cycle.desc_model = fields.desc_image, fields.desc_model
            T_delta = Pose.identity((B,), dtype=dtype, device=device)
            for _ in range(num_iterations):
                field = fields(T_delta)
                T_delta, iteration = self.solve(cycle, field, T_delta)
                cycle.iterations.append(iteration)
            cycles.append(cycle)
            T_k = cycle.iterations[-1].T_m2c.detach()  # re-render at the new estimate; no gradient across cycles
        return RefinerOutput(cycles=cycles, T_final=cycles[-1].iterations[-1].T_m2c, usable=usable)

    def reference_view(self, image: Tensor, patch_camera: Camera, T_ref: Pose, objects: ObjectBatch,
                       renderer: Renderer) -> tuple[CycleOutput, Tensor]:
        """The zoom-in crop around `T_ref` and the object rendered there; `usable` B bool (a
        sample with a non-finite pose or no model point in front of the camera is not: it gets
        an empty render, so its solves fail)."""
        S = self.crop_size
        box, usable = zoom_in_windows(T_ref, patch_camera, objects.points, padding=self.crop_padding)
        obs, camera = crop_image(image, patch_camera, box, S)
        behind = torch.eye(4, dtype=image.dtype, device=image.device)
        behind[2, 3] = -1.0  # renders nothing
        T_render = torch.where(usable[:, None, None], T_ref.matrix(), behind)
        render = renderer.render(list(objects.models), T_render, camera.K, (S, S))
        depth = render.depth.to(image)
        X_ref, valid = camera.unproject_depth(depth)  # B x S x S x 3, B x S x S
        view = CycleOutput(T_ref=T_ref, box=box, camera=camera, image=obs, render_rgb=render.rgb.to(image),
                           render_depth=depth, render_mask=valid & render.mask.to(image.device), points_ref=X_ref,
                           stride=self.solver_stride)
        return view, usable

    def solve(self, view: CycleOutput, field, T_delta: Pose) -> tuple[Pose, IterationOutput]:
        """One iteration's LM solve from `T_delta` on the object's pixels, with the sanity check of its result."""
        mask = view.solver_mask
        weights = mask.to(field.targets.dtype) if field.weights is None else field.weights
        T_start = T_delta.detach() if self.gradient_mode is GradientMode.PER_ITERATION else T_delta
        idx = view.solver_index  # B x M: the foreground of the solver's grid (the rest has weight 0)

        def fg(x: Tensor) -> Tensor:  # B x h x w (x C) -> B x M (x C)
            x = x.flatten(1, 2)
            return torch.gather(x, 1, idx if x.dim() == 2 else idx[..., None].expand(-1, -1, x.shape[-1]))

        T_new, info = solve(fg(field.targets), fg(view.solver_points), fg(weights), view.camera, T_init=T_start,
                            num_steps=self.lm_steps, damping=self.lm_damping, mask=fg(mask))
        # A solve that throws the object behind the camera, or farther than its own distance
        # (a wild field), keeps the previous pose and is reported as failed.
        T_ref = view.T_ref
        moved = T_new @ T_ref
        sane = ((moved.t[..., 2] > MIN_DEPTH) & torch.isfinite(moved.data).all(-1)
                & ((moved.t - T_ref.t).norm(dim=-1) <= T_ref.t.norm(dim=-1)))
        T_new = Pose(torch.where(sane[..., None], T_new.data, T_start.data))
        failed = info.failed | ~sane
        return T_new, IterationOutput(T_m2c=T_new @ T_ref, T_delta=T_new, flow=field.flow, weights=weights,
                                      failed=failed, solver=info)
