"""Overfit a small RNNPose on one batch of synthetic samples: a check that the whole network trains.

    python scripts/overfit_batch.py [--steps 300] [--batch 4] [--lr 5e-4] [model overrides ...]

Adam with cosine annealing and gradient clipping at 10, as in training.

Prints the total loss and each sample's ADD(-S) error in units of the object diameter every
`--every` steps, and the relative loss drop and final errors at the end.
"""

from __future__ import annotations

import argparse
import time

import torch
from hydra import compose, initialize_config_module
from hydra.utils import instantiate

import rnnpose.conf  # noqa: F401  (config resolvers)
from rnnpose.data_modules.synthetic import SampleSettings, SyntheticPoseDataset
from rnnpose.geometry import Pose
from rnnpose.geometry.perturb import DEEPIM_TRAIN
from rnnpose.losses import RNNPoseLoss
from rnnpose.metrics import pose_errors
from rnnpose.objects import builtin_objects
from rnnpose.render.pyrender_backend import PyrenderRenderer


def relative_errors(T_pred: torch.Tensor, batch: dict, objects) -> list[float]:
    """ADD(-S) of each sample divided by its object's diameter."""
    errors = pose_errors(objects, T_pred, batch["T_gt"])["add_s"] / objects.diameters.double()
    return errors.tolist()


def overfit(steps: int, batch_size: int, lr: float, overrides: list[str], every: int = 25, seed: int = 0,
            patch_size: int = 192, verbose: bool = True) -> dict:
    torch.manual_seed(seed)
    with initialize_config_module("rnnpose.conf", version_base="1.3"):
        model = instantiate(compose(config_name=None, overrides=["+model=rnnpose_small", *overrides]).model)
    objects = builtin_objects(num_points=1024)
    renderer = PyrenderRenderer()
    dataset = SyntheticPoseDataset(objects, renderer, length=batch_size, split="val", noise=DEEPIM_TRAIN,
                                   settings=SampleSettings(patch_size=patch_size, seed=seed))
    batch = torch.utils.data.default_collate([dataset[i] for i in range(batch_size)])
    objs = objects.batch(batch["obj_index"])
    T_gt = Pose.from_4x4(batch["T_gt"])
    criterion = RNNPoseLoss()
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max(steps, 1))
    history = []
    start = time.time()
    for step in range(steps + 1):
        output = model(batch["image"], batch["K"], batch["T_init"], objs, renderer)
        total, terms = criterion(output, objs, T_gt, batch["K"], batch["depth_gt"], batch["mask_gt"])
        loss = total.mean()
        errors = relative_errors(output.T_final.matrix().detach(), batch, objs)
        history.append((loss.item(), errors))
        if verbose and step % every == 0:
            parts = " ".join(f"{k}={v.mean().item():.3f}" for k, v in terms.items())
            print(f"step {step:4d}  loss {float(loss):9.3f}  ({parts})  ADD(-S)/d "
                  + " ".join(f"{e:.4f}" for e in errors) + f"  [{time.time() - start:.0f}s]", flush=True)
        if step == steps:
            break
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        optimizer.step()
        schedule.step()
    init_errors = relative_errors(batch["T_init"], batch, objs)
    first, last = history[0][0], history[-1][0]
    result = {"loss_first": first, "loss_last": last, "loss_drop": 1 - last / first,
              "init_errors": init_errors, "final_errors": history[-1][1], "seconds": time.time() - start}
    if verbose:
        print(f"loss {first:.3f} -> {last:.3f} ({100 * result['loss_drop']:.1f}% lower); ADD(-S)/d initial "
              + " ".join(f"{e:.4f}" for e in init_errors) + " -> final "
              + " ".join(f"{e:.4f}" for e in result["final_errors"]) + f"; {result['seconds']:.0f}s")
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--lr", type=float, default=5e-4)
    parser.add_argument("--every", type=int, default=25)
    parser.add_argument("--patch-size", type=int, default=192)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the model, e.g. model.crop_size=96")
    args = parser.parse_args()
    overfit(args.steps, args.batch, args.lr, args.overrides, args.every, patch_size=args.patch_size)


if __name__ == "__main__":
    main()
