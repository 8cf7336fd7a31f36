"""Bad inputs to `rnnpose.refine`, `rnnpose.evaluate` and `rnnpose.Refiner` that used to slip through:
each is now a clear error naming the problem, or is reported and handled."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import trimesh
from PIL import Image

import rnnpose
from hydra_helpers import composed
from rnnpose.data_modules.bop import BopDataModule
from rnnpose.geometry.perturb import PAPER_ROBUST
from rnnpose.objects import BopFolder, builtin_objects, load_bop_models, read_bop_results
from rnnpose.refine import check_output, read_init_pose, refine_bop, refine_single
from rnnpose.refine import run as refine_cli

HEADER = "scene_id,im_id,obj_id,score,R,t,time"
COARSE = "init_poses/coarse_lmo-test.csv"


@pytest.fixture(scope="module")
def lmo_refiner(lmo_sample):
    """The identity refiner on the LM-O objects (no rendering: the plumbing is what is tested)."""
    return rnnpose.Refiner.identity().use_objects(load_bop_models(lmo_sample / "models", num_points=64))


def _rows(lmo_sample, count: int) -> list[str]:
    """The first `count` rows of the coarse CSV that are valid estimates, as CSV lines."""
    lines = (lmo_sample / COARSE).read_text().splitlines()[1:]
    valid = {(e.scene_id, e.im_id, e.obj_id) for e in read_bop_results(lmo_sample / COARSE).estimates}
    return [line for line in lines if tuple(map(int, line.split(",")[:3])) in valid][:count]


def _csv(path, rows: list[str]):
    path.write_text("\n".join([HEADER, *rows]) + "\n")
    return path


def test_refine_refuses_to_overwrite_its_initial_poses(lmo_sample, tmp_path):
    before = (lmo_sample / COARSE).read_bytes()
    with composed("refine", ["refiner=identity", f"data.root={lmo_sample}", f"output={lmo_sample / COARSE}"],
                  tmp_path) as cfg:
        with pytest.raises(ValueError, match="is the file of initial poses it would overwrite"):
            refine_cli(cfg)
    assert (lmo_sample / COARSE).read_bytes() == before


def _refine_with_the_middle_row_changed(lmo_sample, refiner, tmp_path, column: int, value: str):
    """Three valid rows, the second with `column` set to `value`, refined in BOP mode: (CSV, counts)."""
    rows = _rows(lmo_sample, 3)
    fields = rows[1].split(",")
    fields[column] = value
    csv = _csv(tmp_path / "init.csv", [rows[0], ",".join(fields), rows[2]])
    return csv, refine_bop(refiner, BopFolder(lmo_sample), csv, tmp_path / "out.csv")


def test_refine_names_each_rejected_row_with_its_line(lmo_sample, lmo_refiner, tmp_path, caplog):
    with caplog.at_level(logging.WARNING):
        csv, counts = _refine_with_the_middle_row_changed(lmo_sample, lmo_refiner, tmp_path, 5, "nan 0 800")
    assert f"{csv}:3: non-finite t (NaN or inf)" in caplog.text
    assert counts["rejected"] == 1 and counts["refined"] == 2


def test_refine_of_rows_for_no_scene_of_the_dataset_names_the_scenes(lmo_sample, lmo_refiner, tmp_path):
    fields = _rows(lmo_sample, 1)[0].split(",")
    fields[0] = "7"  # LM-O's sample holds scene 2 only
    csv = _csv(tmp_path / "elsewhere.csv", [",".join(fields)])
    with pytest.raises(ValueError, match=r"no row is for an image of .*test: the file's rows are for scenes \[7\], "
                                         r"the split holds scenes \[2\]"):
        refine_bop(lmo_refiner, BopFolder(lmo_sample), csv, tmp_path / "out.csv")


def test_refine_reports_and_skips_a_row_of_an_unknown_image(lmo_sample, lmo_refiner, tmp_path, caplog):
    with caplog.at_level(logging.WARNING):
        _, counts = _refine_with_the_middle_row_changed(lmo_sample, lmo_refiner, tmp_path, 1, "999999")
    assert counts["not_in_dataset"] == 1 and counts["refined"] == 2
    assert "scene 2, image 999999 left out" in caplog.text and "has no camera for image 999999" in caplog.text
    assert len(read_bop_results(tmp_path / "out.csv").estimates) == 2


@pytest.mark.parametrize("batch_size", [0, -1])
def test_a_batch_size_below_one_fails_naming_it(lmo_sample, lmo_refiner, tmp_path, batch_size):
    with pytest.raises(ValueError, match=rf"batch_size must be >= 1 .*got {batch_size}"):
        refine_bop(lmo_refiner, BopFolder(lmo_sample), lmo_sample / COARSE, tmp_path / "out.csv",
                   batch_size=batch_size)
    assert not (tmp_path / "out.csv").exists()
    with pytest.raises(ValueError, match=rf"batch_size must be >= 1, got {batch_size}"):
        BopDataModule(str(lmo_sample), eval_noise=PAPER_ROBUST, batch_size=batch_size, num_points=64)


def test_an_output_whose_folder_is_a_file_fails_naming_it(tmp_path):
    (tmp_path / "taken").write_text("a file")
    with pytest.raises(ValueError, match=r"output=.*taken/refined.csv: .*taken is a file, not a folder"):
        check_output(tmp_path / "taken" / "refined.csv")
    check_output(tmp_path / "new" / "folder" / "refined.csv")  # folders that do not exist yet are made


def _single_inputs(lmo_sample, tmp_path, camera: dict):
    """Image, camera file, mesh and the coarse estimate of the duck in LM-O frame 2/3 (pose.json)."""
    scene = lmo_sample / "test" / "000002"
    est = next(e for e in read_bop_results(lmo_sample / COARSE).estimates if e.key == (2, 3, 9))
    (tmp_path / "camera.json").write_text(json.dumps(camera))
    (tmp_path / "pose.json").write_text(json.dumps(est.T_m2c.tolist()))
    return scene / "rgb" / "000003.png", tmp_path / "camera.json", lmo_sample / "models" / "obj_000009.ply", est


def test_single_mode_checks_the_image_size_against_the_camera(lmo_sample, tmp_path):
    K = json.loads((lmo_sample / "test" / "000002" / "scene_camera.json").read_text())["3"]["cam_K"]
    camera = {"fx": K[0], "fy": K[4], "cx": K[2], "cy": K[5], "width": 1280, "height": 960}
    image, camera_path, mesh, _ = _single_inputs(lmo_sample, tmp_path, camera)
    with pytest.raises(ValueError, match=r"000003.png is 640 x 480 pixels, the camera of .*camera.json is for 1280 x 960"):
        refine_single(rnnpose.Refiner.identity(), image, camera_path, mesh, tmp_path / "pose.json",
                      tmp_path / "out.json", units="mm")


def test_a_json_pose_in_millimetres_is_named(lmo_sample, tmp_path):
    est = next(e for e in read_bop_results(lmo_sample / COARSE).estimates if e.key == (2, 3, 9))
    T = est.T_m2c.copy()
    T[:3, 3] *= 1000  # millimetres in the metres format
    (tmp_path / "pose.json").write_text(json.dumps(T.tolist()))
    with pytest.raises(ValueError, match=r"a 4 x 4 JSON pose is in metres; is its translation in millimetres"):
        read_init_pose(tmp_path / "pose.json")
    (tmp_path / "bop.json").write_text(json.dumps({"cam_R_m2c": T[:3, :3].ravel().tolist(),
                                                   "cam_t_m2c": T[:3, 3].tolist()}))
    np.testing.assert_allclose(read_init_pose(tmp_path / "bop.json"), est.T_m2c)  # the mm format reads mm


def _frame_and_pose():
    K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, 3] = [0.02, -0.01, 0.8]
    return K, T


def test_a_mesh_in_metres_read_as_millimetres_is_named():
    refiner = rnnpose.Refiner.identity()
    refiner.add_object("box", trimesh.creation.box((0.1, 0.08, 0.06)), units="mm")  # metres, said to be mm
    K, T = _frame_and_pose()
    with pytest.raises(ValueError, match=r"box at T_init: degenerate zoom-in window .*0.141 mm across .*are its "
                                         r"mesh's units the ones given to add_object \(units=\)"):
        refiner.refine(np.zeros((480, 640, 3), np.uint8), K, T, "box")


def test_a_pose_in_millimetres_through_the_api_is_named():
    refiner = rnnpose.Refiner.identity()
    refiner.add_object("duck", builtin_objects(num_points=64).get("duck"))
    K, T = _frame_and_pose()
    T[:3, 3] *= 1000
    with pytest.raises(ValueError, match=r"T_init is 800 m from the camera .*is its translation in millimetres"):
        refiner.refine(np.zeros((480, 640, 3), np.uint8), K, T, "duck")


def test_a_float_frame_in_0_255_is_refused():
    refiner = rnnpose.Refiner.identity()
    refiner.add_object("duck", builtin_objects(num_points=64).get("duck"))
    K, T = _frame_and_pose()
    frame = np.full((480, 640, 3), 128.0, np.float32)
    with pytest.raises(ValueError, match=r"a float frame must be in \[0, 1\], this one spans \[128, 128\]"):
        refiner.refine(frame, K, T, "duck")
    result = refiner.refine(frame / 255.0, K, T, "duck")  # the same frame in [0, 1]
    assert not result.failed and np.allclose(result.T_m2c, T)
    assert result.trajectory.shape == (0, 4, 4)  # the identity runs no iteration


def test_evaluate_shows_its_progress(tmp_path, capfd):
    from rnnpose.evaluate import run

    with composed("evaluate", ["refiner=identity", "data.test_size=6", "data.batch_size=2", "data.patch_size=64",
                               "data.objects.num_points=128", "data.num_workers=0"], tmp_path) as cfg:
        run(cfg)
    progress = capfd.readouterr().err
    assert "evaluating (identity)" in progress and "6/6" in progress and "instance/s" in progress


def test_refine_single_mode_shows_no_failure_for_a_good_input(lmo_sample, tmp_path):
    """The checks above do not refuse what is right: the README's single-mode frame, identity."""
    K = json.loads((lmo_sample / "test" / "000002" / "scene_camera.json").read_text())["3"]["cam_K"]
    camera = {"fx": K[0], "fy": K[4], "cx": K[2], "cy": K[5], "width": 640, "height": 480}
    image, camera_path, mesh, est = _single_inputs(lmo_sample, tmp_path, camera)
    result = refine_single(rnnpose.Refiner.identity(), image, camera_path, mesh, tmp_path / "pose.json",
                           tmp_path / "out" / "pose.json", units="mm")
    assert not result.failed and np.allclose(result.T_m2c, est.T_m2c)
    assert Image.open(tmp_path / "out" / "pose_overlay.png").size == (640, 480)
