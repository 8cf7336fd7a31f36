"""Pose scorers and acceptance: the edge scorer prefers the true pose on synthetic renders, a
refinement that scores better by more than the margin is returned unchanged, a rejected one
returns the initial pose exactly; `scorer=<name>` composes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from hydra.utils import instantiate

import rnnpose
from hydra_helpers import composed, group_options
from rnnpose.data_modules.synthetic import LINEMOD_K, SampleSettings, SyntheticPoseDataset
from rnnpose.geometry.perturb import PoseNoise
from rnnpose.hydra_utils import build_refiner
from rnnpose.objects import builtin_objects
from rnnpose.render.pyrender_backend import PyrenderRenderer
from rnnpose.scoring import EdgeScorer, PoseScorer
from rnnpose.scoring.acceptance import choose
from rnnpose.scoring.hypotheses import best_scored

# The coarse poses of the real LM-O frames are off by about 5 deg and 17 mm in depth at 0.8-1 m.
REAL_LIKE = PoseNoise(3.2, (0.005, 0.005, 0.025), None)


@pytest.fixture(scope="module")
def objects():
    return builtin_objects(num_points=256)


def test_the_true_pose_scores_above_disturbed_ones_on_synthetic_renders(objects):
    """30 renders (random backgrounds and occluders) at the real frames' pose errors: the true
    pose scores higher than the disturbed one in nearly all, most of them by more than the margin."""
    scorer = EdgeScorer()
    data = SyntheticPoseDataset(objects, PyrenderRenderer(), 30, split="test",
                                settings=SampleSettings(seed=3, patch_size=128, distance=(0.7, 1.1)), noise=REAL_LIKE)
    margins = []
    for i in range(len(data)):
        sample = data[i]
        scores = scorer.score_poses(sample["image"], sample["K"], objects[int(sample["obj_index"])],
                                    torch.stack([sample["T_gt"], sample["T_init"]]))
        margins.append(scores[0] - scores[1])
    margins = np.array(margins)
    assert np.mean(margins > 0) >= 0.9
    assert np.mean(margins > scorer.margin) >= 0.8 and np.median(margins) > 0.1


class TableScorer(PoseScorer):
    """Scores read from a table: the pose's x translation in mm selects the score."""

    name, margin, worst = "table", 0.05, -1.0

    def __init__(self, table: dict[int, float]) -> None:
        self.table = table

    def score_poses(self, image, K, obj, T_m2c):
        T = torch.as_tensor(np.asarray(T_m2c)).reshape(-1, 4, 4)
        return np.array([self.table[int(round(float(t[0, 3]) * 1000))] for t in T])


def _pose(x_mm: float) -> torch.Tensor:
    T = torch.eye(4)
    T[0, 3], T[2, 3] = x_mm / 1000, 0.8
    return T


def test_choose_returns_the_refined_pose_only_above_the_margin(objects):
    scorer = TableScorer({0: 0.5, 1: 0.56, 2: 0.54, 3: 0.2, 4: -1.0})
    T_init = torch.stack([_pose(0), _pose(0), _pose(0), _pose(4), _pose(0)])
    T_refined = torch.stack([_pose(1), _pose(2), _pose(3), _pose(1), _pose(1)])
    failed = torch.tensor([False, False, False, False, True])
    image = torch.zeros(5, 3, 8, 8)
    choice = choose(scorer, image, torch.eye(3).expand(5, 3, 3), [objects[0]] * 5, T_init, T_refined, failed)
    # 0.56 > 0.5 + 0.05: accepted; 0.54 and 0.2 are not; a failed refinement is a rejected one
    assert choice.accepted.tolist() == [True, False, False, True, False]
    assert torch.equal(choice.T_m2c[0], T_refined[0]) and torch.equal(choice.T_m2c[3], T_refined[3])
    for b in (1, 2, 4):
        assert torch.equal(choice.T_m2c[b], T_init[b])
    assert choice.failed.tolist() == [False] * 5  # the failed one's initial pose is in view
    assert choice.score.tolist() == pytest.approx([0.56, 0.5, 0.5, 0.56, 0.5])
    assert choice.score_init.tolist() == pytest.approx([0.5, 0.5, 0.5, -1.0, 0.5])


