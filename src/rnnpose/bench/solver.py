"""`python -m rnnpose.bench solver`: one weighted LM solve (the loop's 2 steps) against batch size
and number of points, on exact fields of random poses (float64 normal equations)."""

from __future__ import annotations

import torch

from rnnpose.geometry import Camera, Pose
from rnnpose.solver.lm import solve

from .common import emit, print_table, time_call


def problem(batch: int, points: int, device: str):
    g = torch.Generator().manual_seed(0)
    X = torch.rand(batch, points, 3, generator=g) * 0.2 - 0.1
    X[..., 2] += 1.0
    K = torch.tensor([[600.0, 0, 120], [0, 600.0, 120], [0, 0, 1]]).expand(batch, 3, 3)
    camera = Camera.from_K(K, (240, 240))
    T_true = Pose.exp(torch.randn(batch, 6, generator=g) * 0.02)
    target, _ = camera.project(T_true.transform(X))
    return target.to(device), X.to(device), torch.ones(batch, points, device=device), camera.to(device)


@torch.inference_mode()
def run(args) -> list[dict]:
    records, rows = [], []
    for batch in args.batches:
        for points in args.points:
            target, X, w, camera = problem(batch, points, args.device)
            seconds = time_call(lambda: solve(target, X, w, camera, num_steps=args.steps, damping=100.0), args.device,
                                args.repeats)
            record = {"device": args.device, "batch": batch, "points": points, "steps": args.steps,
                      "ms_per_solve": 1000 * seconds, "ms_per_sample": 1000 * seconds / batch,
                      "threads": torch.get_num_threads()}
            records.append(record)
            emit("solver", record)
            rows.append([batch, points, record["ms_per_solve"], record["ms_per_sample"]])
    print_table(f"LM solve ({args.steps} steps, float64 normal equations), {args.device}",
                ["batch", "points", "ms per solve", "ms per sample"], rows)
    return records
