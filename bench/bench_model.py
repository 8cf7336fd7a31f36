"""Forward + backward time and peak memory per sample of the RNNPose configs.

    python bench/bench_model.py [--configs rnnpose rnnpose_small] [--batch 8] [--repeats 2] [--device cpu]

Each configuration runs in its own process (so peak memory is its own): one warm-up step, then
`--repeats` timed steps of forward, loss and backward on a batch of synthetic samples. Prints
one JSON line per configuration: seconds per step and per sample, split into forward / loss /
backward, and the peak memory of the step (CPU: growth of the peak resident set size over the
state before the first step, which includes the model and the batch; CUDA:
torch.cuda.max_memory_allocated).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def _current_rss_mib() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def run_one(config: str, batch_size: int, repeats: int, device: str, patch_size: int) -> dict:
    import torch
    from hydra import compose, initialize_config_module
    from hydra.utils import instantiate

    import rnnpose.conf  # noqa: F401
    from rnnpose.data_modules.synthetic import SyntheticPoseDataset
    from rnnpose.geometry import Pose
    from rnnpose.losses import RNNPoseLoss
    from rnnpose.objects import builtin_objects
    from rnnpose.render.pyrender_backend import PyrenderRenderer

    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        model = instantiate(compose(config_name=None, overrides=[f"+model={config}"]).model).to(device)
    objects = builtin_objects()
    renderer = PyrenderRenderer()
    dataset = SyntheticPoseDataset(objects, renderer, length=batch_size, split="val", patch_size=patch_size)
    batch = {k: v.to(device) for k, v in torch.utils.data.default_collate([dataset[i] for i in range(batch_size)]).items()}
    objs = [objects[int(i)] for i in batch["obj_index"]]
    points = torch.stack([o.points for o in objs]).to(device)
    diameter = torch.tensor([o.diameter for o in objs], device=device)
    symmetric = torch.tensor([o.symmetric for o in objs], device=device)
    T_gt = Pose.from_4x4(batch["T_gt"])
    criterion = RNNPoseLoss()
    cuda = device.startswith("cuda")

    def sync():
        if cuda:
            torch.cuda.synchronize()

    def step() -> tuple[float, float, float]:
        t0 = time.perf_counter()
        out = model(batch["image"], batch["K"], batch["T_init"], objs, renderer)
        sync()
        t1 = time.perf_counter()
        total, _ = criterion(out, T_gt, points, diameter, symmetric, batch["K"], batch["depth_gt"], batch["mask_gt"])
        sync()
        t2 = time.perf_counter()
        total.mean().backward()
        sync()
        t3 = time.perf_counter()
        model.zero_grad(set_to_none=True)
        return t1 - t0, t2 - t1, t3 - t2

    rss_before = _current_rss_mib()
    step()  # warm-up: mesh uploads, allocator
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    times = [step() for _ in range(repeats)]
    fwd, loss, bwd = (min(t[i] for t in times) for i in range(3))
    peak = (torch.cuda.max_memory_allocated() / 2**20 if cuda
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - rss_before)  # Linux: KiB
    return {
        "config": config, "device": device, "batch": batch_size, "crop": model.crop_size,
        "cycles_x_iterations": f"{model.num_cycles}x{model.num_iterations}",
        "params_M": round(sum(p.numel() for p in model.parameters()) / 1e6, 2),
        "threads": torch.get_num_threads(),
        "step_s": round(fwd + loss + bwd, 3), "forward_s": round(fwd, 3), "loss_s": round(loss, 3),
        "backward_s": round(bwd, 3), "per_sample_s": round((fwd + loss + bwd) / batch_size, 3),
        "peak_mem_MiB": round(peak, 1), "peak_mem_per_sample_MiB": round(peak / batch_size, 1),
        "peak_kind": "cuda_max_allocated" if cuda else "cpu_maxrss_growth",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", nargs="+", default=["rnnpose", "rnnpose_small"])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--patch-size", type=int, default=320)
    parser.add_argument("--_child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args._child:
        print(json.dumps(run_one(args._child, args.batch, args.repeats, args.device, args.patch_size)), flush=True)
        return
    for config in args.configs:
        cmd = [sys.executable, __file__, "--_child", config, "--batch", str(args.batch), "--repeats",
               str(args.repeats), "--device", args.device, "--patch-size", str(args.patch_size)]
        subprocess.run(cmd, check=True)


if __name__ == "__main__":
    main()
