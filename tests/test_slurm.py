"""The SLURM path on a real SLURM: the two-node cluster of sweeps/slurm/local_cluster.sh (cluster name
rnnpose-local, with accounting). The quickstart multirun through hydra/launcher=slurm, two-node DDP
both ways (the launcher, the sbatch script) against one process with the same global batch, a job
requeued from outside and one past its time limit resuming where they were stopped, the ablation
sweep with a failing job, and the script's up/down. Each training is a few steps of the tiny
quickstart model. Skipped unless `scontrol show config` reports that cluster: nothing is ever
submitted to another one.

    sweeps/slurm/local_cluster.sh up && eval "$(sweeps/slurm/local_cluster.sh env)"
    python -m pytest -m slurm
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import lightning as L
import pytest
import torch
from hydra.utils import instantiate

from hydra_helpers import REPO, TINY, composed, run_cli
from rnnpose.ablation import apply_ablations
from rnnpose.hydra_utils import instantiate_datamodule

pytestmark = pytest.mark.slurm

CLUSTER = "rnnpose-local"
SCRIPT = REPO / "sweeps" / "slurm" / "local_cluster.sh"
SBATCH = REPO / "sweeps" / "slurm" / "train.sbatch"
QUICK = ["+experiment=quickstart", *TINY, "logger=csv"]
# The DDP comparison: 2 ranks x batch 2 against one process that computes each step's 4 samples as
# the ranks split them (rank r's batch at step g: samples (2g + r) * 2 + j), backpropagates the mean
# of the two halves' losses and steps plain SGD. DDP averages the two ranks' gradients, (a + b) / 2,
# which equals a / 2 + b / 2 bit for bit, so the weights must be identical after any number of steps
# (also across a requeue). The terms that are not a function of the samples alone are off: the
# descriptor loss (it samples pixels per rank: seed, step, rank), the schedule and the gradient
# clipping (both the trainer's, not the step's). One process at batch 4 in one piece is not
# comparable past a step: its rounding differs at 1e-4 after one step and the recurrent solver
# amplifies it (6 % after 3 steps).
DDP = [*QUICK, "loss.w_desc=0", "evaluate=false", "callbacks.evaluation.baselines=[]",
       "module.optimizer._target_=torch.optim.SGD", "module.optimizer.lr=0.01", "~module.scheduler",
       "trainer.gradient_clip_val=null"]


def _cluster_name() -> str | None:
    try:
        shown = subprocess.run(["scontrol", "show", "config"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    found = re.search(r"^ClusterName\s*=\s*(\S+)", shown.stdout, re.M)
    return found.group(1) if found else None


@pytest.fixture(scope="module", autouse=True)
def local_cluster():
    name = _cluster_name()
    if name != CLUSTER:
        pytest.skip(f"needs the local SLURM cluster {CLUSTER} (sweeps/slurm/local_cluster.sh up, then "
                    f"eval \"$(sweeps/slurm/local_cluster.sh env)\"); scontrol reports {name or 'no cluster'}")
    # This process waits for the cluster's jobs: one thread, so that no OpenMP worker of its own
    # (spinning where the machine was idle at its start, rnnpose.runtime) takes a core from them.
    torch.set_num_threads(1)


def _sacct(job: str) -> list[dict]:
    """sacct's allocation rows of `job` (an id, or an array's id for all its tasks)."""
    fields = ["JobID", "State", "Start", "End", "NodeList"]
    out = subprocess.run(["sacct", "-n", "-X", "-P", "-j", job, "-o", ",".join(fields)], capture_output=True,
                         text=True, timeout=60, check=True).stdout
    return [dict(zip(fields, line.split("|"))) for line in out.splitlines() if line]


def _array(sweep: Path) -> str:
    """The SLURM array job of a sweep (submitit's folder of its submission script)."""
    (array,) = [p.name for p in (sweep / ".submitit").iterdir() if p.name.isdigit()]
    return array


def _wait_for(predicate, what: str, timeout: float):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if value := predicate():
            return value
        time.sleep(1)
    raise AssertionError(f"{what}: not within {timeout:.0f} s")


def _job_ended(job: str) -> str | None:
    states = {row["State"].split()[0] for row in _sacct(job)}
    return ",".join(sorted(states)) if states and not states & {"PENDING", "RUNNING", "REQUEUED"} else None


def _logged_steps(run_dir: Path) -> list[int]:
    """The steps of the train/loss_step rows of the run's CSV log (every version)."""
    steps = []
    for path in sorted(run_dir.glob("csv/version_*/metrics.csv")):
        with open(path, newline="") as file:
            steps += [int(row["step"]) for row in csv.DictReader(file) if row.get("train/loss_step")]
    return sorted(steps)


def _saved_on(log: str, signal_name: str) -> list[int]:
    """The steps at which `log` says a checkpoint was saved on `signal_name` (the line logged with
    the save; the later "during training" line may be cut short by the requeue that ends the job)."""
    return [int(s) for s in re.findall(signal_name + r": the checkpoint is saved at the end of step (\d+)", log)]


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=False)["state_dict"]


