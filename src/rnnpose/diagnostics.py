"""Per-iteration diagnostics: where along the refinement loop the estimates improve or go wrong.

For every instance, the pose before refinement (iteration 0) and after each iteration is measured
against the symmetric twin of the truth nearest it (`ObjectBatch.nearest_twin`, as the metrics
do): rotation error (deg), lateral error (x, y in the camera frame, mm), depth error (z, mm,
signed: estimate minus truth) and ADD(-S) over the diameter. From these come, per object and as
the mean over objects, the median and 90th percentile after each iteration, the fraction within
0.1d and the fraction lost (within 0.1d initially, not any more), and, pooled over instances, the
signs of the depth steps (toward the truth or away). The first iteration's field (cycle 1,
iteration 1) is compared with the pose-induced one, `pi(T_gt T_ref^-1 X_ref) - x`, on the rendered
foreground, pooled over the instances (`first_flow_fit`: least-squares slope and correlation; the
oracle's is 1 / 1, a field that does not move 0). `report` writes them as Markdown,
`iteration_figure` draws them against the iteration with the rendering cycles marked.
`python -m rnnpose.diagnose` is the entry point.
"""

from __future__ import annotations

import csv
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from rnnpose.geometry import Pose
from rnnpose.geometry.fields import ground_truth_flow, radial_unit_field
from rnnpose.metrics import median, pose_errors
from rnnpose.objects.batch import ObjectBatch
from rnnpose.objects.registry import ObjectRegistry
from rnnpose.models.outputs import RefinerOutput
from rnnpose.refiner import PatchRefinement, Refiner

ERRORS = ("rot_deg", "lateral_mm", "depth_mm", "add_s_d")
LABELS = {"rot_deg": "rotation error (deg)", "lateral_mm": "lateral error x, y (mm)",
          "depth_mm": "|depth error| z (mm)", "add_s_0.1d": "ADD(-S) < 0.1d (%)"}
THRESHOLD = 0.1  # of the diameter
TOLERANCE_MM = 0.1  # a depth change below this is no change (the oracle on real frames ends ~0.2 mm off)
TAIL = 0.9  # the quantile drawn beside the median: far-off throws


@dataclass
class Trajectories:
    """The per-iteration errors of one refiner on I instances, refined with L iterations.

    errors: `{kind: I x (1 + L)}` of ERRORS, column 0 the initial pose (`inf` for a pose that is
    not finite); cycle: `1 + L` ints, the rendering cycle of each column (0: the initial pose);
    objects: I names; scene_id, im_id: I ints; failed: I bool, the refinement failed (its result
    is the initial pose, counted wrong by the evaluation); missing: per object name, the instances
    left out for want of an initial estimate (the evaluation counts them as missed); reasons: I str,
    why each failed instance failed ("" where it did not; None: not known); flow_sums:
    `flow_fit_sums` of the first iteration, pooled (None for a refiner that does not iterate).
    """

    refiner: str
    objects: np.ndarray
    scene_id: np.ndarray
    im_id: np.ndarray
    errors: dict[str, np.ndarray]
    cycle: np.ndarray
    failed: np.ndarray
    missing: dict[str, int] = field(default_factory=dict)
    reasons: np.ndarray | None = None
    flow_sums: np.ndarray | None = None

    @property
    def num_iterations(self) -> int:
        return len(self.cycle) - 1


def trajectory_errors(objects: ObjectBatch, T_init: Tensor, trajectory: Tensor, T_gt: Tensor,
                      trees: dict | None = None) -> dict[str, np.ndarray]:
    """ERRORS of `T_init` (`B x 4 x 4`) and of every pose of `trajectory` (`B x L x 4 x 4`) against
    `T_gt` (`B x 4 x 4`): `{kind: B x (1 + L)}` float64; `trees`: `pose_errors`' KD-tree cache."""
    B, L = trajectory.shape[:2]
    poses = torch.cat([T_init[:, None].to(trajectory), trajectory], 1).flatten(0, 1).double().cpu()  # B(1+L) x 4 x 4
    truth = T_gt.double().cpu().repeat_interleave(L + 1, 0)  # B(1+L) x 4 x 4
    flat = objects.select([b for b in range(B) for _ in range(L + 1)])
    valid = torch.isfinite(poses).flatten(1).all(1)
    errors = pose_errors(flat, poses, truth, valid=valid, trees=trees)
    poses = torch.where(valid[:, None, None], poses, truth)
    twin = flat.to("cpu", torch.float64).nearest_twin(Pose.from_4x4(truth), Pose.from_4x4(poses)).matrix()
    offset = (poses[:, :3, 3] - twin[:, :3, 3]) * 1000  # B(1+L) x 3, mm in the camera frame
    lateral, depth = offset[:, :2].norm(dim=-1), offset[:, 2]
    lateral[~valid], depth[~valid] = float("inf"), float("inf")
    diameters = torch.tensor([m.diameter for m in flat.models], dtype=torch.float64)
    out = {"rot_deg": errors["rot_err"], "lateral_mm": lateral, "depth_mm": depth,
           "add_s_d": errors["add_s"] / diameters}
    return {k: v.reshape(B, L + 1).numpy() for k, v in out.items()}


