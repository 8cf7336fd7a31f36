"""Learning curves: the loss terms and the held-out metrics of a training against step.

`plot_curves` draws them from the histories the `EvaluationCallback` keeps: one panel of the
training loss terms (raw, faint, and a running mean), one of the held-out ADD(-S) at 0.1d and the
AUC of ADD(-S), with the identity and classical refiners of the same held-out set as horizontal
lines. Plain matplotlib, written to a PNG.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

LOSS_TERMS = ("train/loss", "train/loss_ma", "train/loss_corr", "train/loss_desc")
HELD_OUT = (("add_s_0.1d", "ADD(-S) < 0.1d"), ("auc_add_s", "AUC of ADD(-S)"))
BASELINE_STYLE = {"identity": ":", "classical": "--"}


def running_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Mean over the last `window` values at each position (fewer at the start)."""
    if len(values) == 0:
        return values
    cumulative = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(0, idx - window)
    return (cumulative[idx] - cumulative[lo]) / (idx - lo)


def plot_curves(history: Sequence[Mapping], evaluations: Sequence[Mapping], baselines: Mapping[str, Mapping],
                path: str | Path, split: str = "val", title: str | None = None) -> Path:
    """Draw `curves.png`.

    Args:
        history: per training step `{"step", "train/<term>": value}`.
        evaluations: per held-out evaluation `{"step", <metric>: value}` (metrics.json's mean).
        baselines: `{name: mean metrics}` of refiners evaluated on the same held-out set.
        path: the PNG to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (loss_ax, eval_ax) = plt.subplots(1, 2, figsize=(11, 4), dpi=100)
    steps = np.array([h["step"] for h in history], dtype=float)
    window = max(1, len(history) // 20)
    for i, term in enumerate(LOSS_TERMS):
        values = np.array([h.get(term, np.nan) for h in history], dtype=float)
        if not np.isfinite(values).any():
            continue
        colour = f"C{i}"
        loss_ax.plot(steps, values, color=colour, alpha=0.15, linewidth=0.8)
        loss_ax.plot(steps, running_mean(np.nan_to_num(values), window), color=colour,
                     label=term.split("/", 1)[1])
    loss_ax.set_xlabel("step")
    loss_ax.set_ylabel("training loss (per sample)")
    if len(history) and (np.array([h.get("train/loss", np.nan) for h in history]) > 0).any():
        loss_ax.set_yscale("log")
    loss_ax.legend(fontsize=8)
    loss_ax.grid(alpha=0.3)

    eval_steps = np.array([e["step"] for e in evaluations], dtype=float)
    for i, (key, label) in enumerate(HELD_OUT):
        colour = f"C{i + 4}"
        values = np.array([np.nan if e.get(key) is None else e[key] for e in evaluations], dtype=float)
        if len(values):
            eval_ax.plot(eval_steps, values, "o-", color=colour, label=f"learned: {label}")
        for name, mean in baselines.items():
            if mean.get(key) is not None:
                eval_ax.axhline(mean[key], color=colour, linestyle=BASELINE_STYLE.get(name, "-."), linewidth=1,
                                label=f"{name}: {label}")
    eval_ax.set_xlabel("step")
    eval_ax.set_ylabel(f"held-out ({split}) %")
    eval_ax.legend(fontsize=7)
    eval_ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
