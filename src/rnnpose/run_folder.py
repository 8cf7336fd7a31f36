"""One training per run folder, checked before anything in the folder is touched.

- `check_writable`: a run folder this user cannot write is an error naming the folder and its
  permissions, before Hydra opens its log file there.
- `RunLock`: `<run folder>/run.lock`, taken by the process that launches the run (not by DDP
  ranks, `rank_of_a_run`) and released when it exits. It records pid@host (and the SLURM job id):
  a second training in the folder is an error naming the folder and the holder; the lock of a
  process that died on this host is taken over, as is one of the same SLURM job (a requeued job,
  perhaps on another node).
- `RunFolderGuard`, a Hydra callback (`hydra.callbacks.run_folder` of conf/train.yaml): these checks
  and `rnnpose.resume.check_resume` run before Hydra writes into the run folder (`on_run_start`; a
  multirun job's in `on_job_start`, with Hydra's log file opened lazily), and `.hydra/` is written
  by the guard after them (Hydra's own `output_subdir` is off): a refused command leaves the run it
  found byte for byte as it was. A resumed run keeps the `.hydra/` it started with; the settings a
  resume changed are appended to `.hydra/resumes.yaml`.
"""

from __future__ import annotations

import atexit
import copy
import fcntl
import json
import logging
import os
import pwd
import socket
import stat
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

log = logging.getLogger(__name__)

LOCK_NAME = "run.lock"
# A process with one of these set to another value than 0 is a rank of a run launched elsewhere
# (Lightning's DDP children, torchrun, srun tasks).
RANK_VARIABLES = ("RANK", "LOCAL_RANK", "NODE_RANK", "GROUP_RANK", "SLURM_PROCID")


class RunFolderError(RuntimeError):
    """A run folder that this command cannot use."""


def rank_of_a_run() -> bool:
    """Whether this process is a rank other than 0 of a run that another process launched (and holds)."""
    return any(os.environ.get(key, "0") != "0" for key in RANK_VARIABLES)


def check_writable(folder: str | Path) -> None:
    """Raise RunFolderError, naming the folder and its permissions, where this user cannot create
    or write `folder` (the folder, or its nearest existing parent)."""
    folder = Path(folder).absolute()
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise RunFolderError(f"cannot use the run folder {folder}: {existing} is a file, not a folder; "
                             "choose another hydra.run.dir (or paths.log_dir)")
    if not os.access(existing, os.W_OK | os.X_OK):
        what = f"the run folder {folder}" if existing == folder else f"{existing}, where the run folder {folder} would be made"
        raise RunFolderError(f"cannot write {what}: {_permissions(existing)}; make it writable or choose another "
                             "hydra.run.dir (or paths.log_dir)")


def _permissions(path: Path) -> str:
    info = path.stat()
    owner = _user(info.st_uid)
    me = f"{_user(os.geteuid())} (uid {os.geteuid()})"
    read_only = " on a read-only file system" if _read_only(path) else ""
    return f"{path} is owned by {owner} with mode {stat.filemode(info.st_mode)}{read_only}, and this process runs as {me}"


