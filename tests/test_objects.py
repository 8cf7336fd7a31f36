"""rnnpose.objects: mesh loading, points, diameters, symmetries, registry, BOP files."""

import json
import shutil

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from rnnpose.metrics import add_error, adds_error
from rnnpose.objects import (
    ObjectModel,
    ObjectRegistry,
    best_estimates,
    bop_object_id,
    bop_object_name,
    compute_diameter,
    farthest_point_sampling,
    load_bop_models,
    load_mesh,
    load_mesh_folder,
    pair_estimates_with_gt,
    read_bop_results,
    read_scene_camera,
    read_scene_gt,
    read_test_targets,
    sample_surface_points,
    symmetry_transformations,
)
from rnnpose.objects.symmetry import continuous_steps, rotation_about_axis

LMO_IDS = [1, 5, 6, 8, 9, 10, 11, 12]


@pytest.fixture(scope="session")
def lmo_models(lmo_sample):
    return load_bop_models(lmo_sample / "models", eval_models_dir=lmo_sample / "models_eval", num_points=256)


def _textured_box(colour, offset=(0.0, 0.0, 0.0)):
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    box.apply_translation(offset)
    uv = np.random.default_rng(0).random((len(box.vertices), 2))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(np.full((8, 8, 3), colour, np.uint8)))
    return box


# --- load_mesh --------------------------------------------------------------------------------


def test_missing_file_names_the_path(tmp_path):
    path = tmp_path / "nope.ply"
    with pytest.raises(FileNotFoundError, match="nope.ply"):
        load_mesh(path)


def test_empty_file_fails_naming_file_and_problem(tmp_path):
    path = tmp_path / "empty.ply"
    path.touch()
    with pytest.raises(ValueError, match=r"empty\.ply.*empty"):
        load_mesh(path)


def test_text_file_with_ply_suffix(tmp_path):
    path = tmp_path / "notes.ply"
    path.write_text("this is not a mesh\n")
    with pytest.raises(ValueError, match=r"notes\.ply.*could not be read as a PLY"):
        load_mesh(path)


def test_point_cloud_without_faces(tmp_path):
    path = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((20, 3))).export(path)
    with pytest.raises(ValueError, match=r"cloud\.ply.*no faces"):
        load_mesh(path)


def test_unsupported_suffix(tmp_path):
    path = tmp_path / "mesh.stl"
    trimesh.creation.box().export(path)
    with pytest.raises(ValueError, match=r"mesh\.stl.*unsupported"):
        load_mesh(path)


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".glb"])
def test_round_trip_and_units(tmp_path, suffix):
    box = trimesh.creation.box((100.0, 200.0, 300.0))
    box.visual.vertex_colors = [200, 30, 30, 255]
    box.export(tmp_path / f"box{suffix}")
    mesh = load_mesh(tmp_path / f"box{suffix}", units="mm")
    np.testing.assert_allclose(mesh.extents, [0.1, 0.2, 0.3], atol=1e-9)
    assert mesh.visual.kind in ("vertex", "face", "texture")


def test_glb_scene_with_textured_parts_concatenates_keeping_texture(tmp_path):
    scene = trimesh.Scene([_textured_box(200), _textured_box(50, (0.3, 0.0, 0.0))])
    scene.export(tmp_path / "two.glb")
    mesh = load_mesh(tmp_path / "two.glb")
    assert isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) == 24
    assert mesh.visual.kind == "texture"
    np.testing.assert_allclose(mesh.bounds[:, 0], [-0.05, 0.35], atol=1e-6)


def test_glb_scene_with_mixed_visuals_becomes_vertex_colours(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=1, radius=0.05)
    sphere.visual.vertex_colors = [0, 255, 0, 255]
    trimesh.Scene([_textured_box(200), sphere]).export(tmp_path / "mixed.glb")
    mesh = load_mesh(tmp_path / "mixed.glb")
    assert mesh.visual.kind == "vertex"
    colours = mesh.visual.vertex_colors[:, :3]
    assert (colours == [0, 255, 0]).all(1).any() and (colours == [200, 200, 200]).all(1).any()


def test_obj_with_texture_keeps_it(tmp_path):
    _textured_box(120).export(tmp_path / "box.obj")
    mesh = load_mesh(tmp_path / "box.obj")
    assert mesh.visual.kind == "texture"


# --- points and diameter ----------------------------------------------------------------------


@pytest.mark.parametrize("method", ["fps", "random"])
def test_surface_points_are_deterministic_and_on_the_surface(method):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    a = sample_surface_points(sphere, 300, seed=3, method=method)
    b = sample_surface_points(sphere, 300, seed=3, method=method)
    assert a.shape == (300, 3) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 0.1, atol=1e-3)


def test_farthest_point_sampling_covers_better_than_random():
    dense = np.random.default_rng(0).random((4000, 3))
    fps = farthest_point_sampling(dense, 100)
    rand = dense[:100]

    def coverage(points):
        return np.sqrt(((dense[:, None] - points[None]) ** 2).sum(-1).min(1)).max()

    assert coverage(fps) < 0.75 * coverage(rand)


