"""The ablation study's tables beside the paper's (`tab:ablation`), from a multirun of rnnpose.train.

    python sweeps/ablation_table.py logs/ablation_study/steps400      # Markdown on stdout, DIR/ablations.png
    python sweeps/ablation_table.py DIR --figure docs/ablations.png

Every job folder of DIR that holds a metrics.json is one training: its ablation and seed come from
its `.hydra/` files (`hydra.runtime.choices.ablation`, `seed`). Per ablation the tables give the mean
and the standard deviation over seeds of ADD(-S) at 0.02d / 0.05d / 0.1d and the AUC of ADD(-S) on
each test set the jobs were evaluated on: metrics.json (the data's evaluation noise),
metrics_<noise>.json (`test_noises`) and occluded/metrics.json (sweeps/occluded_test.py). Identity
and classical are the jobs' `baselines` on the same samples (with `data.seed` fixed, one set for
all jobs: their spread is 0). The paper's averages (`tab:ablation` (a) on LINEMOD, (b) on Occlusion-LINEMOD)
stand beside, with its names and order of the rows: each ablation's `paper` node in conf/ablation/. Then one row per job: steps, the weights evaluated, wall time (from the first line of
its train.log to its final metrics.json: a resumed job's includes the time it stood still).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import statistics
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import yaml

METRICS = ("add_s_0.02d", "add_s_0.05d", "add_s_0.1d", "auc_add_s")
HEADERS = ("ADD(-S) 0.02d", "0.05d", "0.1d", "AUC of ADD(-S)")
BASELINES = ("identity", "classical")
ABLATION_CONFIGS = Path(__file__).resolve().parents[1] / "conf" / "ablation"  # one file per ablation


def paper_rows(folder: Path = ABLATION_CONFIGS) -> dict[str, dict]:
    """{ablation: its row of the paper's table (the `paper` node of conf/ablation/<name>.yaml: `row`,
    `label`, `linemod` and `occlusion_linemod` figures)}, in the paper's order."""
    rows = {name: node.get("paper", {}) for path in folder.glob("*.yaml")
            for name, node in (yaml.safe_load(path.read_text()) or {}).items()}
    return dict(sorted(rows.items(), key=lambda item: (item[1].get("row", math.inf), item[0])))


def _paper_figures(rows: dict[str, dict], test_set: str) -> dict[str, tuple[float, ...]]:
    return {name: tuple(row[test_set][m] for m in METRICS[:3]) for name, row in rows.items() if test_set in row}


PAPER_ROWS = paper_rows()
ABLATIONS = {name: row.get("label", name) for name, row in PAPER_ROWS.items()}  # the paper's names, in its order
PAPER = _paper_figures(PAPER_ROWS, "linemod")  # tab:ablation (a), ADD(-S) at 0.02d / 0.05d / 0.1d
PAPER_OCCLUDED = _paper_figures(PAPER_ROWS, "occlusion_linemod")  # tab:ablation (b)
OCCLUDED = "occluded"  # the test set of sweeps/occluded_test.py: <job>/occluded/metrics.json
TIMESTAMP = re.compile(r"^\[(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),(\d{3})\]")


@dataclass
class Job:
    """One training of the multirun: its folder, ablation, seed and metrics records by test set."""

    folder: Path
    ablation: str
    seed: int
    records: dict[str, dict] = field(default_factory=dict)  # test set -> metrics record

    @property
    def steps(self) -> int | None:
        record = self.records["test"]
        return record.get("last", record).get("weights", {}).get("step")

    @property
    def weights(self) -> str:
        weights = self.records["test"].get("weights", {})
        return f"{weights.get('checkpoint', '?')} (step {weights.get('step', '?')})"


def _read_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def job(folder: Path) -> Job | None:
    """The job of a multirun folder, or None where it has no final evaluation yet."""
    record = _read_json(folder / "metrics.json")
    hydra_file, config_file = folder / ".hydra" / "hydra.yaml", folder / ".hydra" / "config.yaml"
    if record is None or "baselines" not in record:
        return None
    if not hydra_file.is_file() or not config_file.is_file():
        raise FileNotFoundError(f"{folder} has a metrics.json but no .hydra/hydra.yaml and config.yaml: "
                                "is it a job folder of a rnnpose.train multirun?")
    choices = yaml.safe_load(hydra_file.read_text())["hydra"]["runtime"]["choices"]
    found = Job(folder, str(choices.get("ablation")), int(yaml.safe_load(config_file.read_text())["seed"]),
                {"test": record})
    for path in sorted(folder.glob("metrics_*.json")):
        found.records[path.stem.removeprefix("metrics_")] = json.loads(path.read_text())
    occluded = _read_json(folder / OCCLUDED / "metrics.json")
    if occluded is not None and "baselines" in occluded:
        found.records[OCCLUDED] = occluded
    return found