def flow_fit_sums(output: RefinerOutput, objects: ObjectBatch, T_gt: Tensor, keep: Tensor | None = None
                  ) -> np.ndarray:
    """Sums for the fit of the first iteration's field (cycle 1, iteration 1), `p`, on the
    pose-induced one, `t = pi(T_gt T_ref^-1 X_ref) - x` (the symmetric twin of `T_gt` nearest the
    rendered pose), over the rendered foreground where `t` is defined, both flow components
    pooled, of the samples `keep` (`B` bool; all by default): `[sum p t, sum t t, sum p p, sum p,
    sum t, count]` (float64)."""
    cycle = output.cycles[0]
    T_ref = cycle.T_ref.to(torch.float64)
    target = objects.to(T_ref.device, torch.float64).nearest_twin(Pose.from_4x4(T_gt.to(T_ref.data)), T_ref)
    true, valid = ground_truth_flow(cycle.render_depth.double(), cycle.camera.to(torch.float64), T_ref, target)
    used = valid & cycle.render_mask.to(valid.device)
    if keep is not None:
        used = used & keep.to(used.device)[:, None, None]
    flow = cycle.iterations[0].flow.detach().double()
    rp, rt = radial_component(flow, used), radial_component(true, used)  # B each, NaN without pixels
    shown = ~torch.isnan(rp)
    rp, rt = rp[shown], rt[shown]
    used = used[:, None].expand_as(true)  # B x 2 x S x S
    p, t = flow[used], true[used]
    return np.array([float(x) for x in ((p * t).sum(), (t * t).sum(), (p * p).sum(), p.sum(), t.sum())]
                    + [float(used.sum())]
                    + [float(x) for x in ((rp * rt).sum(), (rt * rt).sum(), (rp * rp).sum(), rp.sum(), rt.sum())]
                    + [float(shown.sum())])


def radial_component(flow: Tensor, used: Tensor) -> Tensor:
    """The radial (scale) part of each sample's `flow` (`B x 2 x S x S`) on its pixels `used`
    (`B x S x S`): the least-squares `b` of `flow = b radial_unit_field(used)`, in pixels at the
    silhouette's equivalent radius, outward positive, as the precision budget's radial bias is
    made (`B`; NaN for a sample without pixels)."""
    weight = used[:, None].to(flow.dtype)  # B x 1 x S x S
    unit = radial_unit_field(used, flow.dtype) * weight  # B x 2 x S x S
    size = (flow * unit).sum((1, 2, 3)) / (unit * unit).sum((1, 2, 3))  # least squares of flow = size * unit
    return torch.where(weight.sum((1, 2, 3)) > 0, size, torch.nan)


def _fit(pt: float, tt: float, pp: float, ps: float, ts: float, n: float) -> tuple[float, float]:
    """Slope through 0 and Pearson's correlation of p on t from their sums (NaN where undefined)."""
    cov, var_p, var_t = pt - ps * ts / n, pp - ps * ps / n, tt - ts * ts / n
    correlation = cov / np.sqrt(var_p * var_t) if var_p > 0 and var_t > 0 else float("nan")
    return (float(pt / tt) if tt > 0 else float("nan")), float(correlation)


