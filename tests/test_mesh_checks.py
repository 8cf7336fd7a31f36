"""Mesh files checked on loading: truncated PLY files, `units`, and sizes implausible for them."""

import warnings

import numpy as np
import pytest
import trimesh
from hydra.utils import instantiate
from omegaconf import OmegaConf

from conftest import REPO
from rnnpose.objects import Units, load_mesh, load_mesh_folder

CUBE_VERTICES = [(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)]
CUBE_QUADS = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]


def _ascii_cube_ply(size_mm: float = 50.0) -> str:
    """A cube in millimetres with quad faces, which trimesh splits into two triangles each."""
    header = ["ply", "format ascii 1.0", f"element vertex {len(CUBE_VERTICES)}", "property float x",
              "property float y", "property float z", f"element face {len(CUBE_QUADS)}",
              "property list uchar int vertex_indices", "end_header"]
    vertices = [" ".join(f"{size_mm * c:g}" for c in v) for v in CUBE_VERTICES]
    faces = [f"{len(q)} " + " ".join(map(str, q)) for q in CUBE_QUADS]
    return "\n".join(header + vertices + faces) + "\n"


def _truncated_copy(src, dst, fraction):
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


# --- truncated PLY files ----------------------------------------------------------------------


def test_quads_are_not_mistaken_for_missing_faces(tmp_path):
    path = tmp_path / "cube.ply"
    path.write_text(_ascii_cube_ply())
    mesh = load_mesh(path, units="mm")
    assert len(mesh.faces) == 2 * len(CUBE_QUADS)
    np.testing.assert_allclose(mesh.extents, [0.05, 0.05, 0.05])


def test_ascii_ply_truncated_in_its_face_list(tmp_path):
    text = _ascii_cube_ply()
    path = tmp_path / "cube.ply"
    path.write_text(text[: text.rindex("\n", 0, len(text) - 1) - 4])  # the last quad and a half gone
    with pytest.raises(ValueError, match=r"cube\.ply: PLY file is truncated: .*declares 8 vertex and 6 face "
                                         r"elements, the file holds 8 vertex and 5 face"):
        load_mesh(path, units="mm")


@pytest.mark.parametrize("fraction", [0.97, 0.8])  # face lists: the last 34 % (ASCII), 68 % (binary)
@pytest.mark.parametrize(("folder", "vertices", "faces"), [("models", 5841, 11678), ("models_eval", 2825, 5646)])
def test_lmo_model_truncated_in_its_face_list(lmo_sample, tmp_path, folder, vertices, faces, fraction):
    """`models/` holds ASCII PLY files (trimesh reads a truncated one silently), `models_eval/` binary ones."""
    src = lmo_sample / folder / "obj_000001.ply"
    assert src.read_bytes().startswith(b"ply\nformat " + (b"ascii" if folder == "models" else b"binary"))
    path = _truncated_copy(src, tmp_path / "ape.ply", fraction)
    with pytest.raises(ValueError, match=rf"ape\.ply: PLY file is truncated: its header declares {vertices} vertex "
                                         rf"and {faces} face elements, the file holds {vertices} vertex and \d+ face"):
        load_mesh(path, units="mm")


@pytest.mark.parametrize("folder", ["models", "models_eval"])
def test_lmo_model_truncated_in_its_vertex_list(lmo_sample, tmp_path, folder):
    path = _truncated_copy(lmo_sample / folder / "obj_000001.ply", tmp_path / "ape.ply", 0.05)
    with pytest.raises(ValueError, match=r"ape\.ply: PLY file is truncated: .*holds \d+ vertex and 0 face"):
        load_mesh(path, units="mm")


def test_complete_lmo_models_load(lmo_sample):
    for folder, faces in (("models", 11678), ("models_eval", 5646)):
        assert len(load_mesh(lmo_sample / folder / "obj_000001.ply", units="mm").faces) == faces


# --- units ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("units", "size"), [("m", 0.1), ("cm", 10.0), ("mm", 100.0), (Units.MM, 100.0)])
def test_units_convert_to_metres(tmp_path, units, size):
    trimesh.creation.box((size, size, size)).export(tmp_path / "box.ply")
    np.testing.assert_allclose(load_mesh(tmp_path / "box.ply", units=units).extents, [0.1, 0.1, 0.1])
    registry = load_mesh_folder(tmp_path, units=units, num_points=16)
    assert registry.diameters[0] == pytest.approx(0.1 * np.sqrt(3), rel=1e-6)


@pytest.mark.parametrize("units", ["inch", "M", 0.001, None])
def test_unknown_units_list_the_accepted_ones(tmp_path, units):
    trimesh.creation.box((0.1, 0.1, 0.1)).export(tmp_path / "box.ply")
    with pytest.raises(ValueError, match=r"units must be one of \['m', 'cm', 'mm'\]"):
        load_mesh(tmp_path / "box.ply", units=units)
    with pytest.raises(ValueError, match=r"units must be one of \['m', 'cm', 'mm'\]"):
        load_mesh_folder(tmp_path, units=units)


def test_synthetic_meshes_config_takes_units(tmp_path):
    trimesh.creation.box((100.0, 60.0, 40.0)).export(tmp_path / "block.ply")
    cfg = OmegaConf.load(REPO / "conf" / "data" / "synthetic_meshes.yaml")
    assert cfg.objects.units == "m" and "mesh_scale" not in cfg.objects
    cfg.objects.folder, cfg.objects.units, cfg.objects.num_points = str(tmp_path), "mm", 16
    registry = instantiate(cfg.objects)()
    np.testing.assert_allclose(registry[0].mesh.extents, [0.1, 0.06, 0.04])


# --- sizes implausible for the units ----------------------------------------------------------


def test_millimetres_read_as_metres_warn(lmo_sample):
    path = lmo_sample / "models" / "obj_000001.ply"
    with pytest.warns(UserWarning, match=r"obj_000001\.ply: diameter 102 m with units='m' is implausible.*"
                                         r"units='mm' would give 0\.102 m"):
        load_mesh(path, units="m")


def test_metres_read_as_millimetres_warn(tmp_path):
    trimesh.creation.box((0.1, 0.2, 0.3)).export(tmp_path / "box.ply")
    with pytest.warns(UserWarning, match=r"box\.ply: diameter 0\.000374 m with units='mm' is implausible.*"
                                         r"units='m' would give 0\.374 m"):
        load_mesh_folder(tmp_path, units="mm", num_points=16)


def test_no_units_make_a_far_too_large_mesh_plausible(tmp_path):
    trimesh.creation.box((1e6, 1e6, 1e6)).export(tmp_path / "box.ply")
    with pytest.warns(UserWarning, match="no other units gives a plausible size"):
        load_mesh(tmp_path / "box.ply", units="mm")


@pytest.mark.parametrize(("units", "size"), [("m", 0.006), ("m", 5.0), ("cm", 3.0), ("mm", 250.0)])
def test_plausible_sizes_load_without_warning(tmp_path, units, size):
    trimesh.creation.box((size, size, size)).export(tmp_path / "box.ply")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_mesh(tmp_path / "box.ply", units=units)