def rank_split_weights(steps: int, out: Path) -> None:
    """Write to `out` the initial weights and those of one process after `steps` steps of 2 ranks'
    batches of 2, computed as DDP splits them; the network built as train() builds it."""
    overrides = [*DDP, f"data.train_size={4 * steps}", f"trainer.max_steps={steps}"]
    with composed("train", overrides, out.parent) as cfg:
        apply_ablations(cfg)
        L.seed_everything(cfg.seed, workers=True)
        datamodule = instantiate_datamodule(cfg.data)
        module = instantiate(cfg.module, _partial_=True)(
            net=instantiate(cfg.model), loss=instantiate(cfg.loss), renderer=instantiate(cfg.renderer),
            patch_size=datamodule.patch_size, patch_padding=datamodule.patch_padding)
    initial = {k: v.clone() for k, v in module.state_dict().items()}
    datamodule.setup("fit")
    module.objects = datamodule.objects
    loader = datamodule.train_dataloader()
    optimizer = module.optimizer_factory(params=module.parameters())
    module.train()
    for step in range(steps):
        optimizer.zero_grad()
        for rank in range(2):
            first = (2 * step + rank) * 2
            batch = loader.collate_fn([loader.dataset[i] for i in range(first, first + 2)])
            (module.training_step(batch, 0) / 2).backward()
        optimizer.step()
    torch.save({"initial": initial, "trained": module.state_dict()}, out)


@pytest.fixture(scope="module")
def rank_split(tmp_path_factory) -> callable:
    """(initial, trained) weights of `rank_split_weights`, once per step count, computed in a process
    of its own: this one keeps no PyTorch threads that would compete with the cluster's jobs."""
    runs = {}

    def weights(steps: int) -> tuple[dict, dict]:
        if steps not in runs:
            out = tmp_path_factory.mktemp(f"rank_split_{steps}") / "weights.pt"
            code = (f"import sys; sys.path.insert(0, {str(REPO / 'tests')!r}); from pathlib import Path; "
                    f"from test_slurm import rank_split_weights; rank_split_weights({steps}, Path({str(out)!r}))")
            done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900)
            assert done.returncode == 0, done.stderr[-3000:]
            saved = torch.load(out, weights_only=False)
            runs[steps] = saved["initial"], saved["trained"]
        return runs[steps]

    return weights


def _compare_with_one_process(checkpoint: Path, steps: int, rank_split, way: str) -> None:
    initial, one = rank_split(steps)
    ddp = _weights(checkpoint)
    keys = [k for k in one if one[k].is_floating_point()]
    assert ddp.keys() == one.keys()
    moved = sum(float(((one[k].double() - initial[k].double()) ** 2).sum()) for k in keys) ** 0.5
    different = [k for k in keys if not torch.equal(ddp[k], one[k])]
    largest = max(float((ddp[k] - one[k]).abs().max()) for k in keys)
    print(f"two-node DDP ({way}) against one process, {steps} steps: the weights moved {moved:.3e} (L2); "
          f"{len(different)} of {len(keys)} tensors differ, by at most {largest:.1e}")
    assert moved > 0 and not different, different[:5]


# --- the launcher ---------------------------------------------------------------------------------


def test_quickstart_multirun_through_the_slurm_launcher(tmp_path):
    """No resource override: the request follows the trainer (CPU, one task, workers + 1 CPUs)."""
    sweep = tmp_path / "sweep"
    result = run_cli("rnnpose.train", ["-m", *QUICK, "ablation=full,no_sim_score", "hydra/launcher=slurm",
                                       f"hydra.sweep.dir={sweep}"], tmp_path)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-3000:]
    assert "sacct" not in output  # submitit's "Bypassing sacct error" where there is no accounting
    for job in ("0", "1"):
        assert json.loads((sweep / job / "metrics.json").read_text())["weights"]["step"] == 2
    array = _array(sweep)
    assert _wait_for(lambda: _job_ended(array), "the jobs' end", 120) == "COMPLETED" and len(_sacct(array)) == 2


