"""The refinement loop and its field estimators: structure, gradients, the oracle's exactness,
the ablations, the losses."""

import inspect

import pytest
import torch
import torch.nn.functional as F
from hydra import compose, initialize_config_module
from hydra.errors import InstantiationException
from hydra.utils import instantiate

import rnnpose.conf  # noqa: F401  (registers the config resolvers)
from rnnpose.data_modules.synthetic import SampleSettings, SyntheticPoseDataset
from rnnpose.checkpoint import trained_network_config
from rnnpose.geometry import Camera, Pose
from rnnpose.geometry.perturb import PAPER_ROBUST
from rnnpose.losses import RNNPoseLoss, correspondence_loss, model_alignment_loss, shown_targets
from rnnpose.metrics import add_s_error
from rnnpose.models import DISField, GradientMode, OracleField, RecurrentField, RefinementLoop
from rnnpose.models.classical_flow import dis_flow
from rnnpose.objects import builtin_objects
from rnnpose.render.pyrender_backend import PyrenderRenderer

TINY = ["model.crop_size=64", "model.num_cycles=1", "model.num_iterations=2"]


def build(name: str = "rnnpose_small", overrides=()) -> RefinementLoop:
    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        cfg = compose(config_name=None, overrides=[f"+model={name}", *overrides])
    return instantiate(cfg.model)


@pytest.fixture(scope="module")
def objects():
    return builtin_objects(num_points=512)


@pytest.fixture(scope="module")
def renderer():
    return PyrenderRenderer()


@pytest.fixture(scope="module")
def batch(objects):
    dataset = SyntheticPoseDataset(objects, PyrenderRenderer(), length=4, split="val",
                                   settings=SampleSettings(patch_size=128))
    return torch.utils.data.default_collate([dataset[i] for i in range(4)])


def run(model, batch, objects, renderer, **kwargs):
    objs = objects.batch(batch["obj_index"])
    return model(batch["image"], batch["K"], batch["T_init"], objs, renderer, **kwargs), objs


def loss_of(output, batch, objs, **weights):
    return RNNPoseLoss(**weights)(output, objs, Pose.from_4x4(batch["T_gt"]), batch["K"], batch["depth_gt"],
                                  batch["mask_gt"])


@pytest.mark.parametrize("name", ["rnnpose", "rnnpose_small"])
def test_configs_build_the_paper_and_small_networks(name):
    model = build(name)
    params = sum(p.numel() for p in model.parameters())
    assert (params > 10e6) if name == "rnnpose" else (params < 3e6)
    assert model.num_cycles * model.num_iterations == (12 if name == "rnnpose" else 6)
    assert isinstance(model.field, RecurrentField) and model.gradient_mode is GradientMode.PER_ITERATION


def test_prediction_structure(batch, objects, renderer):
    model = build(overrides=TINY + ["model.num_cycles=2"])
    out, _ = run(model, batch, objects, renderer)
    assert len(out.cycles) == 2 and all(len(c.iterations) == 2 for c in out.cycles)
    for cycle in out.cycles:
        assert cycle.image.shape == cycle.render_rgb.shape == (4, 3, 64, 64)
        assert cycle.desc_image.shape == (4, 32, 64, 64) and cycle.desc_model.shape == (4, 512, 32)
        for it in cycle.iterations:
            assert it.flow.shape == (4, 2, 64, 64) and it.weights.shape == (4, 32, 32)  # solver_stride 2
            assert float(it.weights.detach().min()) >= 0 and float(it.weights.detach().max()) <= 1
            assert torch.isfinite(it.T_m2c.data).all()
            assert it.solver.cost.shape == (4, model.lm_steps) and it.solver.accepted.shape == (4, model.lm_steps)
    assert len(out.poses) == 4 and torch.equal(out.T_final.data, out.poses[-1].data)
    assert out.usable.all() and not out.failed.any()
    assert torch.equal(out.cycles[1].T_ref.data, out.cycles[0].iterations[-1].T_m2c.detach().data)


