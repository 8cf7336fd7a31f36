"""Synthetic samples that look like photographs: photo backgrounds, clutter by depth, tabletop
viewpoints, light colours, surface jitter; each option changes the samples as claimed and keeps
them a function of (seed, index)."""

import math

import numpy as np
import pytest
import torch

from rnnpose.data_modules import photos
from rnnpose.data_modules.appearance import SurfaceJitter
from rnnpose.data_modules.augment import PhotometricAugmentation
from rnnpose.data_modules.backgrounds import BackgroundSampler, markers
from rnnpose.data_modules.clutter import Clutter, Layer, clutter_poses, composite
from rnnpose.data_modules.gt_poses import TabletopViews, sample_gt_pose
from rnnpose.data_modules.image_stats import image_statistics
from rnnpose.data_modules.synthetic import LINEMOD_K, LINEMOD_SIZE
from rnnpose.data_modules.synthetic_datamodule import SyntheticDataModule
from rnnpose.geometry import Camera, Pose
from rnnpose.render.base import Lighting, colour_of_temperature
from rnnpose.render.pyrender_backend import PyrenderRenderer
from test_synthetic_data import _dataset, objects, renderer  # noqa: F401  (three coloured primitives, their samples)

P = 64
FLAT = {f"flat{i}": np.full((40, 60, 3), 30 * i + 10, np.uint8) for i in range(8)}  # eight one-colour "photographs"


@pytest.fixture
def flat_photos(monkeypatch):
    monkeypatch.setattr(photos, "packaged_photos", lambda: FLAT)


# -- backgrounds ------------------------------------------------------------------------------
def test_photo_backgrounds_are_crops_of_the_photographs(flat_photos):
    sampler = BackgroundSampler(photos=True, image_prob=1.0, zoom=(1.5, 4.0), flip=True)
    generator = torch.Generator().manual_seed(0)
    levels = set()
    for _ in range(24):
        image = sampler((P, P), generator)
        assert image.shape == (3, P, P)
        assert float(image.max() - image.min()) < 1e-5  # a crop of a one-colour photograph
        levels.add(round(float(image[0, 0, 0]) * 255))
    assert len(levels) >= 4 and levels <= {30 * i + 10 for i in range(8)}  # several of the photographs


def test_photo_colour_shift_and_determinism(flat_photos):
    sampler = BackgroundSampler(photos=True, image_prob=1.0, colour_shift=0.3)
    first = sampler((P, P), torch.Generator().manual_seed(3))
    assert torch.equal(first, sampler((P, P), torch.Generator().manual_seed(3)))
    means = {tuple(sampler((P, P), torch.Generator().manual_seed(s)).mean((1, 2)).tolist()) for s in range(8)}
    assert any(abs(r - g) > 0.01 for r, g, _ in means)  # grey photographs are tinted
    plain = BackgroundSampler(photos=True, image_prob=0.0)
    assert plain((P, P), torch.Generator().manual_seed(0)).std() > 0.01  # image_prob 0: procedural only


def test_too_few_packaged_photos_fail_clearly(monkeypatch):
    monkeypatch.setattr(photos, "packaged_photos", lambda: {"grace_hopper": FLAT["flat0"]})
    with pytest.raises(RuntimeError, match=r"pip install -e \"\.\[realistic\]\""):
        BackgroundSampler(photos=True)


def test_the_installed_packages_photographs():
    pytest.importorskip("skimage")
    pytest.importorskip("sklearn")
    found = photos.packaged_photos()
    assert {"coffee", "china", "grace_hopper"} <= set(found) and len(found) >= photos.MIN_PHOTOS
    assert all(image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8 for image in found.values())


def test_marker_boards():
    board = markers((P, P), torch.Generator().manual_seed(0))
    assert board.shape == (3, P, P) and torch.equal(board, markers((P, P), torch.Generator().manual_seed(0)))
    grey = board.mean(0)
    assert (grey < 0.1).float().mean() > 0.05 and (grey > 0.6).float().mean() > 0.05  # black marks on white


# -- clutter ----------------------------------------------------------------------------------
def test_composite_keeps_the_nearest_surface():
    depth = torch.zeros(8, 8)
    depth[:, :4] = 1.0  # the target: the left half, at 1 m
    target = Layer(torch.full((3, 8, 8), 0.2), depth)
    near = torch.zeros(8, 8)
    near[:2, :] = 0.5  # in front of the target's top rows
    far = torch.full((8, 8), 2.0)  # behind everything
    background = torch.ones(3, 8, 8)
    image, visible = composite(background, target, [Layer(torch.full((3, 8, 8), 0.7), near),
                                                    Layer(torch.full((3, 8, 8), 0.4), far)], max_coverage=0.5)
    expected = (depth > 0) & ~(near > 0)
    assert torch.equal(visible, expected)
    assert torch.allclose(image[:, :2], torch.tensor(0.7)) and torch.allclose(image[:, 2:, :4], torch.tensor(0.2))
    assert torch.allclose(image[:, 2:, 4:], torch.tensor(0.4))  # the far object shows only beside the target
    hides_all = Layer(torch.zeros(3, 8, 8), torch.full((8, 8), 0.1))
    _, visible = composite(background, target, [hides_all], max_coverage=0.5)
    assert torch.equal(visible, depth > 0)  # left out: it would hide more than max_coverage


