"""`rnnpose.Refiner`: refine the poses of a coarse estimator, from Python.

    import rnnpose
    refiner = rnnpose.Refiner.from_checkpoint("best.ckpt")          # or Refiner.classical()
    refiner.add_object("duck", "obj_000009.ply", units="mm")         # features cached once
    result = refiner.refine(rgb, K, T_init, "duck")                   # a full H x W x 3 frame
    result.T_m2c, result.failed, result.reason, result.trajectory, result.overlay(rgb)

Poses in and out are 4 x 4 model-to-camera matrices in metres (OpenCV camera frame). The
refiner cuts the observed patch around the initial pose itself, with the patch settings the
network was trained with (read from the checkpoint). `rnnpose.evaluate`, `rnnpose.refine` and
the checkpoint evaluation during training call the same object (`refine_patches`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
import trimesh
from torch import Tensor

from rnnpose.checkpoint import CheckpointError, load_checkpoint, trained_network
from rnnpose.geometry import Camera, Pose, checked_K
from rnnpose.geometry.crops import PATCH_PADDING, PATCH_SIZE, observed_patch
from rnnpose.initial_view import initial_view, small_view_note, view_problem
from rnnpose.models.classical_flow import DISField
from rnnpose.models.loop import RefinementLoop
from rnnpose.models.oracle_field import OracleField
from rnnpose.models.outputs import RefinerOutput
from rnnpose.models.recurrent_field import ObjectFeatures
from rnnpose.objects.batch import ObjectBatch
from rnnpose.objects.io import PLAUSIBLE_DIAMETER_M, PLAUSIBLE_DISTANCE_M, Units, load_mesh
from rnnpose.objects.model import DEFAULT_NUM_POINTS, ObjectModel
from rnnpose.objects.registry import ObjectRegistry
from rnnpose.render.base import Renderer
from rnnpose.scoring.acceptance import accept_refinements
from rnnpose.scoring.base import PoseScorer

log = logging.getLogger(__name__)

# The baselines, by name: the field estimator each puts in a loop (None: the identity refiner, no loop).
BASELINES: dict[str, type | None] = {"identity": None, "classical": DISField, "oracle": OracleField}


def check_baselines(names: Sequence[str], setting: str | None = None) -> tuple[str, ...]:
    """`names` as a tuple, where each is one of `BASELINES`; else ValueError naming the unknown ones
    (and `setting`, the argument or config key they came from)."""
    unknown = [name for name in dict.fromkeys(names) if name not in BASELINES]
    if unknown:
        where = f"{setting}: " if setting else ""
        raise ValueError(f"{where}unknown baseline{'s' * (len(unknown) > 1)} {', '.join(map(repr, unknown))}; "
                         f"choose from {', '.join(BASELINES)}")
    return tuple(names)


REFINER_SETTINGS = ("patch_size", "patch_padding", "renderer", "name", "scorer")  # a Refiner's, not its loop's


@dataclass
class PatchRefinement:
    """A batch refined from its observed patches (what the evaluation reads).

    T_m2c: `B x 4 x 4` refined poses (the initial pose where `failed`); failed: `B` bool, no
    usable estimate; trajectory: `B x (K N) x 4 x 4` the estimate after every iteration (none for
    the identity refiner); output: the loop's full `RefinerOutput` (no cycle for the identity).
    With a scorer (`rnnpose.scoring.acceptance`): `accepted B` bool, whether `T_m2c` is the refined
    pose (else exactly `T_init`), `score_init B` and `score B` (of `T_m2c`); None without one.
    """

    T_m2c: Tensor
    failed: Tensor
    trajectory: Tensor
    output: RefinerOutput
    accepted: Tensor | None = None
    score_init: Tensor | None = None
    score: Tensor | None = None

    def reasons(self) -> list[str | None]:
        """Why each sample failed (None where it did not)."""
        reasons: list[str | None] = [None] * len(self.failed)
        out = self.output
        rendered = out.cycles[0].render_mask.flatten(1).any(1) if out.cycles else out.usable
        finite = torch.isfinite(out.T_final.data).all(-1)
        for b in self.failed.nonzero()[:, 0].tolist():
            if not bool(out.usable[b]):
                reasons[b] = "the pose could not be cropped (not finite, or the object behind the camera)"
            elif not bool(rendered[b]):
                reasons[b] = "the object is not in view at the initial pose (empty render)"
            elif not bool(finite[b]):
                reasons[b] = "the refined pose is not finite"
            else:
                reasons[b] = "every solve failed (too few weighted pixels, or the field moved the object off)"
        return reasons


@dataclass
class RefineResult:
    """The refinement of one object in one full frame.

    T_m2c: `4 x 4` float64 refined pose (metres; the initial pose where `failed`); failed: the
    refinement gave no usable estimate, and `reason` says why (None where it did not fail);
    trajectory: `(K N) x 4 x 4` the estimate after every iteration (`0 x 4 x 4` where the object
    could not be seen at the initial pose, `rnnpose.initial_view`); T_init, K, label: what was
    refined. With a scorer: `accepted`, whether `T_m2c` is the refined pose (else exactly
    `T_init`), and `score`, the scorer's value of `T_m2c` (None without).
    """

    T_m2c: np.ndarray
    failed: bool
    trajectory: np.ndarray
    T_init: np.ndarray
    K: np.ndarray
    label: str
    object: ObjectModel = field(repr=False)
    accepted: bool | None = None
    score: float | None = None
    reason: str | None = None

    def overlay(self, rgb: np.ndarray | Tensor, T_gt: np.ndarray | Tensor | None = None) -> np.ndarray:
        """The frame with the object's 3D box at the initial (white), refined (red) and, if given,
        true (blue) pose, as the paper's figures draw them: `H x W x 3` uint8."""
        from rnnpose.visualize import draw_poses

        poses = {"init": self.T_init, "pred": self.T_m2c}
        if T_gt is not None:
            poses["gt"] = np.asarray(T_gt, dtype=np.float64)
        return draw_poses(as_uint8_frame(rgb), self.K, self.object.points.numpy(), poses)