@pytest.fixture(scope="module")
def duck_frame(objects):
    """The duck rendered on a textured frame at T_gt (LINEMOD camera)."""
    K = torch.tensor(LINEMOD_K, dtype=torch.float64)
    T_gt = torch.eye(4, dtype=torch.float64)
    T_gt[:3, 3] = torch.tensor([0.02, -0.01, 0.8])
    render = PyrenderRenderer().render([objects.get("duck")], T_gt[None], K[None], (480, 640))
    u = np.linspace(0, 12 * np.pi, 640)
    background = 0.4 + 0.2 * np.sin(u)[None, :, None] * np.ones((480, 1, 3))  # vertical stripes
    frame = np.where(render.mask[0].numpy()[..., None], render.rgb[0].permute(1, 2, 0).numpy(), background)
    return (frame * 255).astype(np.uint8), K.numpy(), T_gt


def test_a_better_refinement_is_returned_unchanged_a_worse_one_gives_the_initial_pose_exactly(objects, duck_frame):
    frame, K, T_gt = duck_frame
    duck = objects.get("duck")
    T_init = T_gt.clone()
    T_init[:3, 3] += torch.tensor([0.006, -0.004, 0.03])
    T_wrong = T_gt.clone()  # a "truth" far off: the oracle refines towards it
    T_wrong[:3, 3] += torch.tensor([-0.03, 0.02, 0.10])
    results = {}
    for scorer in (None, EdgeScorer()):
        refiner = rnnpose.Refiner.oracle(crop_size=64, num_cycles=1, num_iterations=3, scorer=scorer)
        refiner.add_object("duck", duck)
        results[scorer is None] = [refiner.refine(frame, K, T_init.numpy(), "duck", T_gt=T.numpy())
                                   for T in (T_gt, T_wrong)]
    (plain_good, plain_bad), (good, bad) = results[True], results[False]
    assert plain_good.accepted is None and plain_good.score is None
    assert good.accepted and np.array_equal(good.T_m2c, plain_good.T_m2c)  # unchanged
    assert np.linalg.norm(good.T_m2c[:3, 3] - T_gt[:3, 3].numpy()) < 1e-3
    assert bad.accepted is False and not bad.failed
    assert np.array_equal(bad.T_m2c, T_init.numpy())  # exactly the initial pose, float64
    assert not np.allclose(plain_bad.T_m2c, T_init.numpy(), atol=1e-3)  # the refiner alone moved it
    assert good.score > EdgeScorer().score(frame, K, duck, T_init.numpy()) + EdgeScorer().margin


def test_identity_with_a_scorer_accepts_nothing(objects, duck_frame):
    frame, K, T_gt = duck_frame
    refiner = rnnpose.Refiner.identity(scorer=EdgeScorer())
    refiner.add_object("duck", objects.get("duck"))
    result = refiner.refine(frame, K, T_gt.numpy(), "duck")
    assert result.accepted is False and np.array_equal(result.T_m2c, T_gt.numpy())


def test_every_constructor_of_a_refiner_takes_the_scorer():
    from rnnpose.refiner import BASELINES

    scorer = EdgeScorer()
    like = rnnpose.Refiner.classical(num_cycles=1, num_iterations=2).loop
    built = [rnnpose.Refiner.classical(scorer=scorer), rnnpose.Refiner.oracle(scorer=scorer),
             rnnpose.Refiner.identity(scorer=scorer), *(rnnpose.Refiner.baseline(name, like, scorer=scorer)
                                                        for name in BASELINES)]
    assert all(refiner.scorer is scorer for refiner in built)
    assert rnnpose.Refiner.baseline("oracle", like).loop.num_iterations == 2  # the loop of `like`


def test_a_pose_that_shows_nothing_scores_worst(objects, duck_frame):
    frame, K, T_gt = duck_frame
    scorer = EdgeScorer()
    behind = T_gt.clone()
    behind[2, 3] = -0.8
    nan = torch.full((4, 4), float("nan"), dtype=torch.float64)
    scores = scorer.score_poses(frame, K, objects.get("duck"), torch.stack([T_gt, behind, nan]))
    assert 0.5 < scores[0] <= 1 and scores[1] == scores[2] == scorer.worst
    with pytest.raises(ValueError, match="H x W x 3"):
        scorer.score(frame[..., 0], K, objects.get("duck"), T_gt)
    with pytest.raises(ValueError, match="tolerance"):
        EdgeScorer(tolerance=0)


