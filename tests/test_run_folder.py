"""One training per run folder, decided before anything in it is touched: a resume with settings
that train something else, a folder held by another training, a folder that cannot be written, a
full disk while saving a checkpoint, and a longer resumed run's learning-rate schedule."""

from __future__ import annotations

import csv
import errno
import hashlib
import json
import logging
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from unittest import mock

import pytest
import torch
import yaml
from hydra.core.global_hydra import GlobalHydra

from hydra_helpers import TINY, composed
from rnnpose.checkpoint import checkpoint_config, load_checkpoint
from rnnpose.lightning_modules.checkpointing import AtomicCheckpointIO, CheckpointWriteError, TrainingInterrupted
from rnnpose.lightning_modules.schedules import BudgetSchedule, StretchableSchedule
from rnnpose.resume import COSINE, ResumeError, check_resume
from rnnpose.run_folder import LOCK_NAME, RunFolderError, RunLock, hold
from rnnpose.train import main, train

FAST = ["+experiment=quickstart", *TINY, "logger=csv", "evaluate=false", "callbacks.evaluation.baselines=[]"]


def _cli(run_dir: Path, *overrides: str, multirun: bool = False) -> None:
    """`python -m rnnpose.train FAST... hydra.run.dir=run_dir overrides...`, in this process
    (Hydra's callbacks included); a refusal is a SystemExit."""
    folder = f"hydra.sweep.dir={run_dir}" if multirun else f"hydra.run.dir={run_dir}"
    argv = ["rnnpose.train", *(["-m"] if multirun else []), *FAST, folder, *overrides]
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    GlobalHydra.instance().clear()
    try:
        with mock.patch.object(sys, "argv", argv):
            main()
    finally:  # Hydra configured this process's logging for the job: leave it as the other tests had it
        for handler in set(root.handlers) - set(handlers):
            handler.close()
        root.handlers[:], root.level = handlers, level
        GlobalHydra.instance().clear()


def _refused(run_dir: Path, *overrides: str, multirun: bool = False) -> str:
    with pytest.raises(SystemExit) as refusal:
        _cli(run_dir, *overrides, multirun=multirun)
    return str(refusal.value.code)