def first_flow_fit(sums: np.ndarray | None) -> dict[str, float]:
    """From `flow_fit_sums`, pooled over instances: `slope` (least squares of the predicted on the
    pose-induced flow, through 0: 1 for the truth, 0 for a field that does not move), `correlation`
    (Pearson's; NaN for a constant field) and `pixels`; of the radial components
    (`radial_component`, one per instance): `radial_slope`, `radial_correlation`, `radial_bias_px`
    (mean of predicted minus true, outward positive), `radial_rms_px` (root mean square of that
    difference, what the precision budget tolerates), `radial_pred_rms_px` and `radial_true_rms_px`
    (of each alone), and `instances`. NaNs without sums."""
    keys = ("slope", "correlation", "pixels", "radial_slope", "radial_correlation", "radial_bias_px",
            "radial_rms_px", "radial_pred_rms_px", "radial_true_rms_px", "instances")
    if sums is None or sums[5] == 0:
        return {**dict.fromkeys(keys, float("nan")), "pixels": 0.0, "instances": 0.0}
    slope, correlation = _fit(*sums[:6])
    pt, tt, pp, ps, ts, m = sums[6:12]
    radial_slope, radial_correlation = _fit(pt, tt, pp, ps, ts, m)
    return {"slope": slope, "correlation": correlation, "pixels": float(sums[5]), "radial_slope": radial_slope,
            "radial_correlation": radial_correlation, "radial_bias_px": float((ps - ts) / m),
            "radial_rms_px": float(np.sqrt(max(pp - 2 * pt + tt, 0.0) / m)),
            "radial_pred_rms_px": float(np.sqrt(pp / m)), "radial_true_rms_px": float(np.sqrt(tt / m)),
            "instances": float(m)}


def first_iteration(traj: Trajectories) -> dict[str, float]:
    """The first iteration's `first_flow_fit` and its median |depth step| (mm, `depth_steps`)."""
    step = depth_steps(traj)["step_mm"][0] if traj.num_iterations else float("nan")
    return {**first_flow_fit(traj.flow_sums), "depth_step_mm": float(step)}


def iterations_per_cycle(out: PatchRefinement) -> list[int]:
    """How many iterations each rendering cycle of a refinement ran (none for the identity)."""
    return [len(cycle.iterations) for cycle in out.output.cycles]


def collect(refiners: Sequence[Refiner], loader: Iterable[Mapping[str, Tensor]],
            objects: ObjectRegistry) -> list[Trajectories]:
    """Refine every batch of `loader` with each refiner (the same samples for all) and keep the
    errors of every iteration. Instances without an initial estimate (`has_init` False) are left out."""
    parts: dict[str, list[dict]] = {r.name: [] for r in refiners}
    flow_sums: dict[str, np.ndarray | None] = {r.name: None for r in refiners}
    cycles: dict[str, np.ndarray] = {}
    missing: Counter = Counter()
    trees: dict = {}
    for refiner in refiners:
        refiner.use_objects(objects)
    for batch in loader:
        keep = batch["has_init"].bool().numpy() if "has_init" in batch else np.ones(len(batch["obj_index"]), bool)
        batch_objects = objects.batch(batch["obj_index"])
        missing.update(m.name for m, k in zip(batch_objects.models, keep) if not k)
        for refiner in refiners:
            part, cycle, sums = _refine(refiner, batch, batch_objects, trees, keep)
            if sums is not None:
                flow_sums[refiner.name] = sums + (0 if flow_sums[refiner.name] is None else flow_sums[refiner.name])
            if cycles.setdefault(refiner.name, cycle).tolist() != cycle.tolist():
                raise ValueError(f"the {refiner.name} refiner ran {np.bincount(cycle)[1:].tolist()} iterations per "
                                 f"cycle on one batch and {np.bincount(cycles[refiner.name])[1:].tolist()} on another")
            parts[refiner.name].append({k: v[keep] for k, v in part.items()})
    if not sum(len(p["objects"]) for p in parts[refiners[0].name]):
        raise ValueError("the loader gave no instance with an initial pose")
    return [Trajectories(name, *(np.concatenate([p[k] for p in rows]) for k in ("objects", "scene_id", "im_id")),
                         {k: np.concatenate([p[k] for p in rows]) for k in ERRORS}, cycles[name],
                         np.concatenate([p["failed"] for p in rows]), dict(missing),
                         np.concatenate([p["reason"] for p in rows]), flow_sums[name])
            for name, rows in parts.items()]