def test_two_node_ddp_through_the_launcher_equals_one_process(tmp_path, rank_split):
    sweep, steps = tmp_path / "sweep", 3
    result = run_cli("rnnpose.train", ["-m", *DDP, f"data.train_size={4 * steps}", f"trainer.max_steps={steps}",
                                       "hydra/launcher=slurm",
                                       "trainer=ddp",
                                       "trainer.num_nodes=2", "trainer.devices=1", f"hydra.sweep.dir={sweep}"],
                     tmp_path)
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    (job,) = [p for p in (sweep / ".submitit").iterdir() if (p / f"{p.name}_0_log.err").is_file()]
    rank0, rank1 = ((job / f"{job.name}_{rank}_log.err").read_text() for rank in (0, 1))
    assert "distributed_backend=gloo" in rank0 and "Starting with 2 processes" in rank0
    assert "MEMBER: 1/2" in rank0 and "MEMBER: 2/2" in rank1
    assert {row["NodeList"] for row in _sacct(job.name)} == {"n[1-2]"}
    checkpoint = sweep / "0" / "checkpoints" / "last.ckpt"
    assert torch.load(checkpoint, weights_only=False)["global_step"] == steps
    _compare_with_one_process(checkpoint, steps, rank_split, "launcher")


def test_time_limit_saves_requeues_and_resumes_under_the_launcher(tmp_path):
    """--time=2 with submitit's USR2 60 s before it (SLURM checks time limits every 30 s, so it comes
    60-90 s after each start; a larger delay can send it before submitit's handler is installed,
    which kills the job): each time it comes during training, last.ckpt is saved at that step,
    submitit requeues the job, and the job resumes there, until it reaches trainer.max_steps (a signal
    after the last step also stops before the final evaluation). The quickstart's patch and crop
    sizes: steps of 1-3 s, 60 of them so that the first attempt is training when the signal comes."""
    sweep, steps = tmp_path / "sweep", 60
    result = run_cli("rnnpose.train", ["-m", *QUICK, "data.patch_size=128", "model.crop_size=96",
                                       "callbacks.evaluation.baselines=[]", f"trainer.max_steps={steps}",
                                       "trainer.max_epochs=-1", "hydra/launcher=slurm", "hydra.launcher.timeout_min=2",
                                       "hydra.launcher.signal_delay_s=60", "hydra.launcher.max_num_timeout=10",
                                       f"hydra.sweep.dir={sweep}"], tmp_path, timeout=900)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-3000:]
    log = (sweep / "0" / "train.log").read_text()
    saved = _saved_on(log, "SIGUSR2")
    resumed = [int(s) for s in re.findall(r"resuming from \S+last\.ckpt at step (\d+)", log)]
    print(f"time limit (launcher): saved at steps {saved} on the signal, resumed at steps {resumed}")
    assert saved and 0 < saved[0] < steps and set(saved) <= set(resumed) and resumed == sorted(resumed)
    assert _logged_steps(sweep / "0") == list(range(steps))  # continuous: no step trained twice
    assert json.loads((sweep / "0" / "metrics.json").read_text())["weights"]["step"] == steps
    last_stop = max(m.start() for m in re.finditer(r"resuming from \S+ at step (\d+)", log) if int(m.group(1)) < steps)
    assert "written to" not in log[:last_stop]  # an attempt stopped in training has no final evaluation
    assert "written to" in log[last_stop:] and (sweep / "0" / "curves.png").is_file()