def test_gradients_reach_every_learned_part(batch, objects, renderer):
    model = build(overrides=TINY)
    out, objs = run(model, batch, objects, renderer)
    total, terms = loss_of(out, batch, objs)
    assert all(torch.isfinite(v).all() for v in terms.values())
    total.mean().backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing
    # the pose loss alone reaches the descriptors through the similarity weights and the LM
    model.zero_grad()
    out, objs = run(model, batch, objects, renderer)
    total, _ = loss_of(out, batch, objs, w_corr=0.0, w_desc=0.0)
    total.mean().backward()
    field = model.field
    assert field.similarity.raw_sigma.grad.abs() > 0
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in field.descriptor_2d.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in field.context_encoder.parameters())


def test_samples_do_not_interact(batch, objects, renderer):
    model = build(overrides=TINY).eval()
    with torch.no_grad():
        out, _ = run(model, batch, objects, renderer)
        single = {k: v[2:3] for k, v in batch.items()}
        alone, _ = run(model, single, objects, renderer)
    assert torch.allclose(out.T_final.data[2], alone.T_final.data[0], atol=1e-4)


def test_precomputed_object_features_give_the_same_result(batch, objects, renderer):
    model = build(overrides=TINY).eval()
    with torch.no_grad():
        features = model.field.encode_objects(objects.batch(batch["obj_index"]))
        a, _ = run(model, batch, objects, renderer, features=features)
        b, _ = run(model, batch, objects, renderer)
    assert torch.allclose(a.T_final.data, b.T_final.data, atol=1e-6)


@pytest.mark.parametrize("overrides", [
    ["model.field.rectify=false"],
    ["model.gradient_mode=through_cycle"],
    ["model.field.similarity.disabled=true", "model.field.descriptor_3d=null", "model.field.descriptor_2d=null"],
    ["model.field.context_mode=none", "model.field.update_block.context_dim=0", "model.field.context_encoder=null"],
    ["model.field.context_mode=2d", "model.field.context_encoder._target_=rnnpose.models.encoder.ContextEncoder2D",
     "+model.field.context_encoder.hidden_dim=64", "+model.field.context_encoder.context_dim=64",
     "~model.field.context_encoder.out_dim", "~model.field.context_encoder.scale",
     "~model.field.context_encoder.widths", "~model.field.context_encoder.subsampling",
     "+model.field.context_encoder.channels=[32,48,64]"],
])
def test_ablation_variants_run(overrides, batch, objects, renderer):
    model = build(overrides=TINY + overrides)
    out, objs = run(model, batch, objects, renderer)
    no_descriptors = model.field.descriptor_2d is None
    total, _ = loss_of(out, batch, objs, **({"w_desc": 0.0} if no_descriptors else {}))
    total.mean().backward()
    if model.field.similarity.disabled:
        it = out.cycles[0].iterations[0]
        assert torch.equal(it.weights, out.cycles[0].render_mask[:, ::2, ::2].float())
    if no_descriptors:  # a descriptor loss without descriptors is an error, not a silent zero
        with pytest.raises(ValueError, match="loss.w_desc=1 but the field estimator gives no descriptors"):
            loss_of(out, batch, objs)


def test_with_field_keeps_every_setting_of_the_loop():
    settings = dict(num_cycles=2, num_iterations=5, crop_size=64, crop_padding=0.3, lm_steps=3, lm_damping=7.0,
                    solver_stride=2, gradient_mode="through_cycle", eval_cycles=4, eval_iterations=1)
    assert set(settings) == set(inspect.signature(RefinementLoop).parameters) - {"field"}  # all of them
    loop = RefinementLoop(field=OracleField(), **settings).eval()
    baseline = loop.with_field(DISField())
    assert isinstance(baseline.field, DISField) and isinstance(loop.field, OracleField) and not baseline.training
    assert all(getattr(baseline, name) == getattr(loop, name) for name in settings)
    assert baseline.cycles_and_iterations == (4, 1)


