"""python -m rnnpose.bench {modules,train,data,solver} [options] [-- Hydra model overrides]

    python -m rnnpose.bench modules --config rnnpose            the paper's per-module runtime table
    python -m rnnpose.bench train --config rnnpose_small --batch 8
    python -m rnnpose.bench train --config rnnpose_small --batch 4 --patch-size 128 --object duck -- model.crop_size=96
    python -m rnnpose.bench data --workers 0 1 2
    python -m rnnpose.bench solver --batches 1 16 --points 1024 16384 57600
"""

from __future__ import annotations

import argparse
import os
import sys

import rnnpose.runtime  # noqa: F401  (before torch: chooses OpenMP's wait policy)

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    overrides = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(prog="python -m rnnpose.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="bench", required=True)
    default_device = "cuda" if _cuda() else "cpu"
    from rnnpose.geometry.crops import PATCH_SIZE

    def common(p, configs=True):
        p.add_argument("--device", default=default_device)
        p.add_argument("--threads", type=int, default=2, help="torch threads on the CPU")
        p.add_argument("--repeats", type=int, default=3)
        if configs:
            p.add_argument("--config", nargs="+", default=["rnnpose_small"], help="conf/model/<config>.yaml")
            p.add_argument("--patch-size", type=int, default=PATCH_SIZE)

    p = sub.add_parser("modules", help="per-module runtime table (inference)")
    common(p)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 16])
    p = sub.add_parser("train", help="training step time and peak memory per sample")
    common(p)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--object", default=None, help="every sample shows this built-in object (the main job: duck)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p = sub.add_parser("data", help="synthetic samples per second")
    common(p, configs=False)
    p.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--samples", type=int, default=48)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--patch-size", type=int, default=PATCH_SIZE)
    p.add_argument("--objects", default="builtin", help="builtin, or a BOP models folder")
    p = sub.add_parser("solver", help="LM solve time against batch size and points")
    common(p, configs=False)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 16])
    p.add_argument("--points", type=int, nargs="+", default=[1024, 4096, 16384, 57600])
    p.add_argument("--steps", type=int, default=2)
    args = parser.parse_args(argv)
    args.overrides = overrides

    import torch

    torch.set_num_threads(args.threads)
    if args.bench == "modules":
        from .modules import run
    elif args.bench == "train":
        from .train import child, run

        if args.child:
            return child(args)
    elif args.bench == "data":
        from .data import run
    else:
        from .solver import run
    run(args)


def _cuda() -> bool:
    import torch

    return torch.cuda.is_available()


if __name__ == "__main__":
    main()
