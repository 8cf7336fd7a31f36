"""rnnpose.metrics as properties: identities, bounds, invariances, the AUC integration, the
accumulating torchmetrics Metric and its merge across ranks."""

import math

import numpy as np
import pytest
import torch

from rnnpose.metrics import (
    PoseErrorMetric,
    accuracy_below,
    add_error,
    add_s_error,
    adds_error,
    auc_voc,
    format_table,
    median,
    projection_error_px,
    rotation_error_deg,
    translation_error_cm,
)
from rnnpose.objects import ObjectModel, ObjectRegistry
from rnnpose.objects.symmetry import rotation_about_axis

GEN = torch.Generator().manual_seed(0)


def random_poses(B, dtype=torch.float64, scale_deg=30.0, scale_t=0.05, depth=0.8):
    """B x 4 x 4 random poses in front of the camera."""
    T = torch.zeros(B, 4, 4, dtype=torch.float64)
    for b in range(B):
        axis = torch.randn(3, generator=GEN, dtype=torch.float64)
        angle = float(torch.rand(1, generator=GEN)) * math.radians(scale_deg)
        T[b] = torch.from_numpy(rotation_about_axis(angle, axis.numpy()))
        T[b, :3, 3] = torch.randn(3, generator=GEN, dtype=torch.float64) * scale_t + torch.tensor([0, 0, depth])
    return T.to(dtype)


def points(N=200, dtype=torch.float64):
    return (torch.rand(N, 3, generator=GEN, dtype=torch.float64) - 0.5).mul(0.1).to(dtype)


def half_turn_symmetric_points(N=100):
    """A point set invariant under a half turn about z: N x 3."""
    p = points(N // 2)
    return torch.cat([p, p * torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64)])


@pytest.mark.parametrize("B", [1, 4])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_identical_poses_have_zero_errors(B, dtype):
    T, P = random_poses(B, dtype), points(dtype=dtype)
    tol = 1e-12 if dtype == torch.float64 else 1e-6
    assert add_error(T, T, P).abs().max() < tol
    assert adds_error(T, T, P).abs().max() < tol
    assert adds_error(T, T, P, method="cdist").abs().max() < tol
    assert rotation_error_deg(T, T).abs().max() < (1e-6 if dtype == torch.float64 else 1e-2)
    assert translation_error_cm(T, T).abs().max() == 0
    K = torch.tensor([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]], dtype=dtype).expand(B, 3, 3)
    assert projection_error_px(T, T, P, K).abs().max() < tol * 1e3


@pytest.mark.parametrize("B", [1, 5])
def test_adds_is_at_most_add_and_methods_agree(B):
    T_pred, T_gt, P = random_poses(B), random_poses(B), points()
    add, adds = add_error(T_pred, T_gt, P), adds_error(T_pred, T_gt, P)
    assert (adds <= add + 1e-12).all()
    torch.testing.assert_close(adds_error(T_pred, T_gt, P, method="cdist"), adds, rtol=1e-10, atol=1e-12)


def test_add_of_a_translation_is_its_length():
    T_gt = random_poses(3)
    T_pred = T_gt.clone()
    T_pred[:, :3, 3] += torch.tensor([0.01, -0.02, 0.02], dtype=torch.float64)
    torch.testing.assert_close(add_error(T_pred, T_gt, points()), torch.full((3,), 0.03, dtype=torch.float64))
    torch.testing.assert_close(translation_error_cm(T_pred, T_gt), torch.full((3,), 3.0, dtype=torch.float64))


def test_adds_is_invariant_under_the_objects_symmetry():
    P = half_turn_symmetric_points()
    T_gt = random_poses(4)
    S = torch.from_numpy(rotation_about_axis(np.pi, (0, 0, 1)))
    T_pred = T_gt @ S
    assert adds_error(T_pred, T_gt, P).max() < 1e-12
    assert add_error(T_pred, T_gt, P).min() > 0.01
    symmetric = torch.tensor([True, False, True, False])
    mixed = add_s_error(T_pred, T_gt, P, symmetric)
    torch.testing.assert_close(mixed[~symmetric], add_error(T_pred, T_gt, P)[~symmetric])
    assert mixed[symmetric].max() < 1e-12
    # invariance of the value itself: ADD-S(T_pred @ S, T_gt) = ADD-S(T_pred, T_gt)
    T_other = random_poses(4)
    torch.testing.assert_close(adds_error(T_other @ S, T_gt, P), adds_error(T_other, T_gt, P))


