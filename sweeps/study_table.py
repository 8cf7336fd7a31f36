"""The learning study's table: one row per run directory of `sweeps/study.sh`.

    python sweeps/study_table.py logs/study            # markdown, to paste into the README

Reads each run's metrics.json (the test set under the training noise, deepim_train),
metrics_paper_robust.json (the same objects under the paper's robustness noise), the held-out
evaluations kept in checkpoints/eval_step*.json, and the baselines of the same held-out set.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def row(run: Path) -> dict | None:
    test = _load(run / "metrics.json")
    if test is None:
        return None
    robust = _load(run / "metrics_paper_robust.json") or {"mean": {}}
    evals = sorted(run.glob("checkpoints/eval_step*.json"))
    steps = max((json.loads(p.read_text())["step"] for p in evals), default=None)
    return {"run": run.name, "steps": steps, "weights_step": test.get("weights", {}).get("step"),
            "add_0.1d": test["mean"].get("add_s_0.1d"), "auc": test["mean"].get("auc_add_s"),
            "robust_add_0.1d": robust["mean"].get("add_s_0.1d"), "robust_auc": robust["mean"].get("auc_add_s"),
            "baselines": test.get("baselines", {})}


def fmt(value) -> str:
    return "-" if value is None else (f"{value:.2f}" if isinstance(value, float) else str(value))


def main(folder: str) -> None:
    rows = [r for r in (row(p) for p in sorted(Path(folder).iterdir()) if p.is_dir()) if r]
    print("| run | steps | weights (step) | ADD(-S) 0.1d | AUC ADD(-S) | robust noise: 0.1d | AUC |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['run']} | {fmt(r['steps'])} | {fmt(r['weights_step'])} | {fmt(r['add_0.1d'])} | {fmt(r['auc'])} "
              f"| {fmt(r['robust_add_0.1d'])} | {fmt(r['robust_auc'])} |")
    for name, mean in (rows[0]["baselines"] if rows else {}).items():
        print(f"| {name} (same test set) | - | - | {fmt(mean.get('add_s_0.1d'))} | {fmt(mean.get('auc_add_s'))} "
              f"| {fmt(mean.get('robust_add_s_0.1d'))} | {fmt(mean.get('robust_auc_add_s'))} |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "logs/study")
