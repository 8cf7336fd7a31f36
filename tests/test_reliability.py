"""No training lost to a crash: last.ckpt every N steps or minutes and on SIGTERM / Ctrl-C, atomic
checkpoint files, exact resumes in the run directory; and inputs that used to compose silently
fail naming their keys."""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import re
import signal
import time

import lightning as L
import pytest
import torch

from hydra_helpers import TINY, composed
from rnnpose.checkpoint import CheckpointError, load_checkpoint
from rnnpose.data_modules.synthetic_datamodule import StreamSampler
from rnnpose.hydra_utils import instantiate_loggers, resume_path
from rnnpose.lightning_modules import period
from rnnpose.lightning_modules.callbacks import EvaluationCallback
from rnnpose.lightning_modules.checkpointing import (AtomicCheckpointIO, TrainingInterrupted,
                                                      requeue_on_time_limit_after_training)
from rnnpose.lightning_modules.loggers import WANDB_RUN_ID
from rnnpose.train import train

FAST = ["logger=csv", "callbacks.evaluation.baselines=[]"]
CLOCK = [0.0]  # minutes * 60, set by FakeClock


def _train(run_dir, *overrides):
    with composed("train", ["+experiment=quickstart", *TINY, *FAST, *overrides], run_dir) as cfg:
        return train(cfg)


class Probe(L.Callback):
    """At the start of the step after `step` steps: send `signum` to this process, or else crash."""

    def __init__(self, step: int, signum: int | None = None) -> None:
        self.step, self.signum = step, signum

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.global_step == self.step:
            if self.signum is None:
                raise RuntimeError("simulated crash")
            os.kill(os.getpid(), self.signum)


class FakeClock(L.Callback):
    """Four minutes of training a step (it runs before the checkpoint callback, which Lightning puts last)."""

    def on_train_batch_end(self, trainer, *args) -> None:
        CLOCK[0] = trainer.global_step * 240.0


def _probe(**kwargs) -> list[str]:
    return [f"+callbacks.probe._target_={__name__}.Probe", *(f"+callbacks.probe.{k}={v}" for k, v in kwargs.items())]


@pytest.fixture
def saves(monkeypatch) -> list[tuple[str, int]]:
    """(file name, global step) of every checkpoint written, through the atomic writer."""
    record = []
    original = AtomicCheckpointIO.save_checkpoint

    def spy(self, checkpoint, path, storage_options=None):
        record.append((os.path.basename(path), checkpoint["global_step"]))
        return original(self, checkpoint, path, storage_options)

    monkeypatch.setattr(AtomicCheckpointIO, "save_checkpoint", spy)
    return record


def _evaluation_state(run_dir) -> dict:
    callbacks = load_checkpoint(run_dir / "checkpoints" / "last.ckpt")["callbacks"]
    (state,) = [v for k, v in callbacks.items() if k.startswith("EvaluationCallback")]
    return state


def _csv_losses(run_dir) -> dict[int, float]:
    """train/loss_step per step of metrics.csv; of a step logged twice (trained again after a crash), the later row."""
    with open(run_dir / "csv" / "version_0" / "metrics.csv", newline="") as file:
        return {int(r["step"]): float(r["train/loss_step"]) for r in csv.DictReader(file) if r["train/loss_step"]}


# --- keeping the newest checkpoint ----------------------------------------------------------


def test_last_checkpoint_every_n_train_steps(tmp_path, saves):
    _train(tmp_path, "evaluate=false", "trainer.max_steps=5", "callbacks.model_checkpoint.every_n_train_steps=2")
    assert [step for name, step in saves if name == "last.ckpt"] == [2, 4, 5]  # and when training ends


