"""The pyrender backend: OpenCV projection to the pixel, depth on the surface, silhouettes,
colours, lighting, batching, bad input, and per-process GL state."""

from __future__ import annotations

import multiprocessing as mp
import pickle
import sys

import cv2
import numpy as np
import pytest
import torch
import trimesh
from PIL import Image
from scipy.spatial import cKDTree

from rnnpose.geometry import Camera, so3_exp
from rnnpose.objects import ObjectModel, load_mesh
from rnnpose.render import Lighting, PyrenderRenderer, Renderer, RenderOutput
from rnnpose.render import pyrender_backend
from rnnpose.render.pyrender_backend import egl_device_id

FLAT = Lighting(ambient=1.0, camera_light=0.0)  # renders the stored colours


def make_object(name: str, mesh: trimesh.Trimesh) -> ObjectModel:
    points = np.asarray(trimesh.sample.sample_surface(mesh, 256, seed=0)[0], dtype=np.float32)
    return ObjectModel(name=name, mesh=mesh, points=torch.from_numpy(points),
                       diameter=float(np.linalg.norm(mesh.extents)), symmetric=False)


def pose(rotvec, t) -> torch.Tensor:
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = so3_exp(torch.tensor(rotvec, dtype=torch.float64))
    T[:3, 3] = torch.tensor(t, dtype=torch.float64)
    return T


def intrinsics(fx, fy, cx, cy) -> torch.Tensor:
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)


def crop_intrinsics(obj: ObjectModel, T: torch.Tensor, size: int) -> torch.Tensor:
    """K of a square crop of `size` px in which the object spans about 70 %."""
    f = 0.7 * size * float(T[2, 3]) / obj.diameter
    return intrinsics(f, 1.01 * f, (size - 1) / 2 + 3.3, (size - 1) / 2 - 2.7)


@pytest.fixture(scope="module")
def renderer() -> PyrenderRenderer:
    return PyrenderRenderer()


@pytest.fixture(scope="module")
def flat_renderer() -> PyrenderRenderer:
    return PyrenderRenderer(FLAT)


@pytest.fixture(scope="module")
def torus() -> ObjectModel:
    mesh = trimesh.creation.torus(major_radius=0.04, minor_radius=0.015, major_sections=48,
                                  minor_sections=24)
    rgb = (mesh.vertices * 5 + 0.5).clip(0, 1) * 255
    mesh.visual.vertex_colors = np.c_[rgb, np.full(len(rgb), 255)].astype(np.uint8)
    return make_object("torus", mesh)


@pytest.fixture(scope="module")
def lmo_objects(lmo_sample) -> dict[str, ObjectModel]:
    """Decimated LM-O models (ape, driller), metres."""
    return {name: make_object(name, load_mesh(lmo_sample / "models_eval" / f"{name}.ply", units="mm"))
            for name in ("obj_000001", "obj_000008")}


def surface_distance(mesh: trimesh.Trimesh, points: np.ndarray, candidates: int = 8) -> np.ndarray:
    """Distance of each point (P x 3) to the mesh surface (an upper bound: exact distance to the
    faces of its nearest dense surface samples)."""
    samples, face = trimesh.sample.sample_surface(mesh, 60_000, seed=1)
    _, nn = cKDTree(samples).query(points, k=candidates)
    queries = np.repeat(points, candidates, axis=0)
    closest = trimesh.triangles.closest_point(mesh.triangles[face[nn].reshape(-1)], queries)
    return np.linalg.norm(closest - queries, axis=1).reshape(-1, candidates).min(axis=1)


def projected_silhouette(mesh: trimesh.Trimesh, T: torch.Tensor, K: torch.Tensor, size, shift=6,
                         supersample=8):
    """Pixel-centre mask of the union of the OpenCV-projected triangles.

    cv2 also paints every pixel an edge touches (half a pixel of bias along the outline), so the
    triangles are filled at `supersample` x resolution with 1/2^shift px vertex precision and
    sampled at the pixel centres (fine pixel `supersample * u` is coarse pixel u's centre).
    """
    T, K = T.numpy(), K.numpy()
    p = mesh.vertices @ T[:3, :3].T + T[:3, 3]
    uv = p @ K.T
    fixed = np.round(uv[:, :2] / uv[:, 2:] * supersample * 2**shift).astype(np.int32)
    mask = np.zeros((size[0] * supersample, size[1] * supersample), np.uint8)
    for triangle in fixed[mesh.faces]:
        cv2.fillConvexPoly(mask, triangle, 1, lineType=cv2.LINE_8, shift=shift)
    return mask[::supersample, ::supersample].astype(bool)