def _hashes(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A run folder written by the command line: 2 steps, .hydra/, checkpoints, CSV log, train.log."""
    run_dir = tmp_path_factory.mktemp("finished") / "run"
    _cli(run_dir)
    return run_dir


@pytest.fixture
def run_copy(finished, tmp_path) -> Path:
    shutil.copytree(finished, tmp_path / "run")
    return tmp_path / "run"


def _holder(folder: Path) -> subprocess.Popen:
    """Another process holding `folder`'s lock until it is killed."""
    code = ("import sys, time; from rnnpose.run_folder import RunLock; RunLock.acquire(sys.argv[1]); "
            "print('held', flush=True); time.sleep(600)")
    process = subprocess.Popen([sys.executable, "-c", code, str(folder)], stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == "held"
    return process


def _dead_pid() -> int:
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


# --- a resume is the run it claims ------------------------------------------------------------


def test_resume_with_another_setting_is_refused_and_touches_nothing(run_copy):
    before = _hashes(run_copy)
    message = _refused(run_copy, "trainer.max_steps=4", "module.optimizer.lr=1e-2", "seed=3")
    assert message.startswith(f"Error: cannot resume the run in {run_copy} (checkpoints/last.ckpt, step 2) with "
                              "this command's settings; they differ from the run's:")
    assert "  module.optimizer.lr: 0.0005 (the run) -> 0.01 (this command)" in message
    assert "  seed: 0 (the run) -> 3 (this command)" in message and "module.seed: 0" in message
    assert "  trainer.max_steps:" not in message  # raising it is allowed
    assert f"init_from={run_copy / 'checkpoints' / 'last.ckpt'} hydra.run.dir=NEW_DIR" in message
    assert _hashes(run_copy) == before  # .hydra/, checkpoints, logs, and no lock left


def test_resume_may_change_what_does_not_change_the_training(run_copy):
    config = (run_copy / ".hydra" / "config.yaml").read_bytes()
    _cli(run_copy, "callbacks.evaluation.every_n_train_steps=1", "data.val_size=4", "data.num_workers=1",
         "logger=none")
    assert (run_copy / ".hydra" / "config.yaml").read_bytes() == config  # the settings the run started with
    (entry,) = yaml.safe_load((run_copy / ".hydra" / "resumes.yaml").read_text())
    assert entry["step"] == 2 and "data.val_size=4" in entry["overrides"]
    assert entry["changed"]["data.val_size"] == {"run": 2, "now": 4}
    assert entry["changed"]["callbacks.evaluation.every_n_train_steps"] == {"run": 80, "now": 1}
    assert not (run_copy / LOCK_NAME).exists()


def test_allowed_and_refused_differences(finished):
    saved = checkpoint_config(load_checkpoint(finished / "checkpoints" / "last.ckpt"))
    saved["device"] = "cuda:0"
    checkpoint = {"hyper_parameters": {"config": saved}, "global_step": 1}  # mid-way: max_steps may grow
    path = finished / "checkpoints" / "last.ckpt"

    def changed(**keys):
        config = json.loads(json.dumps(saved))
        for key, value in keys.items():
            node = config
            *parents, leaf = key.split("__")
            for parent in parents:
                node = node.setdefault(parent, {})
            node[leaf] = value
        return config

    allowed = [{"device": "cuda:1"}, {"trainer__devices": [0]}, {"trainer__max_steps": 8},
               {"callbacks__model_checkpoint__every_n_minutes": 1}, {"logger": {}}, {"test_noises": {}},
               {"callbacks__probe": {"_target_": "x.Probe"}}, {"paths__output_dir": "/elsewhere"}]
    for keys in allowed:
        assert check_resume(checkpoint, path, changed(**keys), finished), keys
    refused = {"device": "cpu", "trainer__max_steps": 1, "trainer__max_time": "00:01:00:00", "trainer__accelerator": "mps",
               "callbacks__evaluation__monitor": "auc_adds", "data__batch_size": 4, "loss__w_corr": 1.0,
               "trainer__accumulate_grad_batches": 2, "init_from": "/weights.ckpt"}
    for key, value in refused.items():
        with pytest.raises(ResumeError, match=key.replace("__", r"\.")):
            check_resume(checkpoint, path, changed(**{key: value}), finished)
    with pytest.raises(ResumeError, match=r"(?s)init_from: null \(the run\) -> /weights.ckpt .*init_from= starts a new run"):
        check_resume(checkpoint, path, changed(init_from="/weights.ckpt"), finished)
    with pytest.raises(ResumeError, match=r"accumulate_grad_batches: \(not set\) \(the run\) -> 2"):
        check_resume(checkpoint, path, changed(trainer__accumulate_grad_batches=2), finished)
    with pytest.raises(ResumeError, match=rf"cannot resume the run of {path} \(step 1\) in /elsewhere with"):
        check_resume(checkpoint, path, changed(seed=1), "/elsewhere")  # ckpt_path=<another run's checkpoint>


def test_settings_written_by_earlier_code_resume(finished):
    """A run of data=synthetic_bop with the cosine schedule, its settings spelled as before the
    objects node held its own keys, before CosineSchedule and before loss.corr_shown_only, its
    models folder spelled through another path: the same training, so it resumes."""
    saved = checkpoint_config(load_checkpoint(finished / "checkpoints" / "last.ckpt"))
    current = json.loads(json.dumps(saved))
    current["data"]["objects"] = {"_target_": "rnnpose.objects.load_bop_models", "models_dir": "/lmo/models",
                                  "eval_models_dir": None, "obj_ids": [1, 5]}
    current["module"]["scheduler"] = {"_target_": COSINE, "_partial_": True, "eta_min": 0.0}
    old = json.loads(json.dumps(current))
    old["data"].update(_inputs_=["models_dir", "eval_models_dir", "obj_ids"], models_dir="/lmo/models",
                       eval_models_dir=None, obj_ids=[1, 5])
    old["module"]["scheduler"]["_target_"] = "torch.optim.lr_scheduler.CosineAnnealingLR"
    path = finished / "checkpoints" / "last.ckpt"
    assert check_resume({"hyper_parameters": {"config": old}, "global_step": 1}, path, current, finished) == []
    old["loss"].pop("corr_shown_only", None)  # before the key: L_corr on every pixel, as its False
    old["data"]["objects"]["models_dir"] = "/lmo/sub/../models"  # the same folder, spelled otherwise
    assert check_resume({"hyper_parameters": {"config": old}, "global_step": 1}, path, current, finished) == []
    current["loss"]["corr_shown_only"] = True
    with pytest.raises(ResumeError, match=r"loss\.corr_shown_only: False \(the run\) -> True"):
        check_resume({"hyper_parameters": {"config": old}, "global_step": 1}, path, current, finished)
    current["loss"]["corr_shown_only"] = False
    old["data"]["objects"]["models_dir"] = "/lmo/other"  # another folder
    with pytest.raises(ResumeError, match=r"data\.objects\.models_dir"):
        check_resume({"hyper_parameters": {"config": old}, "global_step": 1}, path, current, finished)
    old["data"]["objects"]["models_dir"] = "/lmo/models"
    old["data"]["objects"]["obj_ids"] = [1]  # another training still is one
    with pytest.raises(ResumeError, match=r"data\.objects\.obj_ids"):
        check_resume({"hyper_parameters": {"config": old}, "global_step": 1}, path, current, finished)


def _cosine_lrs(steps: int, end: int, resumed_at: int | None = None, new_end: int | None = None) -> list[float]:
    params = [torch.nn.Parameter(torch.zeros(1))]
    optimizer = torch.optim.Adam(params, lr=1.0)
    schedule = StretchableSchedule(torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=end), end)
    lrs = []
    for step in range(steps):
        if step == resumed_at:
            states = optimizer.state_dict(), schedule.state_dict()
            optimizer = torch.optim.Adam(params, lr=1.0)
            schedule = StretchableSchedule(torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=new_end),
                                           new_end)
            optimizer.load_state_dict(states[0])
            schedule.load_state_dict(json.loads(json.dumps(states[1])))  # as a checkpoint holds it
        lrs.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        schedule.step()
    return lrs


