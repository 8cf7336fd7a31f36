"""Ground-truth poses for synthetic images: a rotation, a distance and an image position."""

from __future__ import annotations

import enum
import math

import torch
from kornia.geometry.conversions import quaternion_to_rotation_matrix

from rnnpose.geometry import Camera, Pose


class RotationSampling(str, enum.Enum):
    UNIFORM = "uniform"  # uniform on SO(3)
    UPPER_HEMISPHERE = "upper_hemisphere"  # viewpoints with the camera above the model's xy-plane


def uniform_rotation(generator: torch.Generator, dtype=torch.float64) -> torch.Tensor:
    """A rotation uniform on SO(3) (normalised Gaussian quaternion), `3 x 3`."""
    q = torch.randn(4, generator=generator, dtype=torch.float64)
    q = q / q.norm()
    return quaternion_to_rotation_matrix(q[None])[0].to(dtype)  # kornia: (w, x, y, z)


def upper_hemisphere_rotation(generator: torch.Generator, dtype=torch.float64) -> torch.Tensor:
    """`R_m2c` of a camera on the upper hemisphere of the model looking at its origin, `3 x 3`.

    The viewpoint is uniform on the hemisphere `z >= 0` of the model frame and the in-plane
    rotation about the optical axis is uniform.
    """
    v = torch.randn(3, generator=generator, dtype=torch.float64)
    v = v / v.norm()
    v[2] = v[2].abs()  # camera position direction, model frame
    z_cam = -v  # optical axis points from the camera to the model origin
    helper = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    if abs(float(z_cam @ helper)) > 0.9:
        helper = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    x_cam = torch.linalg.cross(helper, z_cam)
    x_cam = x_cam / x_cam.norm()
    y_cam = torch.linalg.cross(z_cam, x_cam)
    R_c2m = torch.stack([x_cam, y_cam, z_cam], dim=1)  # columns: camera axes in the model frame
    angle = float(torch.rand(1, generator=generator, dtype=torch.float64)) * 2 * math.pi
    c, s = math.cos(angle), math.sin(angle)
    R_inplane = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return (R_inplane @ R_c2m.T).to(dtype)


def sample_gt_pose(
    camera: Camera,
    diameter: float,
    generator: torch.Generator,
    distance: tuple[float, float] = (0.5, 1.5),
    rotation: RotationSampling | str = RotationSampling.UNIFORM,
    margin: float = 0.5,
) -> Pose:
    """`T_m2c` with the object fully in view of the (unbatched) `camera`.

    The depth of the model origin is uniform in `distance` (metres); its projection is uniform
    over the image shrunk on each side by `margin` times the projected diameter, so the whole
    object stays in view (the model origin is the bounding-box centre for BOP and built-in models).
    """
    rotation = RotationSampling(rotation)
    sampler = uniform_rotation if rotation is RotationSampling.UNIFORM else upper_hemisphere_rotation
    R = sampler(generator)
    lo, hi = distance
    if not 0 < lo <= hi:
        raise ValueError(f"distance range must satisfy 0 < lo <= hi, got {distance}")
    z = lo + (hi - lo) * float(torch.rand(1, generator=generator, dtype=torch.float64))
    w, h = (float(v) for v in camera.size)
    fx, fy = (float(v) for v in camera.f)
    cx, cy = (float(v) for v in camera.c)
    uv = torch.rand(2, generator=generator, dtype=torch.float64)
    pixel = []
    for u01, extent, f in ((uv[0], w, fx), (uv[1], h, fy)):
        border = min(margin * f * diameter / z, extent / 2)
        pixel.append(border + float(u01) * (extent - 2 * border) - 0.5)
    t = torch.tensor([(pixel[0] - cx) / fx * z, (pixel[1] - cy) / fy * z, z], dtype=torch.float64)
    return Pose.from_Rt(R, t)
