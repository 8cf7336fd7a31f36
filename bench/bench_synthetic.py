"""Throughput of the synthetic DataModule: samples per second with 0, 1 and 2 DataLoader workers.

    python bench/bench_synthetic.py [--patch-size 320] [--workers 0 1 2] [--samples 48] [--objects builtin|BOP_DIR]

Each setting draws `--samples` training samples (after a warm-up batch that starts the workers
and uploads the meshes) and prints one JSON line: samples/s, ms per sample and the settings.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from rnnpose.data_modules.synthetic_datamodule import SyntheticDataModule
from rnnpose.objects import builtin_objects, load_bop_models


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--patch-size", type=int, default=320)
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--samples", type=int, default=48)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--objects", default="builtin")
    args = parser.parse_args()
    objects = builtin_objects() if args.objects == "builtin" else load_bop_models(args.objects)
    for workers in args.workers:
        data = SyntheticDataModule(objects, train_size=args.samples + args.batch, batch_size=args.batch,
                                   num_workers=workers, patch_size=args.patch_size)
        torch.manual_seed(0)
        loader = iter(data.train_dataloader())
        next(loader)  # warm-up: worker start, mesh upload
        start, count = time.perf_counter(), 0
        for batch in loader:
            count += batch["image"].shape[0]
        seconds = time.perf_counter() - start
        print(json.dumps({"workers": workers, "patch_size": args.patch_size, "samples": count,
                          "samples_per_s": round(count / seconds, 2), "ms_per_sample": round(1000 * seconds / count, 1),
                          "objects": args.objects, "torch_threads": torch.get_num_threads()}), flush=True)


if __name__ == "__main__":
    main()
