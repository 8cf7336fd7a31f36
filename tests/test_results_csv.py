"""BOP results CSV read row by row: valid estimates kept, bad rows rejected with file, line and reason."""

import logging
import math
import re

import numpy as np
import pytest

from rnnpose.data_modules.bop import BopDataModule, BopRefinementDataset
from rnnpose.objects import (
    BopResults,
    RejectedRow,
    bop_object_id,
    load_bop_models,
    match_estimates,
    read_bop_results,
)

HEADER = "scene_id,im_id,obj_id,score,R,t,time"
IDENTITY = "1 0 0 0 1 0 0 0 1"
HALF_TURN = "-1 0 0 0 -1 0 0 0 1"  # a rotation by pi about z
GOOD_T = "10 -20 800"


def _row(scene=2, im=3, obj=1, score="0.9", R=HALF_TURN, t=GOOD_T, time="-1"):
    return f"{scene},{im},{obj},{score},{R},{t},{time}"


def _write(tmp_path, *rows, name="results.csv"):
    path = tmp_path / name
    path.write_text("\n".join([HEADER, *rows]) + "\n")
    return path


def _rejected_reason(tmp_path, row):
    results = read_bop_results(_write(tmp_path, _row(im=1), row))
    assert len(results.estimates) == 1 and results.estimates[0].im_id == 1 and results.rows_read == 2
    (rejected,) = results.rejected
    assert rejected.path == tmp_path / "results.csv" and rejected.line == 3
    assert str(rejected) == f"{tmp_path / 'results.csv'}:3: {rejected.reason}"
    return rejected


# --- one test per rejection case --------------------------------------------------------------


@pytest.mark.parametrize(
    ("row", "reason"),
    [
        (_row(score="high"), r"malformed row: could not convert string to float: 'high'"),
        (_row(R="1 0 0 0 1 0 0 0"), r"malformed row: R has 8 values, expected 9$"),
        (_row(t="10 800"), r"malformed row: t has 2 values, expected 3$"),
        (_row(R="", t="1 2 3 4"), r"malformed row: R has 0 values, expected 9 and t has 4 values, expected 3$"),
        (_row(t="10 x 800"), r"malformed row: could not convert string to float: 'x'"),
        (_row(time="soon"), r"malformed row: could not convert string to float: 'soon'"),
        (_row() + ",extra", r"malformed row: 8 fields, expected 7"),
    ],
)
def test_malformed_rows_are_rejected(tmp_path, row, reason):
    rejected = _rejected_reason(tmp_path, row)
    assert rejected.key == (2, 3, 1)
    assert re.match(reason, rejected.reason), rejected.reason


@pytest.mark.parametrize("row", ["2,three,1,0.9,1 0 0 0 1 0 0 0 1,0 0 800,-1", "2,3", "2"])
def test_rows_whose_ids_do_not_parse_have_no_key(tmp_path, row):
    rejected = _rejected_reason(tmp_path, row)
    assert rejected.key is None and rejected.reason.startswith("malformed row")


@pytest.mark.parametrize(
    ("row", "named"),
    [
        (_row(score="nan"), "score"),
        (_row(R="nan 0 0 0 1 0 0 0 1"), "R"),
        (_row(t="10 inf 800"), "t"),
        (_row(score="-inf", t="nan nan nan"), "score and t"),
    ],
)
def test_non_finite_values_are_rejected(tmp_path, row, named):
    assert _rejected_reason(tmp_path, row).reason == f"non-finite {named} (NaN or inf)"


@pytest.mark.parametrize(
    ("R", "reason"),
    [
        ("2 0 0 0 2 0 0 0 2", r"R is not a rotation: max \|R\^T R - I\| = 3 > 0.001"),
        ("1 0 0 0 1 0 0 0.01 1", r"R is not a rotation: max \|R\^T R - I\| = 0.01 > 0.001"),
        ("0 0 0 0 0 0 0 0 0", r"R is not a rotation: max \|R\^T R - I\| = 1 > 0.001"),
        ("1 0 0 0 1 0 0 0 -1", r"R is a reflection, not a rotation: det R = -1"),
    ],
)
def test_matrices_that_are_not_rotations_are_rejected(tmp_path, R, reason):
    reason_found = _rejected_reason(tmp_path, _row(R=R)).reason
    assert re.fullmatch(reason, reason_found), reason_found


def test_nearly_orthonormal_rotations_are_kept(tmp_path):
    """Published LM-O rotations are orthonormal to ~3e-4 only."""
    c, s = math.cos(0.3) * (1 + 4e-4), math.sin(0.3)
    results = read_bop_results(_write(tmp_path, _row(R=f"{c} {-s} 0 {s} {c} 0 0 0 1")))
    assert not results.rejected and len(results.estimates) == 1


