import math

import numpy as np
import pytest
import torch
import trimesh
from torch.utils.data import DataLoader

from rnnpose.data_modules.augment import PhotometricAugmentation
from rnnpose.data_modules.gt_poses import sample_gt_pose, upper_hemisphere_rotation
from rnnpose.data_modules.synthetic import (LINEMOD_K, LINEMOD_SIZE, Occlusion, SampleError, SampleSettings,
                                            SyntheticPoseDataset)
from rnnpose.data_modules.synthetic_datamodule import SyntheticDataModule
from rnnpose.geometry import Camera, Pose
from rnnpose.geometry.crops import crop_image, zoom_in_window
from rnnpose.geometry.perturb import DEEPIM_TRAIN, PAPER_ROBUST
from rnnpose.objects import ObjectModel, ObjectRegistry
from rnnpose.render.base import Lighting
from rnnpose.render.pyrender_backend import PyrenderRenderer

P = 64


def _coloured(mesh: trimesh.Trimesh, seed: int) -> trimesh.Trimesh:
    rng = np.random.default_rng(seed)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=rng.integers(40, 255, (len(mesh.vertices), 4)))
    return mesh


@pytest.fixture(scope="module")
def objects() -> ObjectRegistry:
    meshes = {
        "block": trimesh.creation.box((0.12, 0.08, 0.05)),
        "can": trimesh.creation.cylinder(radius=0.04, height=0.12, sections=24),
        "ball": trimesh.creation.icosphere(subdivisions=2, radius=0.05),
    }
    return ObjectRegistry([ObjectModel.from_mesh(name, _coloured(mesh, i), num_points=256)
                           for i, (name, mesh) in enumerate(meshes.items())])


@pytest.fixture(scope="module")
def renderer() -> PyrenderRenderer:
    return PyrenderRenderer(Lighting(ambient=(0.3, 0.7), num_directional=1))


def _dataset(objects, renderer, split="val", length=6, noise=DEEPIM_TRAIN, augmentation=None,
             **settings) -> SyntheticPoseDataset:
    return SyntheticPoseDataset(objects, renderer, length, split, SampleSettings(patch_size=P, **settings), noise=noise,
                                augmentation=augmentation)


def test_sample_schema(objects, renderer):
    sample = _dataset(objects, renderer)[0]
    assert set(sample) == {"image", "K", "T_init", "T_gt", "obj_index", "mask_gt", "depth_gt"}
    assert sample["image"].shape == (3, P, P) and sample["image"].dtype == torch.float32
    assert 0 <= float(sample["image"].min()) and float(sample["image"].max()) <= 1
    assert sample["K"].shape == (3, 3) and sample["T_init"].shape == sample["T_gt"].shape == (4, 4)
    assert sample["mask_gt"].shape == (P, P) and sample["mask_gt"].dtype == torch.bool
    assert sample["mask_gt"].any()
    depth, mask = sample["depth_gt"], sample["mask_gt"]
    assert (depth[mask] > 0).all() and (depth[~mask] == 0).all()
    Pose.from_4x4(sample["T_gt"].double(), validate=True)
    Pose.from_4x4(sample["T_init"].double(), validate=True)


def test_patch_matches_a_crop_of_the_full_frame(objects, renderer):
    """The patch is what a real-data loader cuts out of the full frame around T_init."""
    dataset = _dataset(objects, renderer, occlusion=None, patch_padding=0.3)
    sample = dataset[1]
    obj = objects[int(sample["obj_index"])]
    camera = Camera.from_K(torch.tensor(LINEMOD_K, dtype=torch.float64), LINEMOD_SIZE)
    full = renderer.render([obj], sample["T_gt"][None].double(), camera.K[None], (LINEMOD_SIZE[1], LINEMOD_SIZE[0]))
    box = zoom_in_window(Pose.from_4x4(sample["T_init"].double()).unsqueeze(0), camera,
                         obj.points.double()[None], padding=0.3)
    patch_mask, patch_camera = crop_image(full.mask[:, None].double(), camera, box, P)
    assert torch.allclose(patch_camera.K[0].float(), sample["K"], atol=1e-4)
    cropped = patch_mask[0, 0] > 0.5
    iou = (cropped & sample["mask_gt"]).sum() / (cropped | sample["mask_gt"]).sum()
    assert iou > 0.95


def test_object_in_view_and_noise_applied(objects, renderer):
    dataset = _dataset(objects, renderer, length=12, noise=PAPER_ROBUST)
    angles = []
    for i in range(len(dataset)):
        sample = dataset[i]
        T_gt, T_init = Pose.from_4x4(sample["T_gt"].double()), Pose.from_4x4(sample["T_init"].double())
        assert 0.5 <= float(T_gt.t[2]) <= 1.5
        angle, _ = (T_init @ T_gt.inv()).magnitude()
        angles.append(float(angle))
    assert max(angles) > 0.02  # the initial poses really are disturbed