def _refine(refiner: Refiner, batch: Mapping[str, Tensor], objects: ObjectBatch, trees: dict, keep: np.ndarray
            ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray | None]:
    """One batch refined: `{objects, scene_id, im_id, failed, *ERRORS}` per sample, the cycle of each
    column and the first iteration's `flow_fit_sums` over the samples `keep` (None: no iteration)."""
    T_gt, B = batch["T_gt"], len(objects)
    out = refiner.refine_patches(batch["image"], batch["K"], batch["T_init"], batch["obj_index"],
                                 T_gt=T_gt if refiner.uses_ground_truth else None)
    counts = iterations_per_cycle(out)
    errors = trajectory_errors(objects, batch["T_init"], out.trajectory[:, :sum(counts)].cpu(), T_gt, trees)
    ids = {k: batch[k].numpy() if k in batch else np.full(B, -1) for k in ("scene_id", "im_id")}
    problems = list(batch.get("init_problem", [""] * B))  # not refined: counted failed
    reasons = np.array([p or r or "" for p, r in zip(problems, out.reasons())], dtype=object)
    part = {"objects": np.array([m.name for m in objects.models]), **ids,
            "failed": out.failed.cpu().numpy() | np.array([bool(p) for p in problems]), "reason": reasons, **errors}
    sums = flow_fit_sums(out.output, objects, T_gt, torch.from_numpy(keep)) if counts else None
    return part, np.repeat(np.arange(len(counts) + 1), [1, *counts]), sums


def _quantile(values: np.ndarray, q: float) -> float:
    return median(torch.from_numpy(values)) if q == 0.5 else float(np.quantile(values, q, method="higher"))


def summarise(traj: Trajectories, quantile: float = 0.5) -> dict[str, dict[str, np.ndarray]]:
    """`{object name, ..., "mean", "all": {metric: 1 + L values}}`: per object the `quantile` of each
    error kind over its instances (of |depth|), `add_s_0.1d` and `lost_0.1d` (percent of its
    instances within 0.1d; within 0.1d initially but not after this iteration) and `count`;
    "mean": their mean over objects; "all": the same over all instances pooled (for the tails)."""
    per_object = {name: _statistics(traj, traj.objects == name, quantile) for name in sorted(set(traj.objects.tolist()))}
    metrics = next(iter(per_object.values())).keys()
    mean = {k: np.mean([v[k] for v in per_object.values()], axis=0) for k in metrics}
    mean["count"] = np.sum([v["count"] for v in per_object.values()], axis=0)
    return {**per_object, "mean": mean, "all": _statistics(traj, np.ones(len(traj.objects), bool), quantile)}


def _statistics(traj: Trajectories, sel: np.ndarray, quantile: float) -> dict[str, np.ndarray]:
    values = {k: np.array([_quantile(np.abs(col), quantile) for col in traj.errors[k][sel].T]) for k in ERRORS[:3]}
    within = traj.errors["add_s_d"][sel] < THRESHOLD
    values["add_s_0.1d"] = within.mean(0) * 100
    values["lost_0.1d"] = (within[:, :1] & ~within).mean(0) * 100
    values["count"] = np.full(len(traj.cycle), sel.sum())
    return values


def depth_steps(traj: Trajectories) -> dict[str, np.ndarray]:
    """The depth steps of iterations 1..L, pooled over the instances (L values each, percent):
    `toward`: of the instances whose depth error changed, those whose change points toward the
    truth; `grew`: of all, those whose |depth error| grew; `grew_since_start`: those whose
    |depth error| is larger than initially; `step_mm`: the median |change| (mm)."""
    e = traj.errors["depth_mm"]  # I x (1 + L)
    finite = np.isfinite(e[:, 1:]) & np.isfinite(e[:, :-1])
    step = np.where(finite, np.diff(e, axis=1), 0.0)  # I x L
    moved = np.abs(step) > TOLERANCE_MM
    toward = np.where(moved.any(0), (moved & (step * e[:, :-1] < 0)).sum(0) / np.maximum(moved.sum(0), 1) * 100,
                      np.nan)
    grew = (np.abs(e[:, 1:]) > np.abs(e[:, :-1]) + TOLERANCE_MM).mean(0) * 100
    since = (np.abs(e[:, 1:]) > np.abs(e[:, :1]) + TOLERANCE_MM).mean(0) * 100
    step_mm = np.array([median(torch.from_numpy(np.abs(col[ok]))) for col, ok in zip(step.T, finite.T)])
    return {"toward": toward, "grew": grew, "grew_since_start": since, "step_mm": step_mm}


def cycle_ends(cycle: np.ndarray) -> list[int]:
    """The column of the initial pose and of the last iteration of each rendering cycle."""
    return [int(np.flatnonzero(cycle == k)[-1]) for k in range(int(cycle.max()) + 1)]


