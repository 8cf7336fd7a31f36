"""An object that cannot be seen at its initial pose (off the image, or a few pixels across: a mesh
in the wrong units) is a failure with its reason, through the API, BOP mode, single mode and the
evaluation; no real LM-O instance is refused."""

from __future__ import annotations

import csv
import json
import logging

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

import rnnpose
from rnnpose.data_modules.bop import BopDataModule
from rnnpose.evaluation import evaluate
from rnnpose.initial_view import MIN_SIDE_PX, SMALL_SIDE_PX, initial_view, small_view_note, view_problem
from rnnpose.objects import BopFolder, best_estimates, bop_object_name, load_bop_models, read_bop_results
from rnnpose.refine import failed_path, refine_bop, refine_single, write_bop_csv
from rnnpose.refiner import PatchRefinement

COARSE = "init_poses/coarse_lmo-test.csv"


@pytest.fixture(scope="module")
def lmo(lmo_sample):
    """The LM-O sample's folder, its objects (256 points) and its coarse estimates by key."""
    folder = BopFolder(lmo_sample)
    objects = load_bop_models(lmo_sample / "models", num_points=256)
    return folder, objects, best_estimates(read_bop_results(lmo_sample / COARSE).estimates)


def _duck(lmo):
    """Frame 2/3 of the sample, its K, and the duck's coarse estimate there."""
    folder, _, coarse = lmo
    return folder.read_rgb(2, 3), folder.camera(2, 3), coarse[(2, 3, 9)]


def test_no_real_lmo_instance_is_refused_or_warned(lmo):
    """None of the 127 coarse estimates of the sample's 150 instances; of the true poses, only the
    one that lies off the image (an egg box beyond the right edge, which the coarse estimator missed)."""
    folder, objects, coarse = lmo
    checked, refused = {"coarse": 0, "truth": 0}, []
    for scene in folder.scene_ids():
        for im_id, instances in folder.ground_truth(scene).items():
            K = folder.camera(scene, im_id)
            for inst in instances:
                model, key = objects.get(bop_object_name(inst.obj_id)), (scene, im_id, inst.obj_id)
                poses = {"truth": inst.T_m2c, **({"coarse": coarse[key].T_m2c} if key in coarse else {})}
                for kind, T in poses.items():
                    view = initial_view(model, T, K, (640, 480))
                    if view_problem(model, view, K) is not None or small_view_note(model, view) is not None:
                        refused.append((kind, key, view.on_image))
                    checked[kind] += 1
    assert checked == {"coarse": 127, "truth": 150}  # 23 instances have no coarse estimate
    assert len(refused) == 1 and refused[0][0] == "truth" and refused[0][1][2] == 10 and refused[0][2] < 0.01
    assert refused[0][1] not in coarse


def test_a_pose_far_to_the_side_is_a_failure_with_its_reason(lmo):
    rgb, K, est = _duck(lmo)
    refiner = rnnpose.Refiner.classical().use_objects(lmo[1])
    aside = est.T_m2c.copy()
    aside[0, 3] += 5.0  # 5 m to the side: thousands of pixels off the image
    result = refiner.refine(rgb, K, aside, "obj_000009")
    assert result.failed and np.array_equal(result.T_m2c, aside) and result.trajectory.shape == (0, 4, 4)
    assert result.reason.startswith("not on the image at T_init: 0% of obj_000009's points project onto the 640 x 480 "
                                    "image (needs 10%")
    assert "is T_init a pose in this image, with this camera?" in result.reason


def test_a_one_pixel_image_with_the_k_of_a_640_x_480_camera_is_a_failure(lmo):
    _, K, est = _duck(lmo)
    result = rnnpose.Refiner.identity().use_objects(lmo[1]).refine(np.zeros((1, 1, 3), np.uint8), K, est.T_m2c,
                                                                    "obj_000009")
    assert result.failed and "onto the 1 x 1 image" in result.reason
    assert "K's principal point (325.3, 242) lies outside the image: is K this image's camera?" in result.reason


def test_a_batch_refines_the_objects_it_can_see_and_fails_the_others(lmo):
    rgb, K, est = _duck(lmo)
    aside = est.T_m2c.copy()
    aside[1, 3] -= 3.0
    results = rnnpose.Refiner.identity().use_objects(lmo[1]).refine_batch(
        [rgb] * 3, [K] * 3, [est.T_m2c, aside, est.T_m2c], ["obj_000009"] * 3)
    assert [r.failed for r in results] == [False, True, False]
    assert results[0].reason is None and results[1].reason.startswith("not on the image")