def _user(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return str(uid)


def _read_only(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def pid_alive(pid: int, started: int | None = None) -> bool:
    """Whether process `pid` runs on this host (and, given `started`, is the one that started then:
    its start time in clock ticks since boot, so that a reused pid is not taken for it)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process: it exists
    return started is None or _start_time(pid) in (None, started)


def _start_time(pid: int) -> int | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[19]) if fields[0] not in ("Z", "X") else -1  # field 22 of proc(5): starttime


def _this_process() -> dict[str, Any]:
    record = {"pid": os.getpid(), "host": socket.gethostname(), "started": _start_time(os.getpid()),
              "since": time.strftime("%Y-%m-%d %H:%M:%S %Z")}
    if os.environ.get("SLURM_JOB_ID"):
        record["slurm_job_id"] = os.environ["SLURM_JOB_ID"]
    return record


def describe(record: dict[str, Any]) -> str:
    """pid@host (SLURM job ...) since ..."""
    text = f"pid {record.get('pid', '?')}@{record.get('host', '?')}"
    if record.get("slurm_job_id"):
        text += f" (SLURM job {record['slurm_job_id']})"
    return text + (f" since {record['since']}" if record.get("since") else "")


class RunLock:
    """The lock of one run folder, held by this process until `release` (or its exit)."""

    _held: dict[Path, "RunLock"] = {}  # by folder: a second acquire in the same process is the same run

    def __init__(self, folder: Path, fd: int) -> None:
        self.folder, self.path, self.fd = folder, folder / LOCK_NAME, fd

    @classmethod
    def acquire(cls, folder: str | Path) -> "RunLock | None":
        """Hold `folder` for this process (None for a rank of a run launched elsewhere, and where this
        process holds it already). Raises RunFolderError naming the folder and the holder."""
        folder = Path(folder).absolute()
        if rank_of_a_run() or folder in cls._held:
            return None
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / LOCK_NAME
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                locked = True
            except BlockingIOError:
                locked = False
            except OSError:  # a file system without flock: the record decides alone
                locked = True
            try:
                if os.stat(path).st_ino == os.fstat(fd).st_ino:
                    break  # else its holder removed it meanwhile: lock the new one
            except FileNotFoundError:
                pass
            os.close(fd)
        record = _read_record(fd)
        if not locked or _holds(record):
            os.close(fd)
            hint = ""
            if locked and record.get("host") != socket.gethostname():
                hint = f"; if that process is no longer running, delete {path}"
            raise RunFolderError(f"the run folder {folder} is held by another training: {describe(record)} ({path}). "
                                 f"Wait for it to end, or give this command another folder (hydra.run.dir=DIR){hint}")
        if record:
            log.info("%s: taking over the lock of %s, which is no longer running", folder, describe(record))
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(_this_process()) + "\n").encode(), 0)
        os.fsync(fd)
        lock = cls(folder, fd)
        cls._held[folder] = lock
        atexit.register(lock.release)
        return lock

    def release(self) -> None:
        if RunLock._held.get(self.folder) is not self:
            return
        del RunLock._held[self.folder]
        atexit.unregister(self.release)
        try:
            if os.stat(self.path).st_ino == os.fstat(self.fd).st_ino:
                os.unlink(self.path)
        except FileNotFoundError:
            pass
        os.close(self.fd)


def _read_record(fd: int) -> dict[str, Any]:
    for _ in range(20):  # a holder writes its record right after creating the file
        text = os.pread(fd, 4096, 0).decode(errors="replace").strip()
        if text:
            try:
                return json.loads(text)
            except json.JSONDecodeError:
                return {"pid": text}
        time.sleep(0.05)
    return {}


def _holds(record: dict[str, Any]) -> bool:
    """Whether the process of a lock `record` (found unlocked) may still run the folder's training."""
    if not record or not str(record.get("pid", "")).isdigit():
        return False
    if record.get("host") == socket.gethostname():
        return int(record["pid"]) != os.getpid() and pid_alive(int(record["pid"]), record.get("started"))
    # Another host: its pid cannot be checked here. A requeued SLURM job takes its own lock over.
    return not (record.get("slurm_job_id") and record.get("slurm_job_id") == os.environ.get("SLURM_JOB_ID"))


def hold(folder: str | Path) -> RunLock | None:
    """Check that `folder` can be written and take its lock; then remove the partial checkpoint
    files that dead processes of this host left there (`remove_stale_partials`)."""
    from rnnpose.lightning_modules.checkpointing import remove_stale_partials

    folder = Path(folder).absolute()
    check_writable(folder)
    lock = RunLock.acquire(folder)
    if lock is not None:
        for place in (folder, folder / "checkpoints"):
            for partial in remove_stale_partials(place, pid_alive):
                log.info("removed %s, left by a process that died while writing it", partial)
    return lock


class RunFolderGuard(Callback):
    """Hydra callback of `rnnpose.train`: writability, the lock and the resume check before Hydra
    touches the run folder, then `.hydra/` (see the module's docstring).

    Args:
        output_subdir: the folder of the run's saved configuration, as Hydra's `hydra.output_subdir`.
    """

    def __init__(self, output_subdir: str | None = ".hydra") -> None:
        self.output_subdir = output_subdir
        self.lock: RunLock | None = None
        self.resume: tuple[int, list] | None = None  # (step, allowed differences) of a resumed run

    # Hydra turns an exception of a callback into a warning and goes on: a refusal is a SystemExit
    # with the message (printed alone, exit status 1).
    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        with _refusal():
            self._check(config, str(config.hydra.run.dir))

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        with _refusal():
            check_writable(str(config.hydra.sweep.dir))

    def on_job_start(self, config: DictConfig, **kwargs: Any) -> None:
        with _refusal():
            if config.hydra.mode == RunMode.MULTIRUN:
                self._check(config, config.hydra.runtime.output_dir)
            self._save(config)

    def on_job_end(self, config: DictConfig, job_return: Any, **kwargs: Any) -> None:
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    # ------------------------------------------------------------------------------------
    def _check(self, config: DictConfig, output_dir: str) -> None:
        self.resume = None
        if rank_of_a_run():
            return
        self.lock = hold(output_dir)
        try:
            self.resume = _resume_check(config, os.path.abspath(output_dir))
        except BaseException:
            if self.lock is not None:
                self.lock.release()
                self.lock = None
            raise

    def _save(self, config: DictConfig) -> None:
        if self.output_subdir is None or rank_of_a_run():
            return
        folder = Path(config.hydra.runtime.output_dir) / self.output_subdir
        if self.resume is not None and (folder / "config.yaml").is_file():
            step, changes = self.resume
            if changes:
                entry = {"step": step, "overrides": list(config.hydra.overrides.task),
                         "changed": {key: {"run": old, "now": new} for key, old, new in changes}}
                with open(folder / "resumes.yaml", "a") as file:
                    file.write(OmegaConf.to_yaml([entry]))
            return  # the run keeps the configuration it started with
        folder.mkdir(parents=True, exist_ok=True)
        task = copy.deepcopy(config)
        with read_write(task), open_dict(task):
            del task["hydra"]
        for name, node in (("config.yaml", task), ("hydra.yaml", OmegaConf.masked_copy(config, "hydra")),
                           ("overrides.yaml", config.hydra.overrides.task)):
            (folder / name).write_text(OmegaConf.to_yaml(node))


@contextmanager
def _refusal() -> Iterator[None]:
    from rnnpose.checkpoint import CheckpointError

    try:
        yield
    except (RunFolderError, CheckpointError, FileNotFoundError) as err:
        raise SystemExit(f"Error: {err}") from None


def _resume_check(config: DictConfig, output_dir: str) -> tuple[int, list] | None:
    """(the step it resumes at, the allowed differences of settings) where the command `config`
    (with its `hydra` node) resumes a checkpoint in `output_dir`, else None; ResumeError where it
    may not resume (`rnnpose.resume.check_resume`)."""
    from rnnpose.ablation import apply_ablations
    from rnnpose.checkpoint import CheckpointError, load_settings
    from rnnpose.hydra_utils import plain, resume_path
    from rnnpose.resume import check_resume

    ckpt_path = resume_path(config.get("ckpt_path"), output_dir, config.get("auto_resume", False))
    if ckpt_path is None:
        return None
    previous = HydraConfig.instance().cfg
    job = copy.deepcopy(config)
    with read_write(job.hydra.runtime), open_dict(job.hydra.runtime):
        job.hydra.runtime.output_dir = output_dir
    HydraConfig.instance().set_config(job)
    try:
        with read_write(job), open_dict(job):
            del job["hydra"]
        apply_ablations(job)
        current = plain(job)
        checkpoint = load_settings(ckpt_path)
        changes = check_resume(checkpoint, ckpt_path, current, output_dir)
    except (CheckpointError, FileNotFoundError):
        raise
    except Exception as err:  # a config that does not resolve: `train` reports it, before training
        log.debug("resume check left to the training: %s", err)
        return -1, []
    finally:
        HydraConfig.instance().cfg = previous
    return int(checkpoint.get("global_step", 0)), changes