def test_the_best_scored_hypothesis_is_kept():
    from rnnpose.objects import BopEstimate

    rows = [(BopEstimate(2, 3, obj, score, np.eye(4), -1), np.eye(4), 0.1)
            for obj, score in ((9, 0.4), (9, 0.7), (5, 0.2), (9, 0.7))]
    kept = best_scored(rows)
    assert [(r.obj_id, r.score) for r, _, _ in kept] == [(9, 0.7), (5, 0.2)] and kept[0] is rows[1]


def test_scorer_option_composes(tmp_path):
    assert set(group_options("scorer")) == {"none", "edges"}
    for config in ("evaluate", "refine"):
        with composed(config, ["refiner=identity"], tmp_path) as cfg:
            assert build_refiner(cfg, torch.device("cpu")).scorer is None
        with composed(config, ["refiner=identity", "scorer=edges", "scorer.margin=0.02"], tmp_path) as cfg:
            refiner = build_refiner(cfg, torch.device("cpu"))
            assert isinstance(refiner.scorer, EdgeScorer) and refiner.scorer.margin == 0.02
            assert isinstance(instantiate(cfg.scorer), EdgeScorer)
    for refiner in ("classical", "oracle"):  # the refiner group's constructors, each with the scorer
        with composed("evaluate", [f"refiner={refiner}", "scorer=edges"], tmp_path) as cfg:
            assert isinstance(build_refiner(cfg, torch.device("cpu")).scorer, EdgeScorer)


def test_bop_mode_writes_the_scorers_value_and_keeps_the_best_scored_hypothesis(lmo_sample, tmp_path):
    """Two hypotheses of the duck in frame 3: the coarse row and a copy moved 3 cm aside with a higher
    input score. `best` keeps the moved copy (and writes its scorer value), `scored` the coarse row."""
    from rnnpose.objects import BopFolder, load_bop_models, read_bop_results
    from rnnpose.refine import refine_bop, write_bop_csv

    coarse = next(r for r in read_bop_results(lmo_sample / "init_poses" / "coarse_lmo-test.csv").estimates
                  if r.key == (2, 3, 9))
    moved = coarse.T_m2c.copy()
    moved[0, 3] += 0.03
    rows = [(coarse, coarse.T_m2c, -1.0), (replace(coarse, score=0.99, T_m2c=moved), moved, -1.0)]
    hypotheses = write_bop_csv(tmp_path / "hypotheses.csv", rows)
    scorer = EdgeScorer()
    refiner = rnnpose.Refiner.identity(scorer=scorer)
    refiner.use_objects(load_bop_models(lmo_sample / "models", num_points=256, obj_ids=[9]))
    folder = BopFolder(lmo_sample)
    frame, K = folder.read_rgb(2, 3), folder.camera(2, 3)
    duck = refiner.objects.get("obj_000009")
    expected = {"coarse": scorer.score(frame, K, duck, coarse.T_m2c), "moved": scorer.score(frame, K, duck, moved)}
    assert expected["coarse"] > expected["moved"] + scorer.margin
    for mode, kept in (("best", "moved"), ("scored", "coarse")):
        out = tmp_path / f"{mode}.csv"
        counts = refine_bop(refiner, folder, hypotheses, out, hypotheses=mode)
        written = read_bop_results(out).estimates
        assert len(written) == 1 and counts["accepted"] == 0  # identity: nothing to accept
        assert np.allclose(written[0].T_m2c, coarse.T_m2c if kept == "coarse" else moved, atol=1e-6)
        assert written[0].score == pytest.approx(expected[kept], abs=1e-5)
    with pytest.raises(ValueError, match="needs a scorer"):
        refine_bop(rnnpose.Refiner.identity().use_objects(refiner.objects), folder, hypotheses, tmp_path / "x.csv",
                   hypotheses="scored")