def jobs(multirun: str | Path) -> list[Job]:
    """Every finished job of a multirun folder, in the paper's order of ablations, then by seed."""
    multirun = Path(multirun)
    if not multirun.is_dir():
        raise FileNotFoundError(f"no multirun folder {multirun}")
    found = [j for j in (job(p) for p in sorted(multirun.iterdir()) if p.is_dir()) if j is not None]
    order = list(ABLATIONS)
    return sorted(found, key=lambda j: (order.index(j.ablation) if j.ablation in order else len(order),
                                        j.ablation, j.seed))


def wall_time(folder: Path) -> tuple[float | None, int]:
    """Seconds from the first line of the job's train.log to its final metrics.json, and the number
    of times the job resumed (its log's "resuming from" lines)."""
    log, metrics = folder / "train.log", folder / "metrics.json"
    if not log.is_file():
        return None, 0
    text = log.read_text(errors="replace")
    first = next((TIMESTAMP.match(line) for line in text.splitlines() if TIMESTAMP.match(line)), None)
    if first is None:
        return None, 0
    start = datetime.strptime(first.group(1), "%Y-%m-%d %H:%M:%S").timestamp() + int(first.group(2)) / 1000
    return metrics.stat().st_mtime - start, text.count("] - resuming from ")


def _stats(values: list[float]) -> tuple[float, float]:
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def summary(found: list[Job], test_set: str) -> dict[str, dict[str, list[float]]]:
    """{row: {metric: the values of its jobs}}: one row per ablation, then the baselines."""
    rows: dict[str, dict[str, list[float]]] = {}
    for j in found:
        record = j.records.get(test_set)
        if record is None:
            continue
        for name, mean in [(j.ablation, record["mean"]), *((b, record["baselines"].get(b)) for b in BASELINES)]:
            if mean is None:
                continue
            cells = rows.setdefault(name, {m: [] for m in METRICS})
            for m in METRICS:
                if mean.get(m) is not None:
                    cells[m].append(float(mean[m]))
    return {name: rows[name] for name in [*(r for r in rows if r not in BASELINES), *BASELINES] if name in rows}


def _cell(values: list[float]) -> str:
    if not values:
        return "-"
    mean, spread = _stats(values)
    return f"{mean:.2f} ± {spread:.2f}" if len(values) > 1 else f"{mean:.2f}"


def markdown(found: list[Job], test_set: str, paper: dict[str, tuple] | None) -> str:
    rows = summary(found, test_set)
    seeds = {a: sorted(j.seed for j in found if j.ablation == a and test_set in j.records) for a in rows}
    lines = ["| ablation | seeds | " + " | ".join(HEADERS) + (" | paper: 0.02d / 0.05d / 0.1d |" if paper else " |"),
             "|---" * (len(HEADERS) + 2 + bool(paper)) + "|"]
    for name, cells in rows.items():
        label = f"{ABLATIONS[name]} (`{name}`)" if name in ABLATIONS else name
        who = ",".join(map(str, seeds[name])) if name not in BASELINES else f"{len(cells[METRICS[0]])} jobs"
        line = f"| {label} | {who} | " + " | ".join(_cell(cells[m]) for m in METRICS) + " |"
        if paper:
            line += " " + (" / ".join(f"{v:.2f}" for v in paper[name]) if name in paper else "-") + " |"
        lines.append(line)
    return "\n".join(lines)


