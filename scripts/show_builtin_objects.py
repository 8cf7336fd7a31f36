"""Render the built-in objects from a few viewpoints into one PNG contact sheet.

    PYOPENGL_PLATFORM=egl python scripts/show_builtin_objects.py builtin_objects.png [--size 256]

Rows are objects, columns viewpoints. Uses pyrender directly with the project's camera
convention: OpenCV intrinsics, camera node pose diag(1, -1, -1, 1), object pose T_m2c as the
mesh node pose.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np  # noqa: E402
import pyrender  # noqa: E402
from PIL import Image, ImageDraw, ImageFont  # noqa: E402

from rnnpose.objects.builtin import BUILTIN_OBJECTS, builtin_mesh  # noqa: E402
from rnnpose.objects.model import compute_diameter  # noqa: E402
from rnnpose.objects.symmetry import rotation_about_axis  # noqa: E402

# (spin about the object's z, then tilt about the camera's x): 120 deg tilt looks down at 30 deg
VIEWS = [((0, 0, 1), 30, 120), ((0, 0, 1), 200, 105), ((0, 0, 1), 110, 150), ((0, 0, 1), -60, 60)]
OPENCV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def view_pose(view, distance: float) -> np.ndarray:
    """T_m2c: spin, tilt, then the object `distance` metres in front of the camera."""
    axis, spin, tilt = view
    T = rotation_about_axis(np.deg2rad(tilt), (1, 0, 0)) @ rotation_about_axis(np.deg2rad(spin), axis)
    T[2, 3] = distance
    return T


def render_object(name: str, size: int, renderer: pyrender.OffscreenRenderer) -> list[np.ndarray]:
    mesh = builtin_mesh(name)
    focal = 1.2 * size
    distance = 1.25 * focal * compute_diameter(mesh.vertices) / size
    camera = pyrender.IntrinsicsCamera(focal, focal, (size - 1) / 2, (size - 1) / 2, znear=0.01, zfar=10.0)
    images = []
    for view in VIEWS:
        scene = pyrender.Scene(bg_color=[0.93, 0.93, 0.96, 1.0], ambient_light=[0.35, 0.35, 0.35])
        scene.add(pyrender.Mesh.from_trimesh(mesh), pose=view_pose(view, distance))
        scene.add(camera, pose=OPENCV_TO_GL)
        light = OPENCV_TO_GL @ rotation_about_axis(np.deg2rad(-25), (1, 1, 0))
        scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=3.5), pose=light)
        rgb, _ = renderer.render(scene)
        images.append(rgb)
    return images


def contact_sheet(size: int) -> Image.Image:
    renderer = pyrender.OffscreenRenderer(size, size)
    try:
        rows = [(name, render_object(name, size, renderer)) for name in BUILTIN_OBJECTS]
    finally:
        renderer.delete()
    label_w = 120
    sheet = Image.new("RGB", (label_w + size * len(VIEWS), size * len(rows)), "white")
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=20)
    for r, (name, images) in enumerate(rows):
        spec = BUILTIN_OBJECTS[name]
        tag = "discrete sym." if spec.discrete else "continuous sym." if spec.continuous_axes else "asymmetric"
        draw.text((8, r * size + size // 2 - 20), name, fill="black", font=font)
        draw.text((8, r * size + size // 2 + 4), tag, fill=(90, 90, 90), font=ImageFont.load_default(size=13))
        for c, img in enumerate(images):
            sheet.paste(Image.fromarray(img), (label_w + c * size, r * size))
    return sheet


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("output", type=Path, help="PNG file to write")
    parser.add_argument("--size", type=int, default=256, help="pixels per view")
    args = parser.parse_args()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    contact_sheet(args.size).save(args.output)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