# --- projection convention --------------------------------------------------------------


def pyramid() -> trimesh.Trimesh:
    """Apex at the model origin, base 3 cm behind it (+z): the apex is the nearest point."""
    s, h = 0.02, 0.03
    vertices = np.array([[0, 0, 0], [-s, -s, h], [s, -s, h], [s, s, h], [-s, s, h]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1], [1, 3, 2], [1, 4, 3]])
    return trimesh.Trimesh(vertices, faces, process=False)


@pytest.mark.parametrize("pixel", [(10, 7), (41, 30), (57, 3)])
def test_vertex_lands_on_its_opencv_pixel(flat_renderer, pixel):
    """A vertex that OpenCV projects exactly onto pixel (u, v) is seen at that pixel's centre."""
    H, W, z = 40, 64, 0.5
    K = intrinsics(100.0, 110.0, 30.3, 17.6)
    u, v = pixel
    T = pose([0, 0, 0], [z * (u - 30.3) / 100.0, z * (v - 17.6) / 110.0, z])
    obj = make_object("pyramid", pyramid())
    depth = flat_renderer.render([obj], T[None], K[None], (H, W)).depth[0].double()
    assert abs(depth[v, u] - z) < 2e-5  # a half-pixel error costs ~4 mm on these slopes
    nearest = torch.where(depth > 0, depth, torch.inf).argmin()
    assert (int(nearest % W), int(nearest // W)) == (u, v)
    # pyrender's own convention (pixel centres at +0.5): the apex would not be at that pixel
    shifted = K.clone()
    shifted[:2, 2] -= 0.5
    depth_raw = flat_renderer.render([obj], T[None], shifted[None], (H, W)).depth[0].double()
    assert depth_raw[v, u] - z > 1e-3


@pytest.mark.parametrize("slope", [(0.3, 0.0), (0.0, -0.4), (0.25, 0.2)])
def test_depth_of_a_tilted_plane_matches_opencv_rays(flat_renderer, slope):
    """Depth at every pixel (u, v) equals the plane hit by the ray K^-1 (u, v, 1)."""
    H, W = 48, 80
    fx, fy, cx, cy = 120.0, 100.0, 41.2, 20.7
    gx, gy, z0 = *slope, 0.5
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    vertices = np.c_[corners, z0 + corners @ np.array([gx, gy])]
    plane = make_object("plane", trimesh.Trimesh(vertices, [[0, 2, 1], [0, 3, 2]], process=False))
    out = flat_renderer.render([plane], torch.eye(4)[None], intrinsics(fx, fy, cx, cy)[None], (H, W))
    v, u = np.mgrid[:H, :W]
    expected = z0 / (1 - gx * (u - cx) / fx - gy * (v - cy) / fy)  # z = z0 + gx x + gy y on the ray
    assert out.mask.all()
    assert np.abs(out.depth[0].double().numpy() - expected).max() < 1e-5


# --- geometry of real renders -----------------------------------------------------------


def _surface_check(renderer, obj: ObjectModel, T: torch.Tensor, size=240):
    K = crop_intrinsics(obj, T, size)
    out = renderer.render([obj], T[None], K[None], (size, size))
    points, valid = Camera.from_K(K, (size, size)).unproject_depth(out.depth[0].double())
    assert valid.sum() > 2000 and torch.equal(valid, out.mask[0])
    X_cam = points[valid]
    X_model = (X_cam - T[:3, 3]) @ T[:3, :3]  # T_m2c^-1
    rng = np.random.default_rng(0)
    subset = rng.choice(len(X_model), size=min(3000, len(X_model)), replace=False)
    return surface_distance(obj.mesh, X_model.numpy()[subset])


@pytest.mark.parametrize("rotvec", [(0.3, -0.5, 0.2), (2.0, 0.4, -1.0)])
def test_depth_unprojects_onto_the_mesh_surface_synthetic(renderer, torus, rotvec):
    dist = _surface_check(renderer, torus, pose(rotvec, [0.01, -0.02, 0.6]))
    assert np.median(dist) < 5e-4 and np.quantile(dist, 0.95) < 5e-4


@pytest.mark.parametrize("name", ["obj_000001", "obj_000008"])
def test_depth_unprojects_onto_the_mesh_surface_lmo(renderer, lmo_objects, name):
    dist = _surface_check(renderer, lmo_objects[name], pose([0.4, 2.5, -0.3], [-0.03, 0.02, 0.8]))
    assert np.median(dist) < 5e-4


@pytest.mark.parametrize("which", ["torus", "obj_000001", "obj_000008"])
def test_mask_matches_projected_silhouette(request, renderer, which):
    obj = request.getfixturevalue("torus") if which == "torus" else request.getfixturevalue("lmo_objects")[which]
    T = pose([1.1, -0.4, 0.7], [0.02, 0.01, 0.7])
    K = crop_intrinsics(obj, T, 240)
    mask = renderer.render([obj], T[None], K[None], (240, 240)).mask[0].numpy()
    reference = projected_silhouette(obj.mesh, T, K, (240, 240))
    iou = (mask & reference).sum() / (mask | reference).sum()
    assert iou > 0.98, iou


# --- colours and lighting ---------------------------------------------------------------


def _quad(visual=None, **kwargs) -> trimesh.Trimesh:
    s = 0.05
    vertices = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]], float)
    return trimesh.Trimesh(vertices, [[0, 2, 1], [0, 3, 2]], process=False, visual=visual, **kwargs)


