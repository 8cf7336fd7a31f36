"""Pose metrics of the paper (Sec. 4.1): ADD, ADD-S, ADD(-S) accuracy at k * diameter, AUC of
ADD(-S) and ADD-S over 0-10 cm (PoseCNN), rotation / translation errors, 5 deg 5 cm, 2D projection.

Poses are plain `B x 4 x 4` tensors (model to camera, metres). A missing estimate is an error
of `inf`: it is wrong under every threshold and counts in every denominator.
Naming: `add_s` is ADD(-S) (ADD-S for symmetric objects, ADD otherwise); `adds` is ADD-S always.
For objects with known symmetries the rotation and translation errors are measured to the
symmetric twin of the ground truth nearest the estimate (`ObjectBatch.nearest_twin`: every twin
is a correct pose).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from scipy.spatial import cKDTree
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from rnnpose.geometry import Pose
from rnnpose.objects.batch import ObjectBatch

THRESHOLDS = (0.02, 0.05, 0.1)  # fractions of the diameter (paper Tab. 1)
AUC_MAX_THRESHOLD = 0.1  # metres (PoseCNN)
_CDIST_ELEMENTS = 1 << 22  # distances per cdist chunk
ERROR_KEYS = ("add_s", "adds", "rot_err", "trans_err", "proj_err")  # per-sample errors of `pose_errors`


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply `T` (`B x 4 x 4`) to `points` (`N x 3` or `B x N x 3`): `B x N x 3`."""
    points = points.to(T.dtype)
    return points @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]