@pytest.mark.parametrize("deg", [1e-4, 0.5, 5.0, 90.0, 179.0, 179.999])
def test_rotation_error_of_a_known_rotation(deg):
    T_gt = random_poses(2)
    axis = np.array([0.3, -0.5, 0.8])
    R = torch.from_numpy(rotation_about_axis(math.radians(deg), axis))
    T_pred = R @ T_gt
    expected = torch.full((2,), deg, dtype=torch.float64)
    torch.testing.assert_close(rotation_error_deg(T_pred, T_gt), expected, rtol=1e-8, atol=1e-9)


def test_projection_error_of_a_lateral_shift():
    T_gt = torch.eye(4, dtype=torch.float64)[None].repeat(2, 1, 1)
    T_gt[:, 2, 3] = 1.0
    T_pred = T_gt.clone()
    T_pred[:, 0, 3] = 0.01  # 1 cm at 1 m with fx = 600: 6 px for every point on the z = 0 plane
    P = points()
    P[:, 2] = 0
    K = torch.tensor([[600.0, 0, 320], [0, 500, 240], [0, 0, 1]], dtype=torch.float64).expand(2, 3, 3)
    torch.testing.assert_close(projection_error_px(T_pred, T_gt, P, K), torch.full((2,), 6.0, dtype=torch.float64))
    T_pred[1, 2, 3] = -1.0  # behind the camera: no projection, counts as wrong
    assert math.isinf(projection_error_px(T_pred, T_gt, P, K)[1])


def test_accuracy_thresholds_are_strict():
    errors = torch.tensor([0.0, 0.01, 0.02, float("inf")])
    assert accuracy_below(errors, 0.02) == 50.0
    assert accuracy_below(errors, torch.tensor([0.1, 0.1, 0.03, 0.1])) == 75.0


def _voc_auc_reference(errors, max_threshold=0.1):
    """Direct port of YCB_Video_toolbox plot_accuracy_keyframe.m (VOCap)."""
    D = np.array(errors, dtype=np.float64)
    D[D > max_threshold] = np.inf
    D = np.sort(D)
    n = len(D)
    acc = np.cumsum(np.ones(n)) / n
    idx = np.isfinite(D)
    if not idx.any():
        return 0.0
    rec, prec = D[idx], acc[idx]
    mrec = np.concatenate([[0.0], rec, [0.1]])
    mpre = np.concatenate([[0.0], prec, [prec[-1]]])
    for i in range(1, len(mpre)):
        mpre[i] = max(mpre[i], mpre[i - 1])
    i = np.where(mrec[1:] != mrec[:-1])[0] + 1
    return float(np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) * 10 * 100)


def test_auc_limits():
    assert auc_voc(torch.zeros(7)) == pytest.approx(100.0)
    assert auc_voc(torch.full((7,), float("inf"))) == 0.0
    assert auc_voc(torch.full((7,), 0.2)) == 0.0
    assert math.isnan(auc_voc(torch.zeros(0)))


@pytest.mark.parametrize("n", [1, 10, 100])
def test_auc_of_evenly_spread_errors(n):
    # sorted errors k * 0.1 / n: the right-endpoint steps give (n + 1) / 2n of the area
    errors = torch.arange(1, n + 1, dtype=torch.float64) * 0.1 / n
    assert auc_voc(errors) == pytest.approx(100 * (n + 1) / (2 * n))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_auc_matches_the_ycb_toolbox(seed):
    rng = np.random.default_rng(seed)
    errors = np.abs(rng.normal(0, 0.05, size=57))
    errors[rng.random(57) < 0.1] = np.inf  # missing estimates
    errors[:3] = errors[3]  # ties
    assert auc_voc(torch.from_numpy(errors)) == pytest.approx(_voc_auc_reference(errors), abs=1e-10)


def test_median_counts_inf_as_large():
    assert median(torch.tensor([3.0, 1.0, 2.0, 10.0])) == 2.5
    assert median(torch.tensor([1.0, float("inf"), float("inf")])) == float("inf")
    assert median(torch.tensor([1.0, 2.0, float("inf")])) == 2.0


# --- PoseErrorMetric --------------------------------------------------------------------------


def assert_results_close(a, b):
    assert a.keys() == b.keys() and a["per_object"].keys() == b["per_object"].keys()
    for name in a["per_object"]:
        assert a["per_object"][name] == pytest.approx(b["per_object"][name], nan_ok=True)
    assert a["mean"] == pytest.approx(b["mean"], nan_ok=True)