@pytest.mark.parametrize("t", ["10 -20 0", "10 -20 -800", "0 0 -0.5"])
def test_objects_not_in_front_of_the_camera_are_rejected(tmp_path, t):
    assert "not in front of the camera" in _rejected_reason(tmp_path, _row(t=t)).reason


@pytest.mark.parametrize("t", ["0.137 0.048 0.998", "0 0 9.9"])
def test_translations_in_metres_are_rejected(tmp_path, t):
    reason = _rejected_reason(tmp_path, _row(t=t)).reason
    assert "within 10 mm of the camera centre" in reason and "metres" in reason and "millimetres" in reason


def test_ten_millimetres_away_is_kept(tmp_path):
    assert not read_bop_results(_write(tmp_path, _row(t="0 0 10"))).rejected


@pytest.mark.parametrize("score", ["0", "0.0"])
def test_placeholder_rows_are_rejected_by_name(tmp_path, score):
    row = _row(score=score, R="1.0 0.0 0.0 0.0 1.0 0.0 0.0 0.0 1.0", t="0.0 0.0 0.0")
    assert _rejected_reason(tmp_path, row).reason.startswith("placeholder row")


def test_every_row_is_read_and_line_numbers_count_blank_lines(tmp_path):
    path = _write(tmp_path, _row(im=1), "", _row(im=2, score="nan"), _row(im=3), _row(im=4, t="1 2"))
    results = read_bop_results(path)
    assert isinstance(results, BopResults) and results.path == path and results.rows_read == 4
    assert [e.im_id for e in results.estimates] == [1, 3]
    assert [(r.line, r.key) for r in results.rejected] == [(4, (2, 2, 1)), (6, (2, 4, 1))]
    np.testing.assert_allclose(results.estimates[0].T_m2c[:3, 3], [0.01, -0.02, 0.8])
    assert [e.im_id for e in read_bop_results(path).estimates] == [1, 3]  # the valid rows only


def test_a_wrong_header_is_still_an_error(tmp_path):
    path = tmp_path / "results.csv"
    path.write_text("scene,image,object,score,R,t,time\n" + _row() + "\n")
    with pytest.raises(ValueError, match=r"results\.csv: header must be scene_id,im_id,obj_id,score,R,t,time"):
        read_bop_results(path)
    path.write_text("")
    with pytest.raises(ValueError, match="header must be"):
        read_bop_results(path)
    with pytest.raises(FileNotFoundError, match="no_such.csv"):
        read_bop_results(tmp_path / "no_such.csv")


# --- matching estimates to instances ----------------------------------------------------------


def test_the_valid_hypothesis_wins_over_a_rejected_higher_score(tmp_path):
    in_metres = _row(score="0.99", t="0.01 -0.02 0.8")
    not_a_rotation = _row(score="0.7", R="2 0 0 0 2 0 0 0 2")
    path = _write(tmp_path, in_metres, _row(score="0.5"), not_a_rotation)
    matched = match_estimates(read_bop_results(path), [(2, 3, 1)])
    assert matched[(2, 3, 1)].score == 0.5
    np.testing.assert_allclose(matched[(2, 3, 1)].T_m2c[:3, 3], [0.01, -0.02, 0.8])


def test_matching_logs_each_rejected_row_and_a_summary(tmp_path, caplog):
    path = _write(tmp_path, _row(im=1), _row(im=2, score="nan"), _row(im=3, obj=5), _row(im=7, t="0 0 0.8"))
    caplog.set_level(logging.INFO, logger="rnnpose.objects.bop_scenes")
    matched = match_estimates(read_bop_results(path), [(2, 1, 1), (2, 2, 1), (2, 3, 5), (2, 3, 5), (2, 4, 1)])
    assert sorted(matched) == [(2, 1, 1), (2, 3, 5)]
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert warnings == [
        f"{path}:3: non-finite score (NaN or inf)",
        f"{path}:5: |t| = 0.8 mm is within 10 mm of the camera centre: a translation in metres? "
        "BOP results give t in millimetres",
    ]
    (summary,) = [r.getMessage() for r in caplog.records if r.levelno == logging.INFO]
    assert summary == f"{path}: 4 rows read, 3 of 5 instances matched, 2 rows rejected"


def test_no_matching_row_is_an_error_naming_the_ids(tmp_path):
    path = _write(tmp_path, _row(scene=1, obj=4), _row(scene=3, obj=2), _row(scene=2, obj=9, score="nan"))
    with pytest.raises(ValueError, match=r"results\.csv: no valid row matches an instance of the dataset "
                                         r"\(1 of 3 rows rejected\): the file's rows are for scenes \[1, 3\] and "
                                         r"objects \[2, 4\], the dataset's instances for scenes \[2\] and "
                                         r"objects \[1, 5\]"):
        match_estimates(read_bop_results(path), [(2, 3, 1), (2, 3, 5)])
    assert match_estimates(read_bop_results(path), []) == {}  # no instances: nothing to match


