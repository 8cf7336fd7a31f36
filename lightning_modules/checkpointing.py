"""What a training run keeps when it is killed: whole checkpoint files, the newest checkpoint every
few minutes (or steps) and on SIGTERM / Ctrl-C.

- `AtomicCheckpointIO` (the Trainer's `plugins`): every checkpoint the Trainer writes (last.ckpt,
  best.ckpt, Lightning's hpc_ckpt) goes to a temporary file in the same folder, is fsynced and
  renamed over the old one, so a kill during a save leaves the previous file whole; a failed write
  (a full disk) is a `CheckpointWriteError` naming the file and the cause. The hidden partial file
  of a process killed while writing is removed when the run starts again (`remove_stale_partials`).
- `LastCheckpoint` (`callbacks.model_checkpoint`): `last.ckpt` every `every_n_train_steps` steps
  or `every_n_minutes` (a `Period`), when training ends, and when the process gets SIGTERM (SLURM
  pre-emption, `scontrol requeue`, `kill`), SIGINT (Ctrl-C) or a SLURM time-limit signal (SIGUSR1
  of Lightning's auto-requeue, SIGUSR2 of submitit's): at the end of the step the ranks agree on the
  signal, all save, a time-limit signal goes on to its requeue handler, and training stops with
  `TrainingInterrupted`.

The CSV log that a resumed run continues is `loggers.ContinuedCSVLogger`'s.
"""

from __future__ import annotations

import errno
import logging
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable

import lightning as L
import torch
from lightning.pytorch.callbacks import Checkpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO

from .period import Period

log = logging.getLogger(__name__)

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
PARTIAL_SUFFIX = ".partial"  # `.<file name>.<pid>.partial`: a checkpoint being written
# The time-limit signals of the two SLURM requeue mechanisms: Lightning's SLURMEnvironment
# (auto-requeue, sweeps/slurm/train.sbatch) and submitit's (hydra/launcher=slurm). Handled only where
# such a handler is installed; after the save it runs, then training stops.
REQUEUE_SIGNALS = (signal.SIGUSR1, signal.SIGUSR2)


