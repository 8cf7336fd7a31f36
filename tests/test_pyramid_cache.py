"""PyramidCache: object pyramids built once give the same networks' outputs as pyramids built per batch."""

import pytest
import torch
from hydra import compose, initialize_config_module
from hydra.utils import instantiate

import rnnpose.conf  # noqa: F401  (registers the config resolvers)
from rnnpose.models.kpconv_unet import ObjectPointNet
from rnnpose.models.pyramid_cache import PyramidCache
from rnnpose.objects import ObjectModel, builtin_objects
from rnnpose.objects.batch import ObjectBatch


@pytest.fixture(scope="module")
def objects():
    return builtin_objects(num_points=256)


def batch_of(objects, names, dtype=torch.float32):
    return objects.batch([objects.index(n) for n in names]).to(dtype=dtype)


def assert_pyramids_equal(a, b):
    for field in ("points", "neighbors", "pools", "upsamples"):
        for x, y in zip(getattr(a, field), getattr(b, field), strict=True):
            assert torch.equal(x, y), field


def test_cached_batch_equals_the_batch_pyramid(objects):
    net = ObjectPointNet(out_dim=4, widths=(8, 16, 16), first_radius=0.1, max_neighbors=16, subsampling="prefix")
    objs = batch_of(objects, ["mug", "can", "mug", "eggbox"])
    cache = PyramidCache()
    cached = cache.batch(net, objs)
    assert len(cache) == 3  # one per distinct object
    assert_pyramids_equal(cached, net.build_object_pyramid(objs.points, objs.diameters))
    assert torch.equal(net(objs.points, diameter=objs.diameters, pyramid=cached),
                       net(objs.points, diameter=objs.diameters))


def test_objects_are_built_once_and_told_apart_by_their_points(objects, monkeypatch):
    net = ObjectPointNet(out_dim=4, widths=(8, 16), first_radius=0.1, max_neighbors=16)
    cache = PyramidCache()
    mug = objects.get("mug")
    cache.batch(net, ObjectBatch.of([mug]))
    monkeypatch.setattr(net, "build_pyramid", lambda *a: pytest.fail("a cached object was rebuilt"))
    cache.batch(net, ObjectBatch.of([mug, mug]))
    monkeypatch.undo()
    moved = ObjectModel(mug.name, mug.mesh, mug.points + torch.tensor([0.0, 0.0, 1e-3]), mug.diameter, False)
    cache.batch(net, ObjectBatch.of([moved]))  # same name and size, other geometry
    cache.batch(net, ObjectBatch.of([mug]).to(dtype=torch.float64))
    other = ObjectPointNet(out_dim=4, widths=(8, 16), first_radius=0.2, max_neighbors=16)  # other radii
    cache.batch(other, ObjectBatch.of([mug]))
    assert len(cache) == 4


def test_least_recently_used_pyramids_are_dropped(objects):
    net = ObjectPointNet(out_dim=4, widths=(8,), first_radius=0.1, max_neighbors=8)
    cache = PyramidCache(max_items=2)
    for name in ["mug", "can", "mug", "duck"]:
        cache.batch(net, batch_of(objects, [name]))
    keys = [key[1] for key in cache._items]
    assert keys == [batch_of(objects, [n]).keys[0] for n in ["mug", "duck"]]


def test_network_features_are_unchanged_by_the_cache(objects):
    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        model = instantiate(compose(config_name=None, overrides=["+model=rnnpose_small"]).model).eval()
    objs = batch_of(objects, ["drill", "bracket", "drill"])
    field = model.field
    with torch.no_grad():
        direct = [net(objs.points, diameter=objs.diameters) for net in (field.context_encoder, field.descriptor_3d)]
        cached = field.encode_objects(objs)
        again = field.encode_objects(objs)
    assert len(field.pyramids) == 2  # context and descriptor U-Nets share settings: one entry per object
    for a, b, c in [(direct[0], cached.context, again.context), (direct[1], cached.descriptors, again.descriptors)]:
        assert torch.equal(a, b) and torch.equal(b, c)
    assert not any(k.startswith("pyramids") for k in model.state_dict())  # not saved with the weights


def test_an_object_shown_twice_is_encoded_once_with_the_same_features_and_gradients(objects, monkeypatch):
    torch.manual_seed(0)
    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        model = instantiate(compose(config_name=None, overrides=["+model=rnnpose_small"]).model).train()
    field = model.field
    objs = batch_of(objects, ["drill", "bracket", "drill", "drill"])
    sizes = []
    forward = type(field.context_encoder).forward
    monkeypatch.setattr(type(field.context_encoder), "forward",
                        lambda net, points, *a, **k: sizes.append(len(points)) or forward(net, points, *a, **k))
    shared = field.encode_objects(objs)
    assert sizes == [2]  # drill and bracket, once each
    monkeypatch.undo()
    assert shared.select([1, 2]).context.shape[0] == 2
    params = [p for p in field.parameters() if p.requires_grad]
    weights = torch.randn_like(shared.context), torch.randn_like(shared.descriptors)

    def grads(features):
        loss = (features.context * weights[0]).sum() + (features.descriptors * weights[1]).sum()
        return torch.autograd.grad(loss, params, allow_unused=True)

    separate = [field.context_encoder(objs.points, diameter=objs.diameters),
                field.descriptor_3d(objs.points, diameter=objs.diameters)]
    assert torch.equal(shared.context, separate[0]) and torch.equal(shared.descriptors, separate[1])
    for a, b in zip(grads(shared), grads(type(shared)(*separate)), strict=True):
        if a is not None:
            torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-5)  # summed in another order


def test_selecting_samples_of_an_object_batch(objects):
    objs = batch_of(objects, ["drill", "can", "mug"])
    part = objs.select([2, 1])
    assert [m.name for m in part.models] == ["mug", "can"] and part.keys == (objs.keys[2], objs.keys[1])
    assert torch.equal(part.points, objs.points[[2, 1]]) and torch.equal(part.index, objs.index[[2, 1]])
    assert part.symmetric.tolist() == objs.symmetric[[2, 1]].tolist()
    assert part.symmetric_index.tolist() == [i for i, m in enumerate(part.models) if m.symmetric]