@pytest.mark.parametrize("mode", ["resized", "cells"])
def test_the_rectified_field_replaces_the_grus_coarse_field(mode, batch, objects, renderer):
    """`resized` (the public code's): the whole 1/8 field is the full-resolution rectified flow, zero
    off the object, bilinearly resized; `cells`: the rectified flow in the cells on the object, the
    GRU's own field in the others."""
    loop = build("rnnpose_small", [*TINY, f"model.field.coarse_reset={mode}"]).eval()
    objs = objects.batch(batch["obj_index"])
    image, P = batch["image"], batch["image"].shape[-1]
    view, _ = loop.reference_view(image, Camera.from_K(batch["K"], (P, P)), Pose.from_4x4(batch["T_init"]), objs,
                                  renderer)
    shift = Pose.from_Rt(torch.eye(3).expand(4, 3, 3), torch.tensor([0.01, 0.0, 0.0]).expand(4, 3))  # 1 cm right
    with torch.no_grad():
        cycle = loop.field.begin(view, objs, loop.field.encode_objects(objs))
        cycle(Pose.identity((4,), dtype=image.dtype))
        gru, reset = cycle.flow8.clone(), cycle.rectified(shift)
    h = gru.shape[-1]
    centre = view.render_mask[:, 4::8, 4::8]  # B x h x w: the pixel nearest each cell's centre on the object
    if mode == "resized":  # align_corners: cell i samples pixel i (S - 1) / (h - 1) and its neighbours
        reached = F.interpolate(view.render_mask[:, None].float(), size=(h, h), mode="bilinear",
                                align_corners=True)[:, 0]
        assert (reset[:, 0][reached == 1] > 0).all() and (reached == 1).any()  # the shift moves them right
        assert (reset.permute(0, 2, 3, 1)[reached == 0] == 0).all()  # nothing off the object
        assert not torch.equal(reset.permute(0, 2, 3, 1)[~centre], gru.permute(0, 2, 3, 1)[~centre])
    else:
        assert (reset[:, 0][centre] > 0).all() and centre.any()
        assert torch.equal(reset.permute(0, 2, 3, 1)[~centre], gru.permute(0, 2, 3, 1)[~centre])


def test_checkpoints_written_before_an_option_keep_the_behaviour_they_were_trained_with():
    old = {"model": {"field": {"_target_": "rnnpose.models.recurrent_field.RecurrentField", "rectify": True}}}
    assert trained_network_config(old)["field"]["coarse_reset"] == "cells"
    new = {"model": {"field": {**old["model"]["field"], "coarse_reset": "resized"}}}
    assert trained_network_config(new)["field"]["coarse_reset"] == "resized"
    assert "coarse_reset" not in old["model"]["field"]  # the checkpoint's own config is left as it is
    assert build("rnnpose_small").field.coarse_reset.value == "resized"


@pytest.mark.slow  # the oracle's exactness is also tested at the training noise (test_evaluate.py)
def test_oracle_recovers_the_true_pose_from_robustness_noise(objects, renderer):
    """The geometric core is exact: with the true field, ADD(-S) < 0.02d on >= 99% of samples."""
    dataset = SyntheticPoseDataset(objects, renderer, length=100, split="test", noise=PAPER_ROBUST,
                                   settings=SampleSettings(patch_size=256, occlusion=None))
    oracle = RefinementLoop(field=OracleField(), crop_size=128)
    errors, diameters = [], []
    loader = torch.utils.data.DataLoader(dataset, batch_size=20)
    for b in loader:
        out, objs = run(oracle, b, objects, renderer, T_gt=b["T_gt"])
        for i, obj in enumerate(objs.models):
            errors.append(float(add_s_error(out.T_final.matrix()[i:i + 1].double(), b["T_gt"][i:i + 1].double(),
                                            obj.eval_points.double(), obj.symmetric)))
            diameters.append(obj.diameter)
    ok = sum(e < 0.02 * d for e, d in zip(errors, diameters))
    assert ok >= 99, f"{ok}/100 within 0.02d; worst {max(errors):.4f} m"