class AtomicCheckpointIO(TorchCheckpointIO):
    """Checkpoints written whole or not at all: a temporary file beside the target, flushed and
    fsynced, then `os.replace`d over it (an atomic rename on POSIX) and the folder fsynced.

    Lightning's own writer stages the file in the system's temporary folder and moves it, which is
    a copy into the existing file (truncated first) where that folder is on another file system,
    and fsyncs nothing. Remote paths (`s3://...`) are left to Lightning.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if storage_options is not None or "://" in str(path):
            return super().save_checkpoint(checkpoint, path, storage_options)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f".{path.name}.{os.getpid()}{PARTIAL_SUFFIX}")
        try:
            with open(partial, "wb") as file:
                torch.save(checkpoint, file)
                file.flush()
                os.fsync(file.fileno())
            os.replace(partial, path)
        except BaseException as err:
            partial.unlink(missing_ok=True)
            cause = _os_error(err)
            if cause is not None:
                raise CheckpointWriteError(path, cause) from None  # the message names the cause
            raise
        folder = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(folder)  # the rename itself reaches the disk
        finally:
            os.close(folder)


class CheckpointWriteError(OSError):
    """A checkpoint that could not be written (`errno` of the cause, e.g. ENOSPC); the file it
    would have replaced is kept as it was."""

    def __init__(self, path: Path, cause: OSError) -> None:
        super().__init__(cause.errno, cause.strerror, str(path))
        name = errno.errorcode.get(cause.errno, "") if cause.errno else ""
        detail = f"{cause.strerror or cause} ({name})" if name else str(cause.strerror or cause)
        free = _free_space(path.parent)
        kept = f"the previous {path.name} is kept" if path.is_file() else f"no earlier {path.name} existed"
        self.message = (f"cannot save the checkpoint {path}: {detail}{free}; {kept}. Free space there (or fix the "
                        "cause) and run the same command again to resume from the last checkpoint saved")

    def __str__(self) -> str:
        return self.message


def _os_error(err: BaseException) -> OSError | None:
    """The OSError behind `err` (torch reports a failed write as "unexpected pos ..." and keeps the
    file's own error as the context), or None."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, OSError) and err.errno:
            return err
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return None


def _free_space(folder: Path) -> str:
    try:
        stat = os.statvfs(folder)
    except OSError:
        return ""
    return f", {stat.f_bavail * stat.f_frsize / 2**20:.1f} MiB free in {folder}"


def remove_stale_partials(folder: str | Path, alive: Callable[[int], bool]) -> list[Path]:
    """Remove the hidden `.<name>.<pid>.partial` files that `AtomicCheckpointIO` left in `folder`
    when a process died while writing, those whose pid is not `alive` (on this host). Returns them."""
    removed = []
    for partial in Path(folder).glob(f".*{PARTIAL_SUFFIX}"):
        pid = partial.name[: -len(PARTIAL_SUFFIX)].rsplit(".", 1)[-1]
        if pid.isdigit() and not alive(int(pid)):
            partial.unlink(missing_ok=True)
            removed.append(partial)
    return removed


class TrainingInterrupted(Exception):
    """Training stopped on the signal `signum` (received by this rank or another) after `path` was
    saved at `step`."""

    def __init__(self, signum: int | None, step: int, path: Path) -> None:
        self.signum, self.step, self.path = signum, step, path
        name = signal.Signals(signum).name if signum else "a stop signal on another rank"
        super().__init__(f"{name} during training: saved {path} at step {step}")


class LastCheckpoint(Checkpoint):
    """Keep the newest training state as `<dirpath>/<filename>.ckpt`.

    Saved every `every_n_train_steps` steps or `every_n_minutes` of training since the last save
    (what a crash can lose), whichever comes first; always when training ends; and, with `save_on_signals`, at
    the end of the step during which the process got SIGTERM, SIGINT or a requeue signal
    (`REQUEUE_SIGNALS`, where a handler of one is installed); then, once Lightning has logged that
    step and before the next one (when training ends, for a signal in the last step: the final
    evaluation is left to the resumed run), a requeue signal's own handler runs (submitit's requeues
    the job and exits on rank 0; Lightning's saves its hpc_ckpt and requeues) and training stops with
    `TrainingInterrupted` (a second Ctrl-C stops at once, without saving). Under DDP the ranks
    decide together at every step end (the largest signal number of any rank, all-reduced), so a
    signal that reached one rank stops all of them at the same step, and each save is made by all
    ranks (rank 0 writes).
    Lightning orders checkpoint callbacks last, so a save holds the state the other callbacks
    reached in the same step.

    Args:
        dirpath: folder of the checkpoint; default `<default_root_dir>/checkpoints`.
        filename: its name without `.ckpt`.
        every_n_train_steps: save every N steps (None: by the clock only).
        every_n_minutes: save when this much training time has passed since the last save (None: by
            steps only; rank 0's clock decides, see `Period`).
        save_on_signals: handle SIGTERM, SIGINT and the requeue signals during training as above.
    """

    def __init__(self, dirpath: str | None = None, filename: str = "last", every_n_train_steps: int | None = None,
                 every_n_minutes: float | None = 10.0, save_on_signals: bool = True) -> None:
        self.period = Period(every_n_train_steps, every_n_minutes)
        self.dirpath, self.filename = dirpath, filename
        self.save_on_signals = save_on_signals
        self._signal: int | None = None
        self._stop: tuple[int, int, Path] | None = None  # (signal, step, checkpoint) once saved for it
        self._replaced: dict[int, Any] = {}

    def path(self, trainer: L.Trainer) -> Path:
        folder = Path(self.dirpath) if self.dirpath else Path(trainer.default_root_dir) / "checkpoints"
        return folder / f"{self.filename}.ckpt"

    def save(self, trainer: L.Trainer) -> Path:
        """Save now (every rank must call it), then flush the loggers so the logs reach this step."""
        path = self.path(trainer)
        trainer.save_checkpoint(path, weights_only=False)
        self.period.restart()
        for logger in trainer.loggers:
            logger.save()
        if trainer.is_global_zero:
            log.info("saved %s at step %d", path, trainer.global_step)
        return path

    # --- hooks ---------------------------------------------------------------------------
    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._signal, self._stop = None, None
        self.period.restart()
        if self.save_on_signals and not trainer.fast_dev_run:
            self._install()  # after Lightning's own SIGTERM handler, which this one replaces while training

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, batch,
                           batch_idx: int) -> None:
        if trainer.fast_dev_run:
            return
        signum = self._agreed_signal(trainer, pl_module)
        if signum or self.period.due(trainer):
            self._save_for(trainer, signum)

    def on_train_batch_start(self, trainer: L.Trainer, pl_module: L.LightningModule, batch, batch_idx: int) -> None:
        # The stop saved at the end of the last step comes here, once Lightning has logged that step.
        if self._stop is not None:
            self._interrupt(trainer)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.fast_dev_run:
            self._restore()
            return
        # A signal in the last step (or after it) stops here as in any other step: the final
        # evaluation is left to the resumed run, which may have the time the signal said is short.
        signum = self._agreed_signal(trainer, pl_module)
        if self._stop is None or self._stop[1] != trainer.global_step:
            self._save_for(trainer, signum)
        if self._stop is not None:
            self._interrupt(trainer)
        self._restore()

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        self._restore()

    # --- internals -----------------------------------------------------------------------
    def _agreed_signal(self, trainer: L.Trainer, pl_module: L.LightningModule) -> int:
        """The largest signal number any rank received (0: none); every rank must call it."""
        return int(trainer.strategy.reduce(torch.tensor(self._signal or 0, device=pl_module.device),
                                           reduce_op="max"))

    def _save_for(self, trainer: L.Trainer, signum: int) -> None:
        """Save now; with a signal (0: none), record the stop that follows at this step."""
        if signum and trainer.is_global_zero:
            log.warning("%s: the checkpoint is saved at the end of step %d, then training stops",
                        signal.Signals(signum).name, trainer.global_step)
        path = self.save(trainer)
        if signum:
            self._stop = (signum, trainer.global_step, path)

    def _interrupt(self, trainer: L.Trainer) -> None:
        """Flush the loggers, hand the saved stop's signal to the handler it replaced when that is a
        requeue mechanism's, and raise `TrainingInterrupted`."""
        signum, step, path = self._stop
        for logger in trainer.loggers:
            logger.save()
        requeue = self._replaced.get(signum) if signum in REQUEUE_SIGNALS else None
        self._restore()
        if callable(requeue):
            requeue(signum, None)  # submitit's exits here on rank 0
        raise TrainingInterrupted(signum, step, path)

    def _install(self) -> None:
        requeue = [s for s in REQUEUE_SIGNALS if callable(signal.getsignal(s))]  # a requeue mechanism's
        for signum in (*STOP_SIGNALS, *requeue):
            try:
                self._replaced[signum] = signal.signal(signum, self._on_signal)
            except ValueError:  # not the main thread: signals cannot be handled here
                return

    def _restore(self) -> None:
        for signum, handler in self._replaced.items():
            signal.signal(signum, handler)
        self._replaced = {}

    def _on_signal(self, signum: int, frame) -> None:
        if self._signal is not None:
            if signum == signal.SIGINT:
                raise KeyboardInterrupt  # Ctrl-C twice: stop now
            return
        self._signal = signum
        # Not through logging: a handler runs between two bytecodes of the main thread, which may be
        # inside a write to the same log file (a reentrant write raises and the line is lost). The
        # logged line comes with the save, at the step's end.
        again = " (Ctrl-C again: stop at once)" if signum == signal.SIGINT else ""
        os.write(2, f"{signal.Signals(signum).name}: the checkpoint is saved at the end of this step, then "
                    f"training stops{again}\n".encode())


