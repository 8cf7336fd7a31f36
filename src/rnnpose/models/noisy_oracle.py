"""The oracle field with a known error added: how precise a field the loop needs (the precision budget).

Every rendering cycle, the ground-truth field `t = pi(T_gt T_ref^-1 X_ref) - x` on the rendered
foreground plus one of (`FieldError`, `size` in pixels of the crop):

- `noise`: independent Gaussian noise of standard deviation `size` per pixel and component;
- `smooth`: Gaussian noise of standard deviation `size` drawn on the 1/8 grid and bilinearly
  upsampled (errors correlated over a feature cell, as a convex-upsampled field's are);
- `radial`: a pure scale error, `size * (x - c) / R` (`c` the silhouette's centroid, `R` its
  equivalent radius `sqrt(area / pi)`): `size` pixels at the outline, outward, what a depth error
  of the rendered pose looks like;
- `radial_noise`: the same scale error with a size drawn per instance (and cycle) from a normal
  of standard deviation `size`: a field whose radial part is noise of that root mean square, as
  `rnnpose.diagnose` measures a learned field's (`radial_pred_rms_px`);
- `radial_noise_alone`: that radial noise in place of the true flow (a field that has learned
  no motion, only a radial part uncorrelated with the truth);
- `like_ours`: `0.12 t` plus independent noise that leaves a correlation of 0.25 with `t`: a
  field like the first iteration of the LM-O recipe's network (its slope on the held-out set
  was 0.12; `python -m rnnpose.diagnose` measures both).

Every foreground pixel weighs the same. The noise is seeded by `seed` and the cycle's order, so a
study is repeatable.
"""

from __future__ import annotations

import enum
import math

import torch
import torch.nn.functional as F

from rnnpose.geometry import Pose
from rnnpose.geometry.fields import ground_truth_flow, radial_unit_field
from rnnpose.objects.batch import ObjectBatch

from .encoder import STRIDE  # the feature grid of the learned field
from .field import Field, FixedField, ReferenceView
from .oracle_field import OracleField
from .record import recorded

LIKE_OURS_SLOPE, LIKE_OURS_CORRELATION = 0.12, 0.25


class FieldError(str, enum.Enum):
    NONE = "none"
    NOISE = "noise"
    SMOOTH = "smooth"
    RADIAL = "radial"
    RADIAL_NOISE = "radial_noise"
    RADIAL_NOISE_ALONE = "radial_noise_alone"
    LIKE_OURS = "like_ours"


@recorded
class NoisyOracleField(OracleField):
    """The ground-truth field plus a `FieldError` of `size` pixels (see the module doc)."""

    def __init__(self, error: FieldError | str = FieldError.NONE, size: float = 0.0, seed: int = 0) -> None:
        super().__init__()
        self.error, self.size = FieldError(error), float(size)
        self.generator = torch.Generator().manual_seed(seed)

    def begin(self, view: ReferenceView, objects: ObjectBatch, features, T_target: Pose | None) -> FixedField:
        if T_target is None:
            raise ValueError("the oracle field estimator needs the true pose (T_gt)")
        flow, _ = ground_truth_flow(view.render_depth, view.camera, view.T_ref, T_target)  # B x 2 x S x S
        mask = view.render_mask[:, None].to(flow)  # B x 1 x S x S
        return FixedField(Field.of(view, flow + self.added(flow, mask) * mask))

    def added(self, flow: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The error `B x 2 x S x S` added to the true flow (`mask`: `B x 1 x S x S` foreground)."""
        B, _, S, _ = flow.shape
        if self.error is FieldError.NONE:
            return torch.zeros_like(flow)
        if self.error is FieldError.NOISE:
            return self.size * self._normal(B, 2, S, S).to(flow)
        if self.error is FieldError.SMOOTH:
            coarse = self._normal(B, 2, S // STRIDE, S // STRIDE).to(flow)
            return self.size * F.interpolate(coarse, size=(S, S), mode="bilinear", align_corners=False)
        if self.error in (FieldError.RADIAL, FieldError.RADIAL_NOISE, FieldError.RADIAL_NOISE_ALONE):
            size = self.size if self.error is FieldError.RADIAL else self.size * self._normal(B, 1, 1, 1).to(flow)
            radial = size * radial_unit_field(mask, flow.dtype)
            return radial - flow if self.error is FieldError.RADIAL_NOISE_ALONE else radial
        # LIKE_OURS: corr(s t + n, t) = s std(t) / sqrt(s^2 var(t) + sigma^2) = rho
        count = (2 * mask.sum((1, 2, 3))).clamp_min(1)  # B: flow values on the foreground
        mean = (flow * mask).sum((1, 2, 3)) / count
        std = ((((flow - mean[:, None, None, None]) * mask) ** 2).sum((1, 2, 3)) / count).sqrt()
        rho = LIKE_OURS_CORRELATION
        sigma = LIKE_OURS_SLOPE * std * math.sqrt(1 / rho**2 - 1)  # B
        return (LIKE_OURS_SLOPE - 1) * flow + sigma[:, None, None, None] * self._normal(B, 2, S, S).to(flow)

    def _normal(self, *shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=self.generator)
