"""The command line killed for real: `kill -9` and the same command again, Ctrl-C to the process
group (a DataLoader worker included), and SIGTERM to rank 0 of a 2-process DDP run (the other
rank, which got no signal, stops at the same step)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hydra_helpers import TINY
from rnnpose.checkpoint import load_checkpoint

ENV = {**os.environ, "WANDB_MODE": "disabled", "PYOPENGL_PLATFORM": "egl", "HYDRA_FULL_ERROR": "1"}


def _start(args: list[str], cwd: Path, log: Path) -> subprocess.Popen:
    with open(log, "w") as out:
        return subprocess.Popen([sys.executable, "-m", "rnnpose.train", *args], cwd=cwd, env=ENV, stdout=out,
                                stderr=subprocess.STDOUT, text=True)


def _wait_for(text: str, log: Path, process: subprocess.Popen, timeout: float = 300) -> None:
    deadline = time.monotonic() + timeout
    while text not in log.read_text():
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            pytest.fail(f"no {text!r} in the output (exit {process.returncode}):\n{log.read_text()[-3000:]}")
        time.sleep(0.05)


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.is_file() else []


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")  # an exited child not yet reaped is not running


@pytest.mark.slow  # resuming after a crash is also tested in-process (test_reliability.py, test_train.py)
def test_cli_kill_9_then_the_same_command_resumes(tmp_path):
    run_dir = tmp_path / "run"
    args = ["+experiment=quickstart", *TINY, "trainer.max_steps=8", "callbacks.model_checkpoint.every_n_train_steps=3",
            "logger=csv", "evaluate=false", f"hydra.run.dir={run_dir}"]
    first = _start(args, tmp_path, tmp_path / "first.log")
    _wait_for("last.ckpt at step 3", tmp_path / "first.log", first)
    first.send_signal(signal.SIGKILL)
    assert first.wait(timeout=60) == -signal.SIGKILL
    saved = re.findall(r"last\.ckpt at step (\d+)", (tmp_path / "first.log").read_text())[-1]

    again = subprocess.run([sys.executable, "-m", "rnnpose.train", *args], cwd=tmp_path, env=ENV, capture_output=True,
                           text=True, timeout=600)
    output = again.stdout + again.stderr
    assert again.returncode == 0, output[-3000:]
    assert f"resuming from {run_dir / 'checkpoints' / 'last.ckpt'} at step {saved}" in output
    assert load_checkpoint(run_dir / "checkpoints" / "last.ckpt")["global_step"] == 8


@pytest.mark.slow  # SIGINT in a training is also tested in-process (test_reliability.py)
def test_cli_ctrl_c_to_the_process_group_with_a_worker(tmp_path):
    run_dir = tmp_path / "run"
    args = ["+experiment=quickstart", *TINY, "data.num_workers=1", "trainer.max_steps=200",
            "callbacks.model_checkpoint.every_n_train_steps=2", "logger=csv", f"hydra.run.dir={run_dir}"]
    log = tmp_path / "run.log"
    with open(log, "w") as out:
        process = subprocess.Popen([sys.executable, "-m", "rnnpose.train", *args], cwd=tmp_path, env=ENV, stdout=out,
                                   stderr=subprocess.STDOUT, start_new_session=True)
    _wait_for("last.ckpt at step 2", log, process)
    os.killpg(process.pid, signal.SIGINT)  # what a terminal sends: the worker gets it too
    assert process.wait(timeout=120) == 128 + signal.SIGINT, log.read_text()[-3000:]
    saved = load_checkpoint(run_dir / "checkpoints" / "last.ckpt")["global_step"]
    assert f"SIGINT during training: saved {run_dir / 'checkpoints' / 'last.ckpt'} at step {saved}" in log.read_text()
    assert "Error" not in log.read_text()


@pytest.mark.slow  # a two-rank DDP run
def test_cli_sigterm_to_rank_0_stops_both_ddp_ranks(tmp_path):
    run_dir = tmp_path / "run"
    args = ["+experiment=quickstart", *TINY, "trainer=ddp_cpu", "data.train_size=8", "trainer.max_steps=200",
            "callbacks.model_checkpoint.every_n_train_steps=2", "logger=csv", f"hydra.run.dir={run_dir}"]
    log = tmp_path / "ddp.log"
    rank_0 = _start(args, tmp_path, log)
    _wait_for("last.ckpt at step 2", log, rank_0)
    others = _children(rank_0.pid)
    rank_0.send_signal(signal.SIGTERM)  # rank 1 gets none
    assert rank_0.wait(timeout=120) == 128 + signal.SIGTERM, log.read_text()[-3000:]
    output = log.read_text()
    saved = load_checkpoint(run_dir / "checkpoints" / "last.ckpt")["global_step"]
    # the ranks agree on the signal: rank 1, which got none, names rank 0's and stopped at the same step
    assert output.count(f"SIGTERM during training: saved {run_dir / 'checkpoints' / 'last.ckpt'} at step {saved}") == 2
    assert saved < 200 and not (run_dir / "metrics.json").exists()
    deadline = time.monotonic() + 60
    while any(map(_running, others)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert others and not any(map(_running, others)), "rank 1 is still running"