def _cell(values: Mapping[str, np.ndarray], i: int) -> str:
    return (f"{values['rot_deg'][i]:.1f} / {values['lateral_mm'][i]:.1f} / {values['depth_mm'][i]:.1f} / "
            f"{values['add_s_0.1d'][i]:.0f}")


def cycle_table(traj: Trajectories) -> str:
    """Markdown: one row per object and the mean; the initial pose and the end of each cycle, each
    cell `median rotation (deg) / lateral (mm) / absolute depth (mm) errors / percent within 0.1d`."""
    summary, ends = summarise(traj), cycle_ends(traj.cycle)
    summary.pop("all")
    failed = {name: int(traj.failed[traj.objects == name].sum()) for name in summary if name != "mean"}
    failed["mean"] = int(traj.failed.sum())
    missing = {**traj.missing, "mean": sum(traj.missing.values())}
    head = ["object", "n (failed, no initial pose)", "initial", *(f"after cycle {k}" for k in range(1, len(ends)))]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, values in summary.items():
        label = f"**{name}**" if name == "mean" else name
        lines.append(f"| {label} | {int(values['count'][0])} ({failed[name]}, {missing.get(name, 0)}) | "
                     + " | ".join(_cell(values, i) for i in ends) + " |")
    return "\n".join(lines)


def _percent(value: float) -> str:
    return "-" if np.isnan(value) else f"{value:.0f}"