def test_ablation_sweep_with_a_failing_job(tmp_path):
    """2 ablations x 2 seeds as one array, two at a time; job #1 (full, seed 1) gets a training set
    smaller than a batch: the launcher names it with its log, the other three finish and the table
    is collected from them."""
    sweep = tmp_path / "sweep"
    result = run_cli("rnnpose.train", ["+experiment=ablation_study", *TINY, "logger=csv", "ablation=full,no_sim_score",
                                       "seed=0,1", "hydra/launcher=slurm", "hydra.launcher.array_parallelism=2",
                                       "data.train_size='${oc.select:bad_train_size.job${hydra:job.num},4}'",
                                       "+bad_train_size.job1=1", f"hydra.sweep.dir={sweep}"], tmp_path)
    output = result.stdout + result.stderr
    assert result.returncode != 0  # the sweep reports its failed job
    failed = re.search(r"#1 \(ablation=full seed=1 .*; SLURM job (\S+)\) failed: ValueError: data\.train_size=1 "
                       r".*; its log: (\S+)", output)
    assert failed, output[-3000:]
    assert Path(failed.group(2)).is_file() and "data.train_size=1" in Path(failed.group(2)).read_text()
    assert "1 of 4 jobs failed: #1" in output
    finished = sorted(p.parent.name for p in sweep.glob("*/metrics.json"))
    assert finished == ["full_seed0", "no_sim_score_seed0", "no_sim_score_seed1"]
    array = failed.group(1).split("_")[0]
    # submitit reads a task's result as soon as its pickle is written; SLURM ends the task a moment later
    assert _wait_for(lambda: _job_ended(array), "the array's end", 120) == "COMPLETED"  # a failed training, not a lost job
    rows = _sacct(array)
    assert len(rows) == 4 and {row["State"] for row in rows} == {"COMPLETED"}
    starts = sorted((row["Start"], row["End"]) for row in rows)
    assert all(sum(s <= start < e for s, e in starts) <= 2 for start, _ in starts)  # two at a time

    table = subprocess.run([sys.executable, str(REPO / "sweeps" / "ablation_table.py"), str(sweep)],
                           capture_output=True, text=True, timeout=300)
    assert table.returncode == 0, table.stderr[-3000:]
    assert "full_seed0" in table.stdout and "no_sim_score_seed1" in table.stdout
    assert "full_seed1" not in table.stdout


# --- the sbatch script ----------------------------------------------------------------------------


def _submit(folder: Path, sbatch_options: list[str], overrides: list[str]) -> str:
    env = {**os.environ, "PYTHON": sys.executable, "WANDB_MODE": "disabled", "PYOPENGL_PLATFORM": "egl"}
    result = subprocess.run([str(SBATCH), "--parsable", *sbatch_options, "--", *overrides], cwd=folder, env=env,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    return result.stdout.strip().split(";")[0]


def test_two_node_ddp_by_sbatch_requeued_from_outside_resumes_where_it_was(tmp_path, rank_split):
    """The sbatch script on both nodes; `scontrol requeue` once training has passed step 2: every rank
    saves at the step it is at (SIGTERM), the job comes back in the same run directory, resumes there
    and ends at trainer.max_steps, each step logged once, with the weights of one process that
    trained without interruption."""
    steps = 12
    job = _submit(tmp_path, ["--cpus-per-task=1"],
                  [*DDP, f"data.train_size={4 * steps}", f"trainer.max_steps={steps}",
                   "callbacks.model_checkpoint.every_n_train_steps=2"])
    run_dir = tmp_path / "logs" / "train" / "slurm" / job
    _wait_for(lambda: (run_dir / "checkpoints" / "last.ckpt").is_file(), "the save at step 2", 300)
    subprocess.run(["scontrol", "requeue", job], check=True, timeout=60)
    assert _wait_for(lambda: _job_ended(job), "the requeued job's end", 400) == "COMPLETED"
    (row,) = _sacct(job)
    shown = subprocess.run(["scontrol", "show", "job", job], capture_output=True, text=True, timeout=60).stdout
    assert row["NodeList"] == "n[1-2]" and "Restarts=1 " in shown
    out = (tmp_path / "logs" / "slurm" / f"rnnpose-{job}.out").read_text()
    assert "0: " in out and "1: " in out  # every rank's lines, labelled
    assert "Starting with 2 processes" in out
    rank0 = "\n".join(line for line in out.splitlines() if line.startswith("0: "))
    signalled = _saved_on(rank0, "SIGTERM")
    resumed = [int(s) for s in re.findall(r"resuming from \S+last\.ckpt at step (\d+)", rank0)]
    print(f"requeue (sbatch): saves at steps {signalled}, resumed at {resumed}")
    assert "SIGTERM: the checkpoint is saved at the end of this step" in out  # at once, on stderr
    assert resumed == signalled and 2 <= resumed[0] < steps
    assert _logged_steps(run_dir) == list(range(steps))
    assert torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=False)["global_step"] == steps
    _compare_with_one_process(run_dir / "checkpoints" / "last.ckpt", steps, rank_split, "sbatch, requeued")


