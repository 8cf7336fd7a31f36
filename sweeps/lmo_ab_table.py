"""The LM-O learning A/B's tables: the held-out curve of each run, and the first iteration's field.

    python sweeps/lmo_ab_table.py RUN_DIR...                       # the held-out curves
    python sweeps/lmo_ab_table.py --diagnosed DIAG_DIR RUN_DIR...  # and the first iteration's figures
    python sweeps/lmo_ab_table.py --figure curves.png RUN_DIR...     # and the curves drawn

RUN_DIR: a training run of the A/B (`+experiment=lmo_synthetic` held out at `lmo_coarse`, evaluated
every 250 steps); its held-out evaluations are read from `checkpoints/eval_step*.json`
(ADD(-S)@0.1d / AUC of ADD(-S), mean over objects) and its identity baseline from `train.log`.
DIAG_DIR: a folder of `rnnpose.diagnose` runs named `<run>_<checkpoint>` (e.g. `ab_all_s0_last`),
each with its `first_iteration.json` and `per_iteration.csv`: ADD(-S)@0.1d of the initial poses
and after the refinement, the first iteration's flow slope and correlation against the
pose-induced flow, its radial part against the truth's (px at the silhouette's equivalent radius)
and its median depth step, per checkpoint, with the checkpoint's step.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
from pathlib import Path

import torch


def _identity(run: Path) -> str:
    log = run / "train.log"
    found = re.search(r"held-out baseline identity \(val split\): add_s_0\.1d ([\d.]+), auc_add_s ([\d.]+)",
                      log.read_text()) if log.is_file() else None
    return f"{float(found.group(1)):.2f} / {float(found.group(2)):.2f}" if found else "-"


def curves(runs: list[Path]) -> str:
    evaluations = {run.name: {e["step"]: e["mean"] for e in
                              (json.loads(p.read_text()) for p in run.glob("checkpoints/eval_step*.json"))}
                   for run in runs}
    steps = sorted({step for evals in evaluations.values() for step in evals})
    lines = ["| run | identity | " + " | ".join(f"step {s}" for s in steps) + " |", "|---" * (2 + len(steps)) + "|"]
    for run in runs:
        evals = evaluations[run.name]
        cells = [f"{evals[s]['add_s_0.1d']:.2f} / {evals[s]['auc_add_s']:.2f}" if s in evals else "-" for s in steps]
        lines.append(f"| {run.name} | {_identity(run)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(runs: list[Path], path: Path) -> None:
    """The held-out ADD(-S)@0.1d of each run against the step, the initial poses' dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    identity = None
    for run in runs:
        evals = sorted((json.loads(p.read_text()) for p in run.glob("checkpoints/eval_step*.json")),
                       key=lambda e: e["step"])
        ax.plot([e["step"] for e in evals], [e["mean"]["add_s_0.1d"] for e in evals], marker="o", label=run.name)
        found = _identity(run)
        identity = identity or (float(found.split(" / ")[0]) if found != "-" else None)
    if identity is not None:
        ax.axhline(identity, color="black", linestyle="--", linewidth=1, label=f"initial poses ({identity:.2f})")
    ax.set_xlabel("training step")
    ax.set_ylabel("held-out ADD(-S)@0.1d (%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def within(per_iteration: Path) -> tuple[float, float]:
    """ADD(-S)@0.1d (percent, mean over objects) of the initial poses and after the last iteration,
    from a diagnosis's `per_iteration.csv`."""
    rows = list(csv.DictReader(per_iteration.open(newline="")))
    last = max(int(r["iteration"]) for r in rows)
    found = []
    for iteration in (0, last):
        hits: dict[str, list[bool]] = {}
        for r in rows:
            if int(r["iteration"]) == iteration:
                hits.setdefault(r["object"], []).append(float(r["add_s_d"]) < 0.1)
        found.append(100 * sum(sum(h) / len(h) for h in hits.values()) / len(hits))
    return found[0], found[1]


def first_iterations(runs: list[Path], diagnosed: Path) -> str:
    head = ["run", "weights (step)", "initial / refined @0.1d", "slope", "correlation", "radial slope",
            "radial correlation",
            "radial error, mean (px)", "radial error, rms (px)", "field's radial rms (px)", "truth's radial rms (px)",
            "median depth step (mm)"]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for run in runs:
        for folder in sorted(diagnosed.glob(f"{run.name}_*/first_iteration.json")):
            name = folder.parent.name[len(run.name) + 1:]
            checkpoint = run / "checkpoints" / f"{name}.ckpt"
            step = torch.load(checkpoint, map_location="cpu", weights_only=False, mmap=True)["global_step"] \
                if checkpoint.is_file() else "?"
            fit = json.loads(folder.read_text())["learned"]
            initial, refined = within(folder.parent / "per_iteration.csv")
            cells = [f"{fit[k]:.3f}" for k in ("slope", "correlation", "radial_slope", "radial_correlation")] + \
                    [f"{fit[k]:+.3f}" if k == "radial_bias_px" else f"{fit[k]:.3f}"
                     for k in ("radial_bias_px", "radial_rms_px", "radial_pred_rms_px", "radial_true_rms_px")] + \
                    [f"{fit['depth_step_mm']:.2f}"]
            lines.append(f"| {run.name} | {name} ({step}) | {initial:.2f} / {refined:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--diagnosed", type=Path, help="folder of rnnpose.diagnose runs named <run>_<checkpoint>")
    parser.add_argument("--figure", type=Path, help="also draw the held-out curves into this PNG")
    args = parser.parse_args()
    missing = [str(run) for run in args.runs if not (run / "checkpoints").is_dir()]
    if missing:
        parser.error(f"not a training run (no checkpoints/ folder): {', '.join(missing)}")
    print(curves(args.runs))
    if args.diagnosed:
        print()
        print(first_iterations(args.runs, args.diagnosed))
    if args.figure:
        figure(args.runs, args.figure)


if __name__ == "__main__":
    main()