def test_diameter_of_a_box_is_its_space_diagonal():
    box = trimesh.creation.box((0.1, 0.2, 0.3))
    assert compute_diameter(box.vertices) == pytest.approx(np.sqrt(0.14), rel=1e-12)


@pytest.mark.parametrize("shape", [(500, 3), (50, 2)])
def test_diameter_matches_brute_force(shape):
    points = np.random.default_rng(1).normal(size=shape)
    if shape[1] == 2:  # a flat set has no 3D hull
        points = np.concatenate([points, np.zeros((shape[0], 1))], 1)
    brute = np.sqrt(((points[:, None] - points[None]) ** 2).sum(-1).max())
    assert compute_diameter(points) == pytest.approx(brute, rel=1e-12)


def test_object_model_defaults():
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    obj = ObjectModel.from_mesh("box", box, num_points=64)
    assert obj.points.shape == (64, 3) and obj.points.dtype == torch.float32
    assert obj.eval_points.shape == (4096, 3)  # dense random samples for ADD-S
    assert torch.equal(ObjectModel.from_mesh("box", box, num_points=64).eval_points, obj.eval_points)
    assert ObjectModel("raw", box, obj.points, diameter=0.1, symmetric=False).eval_points is obj.points
    assert obj.diameter == pytest.approx(np.sqrt(0.03))
    assert not obj.symmetric
    half_turn = np.stack([np.eye(4), rotation_about_axis(np.pi, (0, 0, 1))])
    sym = ObjectModel.from_mesh("box", box, num_points=64, symmetries=half_turn)
    assert sym.symmetric and sym.symmetries.shape == (2, 4, 4)
    with pytest.raises(ValueError, match="diameter"):
        ObjectModel("bad", box, obj.points, diameter=0.0, symmetric=False)


# --- registry ---------------------------------------------------------------------------------


def _model(name, n=16, size=0.1):
    return ObjectModel.from_mesh(name, trimesh.creation.box((size, size, size)), num_points=n)


def test_registry_stacks_and_indexes():
    reg = ObjectRegistry([_model("a"), _model("b", size=0.2)])
    assert len(reg) == 2 and reg.names == ["a", "b"] and reg.index("b") == 1
    both = reg.batch([0, 1])
    assert reg.num_points == 16 and both.points.shape == (2, 16, 3) and both.points.dtype == torch.float32
    torch.testing.assert_close(reg.diameters, torch.tensor([0.1, 0.2]) * np.sqrt(3))
    assert both.symmetric.dtype == torch.bool and not both.symmetric.any()
    assert reg.subset(["b"]).names == ["b"]
    with pytest.raises(KeyError, match="'c'.*registry holds"):
        reg.index("c")


def test_registry_rejects_duplicates_and_ragged_points():
    with pytest.raises(ValueError, match="duplicate"):
        ObjectRegistry([_model("a"), _model("a")])
    with pytest.raises(ValueError, match="same number of points"):
        ObjectRegistry([_model("a", 16), _model("b", 32)])


def test_load_mesh_folder(tmp_path):
    trimesh.creation.box((100.0, 100.0, 100.0)).export(tmp_path / "cube.ply")
    trimesh.creation.cylinder(50.0, 100.0).export(tmp_path / "roll.obj")
    (tmp_path / "readme.txt").write_text("not a mesh")
    reg = load_mesh_folder(tmp_path, units="mm", num_points=32, symmetric=["roll"])
    assert reg.names == ["cube", "roll"]
    assert [o.symmetric for o in reg] == [False, True]
    assert reg.diameters[0] == pytest.approx(np.sqrt(3) * 0.1, rel=1e-6)
    with pytest.raises(ValueError, match="without a mesh file"):
        load_mesh_folder(tmp_path, symmetric=["ghost"])


# --- symmetries -------------------------------------------------------------------------------


