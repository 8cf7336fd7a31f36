"""Clutter: other objects of the registry standing around the target, composited by depth.

Real test scenes (Occlusion-LINEMOD) show the target on a table among other objects, which
stand beside it, behind it and in front of it. Here each clutter object stands on the target's
support plane (the plane z = lowest point of the target, in its model frame): it is turned
about that plane's normal, its lowest point rests on the plane and its axis stands a random
distance beside the target's, at least the two objects' radii about their z-axes apart, so
that the objects never intersect. Every object is rendered alone at the patch intrinsics and
the renders are merged by a z-buffer, so the target's mask is the part that no nearer object
hides. Clutter is rendered from simplified meshes (`Clutter.max_faces`), which at the patch's
few hundred pixels look the same and render several times faster.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable, Sequence

import torch
import trimesh
from scipy.spatial import cKDTree

from rnnpose.geometry import Camera, Pose
from rnnpose.objects.model import ObjectModel
from rnnpose.render.base import Renderer


@dataclass(frozen=True)
class Clutter:
    """Other registry objects around the target.

    count: range of the number of clutter objects (uniform integers, both ends included).
    reach: largest gap between the clutter's and the target's extents in the support plane, in
        target diameters (0: touching).
    max_coverage: a clutter object that would leave less than `1 - max_coverage` of the target's
        silhouette visible is left out (one by one, in the order drawn).
    tries: draws of a clutter object's place before it is left out (its projection must fall
        into the patch).
    max_faces: clutter meshes with more faces are rendered simplified to this many (quadric
        decimation, the `fast-simplification` package: pip install -e ".[realistic]"); None: as they are.
    """

    count: tuple[int, int] = (2, 5)
    reach: float = 0.8
    max_coverage: float = 0.6
    tries: int = 4
    max_faces: int | None = 4000

    def __post_init__(self) -> None:
        lo, hi = self.count
        if not (0 <= lo <= hi and self.reach >= 0 and 0 <= self.max_coverage <= 1 and self.tries >= 1
                and (self.max_faces is None or self.max_faces >= 100)):
            raise ValueError(f"Clutter needs 0 <= count[0] <= count[1], reach >= 0, 0 <= max_coverage <= 1, "
                             f"tries >= 1 and max_faces >= 100 (or None), got {self}")
        object.__setattr__(self, "count", (int(lo), int(hi)))


@dataclass(frozen=True)
class Layer:
    """A render at the patch: rgb 3 x P x P, depth P x P (metres, 0 where empty)."""

    rgb: torch.Tensor
    depth: torch.Tensor


def simplified(obj: ObjectModel, max_faces: int | None) -> ObjectModel:
    """`obj` with its mesh decimated to `max_faces` faces for rendering (its vertex colours taken
    from the nearest original vertex), or `obj` itself where it has no more faces than that."""
    mesh = obj.mesh
    if max_faces is None or len(mesh.faces) <= max_faces:
        return obj
    try:
        import fast_simplification  # noqa: F401  (trimesh's decimation backend)
    except ImportError as error:
        raise RuntimeError(f"clutter object {obj.name!r} has {len(mesh.faces)} faces: simplifying it to "
                           f"Clutter.max_faces={max_faces} needs fast-simplification (pip install -e \".[realistic]\"), "
                           "or set max_faces=null") from error
    colours = (mesh.visual.to_color() if mesh.visual.kind == "texture" else mesh.visual).vertex_colors
    simple = mesh.simplify_quadric_decimation(face_count=max_faces)
    _, nearest = cKDTree(mesh.vertices).query(simple.vertices)
    simple.visual = trimesh.visual.ColorVisuals(simple, vertex_colors=colours[nearest])
    return dataclasses.replace(obj, name=f"{obj.name}:simplified", mesh=simple)


def _footprint(obj: ObjectModel) -> tuple[float, float]:
    """(radius about the model's z-axis, lowest z) of the object's points."""
    points = obj.points.to(torch.float64)
    return float(points[:, :2].norm(dim=1).max()), float(points[:, 2].min())


def _about_z(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def clutter_poses(clutter: Clutter, target: ObjectModel, others: Sequence[ObjectModel], T_gt: Pose,
                  camera: Camera, generator: torch.Generator) -> list[tuple[int, Pose]]:
    """(index into `others`, `T_m2c`) of each clutter object placed beside the target."""
    if not others:
        return []
    lo, hi = clutter.count
    count = int(torch.randint(lo, hi + 1, (1,), generator=generator))
    radius_t, foot_t = _footprint(target)
    placed: list[tuple[torch.Tensor, float]] = [(torch.zeros(2, dtype=torch.float64), radius_t)]
    poses = []
    width, height = (float(v) for v in camera.size)
    for _ in range(count):
        index = int(torch.randint(len(others), (1,), generator=generator))
        radius, foot = _footprint(others[index])
        for _ in range(clutter.tries):
            angle, yaw, gap = (float(v) for v in torch.rand(3, generator=generator, dtype=torch.float64))
            distance = radius_t + radius + gap * clutter.reach * target.diameter
            xy = distance * torch.tensor([math.cos(2 * math.pi * angle), math.sin(2 * math.pi * angle)],
                                         dtype=torch.float64)
            if any(float((xy - c).norm()) < radius + r for c, r in placed):
                continue
            centre_model = torch.cat([xy, torch.tensor([foot_t - foot], dtype=torch.float64)])  # feet on the plane
            t = T_gt.transform(centre_model[None])[0]
            uv, valid = camera.project(t[None, None])
            u, v = (float(x) for x in uv[0, 0])
            if not bool(valid.all()) or not (0 <= u < width and 0 <= v < height):
                continue
            R = T_gt.R.to(torch.float64) @ _about_z(2 * math.pi * yaw)
            poses.append((index, Pose.from_Rt(R, t)))
            placed.append((xy, radius))
            break
    return poses


def composite(image: torch.Tensor, target: Layer, clutter: Sequence[Layer], max_coverage: float
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Merge the target and the clutter over `image` (3 x P x P) by depth.

    Returns the image and the target's visible mask (P x P bool). A clutter layer that would hide
    more than `max_coverage` of the target's silhouette (with the layers merged before it) is left out.
    """
    inf = torch.tensor(float("inf"))
    full = target.depth > 0
    zbuffer = torch.where(full, target.depth, inf)
    image = torch.where(full, target.rgb, image)
    visible, area = full.clone(), float(full.sum())
    for layer in clutter:
        front = (layer.depth > 0) & (layer.depth < zbuffer)
        still = visible & ~front
        if area > 0 and 1 - float(still.sum()) / area > max_coverage:
            continue
        image = torch.where(front, layer.rgb, image)
        zbuffer = torch.where(front, layer.depth, zbuffer)
        visible = still
    return image, visible


def render_clutter(renderer: Renderer, placed: Sequence[tuple[ObjectModel, Pose]], K: torch.Tensor,
                   size: tuple[int, int], lights: Callable[[], torch.Generator],
                   colours: Callable[[torch.Tensor], torch.Tensor]) -> list[Layer]:
    """One layer per placed object; `lights()` gives each render the generator of the sample's lights
    (the same lights for every object of the scene), `colours` varies each object's colours."""
    layers = []
    for obj, pose in placed:
        render = renderer.render([obj], pose.matrix()[None], K[None], size, generator=lights())
        layers.append(Layer(colours(render.rgb[0]), render.depth[0]))
    return layers
