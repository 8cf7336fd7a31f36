"""The text files a user gives (results CSVs, camera, pose and BOP JSON files): read with or
without a UTF-8 byte-order mark (Excel's "CSV UTF-8"), errors naming the file and its line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rnnpose.objects import read_bop_results, read_models_info, read_scene_camera
from rnnpose.refine import read_camera, read_init_pose

COARSE = "init_poses/coarse_lmo-test.csv"
BOM = "\ufeff"


def _with_bom(path, text: str):
    path.write_bytes((BOM + text).encode("utf-8"))
    return path


def test_a_results_csv_with_a_byte_order_mark_is_read(lmo_sample, tmp_path):
    text = (lmo_sample / COARSE).read_text()
    plain = read_bop_results(lmo_sample / COARSE)
    marked = read_bop_results(_with_bom(tmp_path / "excel.csv", text))
    assert len(marked.estimates) == len(plain.estimates) and len(marked.rejected) == len(plain.rejected)
    assert np.array_equal(marked.estimates[0].T_m2c, plain.estimates[0].T_m2c)
    one = _with_bom(tmp_path / "one.csv", "\n".join(text.splitlines()[:1] + [text.splitlines()[2]]) + "\n")
    assert read_init_pose(one).shape == (4, 4)  # single mode's one-row CSV


def test_json_files_with_a_byte_order_mark_are_read(lmo_sample, tmp_path):
    scene = lmo_sample / "test" / "000002"
    camera = json.loads((scene / "scene_camera.json").read_text())
    entry = _with_bom(tmp_path / "entry.json", json.dumps(camera["3"]))
    K, size = read_camera(entry)
    assert size is None and np.allclose(K.ravel(), camera["3"]["cam_K"])
    assert read_camera(_with_bom(tmp_path / "camera.json", (lmo_sample / "camera.json").read_text()))[1] == (640, 480)
    T = np.eye(4)
    T[2, 3] = 0.8
    assert np.array_equal(read_init_pose(_with_bom(tmp_path / "pose.json", json.dumps(T.tolist()))), T)
    assert set(read_scene_camera(_with_bom(tmp_path / "scene_camera.json", json.dumps(camera)))) == \
        {int(k) for k in camera}
    models = tmp_path / "models"
    models.mkdir()
    _with_bom(models / "models_info.json", (lmo_sample / "models" / "models_info.json").read_text())
    assert len(read_models_info(models)) == 8


def test_a_json_file_that_does_not_parse_names_its_line(tmp_path):
    (tmp_path / "camera.json").write_text('{\n  "fx": 572.4,\n  "fy": 573.6\n  "cx": 325.3\n}\n')
    with pytest.raises(ValueError, match=r"camera.json:4: not valid JSON \(Expecting ',' delimiter, column 3\)"):
        read_camera(tmp_path / "camera.json")


def test_a_whole_scene_camera_file_as_the_camera_is_named(lmo_sample):
    with pytest.raises(ValueError, match=r"scene_camera.json: a whole scene_camera.json \(20 images\); give camera= "
                                         r"one entry of it"):
        read_camera(lmo_sample / "test" / "000002" / "scene_camera.json")


def test_an_image_that_does_not_read_is_named(lmo_sample, tmp_path):
    import rnnpose
    from rnnpose.refine import refine_single

    (tmp_path / "rgb.png").write_text("not a picture")
    with pytest.raises(ValueError, match=r"image=.*rgb.png: cannot be read as an image \(cannot identify image file"):
        refine_single(rnnpose.Refiner.identity(), tmp_path / "rgb.png", lmo_sample / "camera.json",
                      lmo_sample / "models" / "obj_000009.ply", tmp_path / "pose.json", tmp_path / "out.json",
                      units="mm")


def test_a_transposed_cam_k_is_named(lmo_sample, tmp_path):
    scene = json.loads((lmo_sample / "test" / "000002" / "scene_camera.json").read_text())
    K = np.asarray(scene["3"]["cam_K"]).reshape(3, 3)
    (tmp_path / "scene_camera.json").write_text(json.dumps({"3": {"cam_K": K.T.ravel().tolist()}}))
    with pytest.raises(ValueError, match=r"scene_camera.json: image 3's cam_K: its last row is \[325.26.*, 242.04.*, "
                                         r"1.0\], not \[0, 0, 1\]: is it transposed\?"):
        read_scene_camera(tmp_path / "scene_camera.json")
    (tmp_path / "entry.json").write_text(json.dumps({"cam_K": K.T.ravel().tolist()}))
    with pytest.raises(ValueError, match=r"entry.json: cam_K: its last row is"):
        read_camera(tmp_path / "entry.json")
