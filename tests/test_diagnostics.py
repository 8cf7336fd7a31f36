"""rnnpose.diagnostics and python -m rnnpose.diagnose: per-iteration errors (the oracle converges, the
identity keeps the initial errors), the camera-frame split of the translation error, the depth-step
signs, the Markdown tables and the figures."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import torch

from hydra_helpers import TINY, composed
from rnnpose.diagnose import run
from rnnpose.diagnostics import (
    Trajectories,
    cycle_table,
    depth_steps,
    first_flow_fit,
    first_iteration,
    flow_fit_sums,
    radial_component,
    summarise,
    trajectory_errors,
)
from rnnpose.objects import builtin_objects
from rnnpose.objects.symmetry import rotation_about_axis
from rnnpose.train import train

# One test sample per built-in object (paper_robust noise), 2 cycles x 2 iterations on 64-px crops,
# two LM steps an iteration (with one, the oracle is still 0.2 deg off after these four iterations).
SMALL = ["data.test_size=7", "data.batch_size=7", "data.num_workers=0", "data.patch_size=96", "data.objects.num_points=128",
         "model.crop_size=64", "model.num_cycles=2", "model.num_iterations=2", "model.lm_steps=2"]


@pytest.fixture(scope="module")
def diagnosed(tmp_path_factory):
    out = tmp_path_factory.mktemp("diagnose")
    with composed("diagnose", ["refiner=oracle", "beside=[identity,classical]", *SMALL], out) as cfg:
        runs = {traj.refiner: traj for traj in run(cfg)}
    return runs, out


def test_oracle_errors_fall_to_zero_by_the_last_iteration(diagnosed):
    runs, _ = diagnosed
    oracle = runs["oracle"]
    assert oracle.cycle.tolist() == [0, 1, 1, 2, 2] and len(oracle.objects) == 7
    mean = summarise(oracle)["mean"]
    assert mean["rot_deg"][0] > 1 and mean["depth_mm"][0] > 10 and mean["add_s_0.1d"][0] < 50  # real work to do
    assert mean["rot_deg"][-1] < 0.05 and mean["lateral_mm"][-1] < 0.1 and mean["depth_mm"][-1] < 0.1
    assert mean["add_s_0.1d"][-1] == 100 and mean["lost_0.1d"][-1] == 0
    assert oracle.errors["add_s_d"][:, -1].max() < 0.02  # every instance (the can's symmetry is discretised)


def test_identity_keeps_the_initial_errors_of_the_same_samples(diagnosed):
    runs, _ = diagnosed
    identity, oracle, classical = runs["identity"], runs["oracle"], runs["classical"]
    assert identity.num_iterations == 0 and identity.cycle.tolist() == [0]
    assert classical.cycle.tolist() == oracle.cycle.tolist()  # the beside refiner has the same loop
    for traj in (oracle, classical):
        assert traj.objects.tolist() == identity.objects.tolist()
        for kind, values in identity.errors.items():
            np.testing.assert_allclose(traj.errors[kind][:, 0], values[:, 0])


def test_first_iteration_flow_fit_is_one_for_the_oracle_and_zero_for_a_field_that_does_not_move(diagnosed):
    runs, out = diagnosed
    oracle = first_iteration(runs["oracle"])
    assert oracle["slope"] == pytest.approx(1.0, abs=1e-6) and oracle["correlation"] == pytest.approx(1.0, abs=1e-6)
    assert oracle["pixels"] > 1000 and oracle["depth_step_mm"] > 1  # the true field moves the depth at once
    assert runs["identity"].flow_sums is None
    saved = json.loads((out / "first_iteration.json").read_text())
    assert set(saved) == {"oracle", "classical"} and saved["oracle"]["slope"] == pytest.approx(1.0, abs=1e-6)
    assert "slope 1.000, correlation 1.000" in (out / "iterations.md").read_text()


def test_flow_fit_of_scaled_and_zero_fields():
    """A field 0.12 x the truth has slope 0.12 and correlation 1; a zero field slope 0."""
    from rnnpose.geometry import Camera, Pose
    from rnnpose.models.outputs import CycleOutput, IterationOutput, RefinerOutput

    objects = builtin_objects(num_points=128, names=["duck"]).batch(torch.tensor([0, 0]))
    S = 32
    depth = torch.zeros(2, S, S)
    depth[:, 8:24, 8:24] = 0.8
    camera = Camera.from_K(torch.tensor([[60.0, 0, 16], [0, 60.0, 16], [0, 0, 1]]).expand(2, 3, 3), (S, S))
    T_ref = Pose.from_Rt(torch.eye(3).expand(2, 3, 3), torch.tensor([0.0, 0.0, 0.8]).expand(2, 3))
    T_gt = Pose.from_Rt(torch.eye(3).expand(2, 3, 3), torch.tensor([0.01, 0.0, 0.78]).expand(2, 3)).matrix()
    from rnnpose.geometry.fields import ground_truth_flow

    true, _ = ground_truth_flow(depth, camera, T_ref, Pose.from_4x4(T_gt))
    fits = {}
    for name, flow in (("scaled", 0.12 * true), ("zero", torch.zeros_like(true))):
        view = CycleOutput(T_ref=T_ref, box=torch.zeros(2, 4), camera=camera, image=torch.zeros(2, 3, S, S),
                           render_rgb=torch.zeros(2, 3, S, S), render_depth=depth, render_mask=depth > 0,
                           points_ref=torch.zeros(2, S, S, 3), stride=1)
        view.iterations.append(IterationOutput(T_m2c=T_ref, T_delta=T_ref, flow=flow, weights=None,
                                               failed=torch.zeros(2, dtype=torch.bool), solver=None))
        output = RefinerOutput(cycles=[view], T_final=T_ref, usable=torch.ones(2, dtype=torch.bool))
        fits[name] = first_flow_fit(flow_fit_sums(output, objects, T_gt))
    assert fits["scaled"]["slope"] == pytest.approx(0.12) and fits["scaled"]["correlation"] == pytest.approx(1.0)
    assert fits["zero"]["slope"] == 0 and math.isnan(fits["zero"]["correlation"])
    assert fits["zero"]["pixels"] == 2 * 2 * 16 * 16
    # the truth moves 2 cm closer: its edge outward by r_eq (16 px / sqrt(pi)) x 0.8 / 0.78 - r_eq
    outward = float(radial_component(true, depth > 0)[0])
    assert outward == pytest.approx(16 / math.sqrt(math.pi) * (0.8 / 0.78 - 1), rel=0.02)
    assert fits["scaled"]["radial_slope"] == pytest.approx(0.12, rel=1e-5) and fits["scaled"]["instances"] == 2
    assert fits["scaled"]["radial_bias_px"] == pytest.approx(-0.88 * outward, rel=1e-5)
    assert fits["zero"]["radial_slope"] == 0 and fits["zero"]["radial_rms_px"] == pytest.approx(outward, rel=1e-5)
    assert fits["zero"]["radial_pred_rms_px"] == 0 and fits["zero"]["radial_true_rms_px"] == pytest.approx(outward, rel=1e-5)
    assert fits["scaled"]["radial_pred_rms_px"] == pytest.approx(0.12 * outward, rel=1e-5)


def test_radial_component_is_the_budgets_radial_bias():
    """A field b (x - c) / r_eq on the pixels has radial component b px; a translation has none."""
    used = torch.zeros(1, 20, 20, dtype=torch.bool)
    used[0, 3:15, 5:11] = True
    grid = torch.stack(torch.meshgrid(torch.arange(20.0), torch.arange(20.0), indexing="xy"))  # 2 x S x S, (x, y)
    centre = torch.tensor([7.5, 8.5])[:, None, None]
    r_eq = math.sqrt(72 / math.pi)
    scale = 0.25 * (grid - centre)[None] / r_eq
    shift = torch.tensor([0.7, -0.3])[None, :, None, None].expand(1, 2, 20, 20)
    assert float(radial_component(scale, used)[0]) == pytest.approx(0.25)
    assert float(radial_component(scale + shift, used)[0]) == pytest.approx(0.25)
    assert abs(float(radial_component(shift, used)[0])) < 1e-6
    assert math.isnan(float(radial_component(scale, torch.zeros_like(used))[0]))


def test_a_constant_trajectory_keeps_constant_errors():
    objects = builtin_objects(num_points=128, names=["duck", "eggbox"])
    batch = objects.batch(torch.tensor([0, 1]))
    T_gt = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    T_gt[:, :3, 3] = torch.tensor([0.01, -0.02, 0.8], dtype=torch.float64)
    T_init = T_gt.clone()
    T_init[:, :3, :3] = torch.from_numpy(rotation_about_axis(math.radians(12), (1.0, 0.0, 0.0))[:3, :3])
    T_init[:, 2, 3] += 0.02
    errors = trajectory_errors(batch, T_init, T_init[:, None].repeat(1, 3, 1, 1), T_gt)
    for values in errors.values():
        assert values.shape == (2, 4)
        np.testing.assert_allclose(values, values[:, :1].repeat(4, 1))
    np.testing.assert_allclose(errors["rot_deg"], 12, atol=1e-6)
    np.testing.assert_allclose(errors["depth_mm"], 20, atol=1e-6)


def test_translation_splits_into_lateral_and_signed_depth_and_twins_are_correct():
    objects = builtin_objects(num_points=128, names=["duck", "eggbox"])
    batch = objects.batch(torch.tensor([0, 1, 1]))
    T_gt = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    T_gt[:, :3, 3] = torch.tensor([0.0, 0.0, 0.9], dtype=torch.float64)
    T_pred = T_gt.clone()
    T_pred[0, :3, 3] += torch.tensor([0.003, 0.004, -0.012], dtype=torch.float64)  # 5 mm lateral, 12 mm too near
    T_pred[1, :3, 3] += torch.tensor([0.0, 0.0, 0.007], dtype=torch.float64)  # 7 mm too far
    T_pred[2] = T_gt[2] @ torch.from_numpy(rotation_about_axis(math.pi, (0.0, 0.0, 1.0)))  # the eggbox's twin
    errors = trajectory_errors(batch, T_gt, T_pred[:, None], T_gt)
    np.testing.assert_allclose(errors["lateral_mm"][:, 1], [5, 0, 0], atol=1e-3)
    np.testing.assert_allclose(errors["depth_mm"][:, 1], [-12, 7, 0], atol=1e-3)
    np.testing.assert_allclose(errors["rot_deg"][:, 1], [0, 0, 0], atol=1e-3)
    np.testing.assert_allclose(errors["add_s_d"][:, 0], 0, atol=1e-9)
    bad = T_pred[:, None].clone()
    bad[0, 0, 0, 3] = float("nan")
    assert np.isinf(trajectory_errors(batch, T_gt, bad, T_gt)["depth_mm"][0, 1])


def _trajectories(depth_mm: list[list[float]], objects: list[str]) -> Trajectories:
    depth = np.array(depth_mm, dtype=np.float64)
    zeros = np.zeros_like(depth)
    return Trajectories("test", np.array(objects), np.zeros(len(objects), int), np.zeros(len(objects), int),
                        {"rot_deg": zeros, "lateral_mm": zeros, "depth_mm": depth, "add_s_d": np.abs(depth) / 100},
                        np.array([0, 1, 1, 2]), np.zeros(len(objects), bool))


def test_depth_steps_count_toward_away_and_grown():
    # a: toward, overshoots past the truth (toward, grew), then stays; b: away, toward, toward
    traj = _trajectories([[10.0, 5.0, -7.0, -7.0], [-4.0, -8.0, -3.0, -1.0]], ["a", "b"])
    steps = depth_steps(traj)
    np.testing.assert_allclose(steps["toward"][:2], [50, 100])
    assert steps["toward"][2] == 100  # only b moved
    np.testing.assert_allclose(steps["grew"], [50, 50, 0])
    np.testing.assert_allclose(steps["grew_since_start"], [50, 0, 0])
    np.testing.assert_allclose(steps["step_mm"], [4.5, 8.5, 1.0])
    assert np.isnan(depth_steps(_trajectories([[3.0, 3.0, 3.0, 3.0]], ["a"]))["toward"]).all()


def test_summary_is_per_object_and_its_mean():
    traj = _trajectories([[10.0, 5.0, 1.0, 1.0], [30.0, 20.0, 20.0, 20.0], [-8.0, -1.0, 4.0, 0.5]], ["a", "a", "b"])
    summary = summarise(traj)
    assert list(summary) == ["a", "b", "mean", "all"]
    np.testing.assert_allclose(summary["a"]["depth_mm"], [20, 12.5, 10.5, 10.5])  # median of |depth|
    np.testing.assert_allclose(summary["b"]["add_s_0.1d"], [100, 100, 100, 100])
    np.testing.assert_allclose(summary["a"]["add_s_0.1d"], [0, 50, 50, 50])
    np.testing.assert_allclose(summary["mean"]["depth_mm"], [14, 6.75, 7.25, 5.5])
    assert summary["mean"]["count"].tolist() == [3] * 4
    np.testing.assert_allclose(summary["all"]["depth_mm"], [10, 5, 4, 1])  # pooled over the instances
    np.testing.assert_allclose(summarise(traj, 0.9)["all"]["depth_mm"], [30, 20, 20, 20])


def test_table_has_one_row_per_object_and_the_mean(diagnosed):
    runs, out = diagnosed
    rows = [line for line in cycle_table(runs["oracle"]).splitlines()[2:]]
    names = [row.split("|")[1].strip() for row in rows]
    assert names == [*sorted(set(runs["oracle"].objects.tolist())), "**mean**"] and len(names) == 8
    assert all(row.count("|") == 6 for row in rows)  # object, count, initial, two cycles
    text = (out / "iterations.md").read_text()
    assert "## oracle" in text and "## classical" in text and "## identity" not in text
    assert len((out / "per_iteration.csv").read_text().splitlines()) == 1 + 7 * (5 + 5 + 1)


def test_figures_are_written(diagnosed):
    _, out = diagnosed
    mean, per_object = cv2.imread(str(out / "iterations.png")), cv2.imread(str(out / "iterations_per_object.png"))
    assert mean is not None and per_object is not None
    assert mean.shape[1] == per_object.shape[1] and per_object.shape[0] > 5 * mean.shape[0]
    assert mean.std() > 10  # something is drawn


def test_unknown_settings_fail_naming_them(tmp_path):
    with composed("diagnose", ["refiner=oracle", "beside=[identity,mystery]", *SMALL], tmp_path) as cfg:
        with pytest.raises(ValueError, match="beside: unknown baseline 'mystery'; choose from identity, classical, oracle"):
            run(cfg)
    with composed("diagnose", ["results=init_poses/coarse_lmo-test.csv"], tmp_path) as cfg:
        with pytest.raises(ValueError, match="results= scores a results file"):
            run(cfg)


@pytest.mark.slow
def test_learned_checkpoint_is_diagnosed_beside_its_oracle(tmp_path, monkeypatch):
    import rnnpose.diagnose

    with composed("train", ["+experiment=quickstart", *TINY, "logger=csv", "evaluate=false"], tmp_path / "run") as cfg:
        train(cfg)
    ckpt = tmp_path / "run" / "checkpoints" / "last.ckpt"
    made = []
    original = rnnpose.diagnose.instantiate_datamodule
    monkeypatch.setattr(rnnpose.diagnose, "instantiate_datamodule", lambda *a, **k: made.append(original(*a, **k))
                        or made[-1])
    with composed("diagnose", ["refiner=learned", f"ckpt_path={ckpt}", "data.test_size=2", "data.num_workers=0",
                               "data.objects.num_points=128"], tmp_path / "out") as cfg:
        runs = {traj.refiner: traj for traj in run(cfg)}
    assert [dm.patch_size for dm in made] == [64]  # the checkpoint's
    assert list(runs) == ["learned", "identity", "oracle"]
    assert runs["learned"].cycle.tolist() == runs["oracle"].cycle.tolist()  # the oracle runs the network's loop
    assert summarise(runs["oracle"])["mean"]["rot_deg"][-1] < 0.5
    assert (tmp_path / "out" / "iterations.png").is_file()
