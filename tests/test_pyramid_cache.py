"""PyramidCache: object pyramids built once give the same networks' outputs as pyramids built per batch."""

import pytest
import torch
from hydra import compose, initialize_config_module
from hydra.utils import instantiate

import rnnpose.conf  # noqa: F401  (registers the config resolvers)
from rnnpose.models.kpconv_unet import ObjectPointNet
from rnnpose.models.pyramid_cache import PyramidCache, points_digest
from rnnpose.objects import builtin_objects


@pytest.fixture(scope="module")
def objects():
    return builtin_objects(num_points=256)


def batch_of(objects, names):
    objs = [objects.get(n) for n in names]
    return objs, torch.stack([o.points for o in objs]), torch.tensor([o.diameter for o in objs])


def assert_pyramids_equal(a, b):
    for field in ("points", "neighbors", "pools", "upsamples"):
        for x, y in zip(getattr(a, field), getattr(b, field), strict=True):
            assert torch.equal(x, y), field


def test_cached_batch_equals_the_batch_pyramid(objects):
    net = ObjectPointNet(out_dim=4, widths=(8, 16, 16), first_radius=0.1, max_neighbors=16, subsampling="prefix")
    objs, points, diameter = batch_of(objects, ["mug", "can", "mug", "eggbox"])
    cache = PyramidCache()
    cached = cache.batch(net, [o.points for o in objs], [o.diameter for o in objs], points.device, points.dtype)
    assert len(cache) == 3  # one per distinct object
    assert_pyramids_equal(cached, net.build_object_pyramid(points, diameter))
    assert torch.equal(net(points, diameter=diameter, pyramid=cached), net(points, diameter=diameter))


def test_objects_are_built_once_and_told_apart_by_their_points(objects, monkeypatch):
    net = ObjectPointNet(out_dim=4, widths=(8, 16), first_radius=0.1, max_neighbors=16)
    cache = PyramidCache()
    mug = objects.get("mug")
    cache.batch(net, [mug.points], [mug.diameter], torch.device("cpu"), torch.float32)
    monkeypatch.setattr(net, "build_pyramid", lambda *a: pytest.fail("a cached object was rebuilt"))
    cache.batch(net, [mug.points, mug.points], [mug.diameter] * 2, torch.device("cpu"), torch.float32)
    monkeypatch.undo()
    moved = mug.points + torch.tensor([0.0, 0.0, 1e-3])  # same name and size, other geometry
    cache.batch(net, [moved], [mug.diameter], torch.device("cpu"), torch.float32)
    cache.batch(net, [mug.points], [mug.diameter], torch.device("cpu"), torch.float64)
    other = ObjectPointNet(out_dim=4, widths=(8, 16), first_radius=0.2, max_neighbors=16)  # other radii
    cache.batch(other, [mug.points], [mug.diameter], torch.device("cpu"), torch.float32)
    assert len(cache) == 4


def test_least_recently_used_pyramids_are_dropped(objects):
    net = ObjectPointNet(out_dim=4, widths=(8,), first_radius=0.1, max_neighbors=8)
    cache = PyramidCache(max_items=2)
    for name in ["mug", "can", "mug", "duck"]:
        o = objects.get(name)
        cache.batch(net, [o.points], [o.diameter], torch.device("cpu"), torch.float32)
    keys = [key[1] for key in cache._items]
    assert keys == [points_digest(objects.get(n).points, objects.get(n).diameter) for n in ["mug", "duck"]]


def test_points_off_the_host_are_not_keyed():
    assert points_digest(torch.empty(8, 3, device="meta"), 0.1) is None
    net = ObjectPointNet(out_dim=4, widths=(8,), first_radius=0.1, max_neighbors=8)
    assert PyramidCache().batch(net, [torch.empty(8, 3, device="meta")], [0.1], torch.device("cpu"),
                                torch.float32) is None


def test_network_features_are_unchanged_by_the_cache(objects):
    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        model = instantiate(compose(config_name=None, overrides=["+model=rnnpose_small"]).model).eval()
    objs, points, diameter = batch_of(objects, ["drill", "bracket", "drill"])
    with torch.no_grad():
        direct = model.encode_objects(points, diameter)
        cached = model.encode_objects(points, diameter, objs)
        again = model.encode_objects(points, diameter, objs)
    assert len(model.pyramids) == 2  # context and descriptor U-Nets share settings: one entry per object
    for a, b, c in [(direct.context, cached.context, again.context),
                    (direct.descriptors, cached.descriptors, again.descriptors)]:
        assert torch.equal(a, b) and torch.equal(b, c)
    assert not any(k.startswith("pyramids") for k in model.state_dict())  # not saved with the weights
