"""The precision budget: how large a field error each crop size tolerates (no training).

    python scripts/precision_budget.py [--heldout-samples 64] [--sets lmo_heldout,lmo_sample] [--out FILE]
    python scripts/precision_budget.py --sets lmo_heldout --heldout-samples 128 --sizes 128/96,256/192 \
        --strides 2 --errors none,radial_noise:0.1,radial_noise:0.25,radial_noise:0.4,radial_noise:1.3

The oracle field plus a known error (`rnnpose.models.noisy_oracle`: per-pixel noise, smooth noise
drawn at 1/8, a pure radial bias, a radial part of random size per instance, a field like the LM-O
recipe's network's), every foreground pixel
weighted the same, through the small network's loop (2 cycles x 3 iterations, 2 LM steps each), at
three patch / crop sizes and solver strides 1 and 2, on `data=lmo_heldout` (synthetic, where the
crop is chosen) and on the 20 real frames of `data=lmo_sample` (reported beside, not used to
choose). Prints one Markdown table per set, ADD(-S)@0.1d (mean over objects), the initial poses
and the exact oracle beside the errors. `--sizes`, `--strides` and `--errors` (`kind:size`, the
kinds of `FieldError`) run a part of the grid.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_module

import rnnpose.conf  # noqa: F401  (registers the config resolvers)
from rnnpose.evaluation import evaluate
from rnnpose.hydra_utils import instantiate_datamodule
from rnnpose.models import RefinementLoop
from rnnpose.models.noisy_oracle import FieldError, NoisyOracleField
from rnnpose.refiner import Refiner
from rnnpose.render.pyrender_backend import PyrenderRenderer

SIZES = [(128, 96), (256, 192), (320, 240)]  # patch / crop: the LM-O recipe's, a larger one, the paper's
STRIDES = [1, 2]
ERRORS = [("none", 0.0), *(("noise", s) for s in (0.25, 0.5, 1.0, 2.0)), ("smooth", 1.0),
          *(("radial", b) for b in (0.1, 0.25, 0.5)), ("like_ours", 0.0)]
LOOP = dict(num_cycles=2, num_iterations=3, lm_steps=2)  # the small network's loop (model=rnnpose_small)


def label(error: str, size: float) -> str:
    return {"none": "exact", "noise": f"noise {size:g} px", "smooth": f"smooth {size:g} px",
            "radial": f"radial {size:g} px", "radial_noise": f"radial noise {size:g} px",
            "radial_noise_alone": f"radial noise {size:g} px alone",
            "like_ours": "0.12 t, r 0.25"}[error]


def _errors(text: str) -> list[tuple[str, float]]:
    """`kind[:size],...` -> [(kind, size)], each kind a `FieldError`'s."""
    errors = []
    for item in text.split(","):
        kind, _, size = item.partition(":")
        if kind not in {e.value for e in FieldError}:
            raise argparse.ArgumentTypeError(f"unknown field error {kind!r} (known: "
                                             f"{', '.join(e.value for e in FieldError)})")
        errors.append((kind, float(size or 0.0)))
    return errors


def _sizes(text: str) -> list[tuple[int, int]]:
    """`patch/crop,...` -> [(patch, crop)]."""
    try:
        return [tuple(int(v) for v in item.split("/", 1)) for item in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"sizes are patch/crop pairs, e.g. 128/96,256/192: got {text!r}") from None


def batches(data: str, patch: int, samples: int | None) -> tuple[list[dict], object]:
    """The test split of `data=<data>` cut at `patch` px, as a list of batches, and its registry."""
    overrides = [f"data={data}", f"data.patch_size={patch}", "data.num_workers=0", "data.batch_size=8"]
    if samples is not None:
        overrides.append(f"data.test_size={samples}")
    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        cfg = compose("evaluate", overrides=overrides)
    datamodule = instantiate_datamodule(cfg.data)
    datamodule.setup("test")
    return list(datamodule.test_dataloader()), datamodule.objects


def add_s(refiner: Refiner, data: list[dict], objects) -> float:
    return evaluate(refiner, data, objects).metrics["mean"]["add_s_0.1d"]


def budget(data: str, samples: int | None, renderer, sizes=SIZES, strides=STRIDES, errors=ERRORS) -> dict:
    """`{(patch, crop, stride, error label): ADD(-S)@0.1d}` and the identity's under `"identity"`."""
    found = {}
    for patch, crop in sizes:
        loaded, objects = batches(data, patch, samples)
        if "identity" not in found:
            found["identity"] = add_s(Refiner.identity(), loaded, objects)
        for stride in strides:
            for error, size in errors:
                start = time.perf_counter()
                loop = RefinementLoop(field=NoisyOracleField(error, size), crop_size=crop, solver_stride=stride, **LOOP)
                found[patch, crop, stride, label(error, size)] = add_s(Refiner(loop, renderer=renderer), loaded,
                                                                       objects)
                print(f"{data} {patch}/{crop} stride {stride} {label(error, size)}: "
                      f"{found[patch, crop, stride, label(error, size)]:.2f} ({time.perf_counter() - start:.0f} s)",
                      flush=True)
    return found


def markdown(data: str, found: dict, samples: int | None, sizes=SIZES, strides=STRIDES, errors=ERRORS) -> str:
    columns = [label(e, s) for e, s in errors]
    count = f"{samples} samples" if samples is not None else "all instances"
    lines = [f"### {data} ({count}; identity {found['identity']:.2f})", "",
             "| patch / crop | stride | " + " | ".join(columns) + " |", "|---|---|" + "---|" * len(columns)]
    for patch, crop in sizes:
        for stride in strides:
            cells = [found[patch, crop, stride, c] for c in columns]
            marked = [f"**{v:.2f}**" if v < found["identity"] else f"{v:.2f}" for v in cells]
            lines.append(f"| {patch} / {crop} | {stride} | " + " | ".join(marked) + " |")
    lines += ["", f"ADD(-S)@0.1d, mean over objects; bold: below the initial poses ({found['identity']:.2f})."]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--heldout-samples", type=int, default=64, help="the first N samples of data=lmo_heldout")
    parser.add_argument("--sets", default="lmo_heldout,lmo_sample")
    parser.add_argument("--out", type=Path, default=None, help="also write the tables to this Markdown file")
    parser.add_argument("--sizes", type=_sizes, default=SIZES, help="patch/crop pairs (default: the three)")
    parser.add_argument("--strides", type=lambda t: [int(v) for v in t.split(",")], default=STRIDES)
    parser.add_argument("--errors", type=_errors, default=ERRORS, help="kind:size,... (default: the table's)")
    args = parser.parse_args()
    grid = dict(sizes=args.sizes, strides=args.strides, errors=args.errors)
    torch.set_grad_enabled(False)
    renderer = PyrenderRenderer()
    tables = []
    for data in args.sets.split(","):
        samples = args.heldout_samples if data == "lmo_heldout" else None
        tables.append(markdown(data, budget(data, samples, renderer, **grid), samples, **grid))
        print(tables[-1], flush=True)
        if args.out is not None:
            args.out.write_text("\n\n".join(tables) + "\n")


if __name__ == "__main__":
    main()