def test_oracle_and_bad_inputs_fail_clearly(batch, objects, renderer):
    oracle = RefinementLoop(field=OracleField(), crop_size=64)
    with pytest.raises(ValueError, match="needs T_gt"):
        run(oracle, batch, objects, renderer)
    with pytest.raises(ValueError, match="multiple of 8"):
        RefinementLoop(field=OracleField(), crop_size=60)
    with pytest.raises(ValueError, match="num_cycles"):
        RefinementLoop(field=OracleField(), num_cycles=0)
    with pytest.raises(InstantiationException, match="correlation"):
        build(overrides=["model.field.update_block.corr_channels=100"])
    with pytest.raises(InstantiationException, match="context_dim=0"):
        build(overrides=["model.field.context_mode=none", "model.field.context_encoder=null"])
    with pytest.raises(TypeError, match="image_encoder"):
        RecurrentField()


def test_an_unusable_sample_fails_alone(batch, objects, renderer):
    """A NaN initial pose or one behind the camera fails its sample; the others refine as before."""
    oracle = RefinementLoop(field=OracleField(), crop_size=64, num_cycles=1, num_iterations=2)
    good, _ = run(oracle, batch, objects, renderer, T_gt=batch["T_gt"])
    broken = dict(batch, T_init=batch["T_init"].clone())
    broken["T_init"][1, 0, 3] = float("nan")
    broken["T_init"][2, 2, 3] = -1.0  # behind the camera
    out, _ = run(oracle, broken, objects, renderer, T_gt=batch["T_gt"])
    assert out.failed.tolist() == [False, True, True, False] and out.usable.tolist() == [True, False, False, True]
    for b in (0, 3):
        assert torch.allclose(out.T_final.data[b], good.T_final.data[b], atol=1e-5)


def test_dis_field_estimator_moves_the_pose(batch, objects, renderer):
    loop = RefinementLoop(field=DISField("fast"), crop_size=64, num_cycles=1, num_iterations=1)
    out, _ = run(loop, batch, objects, renderer)
    assert not torch.equal(out.T_final.data, Pose.from_4x4(batch["T_init"]).data)


def test_classical_flow_finds_a_shift():
    torch.manual_seed(0)
    base = torch.nn.functional.interpolate(torch.rand(1, 3, 16, 16), size=(96, 96), mode="bicubic").clamp(0, 1)
    shifted = torch.roll(base, shifts=(2, 3), dims=(2, 3))  # content moves by (+3, +2) px
    flow = dis_flow(base, shifted)
    centre = flow[0, :, 30:66, 30:66].flatten(1).median(dim=1).values
    assert torch.allclose(centre, torch.tensor([3.0, 2.0]), atol=0.3)


def test_model_alignment_loss_properties(objects):
    obj = objects[objects.index("can")]  # continuous symmetry about z
    points = obj.points[None].double()
    T_gt = Pose.from_Rt(torch.eye(3, dtype=torch.float64)[None], torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64))
    spin = Pose.exp(torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.7]], dtype=torch.float64))
    T_sym = T_gt @ spin  # the can turned about its own axis
    plain = model_alignment_loss(T_sym, T_gt, points)
    closest = model_alignment_loss(T_sym, T_gt, points, symmetric=torch.tensor([True]))
    tilt = Pose.exp(torch.tensor([[0.0, 0.0, 0.0, 0.7, 0.0, 0.0]], dtype=torch.float64))  # not a symmetry
    tilted = model_alignment_loss(T_gt @ tilt, T_gt, points, symmetric=torch.tensor([True]))
    # what remains for the symmetric pose is the spacing of the 512 sampled points
    assert float(plain) > 0.01 and float(closest) < 0.25 * float(plain) and float(tilted) > 2 * float(closest)
    assert float(model_alignment_loss(T_gt, T_gt, points)) == 0.0

    xi = (0.01 * torch.randn(1, 6, dtype=torch.float64)).requires_grad_()
    torch.autograd.gradcheck(lambda x: model_alignment_loss(Pose.exp(x) @ T_gt, T_gt, points[:, :32]), (xi,))


