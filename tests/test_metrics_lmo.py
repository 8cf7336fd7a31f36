"""ADD(-S) of two published coarse estimators on the real LM-O sample, against figures from an
independent implementation.

Protocol: model points are the vertices of `models_eval` (metres), diameters from
`models_info.json`, eggbox (10) and glue (11) use ADD-S, the highest-score row per image and
object is the estimate, a missing estimate is wrong, and the mean is over the 8 objects of each
object's accuracy.

The independent figures are reproduced exactly when every annotated instance of
`scene_gt.json` is evaluated (150 instances). `test_targets_bop19.json` lists 144 of them: it
leaves out 6 instances (cat in images 283 and 494, eggbox in 162 and 368, glue in 224 and 283),
which changes the per-object denominators, so the BOP19-target figures differ; they are
checked here as measured by this implementation.
"""

import numpy as np
import pytest
import torch

from rnnpose.metrics import PoseErrorMetric, accuracy_below, add_s_error, format_table
from rnnpose.objects import (
    best_estimates,
    bop_object_name,
    load_bop_models,
    pair_estimates_with_gt,
    read_bop_results,
    read_scene_camera,
    read_scene_gt,
    read_test_targets,
)

LMO_IDS = [1, 5, 6, 8, 9, 10, 11, 12]
ALL_GT_FIGURES = {  # independent implementation, every annotated instance
    "coarse_lmo-test.csv": (3.16, 14.92, 39.45),
    "megapose_lmo-test.csv": (5.08, 19.91, 40.95),
}
BOP19_TARGET_FIGURES = {  # this implementation, the 144 BOP19 targets
    "coarse_lmo-test.csv": (3.24, 15.84, 41.90),
    "megapose_lmo-test.csv": (5.51, 21.01, 43.59),
}


@pytest.fixture(scope="session")
def lmo(lmo_sample):
    registry = load_bop_models(lmo_sample / "models", eval_models_dir=lmo_sample / "models_eval", num_points=64)
    scene = lmo_sample / "test" / "000002"
    return {
        "registry": registry,
        "gt": {2: read_scene_gt(scene / "scene_gt.json")},
        "K": read_scene_camera(scene / "scene_camera.json"),
        "targets": read_test_targets(lmo_sample / "test_targets_bop19.json"),
        "init": lmo_sample / "init_poses",
    }


def _pairs(lmo, csv_name, targets=None):
    estimates = best_estimates(read_bop_results(lmo["init"] / csv_name).estimates)
    pairs = pair_estimates_with_gt(lmo["gt"], estimates, targets)
    obj_index = torch.tensor([lmo["registry"].index(bop_object_name(i)) for i in pairs.obj_id])
    return pairs, obj_index


def _add_s_accuracies(lmo, pairs, obj_index):
    """Mean over objects of ADD(-S) accuracy at 0.02d / 0.05d / 0.1d, and the per-object table."""
    registry, per_object = lmo["registry"], {}
    T_pred, T_gt, valid = (torch.from_numpy(a) for a in (pairs.T_pred, pairs.T_gt, pairs.valid))
    for o, obj in enumerate(registry):
        sel = obj_index == o
        err = add_s_error(T_pred[sel], T_gt[sel], obj.eval_points, obj.symmetric)
        err[~valid[sel]] = float("inf")
        per_object[obj.name] = [accuracy_below(err, k * obj.diameter) for k in (0.02, 0.05, 0.1)]
    return np.mean(list(per_object.values()), axis=0), per_object


@pytest.mark.parametrize("csv_name", list(ALL_GT_FIGURES))
def test_add_s_accuracy_matches_the_independent_figures(lmo, csv_name):
    pairs, obj_index = _pairs(lmo, csv_name)
    assert len(pairs.keys) == 150
    metric = PoseErrorMetric.from_registry(lmo["registry"])
    K = torch.from_numpy(np.stack([lmo["K"][im] for _, im, _ in pairs.keys]))
    T_pred, T_gt, valid = (torch.from_numpy(a) for a in (pairs.T_pred, pairs.T_gt, pairs.valid))
    metric.update(lmo["registry"].batch(obj_index), T_pred, T_gt, K=K, valid=valid)
    result = metric.compute()
    print(f"\n{csv_name}, every annotated instance\n{format_table(result)}")
    measured = [round(result["mean"][f"add_s_{k}d"], 2) for k in ("0.02", "0.05", "0.1")]
    assert measured == pytest.approx(ALL_GT_FIGURES[csv_name], abs=0.01)
    counts = {name: m["count"] for name, m in result["per_object"].items()}
    assert counts == {bop_object_name(i): n for i, n in zip(LMO_IDS, [20, 20, 19, 20, 19, 19, 13, 20])}
    functional, _ = _add_s_accuracies(lmo, pairs, obj_index)
    np.testing.assert_allclose(functional, [result["mean"][f"add_s_{k}d"] for k in ("0.02", "0.05", "0.1")])


@pytest.mark.parametrize("csv_name", list(BOP19_TARGET_FIGURES))
def test_add_s_accuracy_on_the_bop19_targets(lmo, csv_name):
    pairs, obj_index = _pairs(lmo, csv_name, lmo["targets"])
    assert len(pairs.keys) == 144
    mean, per_object = _add_s_accuracies(lmo, pairs, obj_index)
    rows = ", ".join(f"{name}: {np.round(acc, 2).tolist()}" for name, acc in per_object.items())
    print(f"\n{csv_name}, BOP19 targets: {rows}")
    assert np.round(mean, 2).tolist() == pytest.approx(BOP19_TARGET_FIGURES[csv_name], abs=0.01)


def test_symmetric_objects_are_scored_with_adds(lmo):
    pairs, obj_index = _pairs(lmo, "megapose_lmo-test.csv")
    T_pred, T_gt = torch.from_numpy(pairs.T_pred), torch.from_numpy(pairs.T_gt)
    for obj_id in (10, 11):
        obj = lmo["registry"].get(bop_object_name(obj_id))
        sel = (obj_index == lmo["registry"].index(obj.name)) & torch.from_numpy(pairs.valid)
        adds = add_s_error(T_pred[sel], T_gt[sel], obj.eval_points, True)
        add = add_s_error(T_pred[sel], T_gt[sel], obj.eval_points, False)
        assert (adds <= add + 1e-12).all() and (adds < add).any()
