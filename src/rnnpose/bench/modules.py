"""`python -m rnnpose.bench modules`: the paper's runtime table, per module, for a config.

Inference mode, a fixed batch of synthetic samples of the built-in objects (batch 1 and 16),
each module timed per call (median of repeats after warm-up, synchronised on CUDA), and the
whole loop of K cycles x N iterations (the object features computed beforehand, as the paper's
total excludes the once-per-object 3D context). The paper's column is its V100 figure per object.
"""

from __future__ import annotations

import torch

from rnnpose.geometry import Camera, Pose
from rnnpose.render.features import render_features

from .common import build_loop, device_name, emit, print_table, synthetic_batch, time_call

# Xu et al., CVPR 2022, runtime table (ms per object, V100); None: not in the table.
PAPER_V100_MS = {
    "rendering": 8.88,
    "3D context (once per object)": 35.2,
    "3D feature rendering": 5.39,
    "image features": 6.39,
    "2D descriptors": 2.99,
    "correspondence field": 6.21,
    "pose optimisation": 6.23,
    "rectification": 1.48,
    "total, K cycles x N iterations": 238.0,
}
PER_CYCLE = ("rendering", "3D feature rendering", "image features", "2D descriptors")
PER_ITERATION = ("correspondence field", "pose optimisation", "rectification")


@torch.inference_mode()
def measure(config: str, batch_size: int, device: str, patch_size: int, repeats: int, overrides: list[str]) -> dict:
    """Seconds per call of each module, and of the whole loop."""
    torch.manual_seed(0)
    loop = build_loop(config, overrides).to(device).eval()
    field = loop.field
    batch, registry, renderer = synthetic_batch(batch_size, patch_size, device)
    objects = registry.batch(batch["obj_index"]).to(device)
    image, K = batch["image"], batch["K"]
    T_ref = Pose.from_4x4(batch["T_init"])
    patch_camera = Camera.from_K(K, (patch_size, patch_size))
    S = loop.crop_size
    t = {}

    t["3D context (once per object)"] = time_call(lambda: field.encode_objects(objects), device, repeats)
    features = field.encode_objects(objects)
    view, _ = loop.reference_view(image, patch_camera, T_ref, objects, renderer)
    t["rendering"] = time_call(lambda: renderer.render(list(objects.models), T_ref.matrix(), view.camera.K, (S, S)),
                               device, repeats)
    cycle = field.begin(view, objects, features)
    T_m = T_ref.matrix()

    def feature_rendering():
        render_features(features.context, objects.points, cycle.X_c, cycle.valid_c, T_m)
        if features.descriptors is not None:
            render_features(features.descriptors, objects.points, view.solver_points, view.solver_mask, T_m)

    t["3D feature rendering"] = time_call(feature_rendering, device, repeats)

    def image_features():
        with field.amp(view.image):
            fmaps = field.image_encoder(torch.cat([view.render_rgb, view.image])).to(image.dtype)
        from rnnpose.models.correlation import CorrelationPyramid

        CorrelationPyramid(*fmaps.chunk(2), num_levels=field.corr_levels, radius=field.corr_radius)

    t["image features"] = time_call(image_features, device, repeats)

    def descriptors_2d():
        with field.amp(view.image):
            field.descriptor_2d(view.image)

    t["2D descriptors"] = time_call(descriptors_2d, device, repeats) if field.descriptor_2d is not None else None
    T_delta = Pose.identity((batch_size,), dtype=image.dtype, device=image.device)
    first = cycle(T_delta)  # the first iteration: no rectification before it

    def correspondence():
        cycle.first = True  # time the GRU step alone; rectification is timed below
        cycle(T_delta)

    t["correspondence field"] = time_call(correspondence, device, repeats)
    t["pose optimisation"] = time_call(lambda: loop.solve(view, first, T_delta), device, repeats)

    def rectification():
        proj, _ = view.camera.project(T_delta.transform(cycle.X_c.flatten(1, 2)))
        rectified = (proj.unflatten(1, cycle.X_c.shape[1:3]) - cycle.grid_c) / 8
        torch.where(cycle.valid_c[:, None], rectified.permute(0, 3, 1, 2), cycle.flow8)

    t["rectification"] = time_call(rectification, device, repeats)
    t["total, K cycles x N iterations"] = time_call(
        lambda: loop(image, K, T_ref, objects, renderer, features=features), device, max(1, repeats // 2))
    return {"config": config, "overrides": overrides, "batch": batch_size, "device": device_name(device),
            "crop": S, "cycles": loop.cycles_and_iterations[0], "iterations": loop.cycles_and_iterations[1], "seconds": t}


def run(args) -> list[dict]:
    records = []
    for batch_size in args.batches:
        r = measure(args.config[0], batch_size, args.device, args.patch_size, args.repeats, args.overrides)
        records.append(r)
        K, N = r["cycles"], r["iterations"]
        rows = []
        for name, seconds in r["seconds"].items():
            ms = None if seconds is None else 1000 * seconds
            emit("modules", {"config": r["config"], "overrides": r["overrides"], "device": r["device"],
                             "batch": batch_size, "module": name, "ms_per_call": ms,
                             "ms_per_sample": None if ms is None else ms / batch_size,
                             "paper_v100_ms_per_object": PAPER_V100_MS.get(name)})
            rows.append([name, ms, None if ms is None else ms / batch_size, PAPER_V100_MS.get(name)])
        summed = sum(K * (r["seconds"][m] or 0) for m in PER_CYCLE) + sum(K * N * r["seconds"][m] for m in PER_ITERATION)
        rows.append([f"sum of the modules for {K} x {N}", 1000 * summed, 1000 * summed / batch_size, None])
        print_table(f"modules of {r['config']} (crop {r['crop']}, {K} cycles x {N} iterations), batch {batch_size}, "
                    f"{r['device']}, inference", ["module", "ms per call", "ms per sample", "paper V100 ms"], rows)
    return records