def test_rejected_row_prints_as_path_line_reason(tmp_path):
    assert str(RejectedRow(tmp_path / "a.csv", 7, None, "malformed row: 2 fields, expected 7")) == (
        f"{tmp_path / 'a.csv'}:7: malformed row: 2 fields, expected 7")


# --- the data module on the LM-O sample -------------------------------------------------------


@pytest.fixture(scope="module")
def lmo_objects(lmo_sample):
    return load_bop_models(lmo_sample / "models", num_points=32)


def test_dataset_drops_rejected_rows_before_choosing(lmo_sample, lmo_objects, tmp_path, caplog):
    """Instance (2, 3, 5) has a good row and a better-scored NaN one; (2, 3, 6) only a bad one."""
    good = _row(obj=5, score="0.5", R=IDENTITY, t="137.8 47.8 998.0")
    path = _write(tmp_path, _row(obj=5, score="0.99", t="nan 0 1000"), good, _row(obj=6, t="0.1 0.1 1.0"))
    caplog.set_level(logging.INFO)
    dataset = BopRefinementDataset(lmo_sample / "test", lmo_objects, init_poses=path)
    by_key = {(i.scene_id, i.im_id, lmo_objects[i.obj_index].name): i for i in dataset.instances}
    np.testing.assert_allclose(by_key[(2, 3, "obj_000005")].T_init[:3, 3], [0.1378, 0.0478, 0.998])
    assert by_key[(2, 3, "obj_000006")].T_init is None
    assert sum(i.T_init is not None for i in dataset.instances) == 1
    assert f"{path}: 3 rows read, 1 of 150 instances matched, 2 rows rejected" in caplog.messages


def test_dataset_without_any_matching_row_fails(lmo_sample, lmo_objects, tmp_path):
    path = _write(tmp_path, _row(scene=7, obj=2), _row(scene=7, obj=3, im=9))
    with pytest.raises(ValueError, match=r"no valid row matches .* scenes \[7\] and objects \[2, 3\], the dataset's "
                                         r"instances for scenes \[2\] and objects \[1, 5, 6, 8, 9, 10, 11, 12\]"):
        BopRefinementDataset(lmo_sample / "test", lmo_objects, init_poses=path)


def test_lmo_csv_with_three_bad_rows_end_to_end(lmo_sample, tmp_path, caplog):
    """A NaN, a non-rotation and a translation in metres leave exactly those instances (and the
    published file's placeholder rows) without an initial pose; every other one is unchanged."""
    original = lmo_sample / "init_poses" / "coarse_lmo-test.csv"
    rows = [line.split(",") for line in original.read_text().splitlines()]  # rows[n - 1]: line n
    placeholders = {tuple(map(int, r[:3])) for r in rows[1:] if float(r[3]) == 0 and r[5] == "0.0 0.0 0.0"}
    assert len(placeholders) == 14
    edits = {  # line: (column, value)
        2: (5, "nan " + rows[1][5].split(maxsplit=1)[1]),  # NaN in t
        3: (4, "2 0 0 0 2 0 0 0 2"),  # an R that is not a rotation
        4: (5, " ".join(str(float(v) / 1000) for v in rows[3][5].split())),  # t in metres
    }
    for line, (column, value) in edits.items():
        rows[line - 1][column] = value
    edited = tmp_path / "coarse_edited.csv"
    edited.write_text("\n".join(",".join(r) for r in rows) + "\n")
    bad_keys = {tuple(map(int, rows[line - 1][:3])) for line in edits}

    reference = BopDataModule(str(lmo_sample), init_poses=str(original), eval_models_dir=None, num_points=32)
    caplog.clear()
    caplog.set_level(logging.INFO)
    dm = BopDataModule(str(lmo_sample), init_poses=str(edited), eval_models_dir=None, num_points=32, patch_size=32)
    rejected = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(rejected) == 17 and [m.split(": ", 1)[0] for m in rejected[:3]] == [f"{edited}:{n}" for n in edits]
    assert f"{edited}: 141 rows read, 124 of 150 instances matched, 17 rows rejected" in caplog.messages

    for index, (inst, ref) in enumerate(zip(dm.dataset.instances, reference.dataset.instances, strict=True)):
        key = (inst.scene_id, inst.im_id, bop_object_id(dm.objects[inst.obj_index].name))
        if key in bad_keys or key in placeholders:
            assert not bool(dm.dataset[index]["has_init"]), key
        elif ref.T_init is None:  # not detected in the published file either
            assert inst.T_init is None
        else:
            np.testing.assert_array_equal(inst.T_init, ref.T_init)
    assert sum(i.T_init is None for i in dm.dataset.instances) == 26
    assert sum(i.T_init is None for i in reference.dataset.instances) == 23