def add_error(T_pred: torch.Tensor, T_gt: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """ADD: mean distance of corresponding model points under both poses: `B` (metres)."""
    return (transform_points(T_pred, points) - transform_points(T_gt, points)).norm(dim=-1).mean(-1)


def adds_error(
    T_pred: torch.Tensor,
    T_gt: torch.Tensor,
    points: torch.Tensor,
    tree: cKDTree | None = None,
    method: str = "kdtree",
) -> torch.Tensor:
    """ADD-S: mean over GT-posed points of the distance to the closest predicted point: `B`.

    Distances are invariant to a rigid motion of both sets, so the GT points are moved into the
    predicted model frame (`T_pred^-1 @ T_gt`) and matched against the fixed model points:
    one KD-tree per object (`tree`, built on `points` if not given) serves every pose. This
    takes `T_pred` as rigid (a rotation in its 3 x 3 block), as pose estimates are.
    `method="cdist"` uses chunked exact `torch.cdist` instead (stays on the device).
    """
    if points.ndim != 2:
        raise ValueError(f"adds_error takes shared N x 3 points, got {tuple(points.shape)}")
    T_rel = torch.linalg.solve(T_pred.double(), T_gt.double())  # B x 4 x 4, gt model -> pred model
    queries = transform_points(T_rel, points.double())  # B x N x 3
    if method == "kdtree":
        model = points.detach().double().cpu().numpy()
        tree = cKDTree(model) if tree is None else tree
        dist, _ = tree.query(queries.detach().cpu().numpy().reshape(-1, 3))
        dist = torch.from_numpy(dist).reshape(queries.shape[:2])
        return dist.mean(-1).to(device=T_pred.device, dtype=T_pred.dtype)
    if method != "cdist":
        raise ValueError(f"unknown ADD-S method {method!r} (expected 'kdtree' or 'cdist')")
    model = points.double()
    chunk = max(1, _CDIST_ELEMENTS // max(1, queries.shape[0] * model.shape[0]))
    closest = [
        torch.cdist(q, model[None], compute_mode="donot_use_mm_for_euclid_dist").amin(-1)  # B x chunk
        for q in queries.split(chunk, dim=1)
    ]
    return torch.cat(closest, dim=1).mean(-1).to(T_pred.dtype)


def add_s_error(
    T_pred: torch.Tensor,
    T_gt: torch.Tensor,
    points: torch.Tensor,
    symmetric: bool | torch.Tensor,
    tree: cKDTree | None = None,
) -> torch.Tensor:
    """ADD(-S): ADD-S where `symmetric` (bool or `B` bool), ADD elsewhere: `B` (metres)."""
    symmetric = torch.as_tensor(symmetric, dtype=torch.bool, device=T_pred.device).expand(T_pred.shape[0])
    err = add_error(T_pred, T_gt, points)
    if symmetric.any():
        err = torch.where(symmetric, adds_error(T_pred, T_gt, points, tree=tree), err)
    return err


def rotation_error_deg(T_pred: torch.Tensor, T_gt: torch.Tensor) -> torch.Tensor:
    """Angle of `R_pred @ R_gt^T`: `B` degrees. atan2 keeps it accurate near 0 and 180 deg."""
    R = T_pred[:, :3, :3] @ T_gt[:, :3, :3].transpose(1, 2)
    cos = (R.diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2
    axis = torch.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    return torch.rad2deg(torch.atan2(axis.norm(dim=-1) / 2, cos))


def translation_error_cm(T_pred: torch.Tensor, T_gt: torch.Tensor) -> torch.Tensor:
    """Distance between the translations: `B` centimetres."""
    return (T_pred[:, :3, 3] - T_gt[:, :3, 3]).norm(dim=-1) * 100


def projection_error_px(
    T_pred: torch.Tensor, T_gt: torch.Tensor, points: torch.Tensor, K: torch.Tensor
) -> torch.Tensor:
    """Mean 2D distance of the projected model points under both poses: `B` pixels.

    A pose that puts a point at or behind the camera plane has no projection: error `inf`.
    """
    K = K.to(T_pred.dtype)
    p_pred, p_gt = transform_points(T_pred, points), transform_points(T_gt, points)  # B x N x 3
    in_front = (p_pred[..., 2] > 1e-6).all(-1) & (p_gt[..., 2] > 1e-6).all(-1)  # B

    def project(p: torch.Tensor) -> torch.Tensor:
        uvw = p @ K.transpose(1, 2)  # B x N x 3
        return uvw[..., :2] / uvw[..., 2:].clamp_min(1e-6)

    err = (project(p_pred) - project(p_gt)).norm(dim=-1).mean(-1)
    return torch.where(in_front, err, torch.full_like(err, float("inf")))


def accuracy_below(errors: torch.Tensor, thresholds: torch.Tensor | float) -> float:
    """Percentage of `errors` (`B`) strictly below `thresholds` (scalar or `B`)."""
    if errors.numel() == 0:
        return float("nan")
    return float((errors < thresholds).double().mean() * 100)


def auc_voc(errors: torch.Tensor, max_threshold: float = AUC_MAX_THRESHOLD) -> float:
    """Area under the accuracy-threshold curve for thresholds in [0, max_threshold], percent.

    The PoseCNN / YCB-Video toolbox integration (VOC-style average precision): errors above
    the threshold become inf, errors are sorted, the cumulative accuracy at each sorted error
    is held back to the previous error (a right-endpoint step) and the curve is closed at
    `max_threshold`. All-zero errors give 100, all-inf 0.
    """
    errors = errors.detach().double().cpu().flatten()
    n = errors.numel()
    if n == 0:
        return float("nan")
    errors = torch.where(errors > max_threshold, torch.full_like(errors, float("inf")), errors)
    errors, _ = errors.sort()
    accuracy = torch.arange(1, n + 1, dtype=torch.float64) / n
    finite = torch.isfinite(errors)
    if not finite.any():
        return 0.0
    rec, prec = errors[finite], accuracy[finite]
    mrec = torch.cat([rec.new_zeros(1), rec, rec.new_full((1,), max_threshold)])
    mpre = torch.cat([prec.new_zeros(1), prec, prec[-1:]])
    steps = torch.nonzero(mrec[1:] != mrec[:-1]).flatten() + 1
    return float(((mrec[steps] - mrec[steps - 1]) * mpre[steps]).sum() / max_threshold * 100)


def median(values: torch.Tensor) -> float:
    """Median (mean of the middle two for even counts); inf entries count as large values."""
    values = values.detach().double().cpu().flatten().sort().values
    n = values.numel()
    if n == 0:
        return float("nan")
    return float(values[(n - 1) // 2] / 2 + values[n // 2] / 2)


def pose_errors(
    objects: ObjectBatch,
    T_pred: torch.Tensor,
    T_gt: torch.Tensor,
    K: torch.Tensor | None = None,
    valid: torch.Tensor | None = None,
    trees: dict[bytes, cKDTree] | None = None,
) -> dict[str, torch.Tensor]:
    """Per-sample errors of a batch, float64 on the host: `add_s`, `adds` (metres), `rot_err`
    (degrees) and `trans_err` (cm) to the nearest symmetric twin, `proj_err` (pixels; NaN without K).

    Args:
        objects: the batch's objects; T_pred, T_gt: `B x 4 x 4`; K: `B x 3 x 3`;
        valid: `B` bool (False: missing estimate, all its errors are inf);
        trees: a cache of KD-trees of the evaluation points, keyed by object key (filled here).
    """
    B = T_pred.shape[0]
    if T_pred.shape != (B, 4, 4) or T_gt.shape != (B, 4, 4) or len(objects) != B:
        raise ValueError(f"expected B objects and poses B x 4 x 4, got {len(objects)} objects, "
                         f"{tuple(T_pred.shape)}, {tuple(T_gt.shape)}")
    trees = {} if trees is None else trees
    T_pred, T_gt = T_pred.detach().double().cpu(), T_gt.detach().double().cpu()
    valid = torch.ones(B, dtype=torch.bool) if valid is None else valid.detach().bool().cpu()
    # a missing estimate may hold any matrix: evaluate it at T_gt, then its errors become inf
    T_pred = torch.where(valid[:, None, None], T_pred, T_gt)
    errors = {name: torch.full((B,), float("nan"), dtype=torch.float64) for name in ERROR_KEYS}
    host = objects.to("cpu", torch.float64)
    for key in dict.fromkeys(objects.keys):
        sel = torch.tensor([k == key for k in objects.keys])
        model = objects.models[int(sel.nonzero()[0])]
        pts = model.eval_points.double()
        if key not in trees:
            trees[key] = cKDTree(pts.numpy())
        adds = adds_error(T_pred[sel], T_gt[sel], pts, tree=trees[key])
        errors["adds"][sel] = adds
        errors["add_s"][sel] = adds if model.symmetric else add_error(T_pred[sel], T_gt[sel], pts)
        if K is not None:
            errors["proj_err"][sel] = projection_error_px(T_pred[sel], T_gt[sel], pts, K.detach().cpu()[sel])
    T_twin = host.nearest_twin(Pose.from_4x4(T_gt), Pose.from_4x4(T_pred)).matrix()
    errors["rot_err"] = rotation_error_deg(T_pred, T_twin)
    errors["trans_err"] = translation_error_cm(T_pred, T_twin)
    for err in errors.values():
        err[~valid] = float("inf")
    return errors


class PoseErrorMetric(Metric):
    """Per-object pose errors accumulated over batches and DDP ranks; `compute()` gives the
    paper's per-object table and its mean over objects.

    Args:
        names: object names, indexed by `ObjectBatch.index`.
        diameters: `num_obj` diameters (metres).
        thresholds: diameter fractions for the ADD(-S) accuracies.
        auc_max_threshold: upper end of the AUC thresholds (metres).

    `compute()` returns `{"per_object": {name: {metric: value}}, "mean": {metric: value}}` over
    objects seen at least once; accuracies and AUCs are percentages, `count` is the number of
    samples (its mean entry is the total). Without K, `proj_2d_5px` is NaN.
    """

    full_state_update = False
    is_differentiable = False
    higher_is_better = None
    _STATES = ("obj_index",) + ERROR_KEYS

    def __init__(
        self,
        names: Sequence[str],
        diameters: Sequence[float] | torch.Tensor,
        thresholds: Sequence[float] = THRESHOLDS,
        auc_max_threshold: float = AUC_MAX_THRESHOLD,
        **kwargs,
    ):
        super().__init__(**kwargs)
        self.names = list(names)
        self.thresholds = tuple(float(k) for k in thresholds)
        self.auc_max_threshold = float(auc_max_threshold)
        self._diameters = torch.as_tensor(diameters, dtype=torch.float64).cpu()
        if len(self.names) != len(self._diameters):
            raise ValueError("names and diameters need one entry per object")
        self._trees: dict[bytes, cKDTree] = {}
        for state in self._STATES:
            self.add_state(state, default=[], dist_reduce_fx="cat")

    @classmethod
    def from_registry(cls, registry, **kwargs) -> "PoseErrorMetric":
        """From an `rnnpose.objects.ObjectRegistry` (names and diameters)."""
        return cls(registry.names, registry.diameters, **kwargs)

    def update(
        self,
        objects: ObjectBatch,
        T_pred: torch.Tensor,
        T_gt: torch.Tensor,
        K: torch.Tensor | None = None,
        valid: torch.Tensor | None = None,
    ) -> None:
        """Add a batch: its objects (`registry.batch(obj_index)`), `T_pred` / `T_gt` B x 4 x 4,
        `K` B x 3 x 3, `valid` B (False: missing estimate, all its errors are inf)."""
        errors = pose_errors(objects, T_pred, T_gt, K, valid, self._trees)
        for name, err in errors.items():
            getattr(self, name).append(err.to(self.device))
        self.obj_index.append(objects.index.to(self.device))

    def compute(self) -> dict[str, dict]:
        empty = isinstance(self.obj_index, list) and not self.obj_index
        states = {} if empty else {name: dim_zero_cat(getattr(self, name)).cpu() for name in self._STATES}
        per_object = {}
        for obj, name in enumerate(self.names):
            if not states or not (sel := states["obj_index"] == obj).any():
                continue
            per_object[name] = self._object_metrics({k: v[sel] for k, v in states.items()}, obj)
        mean = {}
        if per_object:
            keys = next(iter(per_object.values())).keys()
            mean = {k: float(np.mean([m[k] for m in per_object.values()])) for k in keys}
            mean["count"] = sum(m["count"] for m in per_object.values())
        return {"per_object": per_object, "mean": mean}

    def _object_metrics(self, s: dict[str, torch.Tensor], obj: int) -> dict[str, float]:
        d = float(self._diameters[obj])
        out = {f"add_s_{k:g}d": accuracy_below(s["add_s"], k * d) for k in self.thresholds}
        out["auc_add_s"] = auc_voc(s["add_s"], self.auc_max_threshold)
        out["auc_adds"] = auc_voc(s["adds"], self.auc_max_threshold)
        out["rot_err_deg_median"] = median(s["rot_err"])
        out["trans_err_cm_median"] = median(s["trans_err"])
        out["acc_5deg_5cm"] = float(((s["rot_err"] < 5) & (s["trans_err"] < 5)).double().mean() * 100)
        proj = s["proj_err"]
        out["proj_2d_5px"] = float("nan") if proj.isnan().any() else accuracy_below(proj, 5.0)
        out["count"] = int(s["obj_index"].numel())
        return out


def format_table(result: dict[str, dict], metrics: Sequence[str] | None = None, digits: int = 2) -> str:
    """A plain-text table like the paper's: one row per object, then the mean over objects."""
    rows = dict(result["per_object"])
    if not rows:
        return "(no samples)"
    metrics = list(metrics or next(iter(rows.values())).keys())
    rows["mean"] = result["mean"]
    name_width = max(6, *(len(n) for n in rows))
    widths = [max(len(m), digits + 5) for m in metrics]

    def cell(value, width: int) -> str:
        text = str(value) if isinstance(value, int) else f"{value:.{digits}f}"
        return text.rjust(width)

    header = "object".ljust(name_width) + " | " + " | ".join(m.rjust(w) for m, w in zip(metrics, widths))
    lines = [header, "-" * len(header)]
    for name, values in rows.items():
        if name == "mean":
            lines.append("-" * len(header))
        lines.append(name.ljust(name_width) + " | " + " | ".join(cell(values[m], w) for m, w in zip(metrics, widths)))
    return "\n".join(lines)