def test_stored_colours_are_reproduced(flat_renderer):
    image = np.zeros((8, 8, 3), np.uint8)
    image[:4], image[4:] = (255, 0, 0), (0, 0, 255)
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)  # trimesh: v = 1 is the image's top row
    quads = [
        make_object("textured", _quad(trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(image)))),
        make_object("vertex", _quad(vertex_colors=np.tile([200, 60, 30, 255], (4, 1)))),
        make_object("face", _quad(face_colors=np.tile([20, 160, 90, 255], (2, 1)))),
    ]
    T = pose([0, 0, 0], [0, 0, 0.5]).expand(3, 4, 4)
    out = flat_renderer.render(quads, T, intrinsics(500.0, 500.0, 31.5, 31.5).expand(3, 3, 3), (64, 64))
    rgb = (out.rgb * 255).round()
    assert rgb[0, :, 20, 32].tolist() == [255, 0, 0] and rgb[0, :, 44, 32].tolist() == [0, 0, 255]
    assert (rgb[1, :, 32, 32] - torch.tensor([200, 60, 30])).abs().max() <= 1
    assert (rgb[2, :, 32, 32] - torch.tensor([20, 160, 90])).abs().max() <= 1
    assert (out.rgb[:, :, ~out.mask[0]] == 0).all()


def small_view(obj: ObjectModel, size: int = 64) -> tuple[torch.Tensor, torch.Tensor]:
    T = pose([0.3, 0.2, 0.1], [0, 0, 0.5])
    return T[None], crop_intrinsics(obj, T, size)[None]


def test_default_lighting_is_deterministic_and_leaves_the_global_rng(renderer, torus):
    T, K = small_view(torus)
    torch.manual_seed(0)
    first = renderer.render([torus], T, K, (64, 64))
    drawn = torch.rand(1)
    torch.manual_seed(0)
    assert torch.equal(torch.rand(1), drawn)
    assert torch.equal(renderer.render([torus], T, K, (64, 64)).rgb, first.rgb)
    # the headlight makes the object brighter than the ambient level alone
    ambient_only = PyrenderRenderer(Lighting(camera_light=0.0)).render([torus], T, K, (64, 64))
    assert first.rgb[:, :, first.mask[0]].mean() > ambient_only.rgb[:, :, first.mask[0]].mean()


def test_random_lighting_is_seeded(torus):
    lighting = Lighting(ambient=(0.2, 0.6), num_directional=2, num_point=2)
    T, K = small_view(torus)
    r = PyrenderRenderer(lighting)
    a = r.render([torus], T, K, (64, 64), generator=torch.Generator().manual_seed(1)).rgb
    b = r.render([torus], T, K, (64, 64), generator=torch.Generator().manual_seed(1)).rgb
    c = r.render([torus], T, K, (64, 64), generator=torch.Generator().manual_seed(2)).rgb
    assert torch.equal(a, b) and not torch.equal(a, c)
    seeded = [PyrenderRenderer(Lighting(num_point=1, seed=5)) for _ in range(2)]
    assert torch.equal(*(r.render([torus], T, K, (64, 64)).rgb for r in seeded))