class Refiner:
    """A refinement loop with its renderer, objects and patch settings.

    Args:
        loop: the refinement loop (its field estimator makes it learned, oracle or classical);
            None: the identity refiner (returns the initial poses, through the same types).
        renderer: renders the reference images; default a `PyrenderRenderer` (EGL, headless).
        patch_size, patch_padding: the observed patch cut around the initial pose.
        device: where the loop runs.
        name: what evaluations call this refiner (default from the field estimator: `BASELINES`'
            names, else "learned").
        scorer: a `rnnpose.scoring.PoseScorer`: a refined pose is returned only where it scores
            above the initial pose by the scorer's margin (`rnnpose.scoring.acceptance`).

    A refinement runs the loop in evaluation mode and leaves it in the mode it found it (a
    network that is being trained stays in training mode).
    """

    def __init__(self, loop: RefinementLoop | None = None, *, renderer: Renderer | None = None,
                 patch_size: int = PATCH_SIZE, patch_padding: float = PATCH_PADDING,
                 device: str | torch.device = "cpu", name: str | None = None,
                 scorer: PoseScorer | None = None) -> None:
        self.device = torch.device(device)
        self.loop = None if loop is None else loop.to(self.device)
        self._renderer = renderer
        self.patch_size, self.patch_padding = int(patch_size), float(patch_padding)
        self.name = name or _default_name(loop)
        self.scorer = scorer
        self.checkpoint: Path | None = None  # the checkpoint the network was read from (from_checkpoint)
        self._objects: list[ObjectModel] = []
        self._registry: ObjectRegistry | None = None
        self._features: dict[bytes, ObjectFeatures] = {}

    @property
    def uses_ground_truth(self) -> bool:
        """Whether a refinement needs the true poses (`T_gt`): the oracle's."""
        return self.loop is not None and self.loop.field.uses_ground_truth

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", *,
                        patch_size: int | None = None, patch_padding: float | None = None,
                        renderer: Renderer | None = None, scorer: PoseScorer | None = None) -> "Refiner":
        """The network of a `rnnpose.train` checkpoint (or of its exported weights), built from the
        constructor settings it holds (`rnnpose.checkpoint.trained_network`), with the patch settings
        it was trained with (`patch_size`, `patch_padding` override them)."""
        checkpoint = load_checkpoint(path)
        try:
            loop = trained_network(checkpoint)
        except CheckpointError as err:
            raise CheckpointError(f"{path}: {err}") from None
        saved = trained_patch(checkpoint)
        refiner = cls(loop.eval(), renderer=renderer, device=device, scorer=scorer,
                      patch_size=saved[0] if patch_size is None else patch_size,
                      patch_padding=saved[1] if patch_padding is None else patch_padding)
        refiner.checkpoint = Path(path)
        return refiner

    @classmethod
    def classical(cls, device: str | torch.device = "cpu", preset: str = "medium", **settings) -> "Refiner":
        """OpenCV DIS optical flow with the same loop and solver (no learned parts). `settings`:
        `RefinementLoop`'s (the paper's loop by default) and `Refiner`'s."""
        return cls._around(DISField(preset), device, settings)

    @classmethod
    def oracle(cls, device: str | torch.device = "cpu", **settings) -> "Refiner":
        """The ground-truth field with the same loop and solver: it needs `T_gt` at every call."""
        return cls._around(OracleField(), device, settings)

    @classmethod
    def identity(cls, device: str | torch.device = "cpu", **settings) -> "Refiner":
        """The initial poses, unchanged: the floor every refiner must beat. `settings`: `Refiner`'s."""
        return cls(None, device=device, **settings)

    @classmethod
    def baseline(cls, name: str, like: RefinementLoop, **settings) -> "Refiner":
        """The baseline `name` (one of `BASELINES`) with the crops, cycles and solver of `like`
        (`like.with_field`): what a trained network is compared with. `settings`: `Refiner`'s."""
        check_baselines([name])
        field_estimator = BASELINES[name]
        return cls(None if field_estimator is None else like.with_field(field_estimator()), **settings)

    @classmethod
    def _around(cls, field_estimator, device, settings: dict) -> "Refiner":
        own = {k: settings.pop(k) for k in REFINER_SETTINGS if k in settings}
        return cls(RefinementLoop(field=field_estimator, **settings), device=device, **own)

    # --- objects --------------------------------------------------------------------------
    def add_object(self, label: str, mesh: str | Path | trimesh.Trimesh | ObjectModel, units: str | None = None, *,
                   num_points: int = DEFAULT_NUM_POINTS, symmetries: np.ndarray | Tensor | None = None,
                   symmetric: bool | None = None) -> ObjectModel:
        """Register an object under `label`: a mesh file (PLY, OBJ, GLB) or mesh whose coordinates
        are in `units` ("m", "cm" or "mm"; BOP models are "mm"), or an `ObjectModel` (metres).
        Its features are computed on its first refinement and kept."""
        if not isinstance(mesh, ObjectModel) and units is None:
            raise ValueError(f"add_object({label!r}, ...): give the mesh's units, 'm', 'cm' or 'mm' (BOP models: 'mm')")
        if isinstance(mesh, ObjectModel) and units is not None:
            raise ValueError(f"add_object({label!r}, ObjectModel, units={units!r}): an ObjectModel is in metres "
                             "already, units= would be ignored; drop it (or give the mesh file)")
        if isinstance(mesh, ObjectModel):
            model = mesh if mesh.name == label else ObjectModel(label, mesh.mesh, mesh.points, mesh.diameter,
                                                               mesh.symmetric, mesh.symmetries, mesh.eval_points)
        else:
            if not isinstance(mesh, trimesh.Trimesh):
                mesh = load_mesh(mesh, units=units)
            else:
                mesh = mesh.copy()
                mesh.apply_scale(Units(units).metres)
            model = ObjectModel.from_mesh(label, mesh, num_points=num_points, symmetries=symmetries,
                                          symmetric=symmetric)
        if self._objects and model.num_points != self._objects[0].num_points:
            raise ValueError(f"{label}: {model.num_points} surface points, the refiner's objects have "
                             f"{self._objects[0].num_points}")
        self._objects = [o for o in self._objects if o.name != label] + [model]
        self._registry = None
        return model

    def use_objects(self, registry: ObjectRegistry) -> "Refiner":
        """Refine the objects of `registry` (e.g. a DataModule's), indexed as it indexes them."""
        self._objects, self._registry = list(registry), registry
        return self

    @property
    def objects(self) -> ObjectRegistry:
        if self._registry is None:
            if not self._objects:
                raise ValueError("the refiner has no objects: call add_object(label, mesh, units) first")
            self._registry = ObjectRegistry(self._objects)
        return self._registry

    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            from rnnpose.render.pyrender_backend import PyrenderRenderer

            self._renderer = PyrenderRenderer()
        return self._renderer

    def clear_cache(self) -> None:
        """Forget the objects' features (call it when the network's weights change)."""
        self._features.clear()

    # --- refinement -----------------------------------------------------------------------
    def refine(self, rgb: np.ndarray | Tensor, K: np.ndarray | Tensor, T_init: np.ndarray | Tensor, label: str, *,
               T_gt: np.ndarray | Tensor | None = None) -> RefineResult:
        """Refine `T_init` (4 x 4, metres) of object `label` in the full frame `rgb` (`H x W x 3`,
        uint8 or float in [0, 1], numpy or torch) with intrinsics `K` (3 x 3). `T_gt`: the true
        pose, needed by the oracle only."""
        return self.refine_batch([rgb], [K], [T_init], [label], T_gts=None if T_gt is None else [T_gt])[0]

    def refine_batch(self, images: Sequence, Ks: Sequence, T_inits: Sequence, labels: Sequence[str], *,
                     T_gts: Sequence | None = None) -> list[RefineResult]:
        """`refine` of several objects (in one frame or several) at once, as one batch. An object that
        cannot be seen at its initial pose (`rnnpose.initial_view`) is not refined: its result is a
        failure with the reason, and the others are refined without it."""
        if not (len(images) == len(Ks) == len(T_inits) == len(labels)) or not labels:
            raise ValueError(f"refine_batch needs as many images, Ks, T_inits and labels (got {len(images)}, "
                             f"{len(Ks)}, {len(T_inits)}, {len(labels)})")
        objects = self.objects
        obj_index = torch.tensor([objects.index(label) for label in labels])
        T0 = torch.stack([_pose_matrix(T, f"T_init of {label}") for T, label in zip(T_inits, labels)])
        Ks = [checked_K(K, f"K of {label}") for K, label in zip(Ks, labels)]
        frames = [as_uint8_frame(rgb) for rgb in images]
        problems: list[str | None] = []
        patches, patch_K = [], []
        for frame, K, T, i in zip(frames, Ks, T0, obj_index.tolist()):
            model = objects[i]
            image = torch.tensor(frame).permute(2, 0, 1)[None].double() / 255.0
            camera = Camera.from_K(torch.as_tensor(np.asarray(K), dtype=torch.float64)[None], image.shape[-1:-3:-1])
            try:  # a pose no crop can be cut around is an input error, not a failure
                patch, patch_camera, _ = observed_patch(image, camera, Pose.from_4x4(T[None]),
                                                        model.points.double()[None], self.patch_size,
                                                        self.patch_padding)
            except ValueError as err:
                raise ValueError(f"{model.name} at T_init: {err}{units_hint(model, T)}") from None
            view = initial_view(model, T, K, (frame.shape[1], frame.shape[0]))
            problems.append(view_problem(model, view, K))
            if problems[-1] is not None:
                continue
            if (note := small_view_note(model, view)) is not None:
                log.warning("%s", note)
            patches.append(patch[0].float().clamp(0, 1))
            patch_K.append(patch_camera.K[0].float())
        seen = [b for b, problem in enumerate(problems) if problem is None]
        results: list[RefineResult | None] = [None] * len(labels)
        if seen:
            T_gt = None if T_gts is None else torch.stack([_pose_matrix(T_gts[b], "T_gt", check_rotation=False)
                                                           for b in seen]).float()
            out = self.refine_patches(torch.stack(patches), torch.stack(patch_K), T0[seen].float(), obj_index[seen],
                                      T_gt=T_gt)
            T_m2c = out.T_m2c.double().cpu()
            if out.accepted is not None:  # a rejected refinement returns the initial pose exactly (float64)
                T_m2c = torch.where(out.accepted.cpu()[:, None, None], T_m2c, T0[seen])
            reasons = out.reasons()
            for j, b in enumerate(seen):
                results[b] = RefineResult(
                    T_m2c=T_m2c[j].numpy(), failed=bool(out.failed[j]),
                    trajectory=out.trajectory[j].double().cpu().numpy(), T_init=T0[b].numpy(), K=Ks[b], label=labels[b],
                    object=objects[int(obj_index[b])], accepted=None if out.accepted is None else bool(out.accepted[j]),
                    score=None if out.score is None else float(out.score[j]), reason=reasons[j])
        for b, problem in enumerate(problems):
            if problem is not None:  # returned with its reason (the callers log it)
                results[b] = RefineResult(T_m2c=T0[b].numpy(), failed=True, trajectory=np.zeros((0, 4, 4)),
                                          T_init=T0[b].numpy(), K=Ks[b],
                                          label=labels[b], object=objects[int(obj_index[b])], reason=problem)
        return results

    @torch.no_grad()
    def refine_patches(self, image: Tensor, K: Tensor, T_init: Tensor, obj_index: Tensor,
                       T_gt: Tensor | None = None) -> PatchRefinement:
        """Refine a batch of observed patches (`B x 3 x P x P`, their `K B x 3 x 3`), the samples
        the DataModules yield; `obj_index` into `objects`. A failed sample keeps its initial pose;
        with a scorer, so does a rejected one (`PatchRefinement.accepted`)."""
        if self.uses_ground_truth and T_gt is None:
            raise ValueError(f"the {self.name} refiner needs the true poses (T_gt)")
        refined = self._refine_patches(image, K, T_init, obj_index, T_gt)
        if self.scorer is None:
            return refined
        return accept_refinements(self.scorer, refined, image, K, T_init.to(refined.T_m2c),
                                  [self.objects[int(i)] for i in obj_index])

    def _refine_patches(self, image: Tensor, K: Tensor, T_init: Tensor, obj_index: Tensor,
                        T_gt: Tensor | None) -> PatchRefinement:
        device = self.device
        image, K, T_init = image.to(device), K.to(device), T_init.to(device)
        output = self._run(image, K, T_init, obj_index, None if T_gt is None else T_gt.to(device))
        failed = output.failed
        T_final = torch.where(failed[:, None, None], T_init, output.T_final.matrix())
        return PatchRefinement(T_final, failed, output.trajectory, output)

    def _run(self, image: Tensor, K: Tensor, T_init: Tensor, obj_index: Tensor, T_gt: Tensor | None) -> RefinerOutput:
        """The loop's output in evaluation mode; every module of the loop gets its own mode back."""
        if self.loop is None:
            return RefinerOutput.unrefined(Pose.from_4x4(T_init))
        objects = self.objects.batch(obj_index).to(self.device)
        modes = [(module, module.training) for module in self.loop.modules()]
        self.loop.eval()
        try:
            return self.loop(image, K, T_init, objects, self.renderer, T_gt=T_gt,
                             features=self._object_features(objects))
        finally:
            for module, training in modes:
                module.training = training

    def _object_features(self, objects: ObjectBatch) -> Any:
        """The field estimator's per-object features, computed once per object."""
        missing = [i for i, key in enumerate(objects.keys) if key not in self._features]
        if missing:
            first = {}
            for i in missing:  # one sample per distinct object
                first.setdefault(objects.keys[i], i)
            rows = list(first.values())
            computed = self.loop.field.encode_objects(ObjectBatch.of([objects.models[i] for i in rows]).to(
                objects.device, objects.points.dtype))
            if computed is None:
                return None
            for j, i in enumerate(rows):
                self._features[objects.keys[i]] = computed.select([j])
        if not self._features:
            return None
        return ObjectFeatures.cat([self._features[key] for key in objects.keys])


