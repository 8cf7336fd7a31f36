"""The loggers of a training run, each continuing its own record when the run is resumed.

Every logger of a `logger/` config is called with `resuming` (whether this command resumes the
run of its directory) and closed with `finish()` when the training ends:

- `ContinuedCSVLogger`: Lightning's CSVLogger, except that a reused version folder keeps its
  metrics.csv (Lightning's deletes it) and the rows of the resumed run are appended; resuming, it
  goes on in its newest version.
- `ResumableWandbLogger`: Lightning's WandbLogger whose run id is kept in its `save_dir` (the run
  directory, `wandb_run_id`, written when the run starts), so that a resumed run continues the
  same wandb run; `finish()` ends the wandb run (a multirun trains several times in one process).
"""

from __future__ import annotations

import csv
import secrets
import string
from pathlib import Path
from typing import Any

from lightning.fabric.loggers.logger import rank_zero_experiment
from lightning.pytorch.loggers import CSVLogger, WandbLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter
from lightning.pytorch.utilities.rank_zero import rank_zero_only

WANDB_RUN_ID = "wandb_run_id"  # in the run directory: the wandb run that a resumed run continues


class _ContinuingWriter(ExperimentWriter):
    """Lightning's metrics.csv writer, continuing an existing file instead of deleting it."""

    def _check_log_dir_exists(self) -> None:
        if self._fs.isfile(self.metrics_file_path):
            with self._fs.open(self.metrics_file_path, "r", newline="") as file:
                self.metrics_keys = next(csv.reader(file), [])  # a new key rewrites the file with all rows


class ContinuedCSVLogger(CSVLogger):
    """Lightning's `CSVLogger` (same arguments) whose version folder, when it exists, is continued:
    the resumed run appends to its metrics.csv. After a crash the steps trained again appear twice;
    the later row of a step is the one of the run that went on.

    Args:
        resuming: without a `version`, go on in the newest existing version (a new one if none).
    """

    def __init__(self, save_dir: str | Path, name: str | None = "lightning_logs", version: int | str | None = None,
                 *, resuming: bool = False, **kwargs: Any) -> None:
        if resuming and version is None:
            version = _newest_version(Path(save_dir, name or ""))
        super().__init__(save_dir, name=name, version=version, **kwargs)

    @property
    @rank_zero_experiment
    def experiment(self) -> ExperimentWriter:
        if self._experiment is None:
            self._fs.makedirs(self.root_dir, exist_ok=True)
            self._experiment = _ContinuingWriter(log_dir=self.log_dir)
        return self._experiment

    def finish(self) -> None:
        """Nothing to close: every row is written when it is logged."""


def _newest_version(root: Path) -> int | None:
    versions = [int(p.name.removeprefix("version_")) for p in root.glob("version_*")
                if p.name.removeprefix("version_").isdigit()]
    return max(versions, default=None)


class ResumableWandbLogger(WandbLogger):
    """Lightning's `WandbLogger` (same arguments) whose run id, unless given, is the one kept in
    `<save_dir>/wandb_run_id`.

    Args:
        resuming: continue the run whose id is in the file (WandbLogger resumes an id, "allow");
            otherwise, or without the file, a new id is drawn and written there (by rank 0).
    """

    def __init__(self, *, save_dir: str | Path = ".", id: str | None = None, resuming: bool = False,
                 **kwargs: Any) -> None:
        if id is None and rank_zero_only.rank == 0:
            id = _wandb_run_id(Path(save_dir), resuming)
        super().__init__(save_dir=save_dir, id=id, **kwargs)

    def finish(self) -> None:
        """End the wandb run, so that the next training of this process starts its own."""
        import wandb

        wandb.finish()


def _wandb_run_id(run_dir: Path, resuming: bool) -> str:
    path = run_dir / WANDB_RUN_ID
    if resuming and path.is_file():
        return path.read_text().strip()
    run_id = "".join(secrets.choice(string.ascii_lowercase + string.digits) for _ in range(8))  # as wandb's ids
    run_dir.mkdir(parents=True, exist_ok=True)
    path.write_text(run_id + "\n")
    return run_id
