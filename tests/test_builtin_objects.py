"""Built-in procedural objects: sizes, textures, outward normals, symmetries and their textures."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from rnnpose.metrics import add_error, adds_error
from rnnpose.objects import BUILTIN_OBJECTS, builtin_mesh, builtin_objects
from rnnpose.objects.symmetry import rotation_about_axis

NAMES = list(BUILTIN_OBJECTS)


@pytest.fixture(scope="session")
def builtin():
    return builtin_objects(num_points=256)


def _welded_bodies(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    welded = mesh.copy()
    welded.merge_vertices(merge_tex=True, merge_norm=True)
    return welded.split(only_watertight=False)


def _face_colours(mesh: trimesh.Trimesh) -> np.ndarray:
    """RGB of the texture at each face's centroid (bilinear, OpenGL uv): F x 3."""
    img = np.asarray(mesh.visual.material.image.convert("RGB"), dtype=np.float64)
    H, W = img.shape[:2]
    uv = mesh.visual.uv[mesh.faces].mean(1)
    x, y = uv[:, 0] * W - 0.5, (1 - uv[:, 1]) * H - 0.5
    x0, y0 = np.clip(np.floor(x).astype(int), 0, W - 2), np.clip(np.floor(y).astype(int), 0, H - 2)
    fx, fy = np.clip(x - x0, 0, 1)[:, None], np.clip(y - y0, 0, 1)[:, None]
    top = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    bottom = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def _symmetry_mismatch(mesh: trimesh.Trimesh, T: np.ndarray) -> tuple[float, float]:
    """(fraction of faces whose centroid maps onto a centroid, max colour difference there)."""
    centres = mesh.triangles_center
    dist, match = cKDTree(centres).query(centres @ T[:3, :3].T + T[:3, 3])
    ok = dist < 1e-7
    colours = _face_colours(mesh)
    diff = np.abs(colours[ok] - colours[match[ok]]).max() if ok.any() else np.inf
    return float(ok.mean()), float(diff)


def test_registry_of_at_least_six_objects(builtin):
    assert len(builtin) >= 6 and builtin.names == NAMES
    assert builtin.num_points == 256
    assert (builtin.diameters >= 0.08).all() and (builtin.diameters <= 0.30).all()
    assert sum(not o.symmetric for o in builtin) >= len(NAMES) - 2


@pytest.mark.parametrize("name", NAMES)
def test_mesh_is_centred_textured_and_outward(name):
    mesh = builtin_mesh(name)
    np.testing.assert_allclose(mesh.bounds.sum(0), 0.0, atol=1e-12)  # origin at the bbox centre
    assert mesh.visual.kind == "texture"
    uv = mesh.visual.uv
    assert uv.shape == (len(mesh.vertices), 2) and uv.min() >= 0 and uv.max() <= 1
    atlas = np.asarray(mesh.visual.material.image.convert("RGB")).astype(np.int64)
    packed = atlas[..., 0] << 16 | atlas[..., 1] << 8 | atlas[..., 2]
    assert atlas.std() > 10 and len(np.unique(packed)) > 50  # patterns, not flat paint
    assert np.isfinite(mesh.face_normals).all()
    for body in _welded_bodies(mesh):
        assert body.is_winding_consistent
        assert body.volume > 0  # positive signed volume: normals face out


@pytest.mark.parametrize("name", NAMES)
def test_meshes_are_deterministic_copies(name):
    a, b = builtin_mesh(name), builtin_mesh(name)
    assert a is not b
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(np.asarray(a.visual.material.image), np.asarray(b.visual.material.image))
    a.apply_translation([1.0, 0.0, 0.0])
    np.testing.assert_allclose(builtin_mesh(name).bounds.sum(0), 0.0, atol=1e-12)


def test_objects_are_assembled_from_several_parts():
    parts = {name: len(_welded_bodies(builtin_mesh(name))) for name in NAMES if name != "can"}
    assert all(n >= 2 for n in parts.values()), parts


def test_symmetry_metadata(builtin):
    eggbox, can = builtin.get("eggbox"), builtin.get("can")
    assert eggbox.symmetric and eggbox.symmetries.shape == (2, 4, 4)
    torch.testing.assert_close(eggbox.symmetries[1].double(), torch.from_numpy(rotation_about_axis(np.pi, (0, 0, 1))))
    assert can.symmetric and can.symmetries.shape[0] > 100
    for name in ("mug", "drill", "bracket", "duck", "puncher"):
        assert not builtin.get(name).symmetric and builtin.get(name).symmetries.shape == (1, 4, 4)


@pytest.mark.parametrize(
    "name, T",
    [
        ("eggbox", rotation_about_axis(np.pi, (0, 0, 1))),
        ("can", rotation_about_axis(2 * np.pi * 7 / 64, (0, 0, 1))),  # a step of the 64-section lathe
        ("can", rotation_about_axis(2 * np.pi * 33 / 64, (0, 0, 1))),
    ],
)
def test_texture_respects_the_symmetry(name, T):
    matched, colour_diff = _symmetry_mismatch(builtin_mesh(name), T)
    assert matched == 1.0
    assert colour_diff < 1.0


def test_symmetry_check_detects_an_asymmetric_texture():
    # the mug's body is a lathe, so its faces match under a lathe step, but its logo does not
    mug = builtin_mesh("mug")
    bottom = mug.vertices[np.isclose(mug.vertices[:, 2], mug.vertices[:, 2].min())]
    axis_point = (bottom.min(0) + bottom.max(0)) / 2  # the lathe axis; the handle shifts the bbox centre
    matched, colour_diff = _symmetry_mismatch(mug, rotation_about_axis(2 * np.pi * 7 / 64, (0, 0, 1), axis_point))
    assert matched > 0.3 and colour_diff > 50


@pytest.mark.parametrize("name, index, tolerance", [("eggbox", 1, 1e-9), ("can", 100, 0.01)])
def test_symmetries_leave_adds_near_zero(builtin, name, index, tolerance):
    # the can's symmetry is continuous but its mesh a 64-gon: vertices land between vertices
    obj = builtin.get(name)
    T, identity = obj.symmetries[index : index + 1].double(), torch.eye(4, dtype=torch.float64)[None]
    surface = torch.from_numpy(builtin_mesh(name).vertices)
    assert adds_error(T, identity, surface)[0] < tolerance * obj.diameter
    assert add_error(T, identity, surface)[0] > 0.1 * obj.diameter


_KEPT_RENDERERS: list = []


def test_contact_sheet_script_renders_textured_objects():
    pytest.importorskip("pyrender")
    path = Path(__file__).resolve().parents[1] / "scripts" / "show_builtin_objects.py"
    spec = importlib.util.spec_from_file_location("show_builtin_objects", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    import pyrender

    try:
        renderer = pyrender.OffscreenRenderer(64, 64)
    except Exception as err:  # no EGL / OSMesa on this machine
        pytest.skip(f"offscreen rendering unavailable: {err}")
    # Never deleted: pyrender's delete() terminates the process's EGL display, which the project's
    # own renderer context shares with it; a later test would find that context dead.
    _KEPT_RENDERERS.append(renderer)
    images = script.render_object("drill", 64, renderer)
    background = np.array([0.93, 0.93, 0.96]) * 255
    for img in images:
        fg = np.abs(img.astype(float) - background).max(-1) > 12
        assert 0.05 < fg.mean() < 0.9  # the object is in view and not cut off
        assert img[fg].std(0).max() > 20  # textured, not one flat colour
