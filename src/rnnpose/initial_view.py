"""Whether an object can be seen at its initial pose: the check every refinement of a full frame
passes first (`Refiner.refine_batch`, the BOP evaluation's samples).

At `T_init` the model's surface points are projected with the frame's camera. The refinement is a
failure, with its reason, where fewer than `MIN_ON_IMAGE` of them fall on the image (the object
is off the image: a pose for another image or camera, a K for another image size), or where
their bounding box is under `MIN_SIDE_PX` pixels (nothing to refine: most often a mesh in the
wrong units, a centimetre mesh read as millimetres is 10 x too small) or over `MAX_SIDE` times the
image's larger side (a mesh too large: millimetres read as centimetres). Between `MIN_SIDE_PX` and
`SMALL_SIDE_PX`, and above `LARGE_SIDE` of the image's larger side, the object is refined with a warning: a small
object (or a close-up) and a mesh in the wrong units cannot be told apart from the pose. On the 20
real frames of the LM-O sample the coarse estimates put at least 41 % of an object's points on the
image and make it 47 to 238 px across (of 640).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from rnnpose.geometry import Camera, Pose
from rnnpose.objects.model import ObjectModel

MIN_ON_IMAGE = 0.1  # of the model's surface points, projecting onto the image
MIN_SIDE_PX = 16.0  # the projected object's larger side: below it, a failure
SMALL_SIDE_PX = 30.0  # below it, refined with a warning
LARGE_SIDE, MAX_SIDE = 0.5, 4.0  # of the image's larger side: above them, a warning; a failure
# How much too small a mesh in the wrong units is.
UNIT_MISTAKES = ((10, "a mesh in centimetres read as millimetres"), (100, "a mesh in metres read as centimetres"),
                 (1000, "a mesh in metres read as millimetres"))


@dataclass(frozen=True)
class InitialView:
    """How the object falls on the image at its initial pose: `on_image`, the fraction of its
    points that are in front of the camera and project inside the `size` (w, h) image; `side_px`, the
    larger side of their bounding box; `centre`, its centre (pixels); `distance`, |t| (metres);
    `side_if_scaled`: `side_px` of the model scaled by each factor of `UNIT_MISTAKES` and by a tenth."""

    on_image: float
    side_px: float
    centre: tuple[float, float]
    distance: float
    size: tuple[int, int]
    side_if_scaled: dict[float, float]


def initial_view(model: ObjectModel, T_init: Tensor | np.ndarray, K: Tensor | np.ndarray,
                 size: tuple[int, int]) -> InitialView:
    """The `InitialView` of `model` at `T_init` (4 x 4, metres) in a `size` (w, h) image with `K`."""
    T = Pose.from_4x4(torch.as_tensor(np.asarray(T_init, dtype=np.float64)))
    camera = Camera.from_K(torch.as_tensor(np.asarray(K, dtype=np.float64)), size)

    def project(scale: float):
        p3d = T.transform(model.points.double() * scale)  # N x 3
        p2d, inside = camera.project(p3d)
        seen = p2d[p3d[:, 2] > camera.eps]
        lo, hi = (seen.amin(0), seen.amax(0)) if len(seen) else (torch.zeros(2), torch.zeros(2))
        return float(inside.double().mean()), float((hi - lo).max()), tuple(float(v) for v in (lo + hi) / 2)

    on_image, side, centre = project(1.0)
    scaled = {f: project(f)[1] for f in (0.1, *(f for f, _ in UNIT_MISTAKES))}
    return InitialView(on_image=on_image, side_px=side, centre=centre, distance=float(T.t.norm()),
                       size=(int(size[0]), int(size[1])), side_if_scaled=scaled)


def view_problem(model: ObjectModel, view: InitialView, K: Tensor | np.ndarray) -> str | None:
    """Why `model` cannot be refined from its `view`, None where it can."""
    w, h = view.size
    if view.on_image < MIN_ON_IMAGE:
        cx, cy = float(np.asarray(K)[0, 2]), float(np.asarray(K)[1, 2])
        if not (0 <= cx <= w and 0 <= cy <= h):
            hint = f"K's principal point ({cx:.4g}, {cy:.4g}) lies outside the image: is K this image's camera?"
        elif view.side_px > LARGE_SIDE * max(w, h):
            hint = f"it spans {view.side_px:.4g} px: {_too_large_question(view)}"
        else:
            hint = "is T_init a pose in this image, with this camera?"
        return (f"not on the image at T_init: {view.on_image:.0%} of {model.name}'s points project onto the "
                f"{w} x {h} image (needs {MIN_ON_IMAGE:.0%}; it is centred at ({view.centre[0]:.4g}, "
                f"{view.centre[1]:.4g}) px); {hint}")
    if view.side_px < MIN_SIDE_PX:
        return (f"too small to refine at T_init: {model.name} is {view.side_px:.3g} px across in the image (needs "
                f"{MIN_SIDE_PX:g} px), {model.diameter * 1e3:.3g} mm across at {view.distance:.3g} m: "
                f"{_units_question(view)}")
    if view.side_px > MAX_SIDE * max(w, h):
        return (f"too large to refine at T_init: {model.name} spans {view.side_px:.4g} px of the {w} x {h} image, "
                f"{model.diameter * 1e3:.4g} mm across at {view.distance:.3g} m: {_too_large_question(view)}")
    return None


def small_view_note(model: ObjectModel, view: InitialView) -> str | None:
    """A warning where `model` is refined but so small in the image that its units are in doubt."""
    if MIN_SIDE_PX <= view.side_px < SMALL_SIDE_PX:
        return (f"{model.name} is {view.side_px:.3g} px across at T_init ({model.diameter * 1e3:.3g} mm across at "
                f"{view.distance:.3g} m): refined, but an object this small in the image cannot be told from a mesh "
                f"in the wrong units: {_units_question(view)}")
    if view.side_px > LARGE_SIDE * max(view.size):
        return (f"{model.name} spans {view.side_px:.4g} px at T_init, over half the {view.size[0]} x {view.size[1]} "
                f"image ({model.diameter * 1e3:.4g} mm across at {view.distance:.3g} m): refined, but a close-up "
                f"cannot be told from a mesh in the wrong units: {_too_large_question(view)}")
    return None


UNITS_QUESTION = "Are the mesh's units the ones given (units= of add_object, or of rnnpose.refine)?"


def _units_question(view: InitialView) -> str:
    factor, mistake = next(((f, m) for f, m in UNIT_MISTAKES if view.side_if_scaled[f] >= SMALL_SIDE_PX),
                           UNIT_MISTAKES[-1])
    size = view.side_if_scaled[factor]
    return f"with {factor} x its size ({mistake}) it would be {size:.3g} px across. {UNITS_QUESTION}"


def _too_large_question(view: InitialView) -> str:
    return (f"with a tenth of its size (a mesh in millimetres read as centimetres) it would be "
            f"{view.side_if_scaled[0.1]:.3g} px across. {UNITS_QUESTION}")