def test_a_raised_max_steps_stretches_the_rest_of_the_schedule():
    straight = _cosine_lrs(10, end=4)
    assert straight[:5] == pytest.approx([1.0, 0.853553, 0.5, 0.146447, 0.0], abs=1e-6)
    assert straight[5:] == [0.0] * 5  # no climb back up after the end
    resumed = _cosine_lrs(10, end=4, resumed_at=3, new_end=8)
    stretched = [0.5 * (1 + math.cos(math.pi * (0.75 + (s - 3) * 0.25 / 5))) for s in range(3, 9)]
    assert resumed[:3] == pytest.approx(straight[:3]) and resumed[3:9] == pytest.approx(stretched)
    assert resumed[9] == 0.0 and all(a >= b for a, b in zip(resumed, resumed[1:]))
    assert _cosine_lrs(10, end=4, resumed_at=2, new_end=4) == pytest.approx(straight)  # same length: as before
    ended = _cosine_lrs(10, end=4, resumed_at=5, new_end=8)  # resumed after its end (LR 0): the 8-step curve
    eight = [0.5 * (1 + math.cos(math.pi * s / 8)) for s in range(5, 9)]
    assert ended[:5] == pytest.approx(straight[:5]) and ended[5:9] == pytest.approx(eight) and ended[9] == 0.0


def test_budget_schedule_stretches_too():
    optimizer = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    trainer = mock.Mock(estimated_stepping_batches=100, callbacks=[])
    schedule = StretchableSchedule(BudgetSchedule(optimizer, trainer, warmup=0.1), 100)
    for _ in range(50):
        optimizer.step()
        schedule.step()
    at_50 = optimizer.param_groups[0]["lr"]
    trainer.estimated_stepping_batches = 200
    longer = StretchableSchedule(BudgetSchedule(optimizer, trainer, warmup=0.1), 200)
    longer.load_state_dict(schedule.state_dict())
    assert longer.progress(50) == pytest.approx(0.5) and longer.progress(200) == 1.0
    assert longer.get_lr()[0] == pytest.approx(at_50)


def test_training_resumed_with_more_steps_continues_its_learning_rate(tmp_path):
    settings = [*FAST, "trainer.log_every_n_steps=1", "callbacks.model_checkpoint.every_n_train_steps=2",
                "+callbacks.probe._target_=test_reliability.Probe", "+callbacks.probe.step=2",
                f"+callbacks.probe.signum={int(signal.SIGTERM)}"]
    with composed("train", [*settings, "trainer.max_steps=4"], tmp_path) as cfg, pytest.raises(TrainingInterrupted):
        train(cfg)  # SIGTERM in the third step: saved at step 3 of 4
    with composed("train", [*FAST, "trainer.log_every_n_steps=1", "trainer.max_steps=8"], tmp_path) as cfg:
        train(cfg)
    with open(tmp_path / "csv" / "version_0" / "metrics.csv", newline="") as file:
        lrs = {int(r["step"]): float(r["lr-Adam"]) for r in csv.DictReader(file) if r.get("lr-Adam")}
    base = 5e-4
    expected = {s: base * 0.5 * (1 + math.cos(math.pi * s / 4)) for s in range(3)}
    expected |= {s: base * 0.5 * (1 + math.cos(math.pi * (0.75 + (s - 3) * 0.25 / 5))) for s in range(3, 8)}
    assert lrs == pytest.approx(expected, rel=1e-5)