def test_random_lights_come_from_the_camera_side():
    center = torch.tensor([0.1, -0.05, 0.8], dtype=torch.float64)
    lights = Lighting(num_directional=3, num_point=4, point_distance=(0.3, 0.5)).sample(
        center, torch.Generator().manual_seed(0))
    assert lights.directions.shape == (4, 3) and lights.positions.shape == (4, 3)
    assert torch.allclose(lights.directions[0], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    assert (lights.directions @ center >= 0).all()  # light travels away from the camera side
    offset = lights.positions - center
    assert (offset @ -center >= 0).all()
    assert ((offset.norm(dim=1) >= 0.3 - 1e-9) & (offset.norm(dim=1) <= 0.5 + 1e-9)).all()


@pytest.mark.parametrize("kwargs", [dict(num_directional=4), dict(num_point=5), dict(ambient=(0.6, 0.2)),
                                    dict(point_distance=0.0), dict(camera_light=-1.0)])
def test_invalid_lighting_is_rejected(kwargs):
    with pytest.raises(ValueError, match="Lighting"):
        Lighting(**kwargs)


# --- batches, sizes, state --------------------------------------------------------------


@pytest.mark.parametrize("batch", [1, 3])
def test_batch_equals_single_renders(renderer, torus, batch):
    objects = [torus, make_object("pyramid", pyramid()), torus][:batch]
    T = torch.stack([pose([0.1 * b, 1.0, -0.5], [0.01 * b, 0, 0.6 + 0.1 * b]) for b in range(batch)]).float()
    K = torch.stack([crop_intrinsics(o, T[b].double(), 96) for b, o in enumerate(objects)]).float()
    out = renderer.render(objects, T, K, (96, 80))
    assert isinstance(renderer, Renderer) and isinstance(out, RenderOutput)
    assert out.rgb.shape == (batch, 3, 96, 80) and out.rgb.dtype == torch.float32
    assert out.depth.shape == out.mask.shape == (batch, 96, 80) and out.mask.dtype == torch.bool
    assert out.rgb.device == T.device and 0 <= out.rgb.min() and out.rgb.max() <= 1
    assert out.visible.all() and torch.equal(out.mask, out.depth > 0)
    for b, obj in enumerate(objects):
        single = renderer.render([obj], T[b:b + 1], K[b:b + 1], (96, 80))
        assert torch.equal(single.rgb[0], out.rgb[b]) and torch.equal(single.depth[0], out.depth[b])


def test_size_changes_reuse_one_context_and_one_upload(renderer, torus):
    T = pose([0.2, 0.3, 0.1], [0, 0, 0.5])[None]
    K = crop_intrinsics(torus, T[0], 64)[None]
    first = renderer.render([torus], T, K, (64, 64))
    context = pyrender_backend._context()
    uploaded = len(context.meshes)
    renderer.render([torus], T, K * torch.tensor([[2.0], [2.0], [1.0]], dtype=K.dtype), (128, 100))
    again = PyrenderRenderer().render([torus], T, K, (64, 64))
    assert pyrender_backend._context() is context and len(context.meshes) == uploaded
    assert torch.equal(first.depth, again.depth) and torch.equal(first.rgb, again.rgb)


def test_cleared_cache_renders_the_same(renderer, torus):
    T = pose([0.2, 0.3, 0.1], [0, 0, 0.5])[None]
    K = crop_intrinsics(torus, T[0], 48)[None]
    first = renderer.render([torus], T, K, (48, 48))
    PyrenderRenderer.clear_cache()
    assert pyrender_backend._CONTEXT is None
    assert torch.equal(renderer.render([torus], T, K, (48, 48)).rgb, first.rgb)


def test_pickles_before_and_after_rendering(torus):
    r = PyrenderRenderer(Lighting(num_point=1, seed=3))
    T = pose([0.2, 0.3, 0.1], [0, 0, 0.5])[None]
    K = crop_intrinsics(torus, T[0], 48)[None]
    clone_before = pickle.loads(pickle.dumps(r))
    first = r.render([torus], T, K, (48, 48))
    state = r.__getstate__()
    assert state["_generator"] is None and not any("context" in key for key in state)
    clone_after = pickle.loads(pickle.dumps(r))
    for clone in (clone_before, clone_after):  # each restarts the seeded sequence
        assert torch.equal(clone.render([torus], T, K, (48, 48)).rgb, first.rgb)


def _render_in_child(queue, renderer, obj, T, K):
    queue.put(renderer.render([obj], T, K, (32, 32)).mask.sum().item())


@pytest.mark.skipif(sys.platform != "linux", reason="fork start method")
def test_forked_worker_renders_after_the_parent(renderer, torus):
    """DataLoader workers fork after the model has rendered in the main process."""
    if "llvmpipe" not in PyrenderRenderer.device_name():
        pytest.skip("fork after GL initialisation is only supported on Mesa's software EGL")
    T = pose([0.2, 0.3, 0.1], [0, 0, 0.5])[None]
    K = crop_intrinsics(torus, T[0], 32)[None]
    expected = renderer.render([torus], T, K, (32, 32)).mask.sum().item()
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_render_in_child, args=(queue, renderer, torus, T, K))
    child.start()
    child.join(timeout=30)
    if child.is_alive():
        child.kill()
        pytest.fail("forked worker hung on its first render")
    assert child.exitcode == 0 and queue.get(timeout=5) == expected


