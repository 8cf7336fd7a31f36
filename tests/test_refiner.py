"""rnnpose.Refiner and python -m rnnpose.refine: the README snippet, checkpoints with their patch
settings, BOP results in and out, single mode, and the one rule for failed refinements."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch

import rnnpose
from hydra_helpers import REPO, TINY, composed, run_cli
from rnnpose.evaluate import run as evaluate
from rnnpose.models import Field, FieldEstimator, FixedField, RefinementLoop
from rnnpose.objects import BopFolder, builtin_objects, read_bop_results
from rnnpose.refine import refine_bop, write_bop_csv
from rnnpose.train import train

SMALL_LOOP = ["model.crop_size=64", "model.num_cycles=1", "model.num_iterations=3"]


def readme_snippet() -> str:
    text = (REPO / "README.md").read_text()
    section = text.split("## Using the refiner from Python", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_snippet_runs_as_written(lmo_sample, monkeypatch):
    code = readme_snippet()
    assert len([line for line in code.splitlines() if line.strip()]) <= 10
    monkeypatch.chdir(REPO)  # the snippet's paths are relative to the repository
    if not (REPO / "../shared/data/lmo_sample").is_dir():
        pytest.skip("the README's path to the LM-O sample does not exist here")
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102
    result = namespace["result"]
    assert result.T_m2c.shape == (4, 4) and not result.failed and result.trajectory.shape == (12, 4, 4)
    assert namespace["overlay"].shape == (480, 640, 3)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A 2-step quickstart checkpoint trained on 64-px patches."""
    run_dir = tmp_path_factory.mktemp("run")
    with composed("train", ["+experiment=quickstart", *TINY, "logger=csv", "evaluate=false"], run_dir) as cfg:
        train(cfg)
    return run_dir / "checkpoints" / "last.ckpt"


def test_checkpoint_rebuilds_its_network_and_patch_settings(checkpoint):
    refiner = rnnpose.Refiner.from_checkpoint(checkpoint)
    assert refiner.name == "learned" and refiner.patch_size == 64 and refiner.patch_padding == 0.5
    assert refiner.loop.crop_size == 32 and not refiner.loop.training
    assert rnnpose.Refiner.from_checkpoint(checkpoint, patch_size=96).patch_size == 96


def test_evaluate_uses_the_trained_patch_size_unless_told(checkpoint, tmp_path, monkeypatch):
    import rnnpose.evaluate

    made = []
    original = rnnpose.evaluate.instantiate_datamodule
    monkeypatch.setattr(rnnpose.evaluate, "instantiate_datamodule", lambda *a, **k: made.append(original(*a, **k))
                        or made[-1])
    base = ["refiner=learned", f"ckpt_path={checkpoint}", "data.test_size=2", "data.num_workers=0",
            "data.objects.num_points=128"]
    with composed("evaluate", base, tmp_path / "a") as cfg:
        evaluate(cfg)
        assert cfg.data.patch_size == 320  # the data config stays as composed ...
    with composed("evaluate", [*base, "data.patch_size=96"], tmp_path / "b") as cfg:
        evaluate(cfg)
    assert [dm.patch_size for dm in made] == [64, 96]  # ... the checkpoint's patch, unless the command line sets one
    assert (tmp_path / "a" / "per_instance.csv").is_file() and list((tmp_path / "a" / "overlays").glob("*.png"))


def test_a_refiner_leaves_the_network_in_the_mode_it_found(checkpoint):
    refiner = rnnpose.Refiner.from_checkpoint(checkpoint)
    refiner.loop.train()
    refiner.loop.field.image_encoder.eval()  # a mixed state, e.g. a frozen part
    objects = builtin_objects(num_points=128)
    refiner.use_objects(objects)
    image, K = torch.rand(1, 3, 64, 64), torch.tensor([[[80.0, 0, 32], [0, 80.0, 32], [0, 0, 1]]])
    T = torch.eye(4)[None]
    T[0, 2, 3] = 0.6
    refiner.refine_patches(image, K, T, torch.tensor([objects.index("duck")]))
    assert refiner.loop.training and refiner.loop.field.update_block.training
    assert not refiner.loop.field.image_encoder.training


