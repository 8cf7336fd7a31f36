"""Overlay the LM-O models rendered at their ground-truth poses on the real frames.

    python scripts/overlay_lmo.py overlay.png [--sample DIR] [--frames 6] [--columns 3] [--alpha 0.5]

Each object of a frame is rendered with `PyrenderRenderer` at the frame's size and intrinsics
(scene_camera.json), the renders are composited by depth (so objects occlude each other), blended
over the photo and outlined with one colour per object. If the conventions (OpenCV camera,
pixel centres, mm -> m) hold, the outlines sit on the objects' edges in the photo.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import cv2
import numpy as np
import torch

from rnnpose.objects import BopFolder, bop_object_name, load_bop_models, read_scene_camera, read_scene_gt
from rnnpose.render.pyrender_backend import PyrenderRenderer

SCENE = "000002"
# RGB outline colour per LM-O object id
COLOURS = {1: (255, 80, 80), 5: (80, 255, 80), 6: (80, 160, 255), 8: (255, 230, 60),
           9: (255, 120, 255), 10: (60, 255, 255), 11: (255, 160, 40), 12: (200, 200, 200)}


def default_sample() -> Path:
    env = os.environ.get("RNNPOSE_LMO_SAMPLE")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data" / "lmo_sample"


def overlay_frame(photo: np.ndarray, obj_ids: list[int], masks: np.ndarray, depth: np.ndarray,
                  rgb: np.ndarray, alpha: float) -> np.ndarray:
    """photo: H x W x 3 uint8; masks, depth: O x H x W; rgb: O x H x W x 3 in [0, 1]."""
    nearest = np.where(masks, depth, np.inf).argmin(axis=0)  # H x W: front object per pixel
    any_mask = masks.any(axis=0)
    render = np.take_along_axis(rgb, nearest[None, ..., None], axis=0)[0] * 255
    out = photo.astype(np.float64)
    out[any_mask] = (1 - alpha) * out[any_mask] + alpha * render[any_mask]
    out = out.round().astype(np.uint8)
    for o, obj_id in enumerate(obj_ids):
        visible = (any_mask & (nearest == o)).astype(np.uint8)
        contours, _ = cv2.findContours(visible, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, COLOURS.get(obj_id, (255, 255, 255)), 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("output", type=Path, help="PNG to write")
    parser.add_argument("--sample", type=Path, default=default_sample(), help="LM-O sample folder (BOP)")
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--columns", type=int, default=3)
    parser.add_argument("--alpha", type=float, default=0.5)
    args = parser.parse_args()

    scene_dir = args.sample / "test" / SCENE
    objects = load_bop_models(args.sample / "models", num_points=64)
    gt = read_scene_gt(scene_dir / "scene_gt.json")
    cameras = read_scene_camera(scene_dir / "scene_camera.json")
    image_ids = sorted(gt)
    chosen = [image_ids[i] for i in np.linspace(0, len(image_ids) - 1, args.frames).round().astype(int)]

    renderer = PyrenderRenderer()
    tiles = []
    for im_id in chosen:
        photo = BopFolder(args.sample).read_rgb(int(SCENE), im_id)  # names a missing or unreadable image
        H, W = photo.shape[:2]
        instances = gt[im_id]
        batch = [objects.get(bop_object_name(g.obj_id)) for g in instances]
        T = torch.from_numpy(np.stack([g.T_m2c for g in instances]))
        K = torch.from_numpy(cameras[im_id]).expand(len(instances), 3, 3)
        out = renderer.render(batch, T, K, (H, W))
        tile = overlay_frame(photo, [g.obj_id for g in instances], out.mask.numpy(), out.depth.numpy(),
                             out.rgb.permute(0, 2, 3, 1).numpy(), args.alpha)
        cv2.putText(tile, f"scene {SCENE} image {im_id}", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
        print(f"image {im_id}: {len(instances)} objects, visible {out.visible.tolist()}")

    rows = -(-len(tiles) // args.columns)
    blank = np.zeros_like(tiles[0])
    tiles += [blank] * (rows * args.columns - len(tiles))
    grid = np.concatenate([np.concatenate(tiles[r * args.columns:(r + 1) * args.columns], axis=1)
                           for r in range(rows)], axis=0)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.output), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    print(f"wrote {args.output} ({grid.shape[1]} x {grid.shape[0]})")


if __name__ == "__main__":
    main()
