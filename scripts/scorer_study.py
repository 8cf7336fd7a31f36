"""How well a pose scorer ranks poses: on synthetic renders (where the margin is chosen) and on the
real LM-O frames, and the picture of what it sees.

    python scripts/scorer_study.py synthetic [--samples 200] [--seed 11]
    python scripts/scorer_study.py lmo [--sample DIR] [--csv init_poses/coarse_lmo-test.csv] [--ckpt CKPT]
    python scripts/scorer_study.py view docs/scorer_view.png [--sample DIR]
    python scripts/scorer_study.py truth docs/lmo_truth_vs_coarse.png [--instances 49,12]

`synthetic`: renders of the LM-O models (random lights, blur, sensor noise, procedural
backgrounds, occluders) at the real frames' pose errors (about 5 deg, 17 mm in depth); the true
pose against a disturbed one, and a disturbed pose against another (real-like, DeepIM's training
noise, a third of the real-like noise): how often the more accurate one scores higher, and how
often a candidate that is worse by more than 0.05 d (or better by more) clears each margin.
`lmo`: the 20 real frames; the initial pose against the classical and the oracle refiner's, the
rate at which the scorer prefers the more accurate one and keeps the oracle's, and the scorer's
time per instance beside the refinement's. `view`: one accepted and one rejected classical
refinement on the real frames: the image's edges and the contour at both poses. `truth`: frames
where the photograph itself disagrees with the ground truth: the silhouettes at the coarse and the
true pose on the full frame, magnified.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from rnnpose.geometry import Pose
from rnnpose.geometry.perturb import DEEPIM_TRAIN, PoseNoise, perturb_pose
from rnnpose.metrics import pose_errors
from rnnpose.objects import BopFolder
from rnnpose.scoring import EdgeScorer

REAL_LIKE = PoseNoise(3.2, (0.005, 0.005, 0.025), None)  # median 5 deg, 17 mm in depth
MARGINS = np.round(np.arange(0.0, 0.155, 0.01), 2)
HARM = 0.05  # a candidate worse (better) than the initial pose by more than this many diameters


def default_sample() -> Path:
    return Path(__file__).resolve().parents[1].parent / "shared" / "data" / "lmo_sample"


def lmo_objects(sample: Path):
    return BopFolder(sample).objects(num_points=2048)


def errors_in_diameters(objects, obj_index, T, T_gt) -> np.ndarray:
    batch = objects.batch(torch.as_tensor(obj_index))
    add_s = pose_errors(batch, torch.as_tensor(T).double(), torch.as_tensor(T_gt).double())["add_s"]
    return (add_s / batch.diameters.double()).numpy()


def synthetic(args) -> None:
    from rnnpose.data_modules.augment import PhotometricAugmentation
    from rnnpose.data_modules.synthetic import SampleSettings, SyntheticPoseDataset
    from rnnpose.render.base import Lighting
    from rnnpose.render.pyrender_backend import PyrenderRenderer

    objects = lmo_objects(args.sample)
    light = Lighting(ambient=(0.3, 0.7), camera_light=(0.6, 1.8), num_directional=2,
                     directional_intensity=(0.2, 1.5))
    blur_and_noise = PhotometricAugmentation(blur_prob=1.0, blur_sigma=(0.5, 2.0), noise_prob=0.5)
    data = SyntheticPoseDataset(objects, PyrenderRenderer(lighting=light), args.samples, split="test",
                                settings=SampleSettings(seed=args.seed, patch_size=256, distance=(0.7, 1.1)),
                                noise=REAL_LIKE, augmentation=blur_and_noise)
    scorer = EdgeScorer()
    names = ("true", "initial", "real-like", "DeepIM", "small")
    scores, errors = np.zeros((args.samples, 5)), np.zeros((args.samples, 5))
    for i in range(args.samples):
        sample = data[i]
        generator = torch.Generator().manual_seed(args.seed * 7777 + i)
        T_gt = Pose.from_4x4(sample["T_gt"].double())
        candidates = [perturb_pose(T_gt, noise, generator).matrix()
                      for noise in (REAL_LIKE, DEEPIM_TRAIN, REAL_LIKE.scaled(0.3))]
        poses = torch.stack([T_gt.matrix(), sample["T_init"].double(), *candidates])
        obj = int(sample["obj_index"])
        scores[i] = scorer.score_poses(sample["image"], sample["K"], objects[obj], poses)
        errors[i] = errors_in_diameters(objects, [obj] * 5, poses, T_gt.matrix().expand(5, 4, 4))
    print(f"{args.samples} synthetic samples of the LM-O models (seed {args.seed})")
    for j in (1, 3):
        margin = scores[:, 0] - scores[:, j]
        print(f"true pose above the {names[j]} pose: {100 * np.mean(margin > 0):.1f} %; score margin "
              f"5/25/50 % quantiles {np.quantile(margin, [0.05, 0.25, 0.5]).round(3).tolist()}")
    gain = np.concatenate([scores[:, j] - scores[:, 1] for j in (2, 3, 4)])
    worse_by = np.concatenate([errors[:, j] - errors[:, 1] for j in (2, 3, 4)])
    for j in (2, 3, 4):
        better = errors[:, j] < errors[:, 1]
        right = np.mean((scores[:, j] > scores[:, 1]) == better)
        print(f"initial against a {names[j]} candidate: the more accurate scores higher in {100 * right:.1f} %")
    print("margin:                           " + " ".join(f"{m:5.2f}" for m in MARGINS))
    for label, pick in ((f"harmful (worse > {HARM} d) accepted", worse_by > HARM),
                        (f"helpful (better > {HARM} d) accepted", worse_by < -HARM)):
        rates = [100 * np.mean(gain[pick] > m) for m in MARGINS]
        print(f"{label:33s} " + " ".join(f"{r:5.1f}" for r in rates) + f"   (of {pick.sum()})")


def lmo(args) -> None:
    from rnnpose.data_modules.bop import BopDataModule
    from rnnpose.refiner import Refiner

    scorer = EdgeScorer()
    refiners = {"classical": Refiner.classical(), "oracle": Refiner.oracle()}
    if args.ckpt:
        refiners["learned"] = Refiner.from_checkpoint(args.ckpt)
    # Each refiner sees the patches it works on (a checkpoint's own patch settings), in the same order.
    datas = {name: BopDataModule(root=str(args.sample), init_poses=args.csv, patch_size=refiner.patch_size,
                                 patch_padding=refiner.patch_padding) for name, refiner in refiners.items()}
    for name, refiner in refiners.items():
        datas[name].setup("test")
        refiner.use_objects(datas[name].objects)
    data = datas["classical"]
    rows = {name: [] for name in refiners}
    seconds = {name: 0.0 for name in (*refiners, "scorer")}
    count = 0
    loaders = {name: iter(d.test_dataloader()) for name, d in datas.items()}
    for _ in range(len(data.test_dataloader())):
        batches = {name: next(loader) for name, loader in loaders.items()}
        keep = batches["classical"]["has_init"].bool()
        for name, refiner in refiners.items():
            batch = batches[name]
            start = time.perf_counter()
            out = refiner.refine_patches(batch["image"], batch["K"], batch["T_init"], batch["obj_index"],
                                         T_gt=batch["T_gt"] if name == "oracle" else None)
            seconds[name] += time.perf_counter() - start
            for b in keep.nonzero()[:, 0].tolist():
                obj = int(batch["obj_index"][b])
                poses = torch.stack([batch["T_init"][b], out.T_m2c[b]]).double()
                start = time.perf_counter()
                s = scorer.score_poses(batch["image"][b], batch["K"][b], data.objects[obj], poses)
                seconds["scorer"] += time.perf_counter() - start
                e = errors_in_diameters(data.objects, [obj] * 2, poses, batch["T_gt"][b].double().expand(2, 4, 4))
                rows[name].append((s[1] - s[0], e[0], e[1], bool(out.failed[b])))
        count += int(keep.sum())
    print(f"{count} instances with an initial pose ({args.csv}); scorer margin {scorer.margin}")
    for name, values in rows.items():
        gain, e_init, e_ref, failed = (np.array(v) for v in zip(*values))
        prefers = np.mean((gain > 0) == (e_ref < e_init))
        correct = e_ref < 0.1
        keep = gain > scorer.margin
        print(f"{name}: prefers the more accurate pose in {100 * prefers:.1f} %; accepts {100 * np.mean(keep):.1f} %; "
              f"keeps {100 * np.mean(keep[correct]):.1f} % of the {correct.sum()} refined poses correct at 0.1 d "
              f"({failed.sum()} failed)")
    print(f"seconds per instance (CPU): scorer {seconds['scorer'] / (2 * count):.3f} (two poses: "
          f"{seconds['scorer'] / count:.3f}), " + ", ".join(f"{n} {seconds[n] / count:.3f}" for n in refiners))


def view(args) -> None:
    from rnnpose.data_modules.bop import BopDataModule
    from rnnpose.evaluation import write_image
    from rnnpose.refiner import Refiner
    from rnnpose.scoring.picture import draw_view

    data = BopDataModule(root=str(args.sample), init_poses=args.csv, batch_size=1)
    data.setup("test")
    scorer = EdgeScorer()
    refiner = Refiner.classical(scorer=scorer)
    refiner.use_objects(data.objects)
    wanted, panels = {True: args.accepted, False: args.rejected}, {}
    for index, batch in enumerate(data.test_dataloader()):
        if index not in wanted.values() or not bool(batch["has_init"][0]):
            continue
        out = refiner.refine_patches(batch["image"], batch["K"], batch["T_init"], batch["obj_index"])
        refined = out.trajectory[0, -1] if not bool(out.failed[0]) else out.T_m2c[0]
        obj = int(batch["obj_index"][0])
        poses = torch.stack([batch["T_init"][0], refined.cpu()]).double()
        e = errors_in_diameters(data.objects, [obj] * 2, poses, batch["T_gt"][0].double().expand(2, 4, 4))
        decision = "accepted" if bool(out.accepted[0]) else "rejected: initial pose kept"
        title = (f"{data.objects[obj].name}, image {int(batch['im_id'][0])}: {decision} "
                 f"(margin {scorer.margin}); ADD(-S) init {e[0]:.3f} d, refined {e[1]:.3f} d")
        v = scorer.view(batch["image"][0], batch["K"][0], data.objects[obj], poses)
        panels[bool(out.accepted[0])] = draw_view(v, ["initial (white)", "classical (red)"], title)
    if set(panels) != {True, False}:
        raise SystemExit(f"instances {args.accepted} / {args.rejected} are not one accepted and one rejected: "
                         f"got {sorted(panels)}; choose others with --accepted / --rejected")
    width = max(p.shape[1] for p in panels.values())
    stacked = np.concatenate([np.pad(panels[k], ((0, 8), (0, width - panels[k].shape[1]), (0, 0)))
                              for k in (True, False)], 0)
    print("wrote", write_image(args.output, stacked))


def truth(args) -> None:
    import cv2

    from rnnpose.evaluation import write_image
    from rnnpose.objects import read_bop_results
    from rnnpose.objects.bop import bop_object_name
    from rnnpose.render.pyrender_backend import PyrenderRenderer

    folder = BopFolder(args.sample)
    objects = folder.objects(num_points=2048)
    rows = read_bop_results(folder.file(args.csv)).estimates
    renderer, tiles = PyrenderRenderer(), []
    for index in (int(i) for i in args.instances.split(",")):
        row = rows[index]
        obj = objects.get(bop_object_name(row.obj_id))
        T_gt = next(g.T_m2c for g in folder.ground_truth(row.scene_id)[row.im_id] if g.obj_id == row.obj_id)
        frame = folder.read_rgb(row.scene_id, row.im_id).copy()
        K = torch.from_numpy(folder.camera(row.scene_id, row.im_id)).double()
        render = renderer.render([obj, obj], torch.from_numpy(np.stack([row.T_m2c, T_gt])).double(),
                                 K.expand(2, 3, 3), frame.shape[:2])
        for mask, colour in zip(render.mask.numpy(), ((255, 255, 255), (40, 110, 255))):
            outline, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(frame, outline, -1, colour, 1)
        ys, xs = np.nonzero(render.mask.numpy().any(0))
        crop = frame[max(ys.min() - 12, 0):ys.max() + 12, max(xs.min() - 12, 0):xs.max() + 12]
        crop = cv2.resize(crop, None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST)
        cv2.putText(crop, f"{obj.name}, image {row.im_id}: coarse white, truth blue", (6, 18),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 0), 1, cv2.LINE_AA)
        tiles.append(crop)
    height = max(t.shape[0] for t in tiles)
    picture = np.concatenate([np.pad(t, ((0, height - t.shape[0]), (0, 8), (0, 0))) for t in tiles], 1)
    print("wrote", write_image(args.output, picture))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("synthetic", "lmo", "view", "truth"):
        p = sub.add_parser(name)
        p.add_argument("--sample", type=Path, default=default_sample())
        p.add_argument("--csv", default="init_poses/coarse_lmo-test.csv")
    sub.choices["lmo"].add_argument("--ckpt", help="a learned refiner's checkpoint to rank beside them")
    sub.choices["synthetic"].add_argument("--samples", type=int, default=200)
    sub.choices["synthetic"].add_argument("--seed", type=int, default=11)
    sub.choices["view"].add_argument("output", type=Path)
    sub.choices["truth"].add_argument("output", type=Path)
    sub.choices["truth"].add_argument("--instances", default="0,1", help="row indices of the CSV's valid rows")
    sub.choices["view"].add_argument("--accepted", type=int, default=0, help="dataset index of an accepted instance")
    sub.choices["view"].add_argument("--rejected", type=int, default=1, help="dataset index of a rejected instance")
    args = parser.parse_args()
    torch.set_num_threads(1)
    {"synthetic": synthetic, "lmo": lmo, "view": view, "truth": truth}[args.command](args)


if __name__ == "__main__":
    main()