def registry(names, eval_points, diameters, symmetric, symmetries=None) -> ObjectRegistry:
    """Objects that only the metrics read (no meshes): 64 surface points each, their own eval points."""
    symmetries = symmetries or [None] * len(names)
    return ObjectRegistry(ObjectModel(n, None, p[:64], d, s, sym, p)
                          for n, p, d, s, sym in zip(names, eval_points, diameters, symmetric, symmetries))


@pytest.fixture
def objects():
    names = ["box", "eggbox"]
    pts = [points(120), half_turn_symmetric_points(80)]
    return dict(names=names, eval_points=pts, diameters=[0.1, 0.15], symmetric=[False, True])


def metric_of(objects) -> tuple[PoseErrorMetric, ObjectRegistry]:
    reg = registry(**objects)
    return PoseErrorMetric.from_registry(reg), reg


def batch(B, seed):
    g = torch.Generator().manual_seed(seed)
    obj = torch.randint(0, 2, (B,), generator=g)
    T_gt = random_poses(B)
    T_pred = random_poses(B, scale_deg=8.0, scale_t=0.0, depth=0.0) @ T_gt  # rotation about the camera centre
    T_pred[:, :3, 3] = T_gt[:, :3, 3] + torch.randn(B, 3, generator=g, dtype=torch.float64) * 0.01
    K = torch.tensor([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]], dtype=torch.float64).expand(B, 3, 3)
    valid = torch.rand(B, generator=g) > 0.2
    return obj, T_pred, T_gt, K, valid


def test_metric_matches_the_functions(objects):
    metric, reg = metric_of(objects)
    obj, T_pred, T_gt, K, valid = batch(40, seed=1)
    metric.update(reg.batch(obj), T_pred.float(), T_gt.float(), K=K, valid=valid)
    result = metric.compute()
    assert set(result["per_object"]) == {"box", "eggbox"}
    for o, name in enumerate(objects["names"]):
        sel = obj == o
        err = add_s_error(T_pred[sel], T_gt[sel], objects["eval_points"][o], objects["symmetric"][o])
        err[~valid[sel]] = float("inf")
        for k in (0.02, 0.05, 0.1):
            expected = accuracy_below(err, k * objects["diameters"][o])
            assert result["per_object"][name][f"add_s_{k:g}d"] == pytest.approx(expected)
        assert result["per_object"][name]["auc_add_s"] == pytest.approx(auc_voc(err), abs=1e-3)
        assert result["per_object"][name]["count"] == int(sel.sum())
    for key in ["add_s_0.02d", "add_s_0.05d", "add_s_0.1d", "auc_add_s", "auc_adds", "rot_err_deg_median",
                "trans_err_cm_median", "acc_5deg_5cm", "proj_2d_5px"]:
        assert result["mean"][key] == pytest.approx(np.mean([m[key] for m in result["per_object"].values()]))
    assert result["mean"]["count"] == 40


def test_perfect_and_missing_estimates(objects):
    metric, reg = metric_of(objects)
    T = random_poses(6)
    obj = torch.tensor([0, 0, 0, 1, 1, 1])
    metric.update(reg.batch(obj), T, T, valid=torch.tensor([True, True, False, True, True, True]))
    result = metric.compute()
    box, egg = result["per_object"]["box"], result["per_object"]["eggbox"]
    assert box["add_s_0.02d"] == pytest.approx(200 / 3) and egg["add_s_0.02d"] == 100.0
    assert egg["auc_add_s"] == pytest.approx(100.0) and egg["acc_5deg_5cm"] == 100.0
    assert box["trans_err_cm_median"] == 0.0
    assert math.isnan(box["proj_2d_5px"])  # no K given


def test_unseen_objects_are_left_out_and_empty_metric_is_empty(objects):
    metric, reg = metric_of(objects)
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert metric.compute() == {"per_object": {}, "mean": {}}
    T = random_poses(2)
    metric.update(reg.batch([1, 1]), T, T)
    assert list(metric.compute()["per_object"]) == ["eggbox"]


def test_states_are_cat_reduced_lists(objects):
    metric, _ = metric_of(objects)
    for name in PoseErrorMetric._STATES:
        assert metric._defaults[name] == []
        assert metric._reductions[name].__name__ == "dim_zero_cat"