RENDER_THEN_STEP = """
import importlib.util, sys
import torch, trimesh
from rnnpose.objects import ObjectModel
from rnnpose.render import PyrenderRenderer
mesh = trimesh.creation.box((0.1, 0.1, 0.1))
obj = ObjectModel("box", mesh, torch.zeros(8, 3), diameter=0.17, symmetric=False)
T = torch.eye(4)[None]
T[0, 2, 3] = 0.5
K = torch.tensor([[[60.0, 0, 16], [0, 60.0, 16], [0, 0, 1]]])
assert PyrenderRenderer().render([obj], T, K, (32, 32)).mask.any()
if importlib.util.find_spec("triton") is not None:  # loaded before the GL context, not by the step below
    assert "triton" in sys.modules and "torch._dynamo" in sys.modules
layer = torch.nn.Linear(4, 1)
optimiser = torch.optim.Adam(layer.parameters())
layer(torch.ones(2, 4)).sum().backward()
optimiser.step()
print("stepped")
"""


def test_an_optimiser_steps_after_a_render_in_a_fresh_process():
    """The order that crashed with a CUDA build of torch and Mesa's EGL (triton imported after the
    first EGL context): render first, then the optimiser's first step, in a new interpreter."""
    import subprocess

    result = subprocess.run([sys.executable, "-c", RENDER_THEN_STEP], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and "stepped" in result.stdout, result.stderr[-3000:]


@pytest.mark.parametrize("env, devices, expected", [
    ({}, 1, 0),
    ({"LOCAL_RANK": "3"}, 8, 3),
    ({"LOCAL_RANK": "1"}, 1, 0),  # CPU ranks share Mesa's device
    ({"LOCAL_RANK": "1", "CUDA_VISIBLE_DEVICES": "4,6"}, 8, 6),
    ({"LOCAL_RANK": "1", "CUDA_VISIBLE_DEVICES": "GPU-a,GPU-b"}, 8, 1),
    ({"LOCAL_RANK": "1", "EGL_DEVICE_ID": "2"}, 8, 2),
])
def test_egl_device_follows_the_local_rank(env, devices, expected):
    assert egl_device_id(env, devices) == expected


# --- bad input ---------------------------------------------------------------------------


def test_unrenderable_meshes_are_named(renderer):
    T, K = pose([0, 0, 0], [0, 0, 0.5])[None], intrinsics(100, 100, 15.5, 15.5)[None]
    empty = ObjectModel(name="hollow", mesh=trimesh.Trimesh(), points=torch.zeros(1, 3),
                        diameter=1.0, symmetric=False)
    with pytest.raises(ValueError, match="'hollow'.*no faces|'hollow'.*empty"):
        renderer.render([empty], T, K, (32, 32))
    scene = make_object("scene", _quad())
    scene.mesh = trimesh.Scene([_quad()])
    with pytest.raises(TypeError, match="'scene'"):
        renderer.render([scene], T, K, (32, 32))


@pytest.mark.parametrize("t", [[0, 0, -0.5], [0, 0, 0.01], [2.0, 0, 0.5], [0, -3.0, 0.5]])
def test_objects_out_of_view_give_empty_masks(renderer, torus, t):
    T = torch.stack([pose([0, 0, 0], t), pose([0, 0, 0], [0, 0, 0.5])])
    K = intrinsics(100, 100, 31.5, 31.5).expand(2, 3, 3)
    out = renderer.render([torus, torus], T, K, (64, 64))
    assert out.visible.tolist() == [False, True]
    assert (out.depth[0] == 0).all() and (out.rgb[0] == 0).all()


def test_malformed_inputs_are_rejected(renderer, torus):
    T, K = pose([0, 0, 0], [0, 0, 0.5])[None], intrinsics(100, 100, 15.5, 15.5)[None]
    with pytest.raises(ValueError, match="T_m2c B x 4 x 4"):
        renderer.render([torus, torus], T, K, (32, 32))
    with pytest.raises(ValueError, match="not finite"):
        renderer.render([torus], torch.full_like(T, float("nan")), K, (32, 32))
    skewed = K.clone()
    skewed[0, 0, 1] = 3.0
    with pytest.raises(ValueError, match="no skew"):
        renderer.render([torus], T, skewed, (32, 32))
    with pytest.raises(ValueError, match="size"):
        renderer.render([torus], T, K, (0, 32))
