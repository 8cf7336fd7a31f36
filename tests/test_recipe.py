"""The training recipe's parts: the budget schedule, the noise curriculum, cycles at training vs.
refinement, the held-out evaluation on a clock, and the final comparison under several noises."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import pytest
import torch

from hydra.utils import instantiate
from omegaconf import OmegaConf

from hydra_helpers import CONF, TINY, composed
from rnnpose.data_modules.synthetic import NoiseCurriculum, SampleSettings, SyntheticPoseDataset
from rnnpose.geometry.perturb import DEEPIM_TRAIN
from rnnpose.lightning_modules.rnnpose_module import RNNPoseModule
from rnnpose.lightning_modules.schedules import BudgetSchedule, warmup_cosine
from rnnpose.objects import builtin_objects
from rnnpose.render.pyrender_backend import PyrenderRenderer
from rnnpose.train import train


def test_warmup_cosine_shape():
    assert warmup_cosine(0.0, 0.01) == pytest.approx(1e-3) and warmup_cosine(0.005, 0.01) == pytest.approx(0.5)
    assert warmup_cosine(0.01, 0.01) == pytest.approx(1.0) and warmup_cosine(1.0, 0.01) == pytest.approx(0.0)
    assert warmup_cosine(0.5, 0.0) == pytest.approx(0.5) and warmup_cosine(1.0, 0.0, final=0.1) == pytest.approx(0.1)
    # the RNNPose code's one-cycle: 1e-5 -> 1e-4 over the first 1 % (start 0.1 of the peak), then the cosine
    assert warmup_cosine(0.0, 0.01, start=0.1) == pytest.approx(0.1)
    assert warmup_cosine(0.005, 0.01, start=0.1) == pytest.approx(0.55)
    assert warmup_cosine(0.01, 0.01, start=0.1) == pytest.approx(1.0)


def test_budget_schedule_ends_with_whichever_budget_binds():
    from lightning.pytorch.callbacks import Timer

    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    steps_only = SimpleNamespace(estimated_stepping_batches=1000, callbacks=[])
    schedule = BudgetSchedule(opt, steps_only, warmup=0.0)
    for _ in range(500):
        opt.step()
        schedule.step()
    assert opt.param_groups[0]["lr"] == pytest.approx(0.5)  # half of the steps: half of the cosine
    timer = Timer(duration=dict(seconds=100))
    timer.time_elapsed = lambda stage="train": 75.0  # three quarters of the time spent at step 0
    opt2 = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    clocked = BudgetSchedule(opt2, SimpleNamespace(estimated_stepping_batches=1000, callbacks=[timer]), warmup=0.0)
    assert opt2.param_groups[0]["lr"] == pytest.approx(0.5 * (1 + math.cos(math.pi * 0.75)))
    assert clocked.final == 0.0


# The learning rate of the first 8 steps of a 6-step training at lr 0.5, per schedule (recorded).
SCHEDULE_LRS = {
    ("cosine", ()): [0.5, 0.4665063509461097, 0.375, 0.25, 0.12500000000000006, 0.03349364905389032, 0.0, 0.0],
    ("cosine", (("eta_min", 0.1),)): [0.5, 0.47320508075688783, 0.4, 0.30000000000000004, 0.20000000000000007,
                                      0.12679491924311226, 0.1, 0.1],
    ("budget", ()): [0.0005, 0.4697358159051549, 0.3795519886043989, 0.253966490958702, 0.12729710099410801,
                     0.03415778361095226, 0.0, 0.0],
    ("budget", (("warmup", 0.3), ("start", 0.1), ("final", 0.2))): [
        0.05, 0.3, 0.4977661652450257, 0.4246979603717467, 0.2850539812827152, 0.1533896256340347, 0.1, 0.1],
}


@pytest.mark.parametrize(("schedule", "settings"), list(SCHEDULE_LRS))
def test_each_schedule_gives_the_recorded_learning_rates(schedule, settings):
    cfg = OmegaConf.merge(OmegaConf.load(CONF / "schedule" / f"{schedule}.yaml"), dict(settings))
    module = RNNPoseModule(net=torch.nn.Linear(1, 1), loss=None, scheduler=instantiate(cfg),
                           optimizer=lambda params: torch.optim.SGD(params, lr=0.5))
    module._trainer = SimpleNamespace(estimated_stepping_batches=6, callbacks=[])
    configured = module.configure_optimizers()
    optimizer, scheduler = configured["optimizer"], configured["lr_scheduler"]["scheduler"]
    lrs = []
    for _ in range(8):
        lrs.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert lrs == SCHEDULE_LRS[schedule, settings]


def test_noise_curriculum_grows_along_the_stream():
    curriculum = NoiseCurriculum(start=0.25, samples=100)
    assert [curriculum.scale(i) for i in (0, 50, 100, 1000)] == [0.25, 0.625, 1.0, 1.0]
    objects = builtin_objects(num_points=128)
    data = SyntheticPoseDataset(objects, PyrenderRenderer(), length=4, split="train",
                                settings=SampleSettings(patch_size=64, occlusion=None), noise=DEEPIM_TRAIN,
                                curriculum=NoiseCurriculum(start=0.01, samples=10**6))

    def angle(sample):
        R = sample["T_init"][:3, :3].double() @ sample["T_gt"][:3, :3].double().T
        return math.degrees(math.acos(max(-1.0, min(1.0, (float(R.trace()) - 1) / 2))))

    early = [angle(data[i]) for i in range(8)]
    assert max(early) < 2.0  # 1% of 15-degree sigmas
    with pytest.raises(ValueError, match="curriculum"):
        NoiseCurriculum(start=0.0)


def test_final_evaluation_under_two_noises_with_the_baselines(tmp_path):
    with composed("train", ["+experiment=quickstart", *TINY, "logger=csv", "data.test_size=7",
                            "final_baselines=[identity]"], tmp_path) as cfg:
        assert cfg.data.eval_noise.rot_sigma_deg == 15.0  # the quickstart tests under the training noise
        record = train(cfg)
    robust = json.loads((tmp_path / "metrics_paper_robust.json").read_text())
    assert robust["noise"] == "paper_robust" and robust["weights"] == record["weights"]
    assert set(record["baselines"]) == {"identity"} and set(robust["baselines"]) == {"identity"}
    assert record["baselines"]["identity"] != robust["baselines"]["identity"]  # other initial poses
    assert json.loads((tmp_path / "metrics.json").read_text())["baselines"] == record["baselines"]


def test_held_out_evaluation_on_a_clock(tmp_path):
    with composed("train", ["+experiment=quickstart", *TINY, "logger=csv", "evaluate=false", "trainer.max_steps=3",
                            "callbacks.evaluation.every_n_minutes=0.0001"], tmp_path) as cfg:
        train(cfg)
    steps = sorted(json.loads(p.read_text())["step"] for p in (tmp_path / "checkpoints").glob("eval_step*.json"))
    assert steps == [1, 2, 3] and (tmp_path / "curves.png").is_file()