def iteration_table(traj: Trajectories) -> str:
    """Markdown: one row per iteration, the mean over objects of the per-object medians, the
    percent within 0.1d and lost, and over all instances pooled the depth error's 90th percentile
    and the depth steps (`depth_steps`)."""
    mean, steps = summarise(traj)["mean"], depth_steps(traj)
    tail = summarise(traj, TAIL)["all"]
    head = ["iteration", "cycle", "rotation (deg)", "lateral (mm)", "depth (mm)", f"depth p{TAIL * 100:.0f}, all (mm)",
            "< 0.1d (%)", "lost (%)", "depth step toward truth (%)", "depth error grew (%)",
            "grew since start (%)", "median depth step (mm)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, k in enumerate(traj.cycle):
        step = ["", "", "", ""] if i == 0 else [_percent(steps[s][i - 1]) for s in ("toward", "grew", "grew_since_start")] \
            + [f"{steps['step_mm'][i - 1]:.2f}"]
        cells = [str(i), str(k), f"{mean['rot_deg'][i]:.2f}", f"{mean['lateral_mm'][i]:.1f}",
                 f"{mean['depth_mm'][i]:.1f}", f"{tail['depth_mm'][i]:.1f}", f"{mean['add_s_0.1d'][i]:.1f}",
                 f"{mean['lost_0.1d'][i]:.1f}", *step]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def first_iteration_line(traj: Trajectories) -> str:
    """One sentence: the first iteration's flow slope and correlation, and its median depth step."""
    fit = first_iteration(traj)
    return (f"First iteration (cycle 1, iteration 1), against the pose-induced flow on the rendered foreground "
            f"({fit['pixels']:.0f} flow values of {len(traj.objects)} instances pooled): slope {fit['slope']:.3f}, "
            f"correlation {fit['correlation']:.3f}; its radial (scale) part at the silhouette's equivalent radius, "
            f"one per instance: slope {fit['radial_slope']:.3f}, correlation {fit['radial_correlation']:.3f}, "
            f"error {fit['radial_bias_px']:+.3f} px on average, {fit['radial_rms_px']:.3f} px root mean square "
            f"(the field's own {fit['radial_pred_rms_px']:.3f} px, the truth's {fit['radial_true_rms_px']:.3f} px); "
            f"median depth step {fit['depth_step_mm']:.2f} mm.")


def report(runs: Sequence[Trajectories], title: str = "") -> str:
    """The Markdown report of `runs`: per refiner that iterates, `cycle_table` and `iteration_table`
    (their "initial" column is the initial poses'); where none iterates, the initial poses' table."""
    parts = [f"# Per-iteration errors{': ' + title if title else ''}"]
    if runs and all(traj.num_iterations == 0 for traj in runs):
        parts += [f"## The initial poses ({runs[0].refiner}: no iteration, {len(runs[0].objects)} instances)",
                  "Per object: median rotation error (deg) / lateral (mm) / depth, absolute (mm) / percent within "
                  "0.1d, of the instances with an initial pose (the evaluation counts the others as missed). "
                  "No refiner of this report iterates: add one with beside=[oracle] or refiner=classical.",
                  cycle_table(runs[0])]
    for traj in runs:
        if traj.num_iterations == 0:
            continue
        per_cycle = np.bincount(traj.cycle)[1:].tolist()
        parts += [f"## {traj.refiner} ({len(per_cycle)} cycles x {per_cycle[0]} iterations, "
                  f"{len(traj.objects)} instances)",
                  "Per object: median rotation error (deg) / lateral (mm) / depth, absolute (mm) / percent within "
                  "0.1d, of the instances with an initial pose (the evaluation counts the others as missed).",
                  cycle_table(traj), first_iteration_line(traj),
                  "Every iteration, mean over objects; depth steps pooled over instances.", iteration_table(traj)]
    return "\n\n".join(parts) + "\n"


INSTANCE_COLUMNS = ("refiner", "scene_id", "im_id", "object", "iteration", "cycle", *ERRORS, "failed", "reason")


def write_instances(path: str | Path, runs: Sequence[Trajectories]) -> Path:
    """`per_iteration.csv`: one row per refiner, instance and iteration (INSTANCE_COLUMNS; depth
    signed; a failed instance's reason)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(INSTANCE_COLUMNS)
        for traj in runs:
            for b, name in enumerate(traj.objects):
                for i, k in enumerate(traj.cycle):
                    writer.writerow([traj.refiner, int(traj.scene_id[b]), int(traj.im_id[b]), name, i, int(k),
                                     *(f"{traj.errors[e][b, i]:.6g}" for e in ERRORS), bool(traj.failed[b]),
                                     "" if traj.reasons is None else traj.reasons[b]])
    return path


COLOURS = {"identity": "0.45", "oracle": "tab:green", "classical": "tab:orange", "learned": "tab:red"}


def iteration_figure(runs: Sequence[Trajectories], path: str | Path, per_object: bool = False,
                     title: str = "") -> Path:
    """Draw the errors against the iteration: one panel per error kind (ERRORS' three and the
    percent within 0.1d), a line per refiner (solid: median, dashed: 90th percentile; a refiner
    that does not iterate, the identity, is a flat dotted line), the rendering cycles' boundaries
    dotted. A row for the mean over objects (its 90th percentile: of all instances pooled), and with
    `per_object` one per object. Writes a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    medians = {t.refiner: summarise(t) for t in runs}
    tails = {t.refiner: summarise(t, TAIL) for t in runs}
    objects = [name for name in medians[runs[0].refiner] if name not in ("mean", "all")]
    rows = ["mean", *objects] if per_object else ["mean"]
    longest = max(runs, key=lambda t: t.num_iterations)
    kinds = [*ERRORS[:3], "add_s_0.1d"]
    fig, axes = plt.subplots(len(rows), len(kinds), figsize=(4 * len(kinds), 2.8 * len(rows) + 0.6), dpi=100,
                             squeeze=False, layout="constrained")
    for r, name in enumerate(rows):
        for c, kind in enumerate(kinds):
            ax = axes[r, c]
            for i, traj in enumerate(runs):
                colour = COLOURS.get(traj.refiner, f"C{i + 4}")
                y = medians[traj.refiner][name][kind]
                if traj.num_iterations == 0:
                    ax.axhline(y[0], color=colour, linestyle=":", linewidth=1.5, label=f"{traj.refiner} (initial pose)")
                    continue
                x = np.arange(len(y))
                ax.plot(x, y, "o-", color=colour, markersize=3, label=f"{traj.refiner} median")
                if kind != kinds[-1]:
                    tail = tails[traj.refiner]["all" if name == "mean" else name][kind]
                    ax.plot(x, tail, "--", color=colour, linewidth=0.9, alpha=0.7,
                            label=f"{traj.refiner} p{TAIL * 100:.0f} (mean row: of all instances)")
            for end in cycle_ends(longest.cycle)[1:-1]:
                ax.axvline(end + 0.5, color="0.6", linestyle=":", linewidth=1)
            if kind == kinds[-1]:
                ax.set_ylim(-2, 102)
            else:
                ax.set_yscale("log")
            ax.grid(alpha=0.3)
            ax.set_title(f"{name}: {LABELS[kind]}" if per_object else LABELS[kind], fontsize=9)
            if r == len(rows) - 1:
                ax.set_xlabel("iteration (0: initial pose; dotted: re-render)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 6), fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
