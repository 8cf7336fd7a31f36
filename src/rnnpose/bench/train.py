"""`python -m rnnpose.bench train`: forward + loss + backward per sample and peak memory.

Each configuration runs in its own process, so that the peak memory is its own: one warm-up step,
then `--repeats` timed steps on a fixed batch of synthetic samples (patch 320 by default). Peak
memory: CUDA `max_memory_allocated`; CPU the growth of the peak resident set over the state before
the first step (model and batch included).
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time

import torch

from .common import build_loop, device_name, emit, print_table, synchronize, synthetic_batch


def _rss_mib() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def measure(config: str, batch_size: int, repeats: int, device: str, patch_size: int, overrides: list[str],
            object_name: str | None = None) -> dict:
    """One configuration's training step figures."""
    from rnnpose.geometry import Pose
    from rnnpose.losses import RNNPoseLoss

    torch.manual_seed(0)
    loop = build_loop(config, overrides).to(device).train()
    batch, registry, renderer = synthetic_batch(batch_size, patch_size, device, object_name=object_name)
    objects = registry.batch(batch["obj_index"]).to(device)
    T_gt = Pose.from_4x4(batch["T_gt"])
    loss = RNNPoseLoss()

    def step() -> tuple[float, float, float]:
        t0 = time.perf_counter()
        out = loop(batch["image"], batch["K"], batch["T_init"], objects, renderer)
        synchronize(device)
        t1 = time.perf_counter()
        total, _ = loss(out, objects, T_gt, batch["K"], batch["depth_gt"], batch["mask_gt"],
                        generator=torch.Generator(device).manual_seed(0))
        synchronize(device)
        t2 = time.perf_counter()
        total.mean().backward()
        synchronize(device)
        t3 = time.perf_counter()
        loop.zero_grad(set_to_none=True)
        return t1 - t0, t2 - t1, t3 - t2

    cuda = torch.device(device).type == "cuda"
    rss_before = _rss_mib()
    step()  # warm-up: mesh uploads, allocator, KPConv neighbourhoods
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    times = [step() for _ in range(repeats)]
    fwd, los, bwd = (min(t[i] for t in times) for i in range(3))
    peak = (torch.cuda.max_memory_allocated() / 2**20 if cuda
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - rss_before)
    return {"config": config, "overrides": overrides, "device": device_name(device), "threads": torch.get_num_threads(),
            "batch": batch_size, "patch": patch_size, "crop": loop.crop_size, "object": object_name,
            "cycles_x_iterations": f"{loop.num_cycles}x{loop.num_iterations}",
            "params_M": round(sum(p.numel() for p in loop.parameters()) / 1e6, 2),
            "step_s": round(fwd + los + bwd, 3), "forward_s": round(fwd, 3), "loss_s": round(los, 3),
            "backward_s": round(bwd, 3), "per_sample_s": round((fwd + los + bwd) / batch_size, 4),
            "peak_mem_MiB": round(peak, 1), "peak_kind": "cuda_max_allocated" if cuda else "cpu_maxrss_growth"}


def run(args) -> list[dict]:
    records = []
    for config in args.config:
        cmd = [sys.executable, "-m", "rnnpose.bench", "train", "--child", "--config", config, "--batch",
               str(args.batch), "--repeats", str(args.repeats), "--device", args.device, "--patch-size",
               str(args.patch_size), "--threads", str(args.threads), *(["--object", args.object] if args.object else []),
               *(["--"] + args.overrides if args.overrides else [])]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        records.append(json.loads(next(line for line in out.splitlines() if line.startswith("{"))))
    for record in records:
        emit("train", record)
    print_table(f"training step (forward + loss + backward), batch {args.batch}, patch {args.patch_size}",
                ["config", "device", "threads", "crop, KxN", "step s", "fwd", "loss", "bwd", "per sample s", "peak MiB"],
                [[r["config"] + (" " + " ".join(r["overrides"]) if r["overrides"] else ""), r["device"], r["threads"],
                  f"{r['crop']}, {r['cycles_x_iterations']}", r["step_s"], r["forward_s"], r["loss_s"], r["backward_s"],
                  r["per_sample_s"], r["peak_mem_MiB"]] for r in records])
    return records


def child(args) -> None:
    print(json.dumps(measure(args.config[0], args.batch, args.repeats, args.device, args.patch_size, args.overrides,
                             args.object)), flush=True)
