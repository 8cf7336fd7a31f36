"""`python -m rnnpose.bench data`: synthetic training samples per second with 0, 1, 2 workers.

Each setting draws `--samples` training samples (after a warm-up batch that starts the workers
and uploads the meshes) from the synthetic DataModule of the built-in objects (or a BOP models
folder), as training does.
"""

from __future__ import annotations

import time

import torch

from .common import emit, print_table


def run(args) -> list[dict]:
    from rnnpose.data_modules.synthetic_datamodule import SyntheticDataModule
    from rnnpose.objects import builtin_objects, load_bop_models

    objects = builtin_objects() if args.objects == "builtin" else load_bop_models(args.objects)
    records = []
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
        record = {"workers": workers, "patch_size": args.patch_size, "samples": count, "objects": args.objects,
                  "samples_per_s": round(count / seconds, 2), "ms_per_sample": round(1000 * seconds / count, 1),
                  "threads": torch.get_num_threads()}
        records.append(record)
        emit("data", record)
    print_table(f"synthetic samples ({args.objects} objects, patch {args.patch_size})",
                ["workers", "samples/s", "ms per sample"],
                [[r["workers"], r["samples_per_s"], r["ms_per_sample"]] for r in records])
    return records