def test_evaluation_splits_are_deterministic_whatever_the_workers(objects, renderer):
    dataset = _dataset(objects, renderer, length=4)
    again = [dataset[i] for i in range(4)]
    loaded = next(iter(DataLoader(dataset, batch_size=4, num_workers=2)))
    for i, sample in enumerate(again):
        for key in ("image", "T_init", "T_gt", "mask_gt"):
            assert torch.equal(loaded[key][i], sample[key]), key
    assert [int(s["obj_index"]) for s in again] == [0, 1, 2, 0]  # balanced over objects
    other = _dataset(objects, renderer, split="test", length=4)
    assert not torch.equal(other[0]["T_gt"], again[0]["T_gt"])


def test_training_split_is_a_stream_of_seed_and_index(objects, renderer):
    dataset = _dataset(objects, renderer, split="train", augmentation=PhotometricAugmentation())
    torch.manual_seed(0)
    first = dataset[0]
    torch.manual_seed(1)
    assert torch.equal(dataset[0]["image"], first["image"])  # the global RNG plays no part, augmentation included
    assert not torch.equal(dataset[1]["T_gt"], first["T_gt"])
    beyond = dataset[len(dataset) + 1]  # the stream goes on past one epoch
    assert not torch.equal(beyond["T_gt"], dataset[1]["T_gt"])
    assert not torch.equal(_dataset(objects, renderer, split="train", seed=1)[0]["T_gt"], first["T_gt"])


def test_occluders_hide_part_of_the_object(objects, renderer):
    plain = _dataset(objects, renderer, length=8, occlusion=None)
    occluded = _dataset(objects, renderer, length=8,
                        occlusion=Occlusion(prob=1.0, object_prob=0.5, max_coverage=0.6, min_visible=0.3))
    hidden = []
    for i in range(8):
        a, b = plain[i], occluded[i]
        assert (b["mask_gt"] & ~a["mask_gt"]).sum() == 0 or not torch.equal(a["T_gt"], b["T_gt"])
        if torch.equal(a["T_gt"], b["T_gt"]):
            hidden.append(1 - float(b["mask_gt"].sum() / a["mask_gt"].sum()))
    assert hidden, "occluded samples should keep the same poses as the plain ones"
    assert max(hidden) > 0.05 and max(hidden) <= 0.7  # within max_coverage (plus the redraw margin)


def test_upper_hemisphere_viewpoints():
    generator = torch.Generator().manual_seed(0)
    for _ in range(50):
        R_m2c = upper_hemisphere_rotation(generator)
        camera_dir = R_m2c.T @ torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)  # towards the camera
        assert float(camera_dir[2]) >= -1e-9
        Pose.check_rotation(R_m2c)


def test_gt_pose_keeps_object_in_view():
    camera = Camera.from_K(torch.tensor(LINEMOD_K, dtype=torch.float64), LINEMOD_SIZE)
    generator = torch.Generator().manual_seed(0)
    for _ in range(100):
        T = sample_gt_pose(camera, 0.2, generator)
        p2d, valid = camera.project(T.t[None, None])
        assert bool(valid.all())


def test_unreachable_view_fails_clearly(objects, renderer):
    far = _dataset(objects, renderer, distance=(500.0, 500.0), max_tries=3)
    with pytest.raises(SampleError, match="came into view"):
        far[0]
    with pytest.raises(ValueError, match="at least one object"):
        SyntheticPoseDataset(ObjectRegistry([]), renderer, length=1)


def test_datamodule_batches(objects):
    data = SyntheticDataModule(objects, train_size=4, val_size=2, test_size=2, batch_size=2, patch_size=P)
    batch = next(iter(data.val_dataloader()))
    assert batch["image"].shape == (2, 3, P, P) and batch["obj_index"].shape == (2,)
    assert data.objects is objects
    assert len(data.train_dataloader()) == 2


def test_perturb_configs_match_the_samplers():
    from hydra import compose, initialize_config_module
    from hydra.utils import instantiate

    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        for name, expected in (("deepim_train", DEEPIM_TRAIN), ("paper_robust", PAPER_ROBUST)):
            noise = instantiate(compose(config_name=None, overrides=[f"+perturb={name}"]).perturb)
            assert noise.rot_sigma_deg == expected.rot_sigma_deg
            assert tuple(noise.trans_sigma_m) == tuple(expected.trans_sigma_m)
            assert noise.max_angle_deg == expected.max_angle_deg
    assert math.isclose(PAPER_ROBUST.trans_sigma_m[2], 0.15)