def test_every_failed_result_of_the_loop_carries_its_reason(lmo, monkeypatch):
    """A failure inside the loop (here: a pose it could not use) reaches the API with its reason."""
    from rnnpose.models.outputs import RefinerOutput

    rgb, K, est = _duck(lmo)
    refiner = rnnpose.Refiner.identity().use_objects(lmo[1])

    def unusable(self, image, K, T_init, obj_index, T_gt):
        out = RefinerOutput.unrefined(rnnpose.geometry.Pose.from_4x4(T_init))
        out.usable = torch.zeros_like(out.usable)
        return PatchRefinement(T_init, ~out.usable, out.trajectory, out)

    monkeypatch.setattr(rnnpose.Refiner, "_refine_patches", unusable)
    result = refiner.refine(rgb, K, est.T_m2c, "obj_000009")
    assert result.failed
    assert result.reason == "the pose could not be cropped (not finite, or the object behind the camera)"


def _centimetre_mesh(lmo_sample, obj: int, tmp_path):
    """The LM-O model `obj` written in centimetres (its file is in millimetres)."""
    mesh = trimesh.load(lmo_sample / "models" / f"obj_{obj:06d}.ply", process=False)
    mesh.apply_scale(0.1)
    path = tmp_path / f"obj_{obj:06d}_cm.ply"
    mesh.export(path)
    return path


def test_a_centimetre_mesh_read_as_millimetres_is_a_failure_naming_the_units(lmo, lmo_sample, tmp_path):
    rgb, K, est = _duck(lmo)
    refiner = rnnpose.Refiner.identity()
    refiner.add_object("duck", _centimetre_mesh(lmo_sample, 9, tmp_path), units="mm")  # 10 x too small
    result = refiner.refine(rgb, K, est.T_m2c, "duck")
    assert result.failed and result.reason.startswith("too small to refine at T_init: duck is ")
    assert (f"duck is 5.94 px across in the image (needs {MIN_SIDE_PX:g} px), 10.9 mm across at 1.02 m" in result.reason
            and "with 10 x its size (a mesh in centimetres read as millimetres) it would be" in result.reason
            and "Are the mesh's units the ones given (units= of add_object, or of rnnpose.refine)?" in result.reason)
    refiner.add_object("duck", _centimetre_mesh(lmo_sample, 9, tmp_path), units="cm")  # its true units
    assert not refiner.refine(rgb, K, est.T_m2c, "duck").failed


def test_a_large_object_in_the_wrong_units_is_refined_with_a_warning(lmo, lmo_sample, tmp_path, caplog):
    """The driller (26 cm) 10 x too small is 2.6 cm across: where it is nearest, ~24 px, which a small
    object could be too."""
    folder, objects, coarse = lmo
    key = max((k for k in coarse if k[2] == 8), key=lambda k: initial_view(
        objects.get("obj_000008"), coarse[k].T_m2c, folder.camera(*k[:2]), (640, 480)).side_px)
    refiner = rnnpose.Refiner.identity()
    refiner.add_object("driller", _centimetre_mesh(lmo_sample, 8, tmp_path), units="mm")
    with caplog.at_level(logging.WARNING, logger="rnnpose.refiner"):
        result = refiner.refine(folder.read_rgb(*key[:2]), folder.camera(*key[:2]), coarse[key].T_m2c, "driller")
    assert not result.failed
    side = float(caplog.text.split("driller is ")[1].split(" px")[0])
    assert MIN_SIDE_PX <= side < SMALL_SIDE_PX
    assert "cannot be told from a mesh in the wrong units: with 10 x its size" in caplog.text