def test_model_alignment_loss_of_a_mixed_batch_is_per_sample(objects):
    names = ["mug", "can", "drill", "eggbox"]
    points = torch.stack([objects[objects.index(n)].points[:64] for n in names]).double()
    symmetric = torch.tensor([objects[objects.index(n)].symmetric for n in names])
    assert symmetric.tolist() == [False, True, False, True]
    T_gt = Pose.exp(0.3 * torch.randn(4, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(0)))
    xi = (0.05 * torch.randn(4, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(1))).requires_grad_()
    batched = model_alignment_loss(Pose.exp(xi) @ T_gt, T_gt, points, symmetric)
    for i in range(4):
        alone = model_alignment_loss(Pose.exp(xi[i:i + 1]) @ T_gt[i:i + 1], T_gt[i:i + 1], points[i:i + 1],
                                     symmetric[i:i + 1])
        assert torch.allclose(batched[i], alone[0], rtol=1e-12, atol=0)
    torch.autograd.gradcheck(lambda x: model_alignment_loss(Pose.exp(x) @ T_gt, T_gt, points, symmetric), (xi,))


def test_correspondence_loss_gradcheck_and_masking():
    flow = torch.randn(2, 2, 5, 5, dtype=torch.float64, requires_grad=True)
    gt = torch.randn(2, 2, 5, 5, dtype=torch.float64)
    valid = torch.rand(2, 5, 5) > 0.3
    valid[1] = False
    torch.autograd.gradcheck(lambda f: correspondence_loss(f, gt, valid), (flow,))
    loss = correspondence_loss(flow, gt, valid)
    assert float(loss[1]) == 0.0
    expected = (flow - gt).abs().sum(1)[0][valid[0]].sum() / (2 * 5 * 5)  # RAFT: mean over pixels and channels
    assert torch.allclose(loss[0], expected)


def test_shown_targets_are_the_visible_pixels_the_flow_lands_on():
    flow = torch.zeros(1, 2, 4, 5)
    flow[:, 0] = 1.2  # every pixel's target one pixel to the right (rounded)
    shown = torch.zeros(1, 4, 5, dtype=torch.bool)
    shown[0, 1:3, 2:4] = True
    expected = torch.zeros(1, 4, 5, dtype=torch.bool)
    expected[0, 1:3, 1:3] = True
    assert torch.equal(shown_targets(flow, shown), expected)
    flow[:, 0] = 5.0  # off the crop on the right: shown nowhere, even where the clamped pixel is visible
    assert not shown_targets(flow, torch.ones(1, 4, 5, dtype=torch.bool)).any()


def test_correspondence_loss_on_shown_targets_only(batch, objects, renderer):
    """loss.corr_shown_only: L_corr leaves out the pixels whose target the visible mask hides."""
    torch.manual_seed(0)
    out, objs = run(build(overrides=TINY), batch, objects, renderer)

    def corr(shown_only: bool, mask_gt) -> torch.Tensor:
        loss = RNNPoseLoss(w_ma=0.0, w_desc=0.0, corr_shown_only=shown_only)
        return loss(out, objs, Pose.from_4x4(batch["T_gt"]), batch["K"], batch["depth_gt"], mask_gt)[1]["loss_corr"]

    everything = corr(False, batch["mask_gt"])
    shown = corr(True, batch["mask_gt"])
    half = batch["mask_gt"].clone()
    half[..., : half.shape[-1] // 2] = False  # an occluder over the left half of each patch
    assert (shown <= everything + 1e-6).all() and (corr(True, half) < shown).all()
    assert torch.equal(corr(True, torch.zeros_like(half)), torch.zeros(4))
    with pytest.raises(ValueError, match="corr_shown_only=true needs mask_gt"):
        corr(True, None)


def test_evaluation_mode_may_run_more_cycles_than_training(batch, objects, renderer):
    loop = RefinementLoop(field=OracleField(), crop_size=64, num_cycles=1, num_iterations=2, eval_cycles=3)
    train_out, _ = run(loop.train(), batch, objects, renderer, T_gt=batch["T_gt"])
    eval_out, _ = run(loop.eval(), batch, objects, renderer, T_gt=batch["T_gt"])
    assert len(train_out.cycles) == 1 and len(eval_out.cycles) == 3
    assert all(len(c.iterations) == 2 for c in eval_out.cycles) and loop.cycles_and_iterations == (3, 2)