def test_clutter_stands_beside_the_target(objects):
    camera = Camera.from_K(torch.tensor(LINEMOD_K, dtype=torch.float64), LINEMOD_SIZE)
    generator = torch.Generator().manual_seed(0)
    target, others = objects[0], [objects[1], objects[2]]
    placed = 0
    for _ in range(10):
        T_gt = sample_gt_pose(camera, target.diameter, generator, (0.6, 1.0), TabletopViews())
        for index, T in clutter_poses(Clutter(count=(2, 2)), target, others, T_gt, camera, generator):
            placed += 1
            in_target = (T_gt.inv() @ T)  # the clutter's pose in the target's model frame
            assert torch.allclose(in_target.R[:, 2], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), atol=1e-9)
            foot = in_target.transform(others[index].points.double())[:, 2].min()
            assert abs(float(foot - target.points.double()[:, 2].min())) < 1e-6  # on the same plane
            gap = float(in_target.t[:2].norm())
            radii = [float(o.points.double()[:, :2].norm(dim=1).max()) for o in (target, others[index])]
            assert gap >= sum(radii) - 1e-9  # footprints do not overlap
            uv, valid = camera.project(T.t[None, None])
            assert bool(valid.all()) and 0 <= float(uv[0, 0, 0]) < 640 and 0 <= float(uv[0, 0, 1]) < 480
    assert placed >= 10


def test_clutter_appears_and_mask_is_the_visible_part(objects, renderer):
    plain = _dataset(objects, renderer, length=8, occlusion=None)
    cluttered = _dataset(objects, renderer, length=8, occlusion=None, clutter=Clutter(count=(3, 3), max_coverage=0.6))
    hidden, outside = [], []
    for i in range(8):
        a, b = plain[i], cluttered[i]
        assert torch.equal(a["T_gt"], b["T_gt"]) and torch.equal(a["K"], b["K"])  # clutter changes the scene only
        obj = objects[int(b["obj_index"])]
        full = renderer.render([obj], b["T_gt"][None].double(), b["K"][None].double(), (P, P))
        mask, depth = b["mask_gt"], b["depth_gt"]
        assert not (mask & ~full.mask[0]).any()  # the visible part of the target ...
        assert torch.allclose(depth[mask], full.depth[0][mask]) and (depth[~mask] == 0).all()  # ... at its depth
        visible = float(mask.sum() / full.mask[0].sum())
        assert visible >= 0.4 - 1e-6  # max_coverage 0.6
        hidden.append(1 - visible)
        beside = ~full.mask[0]
        outside.append(float((a["image"][:, beside] - b["image"][:, beside]).abs().amax(0).gt(0.05).float().mean()))
    assert max(hidden) > 0.02  # some clutter stands in front of the target
    assert np.mean(outside) > 0.05  # and beside it


# -- viewpoints, lights, surfaces -------------------------------------------------------------
@pytest.mark.parametrize("elevation, roll", [((5.0, 80.0), 45.0), ((30.0, 30.0), 0.0), ((-10.0, 90.0), 180.0)])
def test_tabletop_viewpoints(elevation, roll):
    views = TabletopViews(elevation_deg=elevation, roll_deg=roll)
    generator = torch.Generator().manual_seed(0)
    for _ in range(200):
        R = views(generator)
        Pose.check_rotation(R)
        towards_camera = R.T @ torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)
        lean = math.degrees(math.atan2(float(R[0, 2]), -float(R[1, 2])))  # the image of the model's z-axis
        assert elevation[0] - 1e-6 <= math.degrees(math.asin(float(towards_camera[2]))) <= elevation[1] + 1e-6
        assert abs(lean) <= roll + 1e-6
    with pytest.raises(ValueError, match="TabletopViews"):
        TabletopViews(elevation_deg=(50.0, 10.0))


def test_light_colours(objects):
    warm, cool = colour_of_temperature(torch.tensor([3000.0, 9000.0]))
    assert float(warm[0]) > float(warm[2]) and float(cool[2]) > float(cool[0])
    assert torch.allclose(torch.stack([warm, cool]).mean(1), torch.ones(2, dtype=torch.float64))
    assert Lighting().sample(torch.tensor([0.0, 0.0, 1.0])).direction_colour is None  # white by default
    K = torch.tensor(LINEMOD_K)[None]
    T = torch.eye(4)[None]
    T[0, 2, 3] = 0.6
    obj = [objects[2]]
    white = PyrenderRenderer(Lighting(ambient=0.0, camera_light=1.5)).render(obj, T, K, (480, 640))
    tinted = PyrenderRenderer(Lighting(ambient=0.0, camera_light=1.5, colour_temperature=(3000.0, 3000.0)))
    tinted = tinted.render(obj, T, K, (480, 640))
    assert torch.equal(white.mask, tinted.mask)
    ratio = tinted.rgb[0][:, white.mask[0]].mean(1) / white.rgb[0][:, white.mask[0]].mean(1)
    assert float(ratio[0]) > 1.05 and float(ratio[2]) < 0.8  # a warm light