def test_bop_mode_writes_the_failed_rows_and_their_reasons_beside_the_output(lmo, lmo_sample, tmp_path, caplog):
    _, _, est = _duck(lmo)
    aside = est.T_m2c.copy()
    aside[0, 3] += 5.0
    init = write_bop_csv(tmp_path / "init.csv", [(est, est.T_m2c, -1.0), (est, aside, -1.0)])
    lines = init.read_text().splitlines()
    init.write_text("\n".join([*lines, "2,3,9,0.5,1 0 0 0 1 0 0 0 1,nan 0 800,-1"]) + "\n")  # a rejected row
    refiner = rnnpose.Refiner.identity().use_objects(lmo[1])
    with caplog.at_level(logging.INFO):
        counts = refine_bop(refiner, BopFolder(lmo_sample), init, tmp_path / "refined.csv", hypotheses="all")
    assert counts["refined"] == 1 and counts["failed"] == 1 and counts["rejected"] == 1
    assert failed_path(tmp_path / "refined.csv") == tmp_path / "refined.failed.csv"
    with (tmp_path / "refined.failed.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["scene_id"], r["im_id"], r["obj_id"]) for r in rows] == [("2", "3", "9")] * 2
    assert rows[0]["reason"] == f"{init}:4: non-finite t (NaN or inf)"
    assert rows[1]["reason"].startswith("refinement failed: not on the image at T_init: 0% of obj_000009's points")
    assert "1 refined, 1 failed (left out)" in caplog.text
    assert f"2 row(s) left out, each with its reason, in {tmp_path / 'refined.failed.csv'}" in caplog.text


def _scene_camera_entry(lmo_sample, tmp_path, im_id: int = 3):
    entry = json.loads((lmo_sample / "test" / "000002" / "scene_camera.json").read_text())[str(im_id)]
    (tmp_path / "camera.json").write_text(json.dumps(entry))
    return tmp_path / "camera.json"


def test_single_mode_checks_a_scene_camera_entry_against_the_image(lmo, lmo_sample, tmp_path):
    _, _, est = _duck(lmo)
    (tmp_path / "pose.json").write_text(json.dumps(est.T_m2c.tolist()))
    Image.fromarray(np.zeros((1, 1, 3), np.uint8)).save(tmp_path / "tiny.png")
    camera = _scene_camera_entry(lmo_sample, tmp_path)
    mesh = lmo_sample / "models" / "obj_000009.ply"
    with pytest.raises(ValueError, match=r"tiny.png is 1 x 1 pixels, but the principal point of .*camera.json's K, "
                                         r"\(325.3, 242\), lies outside it: its K is for another image size"):
        refine_single(rnnpose.Refiner.identity(), tmp_path / "tiny.png", camera, mesh, tmp_path / "pose.json",
                      tmp_path / "out.json", units="mm")
    result = refine_single(rnnpose.Refiner.identity(), lmo_sample / "test" / "000002" / "rgb" / "000003.png", camera,
                           mesh, tmp_path / "pose.json", tmp_path / "out.json", units="mm")
    assert not result.failed and json.loads((tmp_path / "out.json").read_text())["reason"] is None


def test_single_mode_writes_the_reason_of_a_failure(lmo, lmo_sample, tmp_path, caplog):
    _, _, est = _duck(lmo)
    aside = est.T_m2c.copy()
    aside[0, 3] += 5.0
    (tmp_path / "pose.json").write_text(json.dumps(aside.tolist()))
    with caplog.at_level(logging.WARNING):
        result = refine_single(rnnpose.Refiner.identity(), lmo_sample / "test" / "000002" / "rgb" / "000003.png",
                               _scene_camera_entry(lmo_sample, tmp_path), lmo_sample / "models" / "obj_000009.ply",
                               tmp_path / "pose.json", tmp_path / "out.json", units="mm")
    record = json.loads((tmp_path / "out.json").read_text())
    assert result.failed and record["failed"] and record["reason"] == result.reason
    assert record["reason"].startswith("not on the image at T_init")
    assert "refinement (identity) FAILED: not on the image at T_init" in caplog.text


def test_the_evaluation_counts_an_unseen_initial_pose_wrong_with_its_reason(lmo, lmo_sample, tmp_path):
    _, _, est = _duck(lmo)
    aside = est.T_m2c.copy()
    aside[0, 3] += 5.0
    csv_path = write_bop_csv(tmp_path / "aside.csv", [(est, aside, -1.0)])
    dm = BopDataModule(str(lmo_sample), init_poses=str(csv_path), num_points=64, patch_size=32, batch_size=150,
                       scene_ids=[2])
    result = evaluate(rnnpose.Refiner.identity(), dm.test_dataloader(), dm.objects, instances=True)
    row = next(r for r in result.instances if (r["im_id"], r["object"]) == (3, "obj_000009"))
    assert row["failed"] and row["reason"].startswith("not on the image at T_init: 0% of obj_000009's points")
    assert row["add_s_init"] != "" and row["add_s"] == ""  # it had a pose, it was not refined
    assert result.metrics["mean"]["count"] == 150 and result.metrics["mean"]["add_s_0.1d"] == 0


def test_a_transposed_k_through_the_api_is_named(lmo):
    rgb, K, est = _duck(lmo)
    with pytest.raises(ValueError, match=r"K of obj_000009: its last row is .* not \[0, 0, 1\]: is it transposed"):
        rnnpose.Refiner.identity().use_objects(lmo[1]).refine(rgb, K.T, est.T_m2c, "obj_000009")


def test_a_millimetre_mesh_read_as_centimetres_is_named(lmo, lmo_sample, caplog):
    """10 x too large: over half the image at its pose (the sample's objects span at most 238 px of
    640), far beyond the image where it is nearer."""
    rgb, K, est = _duck(lmo)
    refiner = rnnpose.Refiner.identity()
    refiner.add_object("duck", lmo_sample / "models" / "obj_000009.ply", units="cm")
    with caplog.at_level(logging.WARNING, logger="rnnpose.refiner"):
        result = refiner.refine(rgb, K, est.T_m2c, "duck")
    assert not result.failed and "duck spans 580.7 px at T_init, over half the 640 x 480 image" in caplog.text
    assert "with a tenth of its size (a mesh in millimetres read as centimetres) it would be 58.3 px" in caplog.text
    near = est.T_m2c.copy()
    near[:3, 3] *= 0.4
    result = refiner.refine(rgb, K, near, "duck")
    assert result.failed and result.reason.startswith("too large to refine at T_init: duck spans ")