def jobs_markdown(found: list[Job]) -> str:
    lines = ["| job | ablation | seed | steps | weights evaluated | wall time | resumed | ADD(-S) 0.1d / AUC |",
             "|---|---|---|---|---|---|---|---|"]
    for j in found:
        seconds, resumed = wall_time(j.folder)
        wall = "-" if seconds is None else f"{seconds / 60:.1f} min"
        mean = j.records["test"]["mean"]
        score = " / ".join("-" if mean.get(m) is None else f"{mean[m]:.2f}" for m in ("add_s_0.1d", "auc_add_s"))
        lines.append(f"| {j.folder.name} | {j.ablation} | {j.seed} | {j.steps} | {j.weights} | {wall} | {resumed} "
                     f"| {score} |")
    return "\n".join(lines)


def test_sets(found: list[Job]) -> list[str]:
    names = sorted({name for j in found for name in j.records})
    return ["test", *(n for n in names if n not in ("test", OCCLUDED)), *([OCCLUDED] if OCCLUDED in names else [])]


def report(found: list[Job]) -> str:
    test = found[0].records["test"]
    parts = [f"{len(found)} jobs. Mean ± standard deviation over seeds, in percent; baselines over all jobs."]
    for name in test_sets(found):
        if name == "test":
            samples, data = test.get("num_samples", "?"), test.get("data", "?")
            title = f"Test set ({samples} samples of `{data}`, its evaluation noise)"
            paper = PAPER
        elif name == OCCLUDED:
            title, paper = "Occluded test set (an occluder in front of every object: sweeps/occluded_test.py)", \
                PAPER_OCCLUDED
        else:
            title, paper = f"Test set under `{name}` (metrics_{name}.json)", None
        parts += [f"### {title}", markdown(found, name, paper)]
    parts += ["### Jobs", jobs_markdown(found)]
    return "\n\n".join(parts)


def figure(found: list[Job], path: Path) -> Path:
    """`ablations.png`: one panel per metric and test set; bars the mean over seeds, dots the seeds,
    dashed lines identity and classical, diamonds the paper's averages."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = [s for s in test_sets(found) if s in ("test", OCCLUDED)]
    fig, axes = plt.subplots(len(sets), len(METRICS), figsize=(4.2 * len(METRICS), 3.6 * len(sets)), squeeze=False)
    for row, test_set in enumerate(sets):
        rows = summary(found, test_set)
        names = [n for n in rows if n not in BASELINES]
        paper = PAPER_OCCLUDED if test_set == OCCLUDED else PAPER
        for col, (metric, header) in enumerate(zip(METRICS, HEADERS)):
            ax = axes[row][col]
            means = [_stats(rows[n][metric])[0] if rows[n][metric] else math.nan for n in names]
            ax.barh(range(len(names)), means, color="tab:blue", alpha=0.5)
            for y, n in enumerate(names):
                ax.plot(rows[n][metric], [y] * len(rows[n][metric]), "o", color="tab:blue", ms=4)
                if col < 3 and n in paper:
                    ax.plot(paper[n][col], y, "D", color="tab:red", ms=5, label="paper" if y == 0 else None)
            for baseline, colour in zip(BASELINES, ("grey", "tab:green")):
                if baseline in rows and rows[baseline][metric]:
                    ax.axvline(_stats(rows[baseline][metric])[0], ls="--", color=colour, label=baseline)
            ax.set_yticks(range(len(names)), [ABLATIONS.get(n, n) for n in names] if col == 0 else [])
            ax.invert_yaxis()
            ax.set_xlim(0, 100)
            ax.set_title(f"{header}" + (" (occluded)" if test_set == OCCLUDED else ""), fontsize=10)
            if row == 0 and col == len(METRICS) - 1:
                handles, labels = [], []
                for a in axes[0]:
                    for h, lab in zip(*a.get_legend_handles_labels()):
                        if lab not in labels:
                            handles.append(h)
                            labels.append(lab)
                ax.legend(handles, labels, fontsize=8, loc="lower right")
    fig.suptitle("Ablations (bars: mean over seeds, dots: seeds; diamonds: the paper's averages)", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("multirun", type=Path, help="the multirun folder (hydra.sweep.dir)")
    parser.add_argument("--figure", type=Path, default=None, help="where to draw it (default DIR/ablations.png)")
    args = parser.parse_args(argv)
    found = jobs(args.multirun)
    if not found:
        raise SystemExit(f"{args.multirun}: no job folder with a final metrics.json yet")
    print(report(found))
    print(f"\nfigure: {figure(found, args.figure or args.multirun / 'ablations.png')}")


if __name__ == "__main__":
    main()
