"""One rigid object: mesh (metres, visuals kept), surface points, diameter and symmetries.

The model frame is the mesh frame: poses `T_m2c` map these coordinates to the camera.
Symmetries are transformations `T_s` of the model frame with `mesh ~= T_s(mesh)` (shape and
appearance), so a pose `T_m2c` and `T_m2c @ T_s` cannot be told apart in an image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh
from scipy.spatial import ConvexHull, QhullError

DEFAULT_NUM_POINTS = 2048
_DENSE_FACTOR = 8  # farthest-point sampling picks N of 8 N random surface samples


@dataclass
class ObjectModel:
    """A rigid object known to the refiner.

    Attributes:
        name: unique name within a registry (BOP: "obj_000001").
        mesh: the mesh in metres with its visuals (vertex colours or texture).
        points: `N x 3` float32 deterministic surface samples, metres, model frame.
        diameter: largest distance between two points of the object, metres.
        symmetric: whether metrics and losses use the closest-point (ADD-S) variant.
        symmetries: `S x 4 x 4` float32 symmetry transformations including the identity
            (continuous symmetries discretised), or None when unknown / asymmetric.
        eval_points: `M x 3` float32 points for metrics (BOP: vertices of models_eval);
            defaults to `points`.
    """

    name: str
    mesh: trimesh.Trimesh
    points: torch.Tensor
    diameter: float
    symmetric: bool
    symmetries: torch.Tensor | None = None
    eval_points: torch.Tensor | None = None

    def __post_init__(self) -> None:
        self.points = _as_points(self.points, f"{self.name}.points")
        if self.eval_points is None:
            self.eval_points = self.points
        else:
            self.eval_points = _as_points(self.eval_points, f"{self.name}.eval_points")
        if self.symmetries is not None:
            self.symmetries = torch.as_tensor(self.symmetries, dtype=torch.float32)
            if self.symmetries.ndim != 3 or self.symmetries.shape[1:] != (4, 4):
                raise ValueError(f"{self.name}: symmetries must be S x 4 x 4, got {tuple(self.symmetries.shape)}")
        if not (np.isfinite(self.diameter) and self.diameter > 0):
            raise ValueError(f"{self.name}: diameter must be positive, got {self.diameter}")
        self.diameter = float(self.diameter)
        self.symmetric = bool(self.symmetric)

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])

    @classmethod
    def from_mesh(
        cls,
        name: str,
        mesh: trimesh.Trimesh,
        num_points: int = DEFAULT_NUM_POINTS,
        diameter: float | None = None,
        symmetries: np.ndarray | torch.Tensor | None = None,
        symmetric: bool | None = None,
        eval_points: np.ndarray | torch.Tensor | None = None,
        seed: int = 0,
        num_eval_points: int = 4096,
    ) -> "ObjectModel":
        """Build a model from a mesh in metres.

        `diameter` defaults to the one computed from the vertices; `symmetric` defaults to
        whether `symmetries` holds a transformation other than the identity. `eval_points`
        defaults to `num_eval_points` random surface samples: ADD-S matches closest points, so
        its points must be dense, or a correct symmetric pose scores the sampling gap.
        """
        if eval_points is None:
            eval_points = sample_surface_points(mesh, num_eval_points, seed=seed + 1, method="random")
        if symmetric is None:
            symmetric = symmetries is not None and _has_non_identity(symmetries)
        return cls(
            name=name,
            mesh=mesh,
            points=torch.from_numpy(sample_surface_points(mesh, num_points, seed=seed)),
            diameter=compute_diameter(mesh.vertices) if diameter is None else diameter,
            symmetric=symmetric,
            symmetries=symmetries,
            eval_points=None if eval_points is None else torch.as_tensor(eval_points, dtype=torch.float32),
        )


def sample_surface_points(mesh: trimesh.Trimesh, num_points: int, seed: int = 0, method: str = "fps") -> np.ndarray:
    """Deterministic surface samples of a mesh: `num_points x 3` float32.

    "fps" runs farthest-point sampling on a dense area-weighted random sample, which covers
    thin parts evenly; "random" returns the area-weighted random sample itself. Both are seeded
    and return the same points on every call.
    """
    if num_points <= 0:
        raise ValueError(f"num_points must be positive, got {num_points}")
    if len(mesh.faces) == 0:
        raise ValueError("cannot sample surface points of a mesh without faces")
    if method == "random":
        points, _ = trimesh.sample.sample_surface(mesh, num_points, seed=seed)
        return np.asarray(points, dtype=np.float32)
    if method != "fps":
        raise ValueError(f"unknown sampling method {method!r} (expected 'fps' or 'random')")
    dense, _ = trimesh.sample.sample_surface(mesh, _DENSE_FACTOR * num_points, seed=seed)
    return farthest_point_sampling(np.asarray(dense, dtype=np.float64), num_points).astype(np.float32)


def farthest_point_sampling(points: np.ndarray, num: int) -> np.ndarray:
    """Greedy farthest-point subset of `points` (`M x 3`), starting at the point nearest the
    centroid, so the result depends on the input only: `num x 3`."""
    if num >= len(points):
        return points.copy()
    first = int(np.argmin(((points - points.mean(0)) ** 2).sum(1)))
    # float32 coordinate columns with preallocated buffers: ~10x faster than row-wise norms
    x, y, z = (np.ascontiguousarray(points[:, i], dtype=np.float32) for i in range(3))
    chosen = np.empty(num, dtype=np.int64)
    chosen[0] = first
    dist = np.full(len(points), np.inf, dtype=np.float32)
    d, tmp = np.empty_like(dist), np.empty_like(dist)
    for i in range(num):
        j = first if i == 0 else int(dist.argmax())
        chosen[i] = j
        np.square(np.subtract(x, x[j], out=d), out=d)
        d += np.square(np.subtract(y, y[j], out=tmp), out=tmp)
        d += np.square(np.subtract(z, z[j], out=tmp), out=tmp)
        np.minimum(dist, d, out=dist)
    return points[chosen]


def compute_diameter(vertices: np.ndarray, chunk: int = 2048) -> float:
    """Largest pairwise distance of `vertices` (`V x 3`), metres.

    The farthest pair lies on the convex hull, so only hull vertices are compared (in chunks).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if len(vertices) < 2:
        raise ValueError("a diameter needs at least two vertices")
    try:
        hull = vertices[ConvexHull(vertices).vertices]
    except (QhullError, ValueError):  # flat or degenerate point sets have no 3D hull
        hull = vertices
    sq = (hull**2).sum(1)
    best, pair = -1.0, (0, 0)
    for start in range(0, len(hull), chunk):
        d2 = sq[start : start + chunk, None] + sq[None] - 2 * hull[start : start + chunk] @ hull.T  # chunk x H
        i, j = np.unravel_index(int(np.argmax(d2)), d2.shape)
        if d2[i, j] > best:
            best, pair = float(d2[i, j]), (start + i, j)
    # the Gram-matrix form only selects the pair; its distance is recomputed exactly
    return float(np.linalg.norm(hull[pair[0]] - hull[pair[1]]))


def _as_points(points: np.ndarray | torch.Tensor, what: str) -> torch.Tensor:
    points = torch.as_tensor(points, dtype=torch.float32)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0:
        raise ValueError(f"{what} must be N x 3 with N > 0, got {tuple(points.shape)}")
    return points


def _has_non_identity(symmetries: np.ndarray | torch.Tensor) -> bool:
    sym = torch.as_tensor(symmetries, dtype=torch.float64).reshape(-1, 4, 4)
    return bool(((sym - torch.eye(4, dtype=torch.float64)).abs().amax(dim=(1, 2)) > 1e-6).any())