def test_time_interval_is_the_default(tmp_path, saves, monkeypatch):
    monkeypatch.setattr(period, "monotonic", lambda: CLOCK[0])
    CLOCK[0] = 0.0
    with composed("train", ["+experiment=quickstart"], tmp_path) as cfg:
        assert cfg.callbacks.model_checkpoint.every_n_train_steps is None
        assert cfg.callbacks.model_checkpoint.every_n_minutes == 10
    _train(tmp_path, "evaluate=false", "trainer.max_steps=7", f"+callbacks.clock._target_={__name__}.FakeClock",
           "callbacks.evaluation.every_n_minutes=null")  # the same clock would evaluate at every step
    assert [step for name, step in saves if name == "last.ckpt"] == [3, 6, 7]  # 12 minutes, 12 more, the end


def test_a_save_failing_half_way_leaves_the_previous_checkpoint(tmp_path, monkeypatch):
    writer, path = AtomicCheckpointIO(), tmp_path / "checkpoints" / "last.ckpt"
    writer.save_checkpoint({"global_step": 1, "weights": torch.arange(10_000.0)}, path)
    real_save = torch.save

    def half_then_fail(obj, file, *args, **kwargs):
        buffer = io.BytesIO()
        real_save(obj, buffer)
        file.write(buffer.getvalue()[: buffer.tell() // 2])
        raise OSError("No space left on device")

    monkeypatch.setattr(torch, "save", half_then_fail)
    with pytest.raises(OSError, match="No space left"):
        writer.save_checkpoint({"global_step": 2, "weights": torch.zeros(10_000)}, path)
    monkeypatch.undo()
    checkpoint = torch.load(path, weights_only=True)
    assert checkpoint["global_step"] == 1 and torch.equal(checkpoint["weights"], torch.arange(10_000.0))
    assert [p.name for p in path.parent.iterdir()] == ["last.ckpt"]  # the partial file is gone


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_saves_the_step_it_arrived_in_and_stops(signum, tmp_path, capfd, caplog):
    """The handler says so at once on stderr (not through logging: the main thread may be inside a
    write to the same log file); the logged line comes with the save."""
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    with pytest.raises(TrainingInterrupted) as stop, caplog.at_level(logging.WARNING):
        _train(tmp_path, "trainer.max_steps=20", *_probe(step=2, signum=int(signum)))  # arrives in the third step
    assert stop.value.signum == signum and stop.value.step == 3
    name = signal.Signals(signum).name
    assert f"{name}: the checkpoint is saved at the end of this step, then training stops" in capfd.readouterr().err
    assert f"{name}: the checkpoint is saved at the end of step 3, then training stops" in caplog.text
    assert load_checkpoint(tmp_path / "checkpoints" / "last.ckpt")["global_step"] == 3
    assert not (tmp_path / "metrics.json").exists()  # stopped: no final evaluation
    assert {s: signal.getsignal(s) for s in handlers} == handlers


@pytest.mark.parametrize("signum", [signal.SIGUSR1, signal.SIGUSR2])
def test_requeue_signal_saves_the_step_then_hands_over_to_its_requeue_handler(signum, tmp_path):
    """A SLURM time-limit signal (Lightning's SIGUSR1, submitit's SIGUSR2) where its requeue handler
    is installed: last.ckpt of the step it arrived in is written first, then that handler runs once."""
    calls = []

    def requeue(received, frame):
        calls.append((received, load_checkpoint(tmp_path / "checkpoints" / "last.ckpt")["global_step"]))

    previous = signal.signal(signum, requeue)
    try:
        with pytest.raises(TrainingInterrupted) as stop:
            _train(tmp_path, "trainer.max_steps=20", *_probe(step=2, signum=int(signum)))
        assert signal.getsignal(signum) is requeue  # the handler of the mechanism, back after training
    finally:
        signal.signal(signum, previous)
    assert stop.value.signum == signum and stop.value.step == 3
    assert calls == [(signum, 3)]


def test_signal_in_the_last_step_stops_before_the_final_evaluation_and_resume_evaluates(tmp_path):
    """A time-limit signal during the last step is handled as in any other: saved at that step, the
    requeue handler runs and training stops (the final evaluation may not fit in the time left); the
    requeued job resumes at trainer.max_steps, trains nothing and evaluates."""
    calls = []
    previous = signal.signal(signal.SIGUSR2, lambda received, frame: calls.append(received))
    try:
        with pytest.raises(TrainingInterrupted) as stop:
            _train(tmp_path, "trainer.max_steps=3", *_probe(step=2, signum=int(signal.SIGUSR2)))
    finally:
        signal.signal(signal.SIGUSR2, previous)
    assert stop.value.step == 3 and calls == [signal.SIGUSR2]
    assert not (tmp_path / "metrics.json").exists()
    record = _train(tmp_path, "trainer.max_steps=3", "auto_resume=true")
    assert record["weights"]["step"] == 3 and (tmp_path / "metrics.json").is_file()


def test_time_limit_signal_after_the_training_requeues_the_job(tmp_path, monkeypatch):
    """Under SLURM, a time-limit signal after `fit` (Lightning's handler gone) requeues the job
    (`scontrol requeue`, rank 0) and ends the process, instead of killing it by the default action;
    a signal that a requeue mechanism still handles (submitit's) is left to it."""
    calls = tmp_path / "scontrol.args"
    scontrol = tmp_path / "bin" / "scontrol"
    scontrol.parent.mkdir()
    scontrol.write_text(f"#!/bin/sh\necho \"$@\" >> {calls}\n")
    scontrol.chmod(0o755)
    monkeypatch.setenv("PATH", f"{scontrol.parent}:{os.environ['PATH']}")
    for key, value in {"SLURM_NTASKS": "2", "SLURM_JOB_NAME": "rnnpose", "SLURM_JOB_ID": "77"}.items():
        monkeypatch.setenv(key, value)
    previous = signal.signal(signal.SIGUSR1, signal.SIG_DFL)
    try:
        assert requeue_on_time_limit_after_training(is_global_zero=True)
        with pytest.raises(SystemExit):
            os.kill(os.getpid(), signal.SIGUSR1)
            time.sleep(1)  # the handler runs here
        assert calls.read_text().split() == ["requeue", "77"]
        def mechanism(signum, frame):
            pass

        signal.signal(signal.SIGUSR1, mechanism)
        assert not requeue_on_time_limit_after_training(is_global_zero=True)
        assert signal.getsignal(signal.SIGUSR1) is mechanism
    finally:
        signal.signal(signal.SIGUSR1, previous)


# --- resuming -----------------------------------------------------------------------------


@pytest.mark.parametrize("workers", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_crash_and_resume_repeat_the_uninterrupted_run(workers, tmp_path, caplog):
    """Six steps straight, against: a checkpoint at step 3 (mid-epoch: 2 steps an epoch), a crash
    after step 4, the same command again. Losses, evaluations and best checkpoint agree, also where
    a DataLoader worker draws the first indices before the trainer has restored its step."""
    settings = ["evaluate=false", "trainer.max_steps=6", "callbacks.model_checkpoint.every_n_train_steps=3",
                "callbacks.evaluation.every_n_train_steps=2", f"data.num_workers={workers}"]
    straight, crashed = tmp_path / "straight", tmp_path / "crashed"
    _train(straight, *settings)
    with pytest.raises(RuntimeError, match="simulated crash"):
        _train(crashed, *settings, *_probe(step=4))
    with caplog.at_level(logging.INFO, logger="rnnpose.train"):
        _train(crashed, *settings)
    assert f"resuming from {crashed / 'checkpoints' / 'last.ckpt'} at step 3" in caplog.text

    expected, resumed = _evaluation_state(straight), _evaluation_state(crashed)
    assert [h["step"] for h in resumed["history"]] == [1, 2, 3, 4, 5, 6]
    for a, b in zip(expected["history"], resumed["history"]):
        assert b == pytest.approx(a, rel=1e-6, abs=1e-7)
    assert [e["step"] for e in resumed["evaluations"]] == [2, 4, 6]
    assert resumed["evaluations"] == expected["evaluations"]
    assert (resumed["best_step"], resumed["best_score"]) == (expected["best_step"], expected["best_score"])
    # the CSV logger went on in version_0; step 3 (0-based), lost in the crash, was logged again
    assert _csv_losses(crashed) == pytest.approx(_csv_losses(straight), rel=1e-6)
    assert sorted(p.name for p in (crashed / "csv").iterdir()) == ["version_0"]


def test_stream_sampler_follows_the_step():
    step = [0]
    ranks = [StreamSampler(list(range(8)), 2, num_replicas=2, rank=r, step=lambda: step[0]) for r in (0, 1)]
    assert len(ranks[0]) == 4  # 2 steps of batch 2 an epoch
    assert list(ranks[0]) == [0, 1, 4, 5] and list(ranks[1]) == [2, 3, 6, 7]
    step[0] = 3  # resumed in the middle of the second epoch: its last step only
    assert list(ranks[0]) == [12, 13] and list(ranks[1]) == [14, 15]
    alone = StreamSampler(list(range(8)), 2)  # no trainer: the epochs follow one another
    assert list(alone) == list(range(8)) and list(alone) == list(range(8, 16))
    with pytest.raises(ValueError, match="no batch of 4"):
        StreamSampler(list(range(3)), 4)


def test_furthest_checkpoint_of_the_run_directory_resumes(tmp_path):
    """last.ckpt or an hpc_ckpt of Lightning's SLURM requeue, whichever holds the later step; at the
    same step last.ckpt (saved at the step's end; the hpc_ckpt, saved at the next step's start, would
    resume logging one step further)."""
    last, hpc = tmp_path / "checkpoints" / "last.ckpt", tmp_path / "hpc_ckpt_1.ckpt"
    last.parent.mkdir()
    torch.save({"global_step": 18}, last)
    torch.save({"global_step": 18}, hpc)  # written after last.ckpt, at the same step
    assert resume_path(None, tmp_path, auto_resume=True) == str(last)
    torch.save({"global_step": 30}, hpc)  # a requeue without LastCheckpoint's save on signals
    assert resume_path(None, tmp_path, auto_resume=True) == str(hpc)
    hpc.write_bytes(b"not a checkpoint")
    assert resume_path(None, tmp_path, auto_resume=True) == str(last)
    assert resume_path(None, tmp_path, auto_resume=False) is None


def test_wandb_run_id_is_kept_in_the_run_directory(tmp_path):
    with composed("train", ["logger=wandb"], tmp_path) as cfg:
        (first,) = instantiate_loggers(cfg.logger, resuming=False)
        (resumed,) = instantiate_loggers(cfg.logger, resuming=True)
        (fresh,) = instantiate_loggers(cfg.logger, resuming=False)
    assert first._wandb_init["id"] == resumed._wandb_init["id"] != fresh._wandb_init["id"]
    assert resumed._wandb_init["resume"] == "allow"
    assert (tmp_path / WANDB_RUN_ID).read_text().strip() == fresh._wandb_init["id"]


def test_final_evaluation_of_the_best_and_of_the_last_weights(tmp_path, monkeypatch):
    monkeypatch.setattr(EvaluationCallback, "_improves", lambda self, score: self.best_score is None)
    record = _train(tmp_path, "trainer.max_steps=3", "callbacks.evaluation.every_n_train_steps=1")
    assert record["weights"] == {"checkpoint": "best", "step": 1}
    assert record["last"]["weights"] == {"checkpoint": "last", "step": 3} and set(record["last"]["mean"])
    assert json.loads((tmp_path / "metrics.json").read_text()) == record
    assert json.loads((tmp_path / "final_last" / "metrics.json").read_text())["weights"] == record["last"]["weights"]


# --- inputs that fail clearly -------------------------------------------------------------


def test_training_set_smaller_than_a_batch_fails_naming_the_keys(tmp_path):
    with pytest.raises(ValueError, match=r"data.train_size=1 holds no training batch of data.batch_size=2"):
        _train(tmp_path, "data.train_size=1")
    assert not (tmp_path / "metrics.json").exists()


def test_zero_max_steps_fails_naming_the_key(tmp_path):
    with pytest.raises(ValueError, match=r"trainer.max_steps=0 trains nothing"):
        _train(tmp_path, "trainer.max_steps=0")
    assert not (tmp_path / "metrics.json").exists()


@pytest.mark.parametrize("task", ["train", "evaluate"])
def test_zero_cycles_fail_clearly(task, tmp_path):
    with pytest.raises(Exception, match=r"num_cycles must be >= 1, got 0"):
        if task == "train":
            _train(tmp_path, "model.num_cycles=0")
        else:
            _evaluate(tmp_path, "refiner=oracle", "model.num_cycles=0")


def _evaluate(run_dir, *overrides):
    from rnnpose.evaluate import run

    with composed("evaluate", ["data.test_size=2", "data.patch_size=64", "data.objects.num_points=128",
                               "data.num_workers=0", *overrides], run_dir) as cfg:
        return run(cfg)


@pytest.mark.parametrize("task", ["train", "evaluate"])
def test_unknown_split_fails_clearly(task, tmp_path):
    with pytest.raises(ValueError, match=r"split='foo': choose val or test"):
        _train(tmp_path, "eval_split=foo") if task == "train" else _evaluate(tmp_path, "refiner=identity", "split=foo")
    assert not (tmp_path / "checkpoints").exists()  # before any training


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
@pytest.mark.parametrize("task", ["train", "evaluate"])
def test_cuda_without_a_gpu_fails_clearly(task, tmp_path):
    with pytest.raises(ValueError, match=r"device=cuda but this machine has no CUDA GPU"):
        _train(tmp_path, "device=cuda") if task == "train" else _evaluate(tmp_path, "refiner=identity", "device=cuda")
    assert not (tmp_path / "checkpoints").exists()


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A run directory trained for 2 steps with the small network (update_block.hidden_dim 64)."""
    run_dir = tmp_path_factory.mktemp("trained")
    _train(run_dir, "evaluate=false")
    return run_dir


def test_resume_with_another_network_names_the_difference(trained, tmp_path):
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "checkpoints" / "last.ckpt").write_bytes((trained / "checkpoints" / "last.ckpt").read_bytes())
    with pytest.raises(CheckpointError) as error:
        _train(run_dir, "trainer.max_steps=4", "model.field.update_block.hidden_dim=128")
    message = str(error.value)
    assert message.startswith(f"cannot resume the run in {run_dir} (checkpoints/last.ckpt, step 2) with this "
                              "command's settings; they differ from the run's:\n")
    assert "\n  model.field.update_block.hidden_dim: 64 (the run) -> 128 (this command)\n" in message
    assert "start a new run in another folder (hydra.run.dir=NEW_DIR)" in message and "size mismatch" not in message


def test_checkpoint_without_a_config_names_the_mismatch(trained, tmp_path):
    checkpoint = load_checkpoint(trained / "checkpoints" / "last.ckpt")
    del checkpoint["hyper_parameters"]["config"]
    path = tmp_path / "no_config.ckpt"
    torch.save(checkpoint, path)
    with pytest.raises(CheckpointError) as error:
        _train(tmp_path / "run", f"ckpt_path={path}", "model.field.update_block.hidden_dim=128")
    message = str(error.value)
    assert "no_config.ckpt holds no run configuration and does not fit this run's network" in message
    assert re.search(r": net\.\S+ is [\d x]+ there and [\d x]+ here \(\d+ tensors of other shapes", message)
    assert "\n" not in message