def test_two_node_ddp_by_sbatch_past_its_time_limit_resumes_where_it_was(tmp_path):
    """The sbatch script on both nodes with --time=2 and Lightning's SIGUSR1 60 s before it (it came
    20-60 s after each start, SLURM sending it up to a minute early): every rank saves last.ckpt at the end of the step it is in, Lightning
    saves its hpc_ckpt and requeues the job (its own mechanism: no submitit here), and the job resumes
    in the same run directory, until trainer.max_steps, each step logged once."""
    steps = 60  # of the quickstart's patch and crop sizes, 1-3 s each: the first attempt trains past the signal
    job = _submit(tmp_path, ["--cpus-per-task=1", "--time=2", "--signal=SIGUSR1@60"],
                  [*DDP, "data.patch_size=128", "model.crop_size=96", f"data.train_size={4 * steps}",
                   f"trainer.max_steps={steps}"])
    run_dir = tmp_path / "logs" / "train" / "slurm" / job
    assert _wait_for(lambda: _job_ended(job), "the job's end", 1200) == "COMPLETED"
    out = (tmp_path / "logs" / "slurm" / f"rnnpose-{job}.out").read_text()
    rank0 = "\n".join(line for line in out.splitlines() if line.startswith("0: "))
    signalled = _saved_on(rank0, "SIGUSR1")
    resumed = [int(s) for s in re.findall(r"resuming from \S+\.ckpt at step (\d+)", rank0)]
    print(f"time limit (sbatch): saves at steps {signalled}, resumed at {resumed}")
    assert not re.search(r"submitit (INFO|WARNING)", out)  # Lightning's requeue alone
    assert "SIGUSR1: the checkpoint is saved at the end of this step" in out
    # a signal after the last step requeues too: the job then resumes at trainer.max_steps
    assert signalled and resumed[:len(signalled)] == signalled and set(resumed[len(signalled):]) <= {steps}
    assert 0 < resumed[0] < steps
    assert _logged_steps(run_dir) == list(range(steps))
    assert torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=False)["global_step"] == steps


# --- the cluster script ---------------------------------------------------------------------------


def _etc() -> dict[str, str]:
    """What /etc holds: every file's content (a digest) or link target (a rewritten file with the
    same content counts as the same)."""
    found = {}
    for root, _, files in os.walk("/etc"):
        for name in files:
            path = os.path.join(root, name)
            try:
                found[path] = (os.readlink(path) if os.path.islink(path)
                               else hashlib.sha256(Path(path).read_bytes()).hexdigest())
            except OSError:
                pass
    return found


def _daemons() -> dict[str, int]:
    folder = Path(os.environ.get("RNNPOSE_SLURM_DIR", "/tmp/rnnpose-slurm")) / "run"
    return {p.stem: int(p.read_text()) for p in folder.glob("*.pid")}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _marked(marker: str) -> list[int]:
    """The pids of the processes whose command line holds `marker`."""
    found = subprocess.run(["pgrep", "-f", marker], capture_output=True, text=True)
    return [int(pid) for pid in found.stdout.split()]


def _script(command: str) -> subprocess.CompletedProcess:
    result = subprocess.run([str(SCRIPT), command], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    return result


def test_down_stops_its_daemons_and_leaves_etc_as_it_was(tmp_path):
    """down, up, down: the first down cancels a job still running (none of its processes outlives the
    cluster), the second leaves /etc as the first did and no daemon of the cluster; then up again
    for whatever runs next."""
    started = _daemons()
    assert set(started) == {"munged", "mariadb", "slurmdbd", "slurmctld", "slurmd-n1", "slurmd-n2"}
    marker = f"rnnpose-down-{os.getpid()}"
    job = subprocess.run(["sbatch", "--parsable", "-o", str(tmp_path / "sleep.out"), "--wrap",
                          f"{sys.executable} -c 'import time; time.sleep(600)' {marker}"], capture_output=True,
                         text=True, timeout=60, check=True).stdout.strip().split(";")[0]
    _wait_for(lambda: _marked(marker), "the sleeping job's start", 120)
    try:
        down = _script("down")
        assert f"cancelled the jobs in the queue: {job}" in down.stdout
        assert not _marked(marker)  # the job's process went with it
        assert not any(_alive(pid) for pid in started.values()) and not _daemons()
        etc = _etc()
        up = _script("up")
        seconds = int(re.search(r"sacct answering \((\d+) s\)", up.stdout).group(1))
        print(f"local_cluster.sh up (installed): {seconds} s")
        again = _daemons()
        assert len(again) == 6 and all(_alive(pid) for pid in again.values())
        _script("down")
        assert not any(_alive(pid) for pid in again.values())
        assert _etc() == etc
    finally:
        _script("up")