# --- one run per folder ---------------------------------------------------------------------


def test_a_held_folder_is_refused_then_taken_over_when_its_holder_died(run_copy):
    holder = _holder(run_copy)
    try:
        before = _hashes(run_copy)
        message = _refused(run_copy)
        assert message.startswith(f"Error: the run folder {run_copy} is held by another training: "
                                  f"pid {holder.pid}@{socket.gethostname()} since ")
        assert f"({run_copy / LOCK_NAME}). Wait for it to end, or give this command another folder" in message
        assert _hashes(run_copy) == before
    finally:
        holder.kill()
        holder.wait()
    stale = run_copy / "checkpoints" / f".last.ckpt.{_dead_pid()}.partial"
    stale.write_bytes(b"half a checkpoint")
    _cli(run_copy)  # the holder died: the same command runs (resumes the finished run, 0 steps)
    assert not stale.exists() and not (run_copy / LOCK_NAME).exists()


def test_a_multirun_job_in_a_held_folder_is_refused_before_hydra_writes_there(tmp_path):
    _cli(tmp_path / "sweep", "seed=0", multirun=True)
    job = tmp_path / "sweep" / "0"
    assert (job / ".hydra" / "config.yaml").is_file() and (job / "checkpoints" / "last.ckpt").is_file()
    holder = _holder(job)
    try:
        before = _hashes(job)
        message = _refused(tmp_path / "sweep", "seed=0", multirun=True)
        assert f"the run folder {job} is held by another training: pid {holder.pid}@" in message
        assert _hashes(job) == before
    finally:
        holder.kill()
        holder.wait()


def test_lock_rules(tmp_path, monkeypatch):
    monkeypatch.delenv("SLURM_JOB_ID", raising=False)
    lock = RunLock.acquire(tmp_path)
    record = json.loads((tmp_path / LOCK_NAME).read_text())
    assert record["pid"] == os.getpid() and record["host"] == socket.gethostname()
    assert RunLock.acquire(tmp_path) is None  # this process holds it already: the same run
    lock.release()
    assert not (tmp_path / LOCK_NAME).exists()

    # a stale lock of a dead process on this host is taken over
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": _dead_pid(), "host": socket.gethostname()}))
    RunLock.acquire(tmp_path).release()

    # another host's lock: refused, unless it is this SLURM job's (requeued, perhaps on another node)
    other = {"pid": 4242, "host": "node-17", "slurm_job_id": "991", "since": "2026-12-20 10:00:00 UTC"}
    (tmp_path / LOCK_NAME).write_text(json.dumps(other))
    with pytest.raises(RunFolderError, match=rf"held by another training: pid 4242@node-17 \(SLURM job 991\) since "
                                             rf"2026-12-20 10:00:00 UTC .*if that process is no longer running, "
                                             rf"delete {tmp_path / LOCK_NAME}"):
        RunLock.acquire(tmp_path)
    monkeypatch.setenv("SLURM_JOB_ID", "991")
    lock = RunLock.acquire(tmp_path)
    assert json.loads((tmp_path / LOCK_NAME).read_text())["slurm_job_id"] == "991"

    # DDP ranks of the run are the run
    for key, value in (("LOCAL_RANK", "1"), ("RANK", "3"), ("NODE_RANK", "1"), ("SLURM_PROCID", "2")):
        with monkeypatch.context() as env:
            env.setenv(key, value)
            assert RunLock.acquire(tmp_path / "other") is None and not (tmp_path / "other").exists()
    lock.release()


