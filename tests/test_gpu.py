"""On a CUDA GPU (`python -m pytest -m gpu`, run by bench/gpu_check.sh): the renderer on the NVIDIA
EGL device, a training step on CUDA, the oracle on CUDA. Skipped where there is no GPU."""

from __future__ import annotations

import pytest
import torch

pytestmark = [pytest.mark.gpu,
              pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")]


@pytest.fixture(scope="module")
def objects():
    from rnnpose.objects import builtin_objects

    return builtin_objects(num_points=1024)


def test_renderer_uses_the_nvidia_egl_device(objects):
    from OpenGL import GL

    from rnnpose.render.pyrender_backend import PyrenderRenderer

    renderer = PyrenderRenderer()
    T = torch.eye(4)[None].cuda()
    T[0, 2, 3] = 0.6
    K = torch.tensor([[500.0, 0, 64], [0, 500.0, 64], [0, 0, 1]])[None].cuda()
    out = renderer.render([objects.get("duck")], T, K, (128, 128))
    assert out.mask.device.type == "cuda" and out.mask.sum() > 100
    vendor = GL.glGetString(GL.GL_VENDOR).decode()
    assert "NVIDIA" in vendor, f"rendering on {vendor!r}, not the NVIDIA EGL device"


def test_training_step_on_cuda(objects):
    from rnnpose.bench.common import build_loop, synthetic_batch
    from rnnpose.geometry import Pose
    from rnnpose.losses import RNNPoseLoss

    loop = build_loop("rnnpose_small").cuda().train()
    batch, registry, renderer = synthetic_batch(4, 256, "cuda", num_points=1024)
    batch_objects = registry.batch(batch["obj_index"]).to("cuda")
    out = loop(batch["image"], batch["K"], batch["T_init"], batch_objects, renderer)
    total, terms = RNNPoseLoss()(out, batch_objects, Pose.from_4x4(batch["T_gt"]), batch["K"], batch["depth_gt"],
                                 batch["mask_gt"], generator=torch.Generator("cuda").manual_seed(0))
    total.mean().backward()
    assert all(torch.isfinite(v).all() for v in terms.values())
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in loop.parameters() if p.requires_grad)


def test_oracle_on_cuda(objects):
    from rnnpose.bench.common import synthetic_batch
    from rnnpose.metrics import pose_errors
    from rnnpose.refiner import Refiner

    batch, registry, _ = synthetic_batch(16, 256, "cuda", num_points=1024)
    oracle = Refiner.oracle(device="cuda", crop_size=128).use_objects(registry)
    out = oracle.refine_patches(batch["image"], batch["K"], batch["T_init"], batch["obj_index"], T_gt=batch["T_gt"])
    errors = pose_errors(registry.batch(batch["obj_index"]), out.T_m2c, batch["T_gt"])["add_s"]
    diameters = registry.diameters[batch["obj_index"].cpu()].double()
    assert (errors < 0.02 * diameters).float().mean() >= 0.9