def trained_patch(checkpoint: dict) -> tuple[int, float]:
    """(patch_size, patch_padding) a checkpoint's network was trained with: its hyperparameters
    (`RNNPoseModule`'s), the defaults where the module was given none."""
    hparams = checkpoint.get("hyper_parameters") or {}
    size, padding = hparams.get("patch_size"), hparams.get("patch_padding")
    return int(PATCH_SIZE if size is None else size), float(PATCH_PADDING if padding is None else padding)


def units_hint(model: ObjectModel, T_init: Tensor) -> str:
    """What looks wrong with the units of an object and its pose where a crop fails ("" if nothing)."""
    hints = []
    low, high = PLAUSIBLE_DIAMETER_M
    if not low <= model.diameter <= high:
        hints.append(f"the object is {model.diameter * 1e3:.3g} mm across (expected {low * 1e3:g} mm to {high:g} m): "
                     "are its mesh's units the ones given to add_object (units=)?")
    distance, (near, far) = float(T_init[:3, 3].norm()), PLAUSIBLE_DISTANCE_M
    if not near <= distance <= far:
        hints.append(f"T_init is {distance:.3g} m from the camera (expected {near:g} to {far:g} m): poses are in "
                     "metres; is its translation in millimetres?")
    return "".join(f"; {hint}" for hint in hints)


