"""The learning study's table: one row per run directory of `sweeps/study.sh`.

    python sweeps/study_table.py logs/study            # markdown, to paste into docs/learning_study.md

Reads each run's metrics.json (the test set under the training noise, deepim_train, with the
weights the held-out set chose), metrics_paper_robust.json (the same objects under the paper's
robustness noise) and the held-out evaluations kept in checkpoints/eval_step*.json (64 samples,
training noise): their best and their last. The baselines are each run's own, on the same test
sets (a variant that changes the patch changes what the classical refiner sees).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

METRICS = ("add_s_0.1d", "auc_add_s")


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _pair(mean: dict | None) -> str:
    if not mean:
        return "-"
    return " / ".join("-" if mean.get(m) is None else f"{mean[m]:.2f}" for m in METRICS)


def row(run: Path) -> dict | None:
    test = _load(run / "metrics.json")
    if test is None:
        return None
    robust = _load(run / "metrics_paper_robust.json") or {"mean": {}, "baselines": {}}
    evals = sorted((json.loads(p.read_text()) for p in run.glob("checkpoints/eval_step*.json")), key=lambda e: e["step"])
    chosen = test.get("weights", {}).get("step")  # the callback's choice (its monitor; a tie goes to the later step)
    best = next((e for e in evals if e["step"] == chosen), evals[-1] if evals else None)
    return {"run": run.name, "steps": evals[-1]["step"] if evals else None,
            "weights_step": test.get("weights", {}).get("step"),
            "held_best": best, "held_last": evals[-1] if evals else None,
            "test": test["mean"], "robust": robust["mean"],
            "baselines": test.get("baselines", {}), "robust_baselines": robust.get("baselines", {})}


def main(folder: str) -> None:
    rows = [r for r in (row(p) for p in sorted(Path(folder).iterdir()) if p.is_dir()) if r]
    print("ADD(-S)@0.1d / AUC of ADD(-S), mean over objects. Held-out: 64 samples, training noise. "
          "Test: 140 samples with the chosen weights, training noise (deepim_train) and the paper's robustness noise.\n")
    print("| run | steps | held-out, chosen weights (step) | held-out last | test, learned | test, identity "
          "| test, classical | robust, learned | robust, identity |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        best = r["held_best"]
        best_txt = "-" if best is None else f"{_pair(best['mean'])} ({best['step']})"
        last_txt = "-" if r["held_last"] is None else _pair(r["held_last"]["mean"])
        print(f"| {r['run']} | {r['steps'] or '-'} | {best_txt} | {last_txt} "
              f"| {_pair(r['test'])} | {_pair(r['baselines'].get('identity'))} "
              f"| {_pair(r['baselines'].get('classical'))} | {_pair(r['robust'])} "
              f"| {_pair(r['robust_baselines'].get('identity'))} |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "logs/study")