def test_two_rank_merge_equals_one_metric_over_all_data(objects):
    """What DDP sync does with cat-reduced list states: concatenate the ranks' lists."""
    data = [batch(16, seed=s) for s in range(4)]
    reg = registry(**objects)
    single, rank0, rank1 = (PoseErrorMetric.from_registry(reg) for _ in range(3))
    for i, (obj, T_pred, T_gt, K, valid) in enumerate(data):
        single.update(reg.batch(obj), T_pred, T_gt, K=K, valid=valid)
        (rank0 if i % 2 == 0 else rank1).update(reg.batch(obj), T_pred, T_gt, K=K, valid=valid)
    synced = PoseErrorMetric.from_registry(reg)  # the state after all_gather + dim_zero_cat
    for name in PoseErrorMetric._STATES:
        setattr(synced, name, [torch.cat(getattr(rank0, name)), torch.cat(getattr(rank1, name))])
    synced._update_count = 1
    expected = single.compute()
    assert_results_close(synced.compute(), expected)
    rank0.merge_state(rank1)
    assert_results_close(rank0.compute(), expected)


def _ddp_worker(rank, init_file, objects, data, out):
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=2)
    metric, reg = metric_of(objects)
    for i, (obj, T_pred, T_gt, K, valid) in enumerate(data):
        if i % 2 == rank:
            metric.update(reg.batch(obj), T_pred, T_gt, K=K, valid=valid)
    result = metric.compute()  # torchmetrics gathers the list states across both ranks here
    if rank == 0:
        torch.save(result, out)
    dist.destroy_process_group()


@pytest.mark.slow
def test_real_two_process_ddp_sync(objects, tmp_path):
    import torch.multiprocessing as mp

    data = [batch(8 + 3 * s, seed=s) for s in range(4)]  # uneven sizes per rank
    single, reg = metric_of(objects)
    for obj, T_pred, T_gt, K, valid in data:
        single.update(reg.batch(obj), T_pred, T_gt, K=K, valid=valid)
    out = tmp_path / "result.pt"
    mp.spawn(_ddp_worker, args=(str(tmp_path / "init"), objects, data, str(out)), nprocs=2, join=True)
    assert_results_close(torch.load(out, weights_only=False), single.compute())


def test_from_registry_and_table(objects):
    metric, reg = metric_of(objects)
    obj, T_pred, T_gt, K, valid = batch(10, seed=3)
    metric.update(reg.batch(obj), T_pred, T_gt, K=K, valid=valid)
    table = format_table(metric.compute())
    lines = table.splitlines()
    assert lines[0].split("|")[0].strip() == "object" and "add_s_0.1d" in lines[0] and "count" in lines[0]
    assert [l.split("|")[0].strip() for l in lines if "|" in l][1:] == ["box", "eggbox", "mean"]
    assert format_table({"per_object": {}, "mean": {}}) == "(no samples)"


def test_rotation_and_translation_errors_are_to_the_nearest_symmetric_twin(objects):
    half_turn = torch.from_numpy(rotation_about_axis(math.pi, [0, 0, 1]))
    sym = dict(objects, symmetries=[None, torch.stack([torch.eye(4, dtype=torch.float64), half_turn])])
    T_gt = random_poses(4)
    small = random_poses(4, scale_deg=2.0, scale_t=0.0, depth=0.0)  # <= 2 deg about the model origin
    T_pred = T_gt @ half_turn @ small  # the twin of T_gt, slightly off
    obj = torch.tensor([1, 1, 0, 0])
    (aware, aware_reg), (blind, blind_reg) = metric_of(sym), metric_of(objects)
    aware.update(aware_reg.batch(obj), T_pred, T_gt)
    blind.update(blind_reg.batch(obj), T_pred, T_gt)
    egg_aware, egg_blind = aware.compute()["per_object"]["eggbox"], blind.compute()["per_object"]["eggbox"]
    twin_err = rotation_error_deg(T_pred[:2], T_gt[:2] @ half_turn)
    assert egg_aware["rot_err_deg_median"] == pytest.approx(median(twin_err)) and egg_aware["rot_err_deg_median"] < 2.0
    assert egg_blind["rot_err_deg_median"] > 170.0
    assert egg_aware["acc_5deg_5cm"] == 100.0 and egg_blind["acc_5deg_5cm"] == 0.0
    # an object without symmetries keeps the plain errors, whatever its neighbours have
    assert aware.compute()["per_object"]["box"] == pytest.approx(blind.compute()["per_object"]["box"], nan_ok=True)
    with pytest.raises(ValueError, match="eggbox.*4 x 4"):
        registry(**dict(objects, symmetries=[None, torch.eye(3)]))


def test_update_checks_shapes(objects):
    metric, reg = metric_of(objects)
    with pytest.raises(ValueError, match="B x 4 x 4"):
        metric.update(reg.batch([0]), torch.eye(4), torch.eye(4))
