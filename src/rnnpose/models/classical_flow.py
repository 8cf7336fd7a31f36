"""A classical correspondence field: OpenCV's DIS dense optical flow (Kroeger et al., ECCV 2016).

`DISField` is the `classical` baseline of the refiner: the same crops, solver and rendering
cycles as RNNPose, with the flow from rendered to observed crop computed by DIS once per cycle
instead of by the recurrent network, every foreground pixel weighted equally.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import Tensor

from rnnpose.geometry import Pose
from rnnpose.objects.batch import ObjectBatch

from .field import Field, FieldEstimator, FixedField, ReferenceView
from .record import recorded

_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


def _gray(image: Tensor) -> np.ndarray:
    """`3 x H x W` in [0, 1] -> `H x W` uint8."""
    rgb = (image.detach().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8)
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


@torch.no_grad()
def dis_flow(reference: Tensor, observed: Tensor, preset: str = "medium") -> Tensor:
    """Flow from `reference` to `observed` (`B x 3 x H x W` in [0, 1]) -> `B x 2 x H x W` pixels.

    `flow(x)` points from reference pixel x to its match `x + flow(x)` in the observed image.
    Runs per sample on the CPU (a baseline, not part of the learned network).
    """
    if preset not in _PRESETS:
        raise ValueError(f"unknown DIS preset {preset!r}; choose from {sorted(_PRESETS)}")
    dis = cv2.DISOpticalFlow_create(_PRESETS[preset])
    flows = [dis.calc(_gray(ref), _gray(obs), None) for ref, obs in zip(reference, observed)]  # H x W x 2 each
    flow = torch.from_numpy(np.stack(flows)).permute(0, 3, 1, 2)  # B x 2 x H x W
    return flow.to(device=reference.device, dtype=reference.dtype)


@recorded
class DISField(FieldEstimator):
    """OpenCV DIS flow from the reference render to the observed crop (`preset`: ultrafast, fast, medium)."""

    def __init__(self, preset: str = "medium") -> None:
        super().__init__()
        if preset not in _PRESETS:
            raise ValueError(f"unknown DIS preset {preset!r}; choose from {sorted(_PRESETS)}")
        self.preset = preset

    def begin(self, view: ReferenceView, objects: ObjectBatch, features, T_target: Pose | None) -> FixedField:
        return FixedField(Field.of(view, dis_flow(view.render_rgb, view.image, self.preset)))