def test_symmetry_set_from_models_info():
    info = {
        "symmetries_discrete": [[1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 20.0, 0, 0, 0, 1]],
        "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [5.0, 0, 0]}],
    }
    sym = symmetry_transformations(info)
    steps = continuous_steps(0.01)
    assert sym.shape == (2 * steps, 4, 4)
    np.testing.assert_array_equal(sym[0], np.eye(4))
    R = sym[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(sym[steps, :3, 3], [0.0, 0.0, 0.02])  # discrete translation mm -> m
    axis_point = np.array([0.005, 0.0, 0.3, 1.0])  # on the continuous axis: fixed by its rotations
    np.testing.assert_allclose(sym[:steps] @ axis_point, np.broadcast_to(axis_point, (steps, 4)), atol=1e-12)


# --- BOP models (real LM-O sample) ------------------------------------------------------------


def test_lmo_models_metadata(lmo_models, lmo_sample):
    info = json.loads((lmo_sample / "models" / "models_info.json").read_text())
    assert lmo_models.names == [bop_object_name(i) for i in LMO_IDS]
    assert bop_object_id("obj_000010") == 10
    for obj_id, obj in zip(LMO_IDS, lmo_models):
        assert obj.diameter == pytest.approx(info[str(obj_id)]["diameter"] / 1000)
        assert obj.diameter == pytest.approx(compute_diameter(obj.mesh.vertices), rel=0.01)
        assert obj.mesh.visual.kind == "vertex"
        assert obj.symmetric == (obj_id in (10, 11))
        assert obj.symmetries.shape == ((2 if obj_id in (10, 11) else 1), 4, 4)
    assert lmo_models.num_points == 256 and len(lmo_models) == 8
    assert [o.symmetric for o in lmo_models] == [i in (10, 11) for i in LMO_IDS]


def test_lmo_eval_points_are_models_eval_vertices_in_metres(lmo_models, lmo_sample):
    ape_eval = trimesh.load(lmo_sample / "models_eval" / "obj_000001.ply", process=False)
    torch.testing.assert_close(lmo_models[0].eval_points, torch.tensor(ape_eval.vertices / 1000, dtype=torch.float32))
    np.testing.assert_allclose(lmo_models[0].mesh.extents, [0.0758686, 0.0775992, 0.091769], atol=1e-6)
    bounds = torch.tensor(lmo_models[0].mesh.bounds, dtype=torch.float32)
    assert ((lmo_models[0].points >= bounds[0] - 1e-6) & (lmo_models[0].points <= bounds[1] + 1e-6)).all()


@pytest.mark.parametrize("obj_id", [10, 11])
def test_lmo_symmetry_maps_the_model_onto_itself(lmo_models, obj_id):
    obj = lmo_models[lmo_models.index(bop_object_name(obj_id))]
    T_sym = obj.symmetries[1:].double()
    identity = torch.eye(4, dtype=torch.float64)[None]
    assert adds_error(T_sym, identity, obj.eval_points)[0] < 0.02 * obj.diameter  # decimated vertices
    assert add_error(T_sym, identity, obj.eval_points)[0] > 0.2 * obj.diameter


def test_bop_folder_errors(tmp_path, lmo_sample):
    with pytest.raises(FileNotFoundError, match="no models_info.json"):
        load_bop_models(tmp_path)
    folder = tmp_path / "models"
    folder.mkdir()
    shutil.copy(lmo_sample / "models" / "obj_000001.ply", folder)
    (folder / "models_info.json").write_text(json.dumps({"1": {"diameter": 102.0}, "2": {"diameter": 50.0}}))
    with pytest.raises(FileNotFoundError, match=r"models.*no model file obj_000002\.ply"):
        load_bop_models(folder, num_points=8)
    with pytest.raises(KeyError, match="no entry for object ids \\[7\\]"):
        load_bop_models(folder, obj_ids=[7])
    assert load_bop_models(folder, obj_ids=[1], num_points=8).names == ["obj_000001"]


# --- BOP scenes and results -------------------------------------------------------------------


def test_scene_files(lmo_sample):
    scene = lmo_sample / "test" / "000002"
    gt = read_scene_gt(scene / "scene_gt.json")
    assert len(gt) == 20 and sum(len(v) for v in gt.values()) == 150
    first = gt[3][0]
    assert first.obj_id == 1
    np.testing.assert_allclose(first.T_m2c[:3, 3], [0.16168945982, -0.11374032768, 1.11283112737])
    R = first.T_m2c[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-3)  # LM-O GT rotations are orthonormal to ~3e-4 only
    K = read_scene_camera(scene / "scene_camera.json")[3]
    np.testing.assert_allclose(K, [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
    targets = read_test_targets(lmo_sample / "test_targets_bop19.json")
    assert len(targets) == 144 and targets[0].key == (2, 3, 1)


def test_results_csv_best_estimate_and_pairing(lmo_sample, tmp_path):
    rows = read_bop_results(lmo_sample / "init_poses" / "megapose_lmo-test.csv").estimates
    best = best_estimates(rows)
    assert len(best) < len(rows)
    for est in rows:
        assert best[est.key].score >= est.score
    gt = {2: read_scene_gt(lmo_sample / "test" / "000002" / "scene_gt.json")}
    every = pair_estimates_with_gt(gt, best)
    targeted = pair_estimates_with_gt(gt, best, read_test_targets(lmo_sample / "test_targets_bop19.json"))
    assert every.T_gt.shape == (150, 4, 4) and targeted.T_gt.shape == (144, 4, 4)
    assert every.valid.sum() == len(best)  # every estimate matches an annotated instance
    missing = every.T_pred[~every.valid]
    np.testing.assert_array_equal(missing, np.broadcast_to(np.eye(4), missing.shape))
    bad = tmp_path / "bad.csv"
    bad.write_text("scene_id,im_id,obj_id,score,R,t,time\n2,3,1,0.5,1 0 0,0 0 0,-1\n")
    assert read_bop_results(bad).estimates == []  # the malformed row is rejected, not raised (test_results_csv.py)