@pytest.mark.slow  # two trainings started at once from the command line
def test_cli_two_trainings_in_one_folder(tmp_path):
    from hydra_helpers import run_cli

    args = [*FAST, "trainer.max_steps=40", f"hydra.run.dir={tmp_path / 'run'}"]
    env = {**os.environ, "WANDB_MODE": "disabled"}
    first = subprocess.Popen([sys.executable, "-m", "rnnpose.train", *args], cwd=tmp_path, env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        while not (tmp_path / "run" / LOCK_NAME).exists():
            assert first.poll() is None
            time.sleep(0.1)
        second = run_cli("rnnpose.train", args, tmp_path)
        assert second.returncode == 1
        assert second.stderr.strip().splitlines()[-1].startswith(
            f"Error: the run folder {tmp_path / 'run'} is held by another training: pid {first.pid}@")
    finally:
        assert first.wait(timeout=600) == 0
    assert load_checkpoint(tmp_path / "run" / "checkpoints" / "last.ckpt")["global_step"] == 40


# --- a folder that cannot be written, a full disk ---------------------------------------------


def _mount_tmpfs(folder: Path, options: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True,
                            text=True)
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({result.stderr.strip()}); needs root with CAP_SYS_ADMIN")


@pytest.fixture
def mounts():
    mounted = []
    yield mounted
    for folder in reversed(mounted):
        subprocess.run(["umount", str(folder)], check=False)


@pytest.fixture
def unwritable(tmp_path, mounts) -> Path:
    """A folder this process cannot write: mode 555 for a user, a read-only file system for root."""
    folder = tmp_path / "readonly"
    if os.geteuid() != 0:
        folder.mkdir()
        (folder / "run").mkdir()
        folder.chmod(0o555)
        (folder / "run").chmod(0o555)
        yield folder
        (folder / "run").chmod(0o755)
        folder.chmod(0o755)
        return
    _mount_tmpfs(folder, "size=1m")
    mounts.append(folder)
    (folder / "run").mkdir()
    subprocess.run(["mount", "-o", "remount,ro", str(folder)], check=True)
    yield folder


def test_an_unwritable_run_folder_is_named_before_any_work(unwritable):
    message = _refused(unwritable / "run")
    assert message.startswith(f"Error: cannot write the run folder {unwritable / 'run'}: {unwritable / 'run'} is "
                              "owned by ")
    assert "with mode dr" in message and "and this process runs as" in message
    assert "Unable to configure handler" not in message
    message = _refused(unwritable / "new" / "run")
    assert f"cannot write {unwritable}, where the run folder {unwritable / 'new' / 'run'} would be made:" in message


def test_a_run_folder_under_a_file_is_named(tmp_path):
    (tmp_path / "notes.txt").write_text("")
    message = _refused(tmp_path / "notes.txt" / "run")
    assert message == (f"Error: cannot use the run folder {tmp_path / 'notes.txt' / 'run'}: {tmp_path / 'notes.txt'} "
                       "is a file, not a folder; choose another hydra.run.dir (or paths.log_dir)")


def test_a_full_disk_while_saving_names_the_file_and_keeps_the_old_checkpoint(tmp_path, mounts):
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, "size=1m")
    mounts.append(disk)
    writer, path = AtomicCheckpointIO(), disk / "checkpoints" / "last.ckpt"
    writer.save_checkpoint({"global_step": 1, "weights": torch.arange(1000.0)}, path)
    with pytest.raises(CheckpointWriteError) as error:
        writer.save_checkpoint({"global_step": 2, "weights": torch.zeros(1_000_000)}, path)  # 4 MB
    assert error.value.errno == errno.ENOSPC
    assert str(error.value).startswith(f"cannot save the checkpoint {path}: No space left on device (ENOSPC), ")
    assert "MiB free in" in str(error.value) and "; the previous last.ckpt is kept." in str(error.value)
    assert torch.load(path, weights_only=True)["global_step"] == 1
    assert [p.name for p in path.parent.iterdir()] == ["last.ckpt"]  # the partial file is gone


def test_a_full_disk_during_training(finished, tmp_path, mounts):
    size = (finished / "checkpoints" / "last.ckpt").stat().st_size
    run_dir = tmp_path / "run"
    _mount_tmpfs(run_dir / "checkpoints", f"size={int(size * 1.5)}")  # one checkpoint, not a second beside it
    mounts.append(run_dir / "checkpoints")
    with composed("train", [*FAST, "callbacks.model_checkpoint.every_n_train_steps=1"], run_dir) as cfg:
        with pytest.raises(CheckpointWriteError, match=rf"cannot save the checkpoint {run_dir}/checkpoints/last.ckpt: "
                                                       r"No space left on device \(ENOSPC\)"):
            train(cfg)
    assert load_checkpoint(run_dir / "checkpoints" / "last.ckpt")["global_step"] == 1
    assert not list((run_dir / "checkpoints").glob(".*.partial")) and not (run_dir / LOCK_NAME).exists()


def test_stale_partial_checkpoints_of_dead_processes_are_removed(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    dead = tmp_path / "checkpoints" / f".last.ckpt.{_dead_pid()}.partial"
    dead_hpc = tmp_path / f".hpc_ckpt_1.ckpt.{_dead_pid()}.partial"
    alive = tmp_path / "checkpoints" / f".best.ckpt.{os.getppid()}.partial"
    for partial in (dead, dead_hpc, alive):
        partial.write_bytes(b"partial")
    hold(tmp_path).release()
    assert not dead.exists() and not dead_hpc.exists() and alive.exists()