def test_refine_a_full_frame_with_every_refiner():
    objects = builtin_objects(num_points=256)
    from rnnpose.data_modules.synthetic import LINEMOD_K
    from rnnpose.render.pyrender_backend import PyrenderRenderer

    renderer = PyrenderRenderer()
    K = torch.tensor(LINEMOD_K, dtype=torch.float64)
    T_gt = torch.eye(4, dtype=torch.float64)
    T_gt[:3, 3] = torch.tensor([0.02, -0.01, 0.8])
    duck = objects.get("duck")
    render = renderer.render([duck], T_gt[None], K[None], (480, 640))
    frame = (render.rgb[0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)  # the duck on black
    T_init = T_gt.clone()
    T_init[:3, 3] += torch.tensor([0.01, 0.005, 0.03])
    errors = {}
    for refiner in (rnnpose.Refiner.identity(), rnnpose.Refiner.oracle(crop_size=96, num_cycles=2),
                    rnnpose.Refiner.classical(crop_size=96, num_cycles=2)):
        refiner.add_object("duck", duck)
        result = refiner.refine(frame, K.numpy(), T_init.numpy(), "duck", T_gt=T_gt.numpy())
        errors[refiner.name] = float(np.linalg.norm(result.T_m2c[:3, 3] - T_gt[:3, 3].numpy()))
        assert result.overlay(frame, T_gt).shape == frame.shape
    assert errors["identity"] == pytest.approx(float(np.linalg.norm([0.01, 0.005, 0.03])), rel=1e-6)
    assert errors["oracle"] < 1e-4 and errors["classical"] < errors["identity"]
    with pytest.raises(ValueError, match="true poses"):
        oracle = rnnpose.Refiner.oracle(crop_size=96)
        oracle.add_object("duck", duck)
        oracle.refine(frame, K.numpy(), T_init.numpy(), "duck")


def test_bad_calls_fail_clearly():
    refiner = rnnpose.Refiner.identity()
    with pytest.raises(ValueError, match="no objects"):
        refiner.refine(np.zeros((48, 64, 3), np.uint8), np.eye(3), np.eye(4), "duck")
    with pytest.raises(ValueError, match="units"):
        refiner.add_object("duck", REPO / "no_such.ply")
    refiner.add_object("duck", builtin_objects(num_points=64).get("duck"))
    with pytest.raises(KeyError, match="unknown object 'mug'"):
        refiner.refine(np.zeros((48, 64, 3), np.uint8), np.eye(3), np.eye(4), "mug")
    not_a_rotation = np.diag([1.0, 2.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="rotation"):
        refiner.refine(np.zeros((48, 64, 3), np.uint8), np.eye(3), not_a_rotation, "duck")
    with pytest.raises(ValueError, match="H x W x 3"):
        refiner.refine(np.zeros((48, 64), np.uint8), np.eye(3), np.eye(4), "duck")


class NoField(FieldEstimator):
    """A field estimator that weights no pixel: every solve fails."""

    def begin(self, view, objects, features, T_target):
        flow = view.image.new_zeros(view.image.shape[0], 2, view.size, view.size)
        return FixedField(Field.of(view, flow, weights=view.solver_mask.float() * 0))


def test_failed_refinements_are_left_out_and_counted_wrong(lmo_sample, tmp_path):
    refiner = rnnpose.Refiner(RefinementLoop(field=NoField(), crop_size=32, num_cycles=1, num_iterations=1), name="none")
    refiner.use_objects(_lmo_objects(lmo_sample))
    out = tmp_path / "none.csv"
    counts = refine_bop(refiner, BopFolder(lmo_sample), lmo_sample / "init_poses" / "coarse_lmo-test.csv", out)
    assert counts["refined"] == 0 and counts["failed"] == 127 and counts["rejected"] == 14
    assert out.read_text().splitlines() == ["scene_id,im_id,obj_id,score,R,t,time"]


def _lmo_objects(lmo_sample):
    from rnnpose.objects import load_bop_models

    return load_bop_models(lmo_sample / "models", eval_models_dir=lmo_sample / "models_eval", num_points=256)


def test_bop_csv_round_trip(tmp_path, lmo_sample):
    rows = read_bop_results(lmo_sample / "init_poses" / "coarse_lmo-test.csv").estimates[:5]
    path = write_bop_csv(tmp_path / "out.csv", [(r, r.T_m2c, 0.25) for r in rows])
    again = read_bop_results(path)
    assert not again.rejected and len(again.estimates) == 5
    for a, b in zip(rows, again.estimates):
        assert a.key == b.key and a.score == pytest.approx(b.score) and b.time == 0.25
        assert np.allclose(a.T_m2c, b.T_m2c, atol=1e-9)


def _table(record) -> dict:
    return {name: {k: round(v, 2) for k, v in values.items() if v is not None}
            for name, values in {**record["per_object"], "mean": record["mean"]}.items()}


@pytest.mark.slow  # the whole LM-O sample twice; test_bop_csv_round_trip is the short check
def test_refined_csv_scores_like_the_direct_evaluation(lmo_sample, tmp_path):
    """BOP mode with the oracle, then `evaluate results=` on its CSV: the table of `evaluate refiner=oracle`;
    `results=` on the coarse CSV: the table of `refiner=identity`."""
    data = [f"data.root={lmo_sample}", "data.num_points=512"]
    out = tmp_path / "refined.csv"
    result = run_cli("rnnpose.refine", ["refiner=oracle", *data, *SMALL_LOOP, f"output={out}",
                                        f"paths.log_dir={tmp_path}"], tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    refined, failed = map(int, re.search(r"(\d+) refined, (\d+) failed", result.stderr + result.stdout).groups())
    assert refined + failed == 127 and refined > 100
    records = {}
    for name, overrides in {"results": [f"results={out}"], "oracle": ["refiner=oracle", *SMALL_LOOP],
                            "coarse": ["results=init_poses/coarse_lmo-test.csv"], "identity": ["refiner=identity"]}.items():
        with composed("evaluate", ["data=lmo_sample", *data, *overrides], tmp_path / name) as cfg:
            records[name] = evaluate(cfg)
    assert _table(records["results"]) == _table(records["oracle"])
    assert _table(records["coarse"]) == _table(records["identity"])
    assert records["oracle"]["mean"]["add_s_0.02d"] > 60  # the oracle refines, the comparison is not trivial


def test_single_mode_writes_the_pose_and_an_overlay(lmo_sample, tmp_path):
    scene = lmo_sample / "test" / "000002"
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps(json.loads((scene / "scene_camera.json").read_text())["3"]))
    est = next(e for e in read_bop_results(lmo_sample / "init_poses" / "coarse_lmo-test.csv").estimates
               if e.key == (2, 3, 9))
    init = tmp_path / "pose.json"
    init.write_text(json.dumps(est.T_m2c.tolist()))
    out = tmp_path / "refined.json"
    result = run_cli("rnnpose.refine", ["refiner=classical", *SMALL_LOOP, f"image={scene / 'rgb' / '000003.png'}",
                                        f"camera={camera}", f"mesh={lmo_sample / 'models' / 'obj_000009.ply'}",
                                        f"init={init}", f"output={out}", f"paths.log_dir={tmp_path}"], tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    record = json.loads(out.read_text())
    assert np.asarray(record["T_m2c"]).shape == (4, 4) and record["refiner"] == "classical"
    assert np.allclose(np.asarray(record["t_mm"]) / 1000, np.asarray(record["T_m2c"])[:3, 3])
    assert (tmp_path / "refined_overlay.png").is_file()


def test_unknown_baselines_are_named_wherever_they_are_given():
    from rnnpose.lightning_modules.callbacks import EvaluationCallback
    from rnnpose.refiner import check_baselines

    assert check_baselines(["identity", "oracle"]) == ("identity", "oracle")
    with pytest.raises(ValueError, match=r"^unknown baseline 'mystery'; choose from identity, classical, oracle$"):
        rnnpose.Refiner.baseline("mystery", like=None)
    with pytest.raises(ValueError, match=r"^baselines: unknown baselines 'a', 'b'; choose from identity, classical"):
        EvaluationCallback(baselines=("identity", "a", "b"))