def requeue_on_time_limit_after_training(is_global_zero: bool, requeue_signal: int = signal.SIGUSR1) -> bool:
    """Under SLURM (Lightning's `SLURMEnvironment`), keep the time-limit signal a requeue after the
    training: Lightning's auto-requeue handles `requeue_signal` only while `fit` runs, and one that
    comes later (in the final evaluation, or while the process ends) would kill the job by its
    default action, the job FAILED and its final evaluation lost. From the call on, the signal
    requeues the job (`scontrol requeue`, rank 0) and ends the process; the requeued job resumes at
    the last step, trains nothing and evaluates. Where a requeue mechanism other than Lightning's
    handles the signal (submitit: SIGUSR2), its handler stays. Returns whether the handler was set."""
    from lightning.fabric.plugins.environments import SLURMEnvironment

    if not SLURMEnvironment.detect() or callable(signal.getsignal(requeue_signal)):
        return False
    array, task = os.environ.get("SLURM_ARRAY_JOB_ID"), os.environ.get("SLURM_ARRAY_TASK_ID")
    job = f"{array}_{task}" if array and task else os.environ["SLURM_JOB_ID"]

    def requeue(signum: int, frame) -> None:
        log.warning("%s after the training: requeueing SLURM job %s; it resumes at the last step and evaluates",
                    signal.Signals(signum).name, job)
        if is_global_zero:
            subprocess.run(["scontrol", "requeue", job], check=False)
        sys.exit(0)

    signal.signal(requeue_signal, requeue)
    return True
