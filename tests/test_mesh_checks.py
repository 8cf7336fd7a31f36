"""Mesh files checked on loading: `units`, and sizes implausible for them."""

import warnings

import numpy as np
import pytest
import trimesh
from hydra.utils import instantiate
from omegaconf import OmegaConf

from conftest import REPO
from rnnpose.objects import Units, load_mesh, load_mesh_folder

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
    assert cfg.units == "m" and "mesh_scale" not in cfg and "units" in cfg._inputs_
    cfg.mesh_dir, cfg.units, cfg.objects.num_points = str(tmp_path), "mm", 16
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