def test_surface_jitter():
    rgb = torch.rand(3, 16, 16, generator=torch.Generator().manual_seed(0))
    jitter = SurfaceJitter()
    out = jitter(rgb, torch.Generator().manual_seed(1))
    assert out.shape == rgb.shape and 0 <= float(out.min()) and float(out.max()) <= 1
    assert not torch.allclose(out, rgb) and torch.equal(out, jitter(rgb, torch.Generator().manual_seed(1)))
    same = SurfaceJitter(brightness=(1.0, 1.0), gamma=(1.0, 1.0), saturation=(1.0, 1.0))
    assert torch.allclose(same(rgb, torch.Generator()), rgb, atol=1e-6)
    with pytest.raises(ValueError, match="gamma"):
        SurfaceJitter(gamma=(0.0, 1.0))


# -- the whole sample ---------------------------------------------------------------------------
def _everything(objects, renderer, split, **kwargs):
    return _dataset(objects, renderer, split=split, length=4, clutter=Clutter(), surface=SurfaceJitter(),
                    rotation=TabletopViews(), distance=(0.6, 1.3),
                    backgrounds=BackgroundSampler(kinds=("noise", "markers"), photos=True, flip=True,
                                                  colour_shift=0.2), **kwargs)


def test_samples_stay_a_function_of_seed_and_index(objects, flat_photos):
    renderer = PyrenderRenderer(Lighting(num_directional=2, num_point=1, colour_temperature=(3500.0, 8000.0)))
    train = _everything(objects, renderer, "train", augmentation=PhotometricAugmentation())
    torch.manual_seed(0)
    first = train[5]
    torch.manual_seed(1)
    again = train[5]
    for key in first:
        assert torch.equal(first[key], again[key]), key
    assert not torch.equal(train[6]["image"], first["image"])
    val = _everything(objects, renderer, "val")
    assert torch.equal(val[1]["image"], val[1]["image"])


def test_validation_samples_ignore_the_training_augmentation(objects):
    kwargs = dict(train_size=4, val_size=2, test_size=2, batch_size=2, patch_size=P, clutter=Clutter())
    a = SyntheticDataModule(objects, augmentation=PhotometricAugmentation(), **kwargs)
    b = SyntheticDataModule(objects, augmentation=PhotometricAugmentation(noise_std=0.2, noise_prob=1.0), **kwargs)
    for split in ("val", "test"):
        for i in range(2):
            assert torch.equal(a.dataset(split)[i]["image"], b.dataset(split)[i]["image"]), split
    assert not torch.equal(a.dataset("train")[0]["image"], b.dataset("train")[0]["image"])


# -- image statistics ---------------------------------------------------------------------------
def test_image_statistics_measure_what_they_say():
    generator = torch.Generator().manual_seed(0)
    flat = torch.full((3, 128, 128), 0.5)
    noisy = (flat + 8 / 255 * torch.randn(1, 128, 128, generator=generator)).clamp(0, 1)  # grey noise
    stats = image_statistics(noisy)
    assert abs(stats["noise"] - 8) < 1.0 and stats["saturation"] < 1e-6
    assert abs(stats["brightness"] - 0.5) < 0.01
    assert image_statistics(flat)["noise"] < 1e-3
    sharp = torch.rand(3, 64, 64, generator=generator)
    blurred = torch.nn.functional.avg_pool2d(sharp[None], 3, 1, 1)[0]
    assert image_statistics(blurred)["sharpness"] < 0.3 * image_statistics(sharp)["sharpness"]
    red = torch.zeros(3, 8, 8)
    red[0] = 0.8
    assert abs(image_statistics(red)["saturation"] - 1.0) < 1e-6


def test_sensor_noise_of_a_random_level():
    augment = PhotometricAugmentation(jitter_prob=0.0, blur_prob=0.0, noise_std=[0.01, 0.03], noise_prob=1.0)
    torch.manual_seed(0)
    out = augment(torch.full((16, 3, 32, 32), 0.5))
    levels = (out - 0.5).flatten(1).std(1)
    assert float(levels.min()) > 0.008 and float(levels.max()) < 0.032 and float(levels.max() - levels.min()) > 0.005
    with pytest.raises(ValueError, match="noise_std"):
        PhotometricAugmentation(noise_std=(0.03, 0.01))
