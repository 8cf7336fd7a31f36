import shutil

import pytest
import torch

from rnnpose.data_modules.bop import BopDataModule, BopRefinementDataset
from rnnpose.geometry.perturb import PAPER_ROBUST
from rnnpose.metrics import PoseErrorMetric
from rnnpose.refiner import Refiner


@pytest.fixture(scope="module")
def coarse(lmo_sample):
    return BopDataModule(str(lmo_sample), init_poses="init_poses/coarse_lmo-test.csv", batch_size=16, patch_size=128,
                         num_points=512)


def test_initial_poses_through_the_data_path_give_the_reference_figures(coarse):
    metric = PoseErrorMetric.from_registry(coarse.objects)
    for batch in coarse.test_dataloader():
        metric.update(coarse.objects.batch(batch["obj_index"]), batch["T_init"].double(), batch["T_gt"].double(),
                      valid=batch["has_init"])
    mean = metric.compute()["mean"]
    figures = [round(mean[k], 2) for k in ("add_s_0.02d", "add_s_0.05d", "add_s_0.1d")]
    assert figures == [3.16, 14.92, 39.45]  # every annotated instance, missing estimates wrong


def test_samples_are_patches_around_the_initial_pose(coarse):
    index = next(i for i, inst in enumerate(coarse.dataset.instances) if inst.T_init is not None)
    sample = coarse.dataset[index]
    assert sample["image"].shape == (3, 128, 128) and bool(sample["has_init"])
    assert not bool(coarse.dataset[0]["has_init"])  # the first instance has no estimate in the CSV
    obj = coarse.objects[int(sample["obj_index"])]
    centre = sample["T_init"][:3, 3]
    uv = sample["K"] @ centre
    uv = uv[:2] / uv[2]
    assert ((uv > 0) & (uv < 128)).all()  # the initial pose projects into its patch
    assert float(sample["image"].std()) > 0.05  # real pixels, not padding
    assert obj.name.startswith("obj_")


def test_noise_protocol_is_deterministic(lmo_sample):
    dm = BopDataModule(str(lmo_sample), eval_noise=PAPER_ROBUST, batch_size=4, patch_size=64, num_points=256)
    a, b = dm.dataset[3], dm.dataset[3]
    assert torch.equal(a["T_init"], b["T_init"]) and not torch.equal(a["T_init"], a["T_gt"])


def test_wrong_folders_fail_clearly(lmo_sample, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        BopDataModule(str(tmp_path / "nowhere"), eval_noise=PAPER_ROBUST)
    broken = tmp_path / "lmo"
    shutil.copytree(lmo_sample / "models", broken / "models")
    (broken / "test" / "000002").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="not a BOP scene folder: scene_gt.json is missing"):
        BopDataModule(str(broken), eval_noise=PAPER_ROBUST, num_points=64)
    with pytest.raises(FileNotFoundError, match="no_such.csv"):
        BopDataModule(str(lmo_sample), init_poses="no_such.csv", num_points=64)
    with pytest.raises(ValueError, match="exactly one source"):
        BopRefinementDataset(lmo_sample / "test", BopDataModule(str(lmo_sample), eval_noise=PAPER_ROBUST,
                                                                num_points=64).objects)


@pytest.mark.slow
def test_oracle_on_real_frames(coarse):
    """With the true field, every estimate within reach converges; estimates that are off by more
    than the object's distance stay where they are, reported as failed."""
    oracle = Refiner.oracle(crop_size=128).use_objects(coarse.objects)
    metric = PoseErrorMetric.from_registry(coarse.objects)
    for batch in coarse.test_dataloader():
        out = oracle.refine_patches(batch["image"], batch["K"], batch["T_init"], batch["obj_index"], T_gt=batch["T_gt"])
        metric.update(coarse.objects.batch(batch["obj_index"]), out.T_m2c.double(), batch["T_gt"].double(),
                      valid=batch["has_init"] & ~out.failed)
    result = metric.compute()
    assert result["mean"]["add_s_0.02d"] > 75
    assert result["per_object"]["obj_000009"]["add_s_0.02d"] == 100.0
