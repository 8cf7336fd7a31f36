"""What used to pass without a word: ground-truth objects without a model, instances without an
initial pose, a scorer with nothing to accept, a report with nothing in it. Each is now counted and
named, or refused with what to do."""

from __future__ import annotations

import json
import logging
import os

import pytest

import rnnpose
from hydra_helpers import composed
from rnnpose.data_modules.bop import BopDataModule
from rnnpose.evaluation import evaluate, evaluate_split

COARSE = "init_poses/coarse_lmo-test.csv"
FAST_LMO = {"num_points": 64, "patch_size": 32, "batch_size": 150}


def _sample_without(lmo_sample, tmp_path, obj_id: int):
    """The LM-O sample, linked file by file, with `obj_id` dropped from models_info.json."""
    root = tmp_path / "lmo"
    (root / "models").mkdir(parents=True)
    for name in ("test", "models_eval", "init_poses"):
        os.symlink(lmo_sample / name, root / name)
    for ply in (lmo_sample / "models").glob("*.ply"):
        os.symlink(ply, root / "models" / ply.name)
    info = json.loads((lmo_sample / "models" / "models_info.json").read_text())
    info.pop(str(obj_id))
    (root / "models" / "models_info.json").write_text(json.dumps(info))
    return root


def test_ground_truth_of_an_object_without_a_model_is_counted_and_named(lmo_sample, tmp_path, caplog):
    root = _sample_without(lmo_sample, tmp_path, 5)
    with caplog.at_level(logging.WARNING):
        dm = BopDataModule(str(root), init_poses=COARSE, **FAST_LMO)
        _, record = evaluate_split(rnnpose.Refiner.identity(), dm, "test", tmp_path / "run", data="lmo", figures=0)
    n = dm.left_out["obj_000005"]
    assert dm.left_out == {"obj_000005": n} and n > 0 and record["left_out"] == {"obj_000005": n}
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["left_out"] == {"obj_000005": n}
    assert record["num_samples"] + n == 150  # every instance counted or named
    assert f"{n} ground-truth instance(s) of obj_000005 (object 5) are NOT evaluated: " \
           f"{root / 'models' / 'models_info.json'} has no model of it" in caplog.text
    assert "obj_000005.ply has no entry in" in caplog.text
    assert f"NOT in these metrics: {n} ground-truth instance(s) of objects without a model (obj_000005: {n})" \
        in caplog.text


def test_instances_without_an_initial_pose_have_no_error_figures_and_say_why(lmo_sample):
    dm = BopDataModule(str(lmo_sample), init_poses=COARSE, **FAST_LMO)
    assert dm.left_out == {}  # the sample's every object has its model
    result = evaluate(rnnpose.Refiner.identity(), dm.test_dataloader(), dm.objects, instances=True)
    missed = [r for r in result.instances if r["reason"].startswith("no initial pose")]
    assert len(missed) == 23 and len(result.instances) == 150
    for row in missed:
        assert row["failed"] and row["iterations"] == 0
        assert all(row[k] == "" for k in ("add_s_init", "add_s", "rot_err_deg_init", "trans_err_cm_init",
                                          "rot_err_deg", "trans_err_cm", "add_s_init_d", "add_s_d"))
        assert f"{lmo_sample / COARSE} has no valid row for scene 2, image {row['im_id']}, object " in row["reason"]
    assert all(isinstance(r["add_s_init"], float) and r["reason"] == "" for r in result.instances if r not in missed)
    assert round(result.metrics["mean"]["add_s_0.1d"], 2) == 39.45  # the sample's identity, unchanged


def test_evaluate_refuses_a_scorer_on_a_results_file(lmo_sample, tmp_path):
    from rnnpose.evaluate import run

    with composed("evaluate", ["data=lmo_sample", f"data.root={lmo_sample}", f"results={COARSE}", "scorer=edges"],
                  tmp_path) as cfg:
        with pytest.raises(ValueError, match=r"results=init_poses/coarse_lmo-test.csv scores the file's poses as they "
                                             r"are: there is no refined pose for scorer=edges to accept or reject; "
                                             r"drop scorer= .*rnnpose.refine refiner=identity scorer=edges "
                                             r"hypotheses=scored"):
            run(cfg)
    assert not (tmp_path / "metrics.json").exists()


@pytest.mark.parametrize("config", ["evaluate", "diagnose"])
def test_a_scorer_on_the_identity_refiner_is_refused(config, tmp_path):
    from importlib import import_module

    with composed(config, ["refiner=identity", "scorer=edges", "data.test_size=2"], tmp_path) as cfg:
        with pytest.raises(ValueError, match=r"scorer=edges accepts or rejects refined poses, and refiner=identity "
                                             r"refines none .*drop scorer=, or choose a refiner that refines"):
            import_module(f"rnnpose.{config}").run(cfg)


def test_diagnose_of_the_identity_alone_reports_the_initial_poses(tmp_path):
    from rnnpose.diagnose import run

    small = ["data.test_size=7", "data.batch_size=7", "data.num_workers=0", "data.patch_size=64",
             "data.objects.num_points=128"]
    with composed("diagnose", ["refiner=identity", "beside=[]", *small], tmp_path) as cfg:
        run(cfg)
    text = (tmp_path / "iterations.md").read_text()
    assert "## The initial poses (identity: no iteration, 7 instances)" in text
    assert "| **mean** | 7 (0, 0) |" in text and "| object | n (failed, no initial pose) | initial |" in text
    assert (tmp_path / "per_iteration.csv").read_text().splitlines()[0].endswith(",failed,reason")


@pytest.mark.parametrize(("overrides", "message"), [
    (["units=cm"], r"units=: BOP mode does not read it, single mode \(image=, camera=, mesh=, init=\) does; drop it"),
    (["image=rgb.png", "camera=c.json", "mesh=m.ply", "init=p.json", "hypotheses=all", "data.num_points=64"],
     r"hypotheses=, data.num_points=: single mode \(image=, camera=, mesh=, init=\) does not read them, BOP mode "
     r"does; drop them"),
])
def test_refine_refuses_a_setting_its_mode_would_ignore(overrides, message, tmp_path):
    from rnnpose.refine import run

    with composed("refine", ["refiner=identity", f"output={tmp_path / 'out.csv'}", *overrides], tmp_path) as cfg:
        with pytest.raises(ValueError, match=message):
            run(cfg)


def test_evaluate_refuses_results_beside_init_poses(lmo_sample, tmp_path):
    from rnnpose.evaluate import run

    with composed("evaluate", ["data=lmo_sample", f"data.root={lmo_sample}", f"results={COARSE}",
                               "data.init_poses=init_poses/megapose_lmo-test.csv"], tmp_path) as cfg:
        with pytest.raises(ValueError, match=r"results=init_poses/coarse_lmo-test.csv and data.init_poses=init_poses/"
                                             r"megapose_lmo-test.csv: results= is the file scored"):
            run(cfg)


def test_add_object_refuses_units_for_an_object_model():
    from rnnpose.objects import builtin_objects

    with pytest.raises(ValueError, match=r"add_object\('duck', ObjectModel, units='mm'\): an ObjectModel is in metres "
                                         r"already, units= would be ignored"):
        rnnpose.Refiner.identity().add_object("duck", builtin_objects(num_points=64).get("duck"), units="mm")
