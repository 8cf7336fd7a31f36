"""Ground-truth poses for synthetic images: a rotation, a distance and an image position."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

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


def rotation_sampler(rotation: RotationSampling | str | TabletopViews):
    """The function `generator -> R_m2c` of a rotation setting."""
    if isinstance(rotation, TabletopViews):
        return rotation
    rotation = RotationSampling(rotation)
    return uniform_rotation if rotation is RotationSampling.UNIFORM else upper_hemisphere_rotation


@dataclass(frozen=True)
class TabletopViews:
    """Viewpoints of an object standing on a table seen from above (the model's z-axis up).

    The camera's elevation above the model's xy-plane is in `elevation_deg` (uniform over that
    band of the viewing sphere, azimuth uniform), and the image of the model's z-axis leans at
    most `roll_deg` from the image's up direction (uniform), as with a camera held above a table.
    """

    elevation_deg: tuple[float, float] = (5.0, 80.0)
    roll_deg: float = 45.0

    def __post_init__(self) -> None:
        lo, hi = (float(v) for v in self.elevation_deg)
        if not (-90 <= lo <= hi <= 90 and 0 <= self.roll_deg <= 180):
            raise ValueError(f"TabletopViews needs -90 <= elevation_deg[0] <= elevation_deg[1] <= 90 and "
                             f"0 <= roll_deg <= 180, got {self}")
        object.__setattr__(self, "elevation_deg", (lo, hi))

    def __call__(self, generator: torch.Generator, dtype=torch.float64) -> torch.Tensor:
        """`R_m2c`, `3 x 3`."""
        u = torch.rand(3, generator=generator, dtype=torch.float64)
        lo, hi = (math.sin(math.radians(e)) for e in self.elevation_deg)
        z = lo + (hi - lo) * float(u[0])  # uniform in sin(elevation): uniform over the band's area
        azimuth = 2 * math.pi * float(u[1])
        ring = math.sqrt(max(0.0, 1 - z * z))
        v = torch.tensor([ring * math.cos(azimuth), ring * math.sin(azimuth), z], dtype=torch.float64)
        z_cam = -v  # the optical axis, model frame: from the camera to the model origin
        down = -torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)  # image down: the model's -z, ...
        down = down - (down @ z_cam) * z_cam  # ... made orthogonal to the optical axis
        if float(down.norm()) < 1e-6:  # straight from above: any image direction is "down"
            down = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64) - z_cam[0] * z_cam
        y_cam = down / down.norm()
        x_cam = torch.linalg.cross(y_cam, z_cam)
        R_c2m = torch.stack([x_cam, y_cam, z_cam], dim=1)  # columns: camera axes in the model frame
        angle = math.radians(self.roll_deg) * (2 * float(u[2]) - 1)
        c, s = math.cos(angle), math.sin(angle)
        R_roll = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
        return (R_roll @ R_c2m.T).to(dtype)


def sample_gt_pose(
    camera: Camera,
    diameter: float,
    generator: torch.Generator,
    distance: tuple[float, float] = (0.5, 1.5),
    rotation: RotationSampling | str | TabletopViews = RotationSampling.UNIFORM,
    margin: float = 0.5,
) -> Pose:
    """`T_m2c` with the object fully in view of the (unbatched) `camera`.

    The depth of the model origin is uniform in `distance` (metres); its projection is uniform
    over the image shrunk on each side by `margin` times the projected diameter, so the whole
    object stays in view (the model origin is the bounding-box centre for BOP and built-in models).
    `rotation` is a `RotationSampling` name or a `TabletopViews`.
    """
    R = rotation_sampler(rotation)(generator)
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