def as_uint8_frame(rgb: np.ndarray | Tensor) -> np.ndarray:
    """An `H x W x 3` frame (uint8, or float in [0, 1]; numpy or torch) as uint8 numpy."""
    frame = rgb.detach().cpu().numpy() if isinstance(rgb, Tensor) else np.asarray(rgb)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"expected an H x W x 3 RGB frame, got shape {frame.shape}")
    if frame.dtype != np.uint8:
        if not np.isfinite(frame).all():
            raise ValueError("the frame has non-finite values")
        if frame.min() < -FRAME_ATOL or frame.max() > 1 + FRAME_ATOL:
            raise ValueError(f"a float frame must be in [0, 1], this one spans [{frame.min():.4g}, {frame.max():.4g}] "
                             "(a frame in [0, 255]: pass it as uint8, or divide it by 255)")
        frame = (np.clip(frame, 0, 1) * 255).round().astype(np.uint8)
    return np.ascontiguousarray(frame)


FRAME_ATOL = 1e-3  # a float frame's excursion beyond [0, 1] that is rounding, not another range
ROTATION_ATOL = 1e-3  # orthonormality accepted in input poses (BOP ground truth holds to ~3e-4)


def _pose_matrix(T, what: str, check_rotation: bool = True) -> Tensor:
    """A checked 4 x 4 pose (finite; a rotation block orthonormal to ROTATION_ATOL) as a float64 tensor."""
    T = torch.as_tensor(np.asarray(T, dtype=np.float64))
    if T.shape != (4, 4):
        raise ValueError(f"{what} must be a 4 x 4 matrix, got shape {tuple(T.shape)}")
    if not check_rotation:
        if not torch.isfinite(T).all():
            raise ValueError(f"{what} is not finite")
        return T
    try:
        return Pose.from_4x4(T, validate=True, atol=ROTATION_ATOL).matrix()
    except ValueError as err:
        raise ValueError(f"{what}: {err}") from None


def _default_name(loop: RefinementLoop | None) -> str:
    field_estimator = None if loop is None else type(loop.field)
    return next((name for name, kind in BASELINES.items() if kind is field_estimator), "learned")
