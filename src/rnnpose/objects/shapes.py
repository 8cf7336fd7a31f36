"""Boolean-free mesh building with UV coordinates, for the built-in objects.

A `Part` is a set of triangles with per-vertex UVs in [0, 1]^2 and one texture tile.
Surfaces are parametric grids (`param_surface`): lathes, ellipsoids, boxes, swept tubes and
plates with round holes. `assemble` packs the tiles of all parts into one atlas, orients every
closed body outwards and centres the object on its bounding box (the BOP convention).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import trimesh
from PIL import Image

Array = np.ndarray


@dataclass
class Part:
    """Triangles sharing one texture: `vertices` V x 3, `faces` F x 3, `uv` V x 2, `texture` H x W x 3."""

    vertices: Array
    faces: Array
    uv: Array
    texture: Array

    def transformed(self, R: Array | None = None, t: Sequence[float] = (0.0, 0.0, 0.0)) -> "Part":
        R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
        return Part(self.vertices @ R.T + np.asarray(t, dtype=np.float64), self.faces, self.uv, self.texture)


def merge(parts: Sequence[Part], texture: Array) -> Part:
    """Several surfaces as one part sharing `texture` (their UVs are kept)."""
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return Part(
        np.concatenate([p.vertices for p in parts]),
        np.concatenate([p.faces + o for p, o in zip(parts, offsets)]),
        np.concatenate([p.uv for p in parts]),
        texture,
    )


def param_surface(fn: Callable[[Array, Array], Array], nu: int, nv: int, texture: Array) -> Part:
    """Grid surface `fn(u, v) -> ... x 3` over [0, 1]^2 with `nu x nv` quads, uv = (u, v).

    Triangles follow d/du x d/dv; zero-area triangles (poles, collapsed rings) are dropped.
    """
    u, v = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    vertices = np.asarray(fn(u, v), dtype=np.float64).reshape(-1, 3)
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    tri = vertices[faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    faces = faces[area > 1e-12]
    return Part(vertices, faces, np.stack([u.ravel(), v.ravel()], -1), texture)


def lathe(profile_rz: Sequence[tuple[float, float]], texture: Array, sections: int = 64) -> Part:
    """Surface of revolution about z of a polyline (r, z); u = angle / 2 pi, v = arc length."""
    profile = np.asarray(profile_rz, dtype=np.float64)
    nv = len(profile) - 1
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(profile, axis=0), axis=1))])

    def fn(u: Array, v: Array) -> Array:
        i = np.rint(v * nv).astype(int)  # grid rows are the profile points
        r, z, phi = profile[i, 0], profile[i, 1], 2 * np.pi * u
        return np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)

    part = param_surface(fn, sections, nv, texture)
    part.uv[:, 1] = (arc / arc[-1])[np.rint(part.uv[:, 1] * nv).astype(int)]
    return part


def lathe_pieces(pieces: Sequence[Sequence[tuple[float, float]]], texture: Array, sections: int = 64) -> Part:
    """Several lathe polylines sharing a texture; separate pieces keep sharp creases sharp."""
    return merge([lathe(p, texture, sections) for p in pieces], texture)


def ellipsoid(radii: Sequence[float], texture: Array, nu: int = 48, nv: int = 24) -> Part:
    """Ellipsoid at the origin; u = longitude from +x, v = latitude from the south pole."""
    rx, ry, rz = radii

    def fn(u: Array, v: Array) -> Array:
        phi, theta = 2 * np.pi * (u + 0.5), np.pi * (v - 0.5)  # seam at -x
        return np.stack([rx * np.cos(theta) * np.cos(phi), ry * np.cos(theta) * np.sin(phi), rz * np.sin(theta)], -1)

    return param_surface(fn, nu, nv, texture)


def box(extents: Sequence[float], textures: Sequence[Array], n: int = 2) -> list[Part]:
    """A box at the origin as 3 parts: sides along x, sides along y, top and bottom.

    Side faces run counter-clockwise about z and the top/bottom uv are planar (x, y), so a
    180-degree turn about z maps the box and its uv layout onto itself (given textures that
    satisfy `textures.rot180_symmetric` on top/bottom).
    """
    ex, ey, ez = np.asarray(extents, dtype=np.float64) / 2

    def face(origin, e1, e2) -> Callable[[Array, Array], Array]:
        o, e1, e2 = (np.asarray(x, dtype=np.float64) for x in (origin, e1, e2))
        return lambda u, v: o + u[..., None] * e1 + v[..., None] * e2

    x_sides = [
        param_surface(face((ex, -ey, -ez), (0, 2 * ey, 0), (0, 0, 2 * ez)), n, n, textures[0]),
        param_surface(face((-ex, ey, -ez), (0, -2 * ey, 0), (0, 0, 2 * ez)), n, n, textures[0]),
    ]
    y_sides = [
        param_surface(face((ex, ey, -ez), (-2 * ex, 0, 0), (0, 0, 2 * ez)), n, n, textures[1]),
        param_surface(face((-ex, -ey, -ez), (2 * ex, 0, 0), (0, 0, 2 * ez)), n, n, textures[1]),
    ]
    caps = [
        param_surface(face((-ex, -ey, ez), (2 * ex, 0, 0), (0, 2 * ey, 0)), n, n, textures[2]),
        param_surface(face((-ex, -ey, -ez), (0, 2 * ey, 0), (2 * ex, 0, 0)), n, n, textures[2]),
    ]
    caps[1].uv = caps[1].uv[:, ::-1].copy()  # planar (x, y) uv on the bottom as well
    return [merge(x_sides, textures[0]), merge(y_sides, textures[1]), merge(caps, textures[2])]


def solid_box(extents: Sequence[float], texture: Array) -> Part:
    """A box whose six faces each show the whole `texture`."""
    return merge(box(extents, [texture] * 3), texture)


def tube(path: Array, radius: float, texture: Array, sections: int = 24) -> Part:
    """A tube of circular section swept along `path` (K x 3) with flat end caps; u around, v along."""
    path = np.asarray(path, dtype=np.float64)
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.cross(tangent[0], [0.0, 0.0, 1.0] if abs(tangent[0, 2]) < 0.9 else [1.0, 0.0, 0.0])
    frames = []
    for t in tangent:  # parallel transport keeps the section from twisting
        normal = normal - t * (normal @ t)
        normal /= np.linalg.norm(normal)
        frames.append((normal, np.cross(t, normal)))
    n1 = np.array([f[0] for f in frames])
    n2 = np.array([f[1] for f in frames])
    k = len(path) - 1

    def wall(u: Array, v: Array) -> Array:
        i = np.rint(v * k).astype(int)
        phi = 2 * np.pi * u[..., None]
        return path[i] + radius * (np.cos(phi) * n1[i] + np.sin(phi) * n2[i])

    def cap(end: int, sign: float) -> Part:
        def fn(u: Array, v: Array) -> Array:
            phi = 2 * np.pi * u[..., None]
            return path[end] + sign * radius * v[..., None] * (np.cos(phi) * n1[end] + np.sin(phi) * n2[end])

        return param_surface(fn, sections, 2, texture)

    return merge([param_surface(wall, sections, k, texture), cap(0, 1.0), cap(-1, -1.0)], texture)


def holed_plate(
    cells: Sequence[Sequence[bool]], cell: float, thickness: float, hole_radius: float, texture: Array
) -> Part:
    """A plate of `len(cells) x len(cells[0])` square cells (x by y, side `cell`), with a
    through-hole in each cell marked True; z from 0 to `thickness`, x and y from 0.

    Top and bottom have planar uv over the whole plate. Each cell's face is a ring from its
    square outline to its hole (radius 0: no hole); outer walls and hole walls use the same
    angular samples, so the plate is one closed surface.
    """
    nx, ny = len(cells), len(cells[0])
    sections = 32  # a multiple of 8 puts samples at the square's corners
    phi = 2 * np.pi * np.arange(sections + 1) / sections
    square = (cell / 2) / np.maximum(np.abs(np.cos(phi)), np.abs(np.sin(phi)))
    outline = np.stack([square * np.cos(phi), square * np.sin(phi)], -1)  # sections+1 x 2
    circle = np.stack([np.cos(phi), np.sin(phi)], -1)
    size = np.array([nx * cell, ny * cell])
    pieces = []
    for i in range(nx):
        for j in range(ny):
            c = np.array([(i + 0.5) * cell, (j + 0.5) * cell])
            r = hole_radius if cells[i][j] else 0.0
            for z in (thickness, 0.0):

                def ring(u: Array, v: Array, z=z, c=c, r=r) -> Array:
                    k = np.rint(u * sections).astype(int)
                    xy = c + (1 - v[..., None]) * outline[k] + v[..., None] * r * circle[k]
                    return np.concatenate([xy, np.full(u.shape + (1,), z)], -1)

                pieces.append(_planar_uv(param_surface(ring, sections, 1, texture), size))
            if r > 0:
                pieces.append(_prism_wall(c + r * circle, thickness, texture))
            exterior = [i == nx - 1, j == ny - 1, i == 0, j == 0]  # +x, +y, -x, -y sides
            for side, is_out in enumerate(exterior):
                if is_out:
                    mid = side * sections // 4
                    ks = np.arange(mid - sections // 8, mid + sections // 8 + 1) % sections
                    pieces.append(_prism_wall(c + outline[ks], thickness, texture))
    return merge(pieces, texture)


def _prism_wall(polyline_xy: Array, height: float, texture: Array) -> Part:
    """Vertical wall over a polyline from z = 0 to `height`; u along the polyline, v up."""
    k = len(polyline_xy) - 1

    def fn(u: Array, v: Array) -> Array:
        xy = polyline_xy[np.rint(u * k).astype(int)]
        return np.concatenate([xy, v[..., None] * height], -1)

    return param_surface(fn, k, 1, texture)


def _planar_uv(part: Part, size: Array) -> Part:
    part.uv = part.vertices[:, :2] / size
    return part


def assemble(parts: Sequence[Part], tile: int = 256, pad: int = 3) -> trimesh.Trimesh:
    """One textured mesh from parts: a square atlas of tiles, outward winding per closed body,
    origin at the bounding-box centre."""
    cols = int(np.ceil(np.sqrt(len(parts))))
    rows = int(np.ceil(len(parts) / cols))
    atlas = np.zeros((rows * tile, cols * tile, 3), dtype=np.uint8)
    uvs, offset, faces = [], 0, []
    inner = tile - 2 * pad
    for n, part in enumerate(parts):
        r, c = divmod(n, cols)
        # the texture fills the inner square exactly; the border repeats its edge against bleeding
        texture = np.asarray(Image.fromarray(part.texture).resize((inner, inner), Image.Resampling.LANCZOS))
        padded = np.pad(texture, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
        atlas[r * tile : (r + 1) * tile, c * tile : (c + 1) * tile] = padded
        u = (c * tile + pad + np.clip(part.uv[:, 0], 0, 1) * inner) / (cols * tile)
        v = 1 - (r * tile + pad + (1 - np.clip(part.uv[:, 1], 0, 1)) * inner) / (rows * tile)  # image rows run down
        uvs.append(np.stack([u, v], -1))
        faces.append(part.faces + offset)
        offset += len(part.vertices)
    vertices = np.concatenate([p.vertices for p in parts])
    faces = orient_outward(vertices, np.concatenate(faces))
    vertices = vertices - (vertices.min(0) + vertices.max(0)) / 2
    visual = trimesh.visual.TextureVisuals(uv=np.concatenate(uvs), image=Image.fromarray(atlas))
    return trimesh.Trimesh(vertices, faces, visual=visual, process=False)


def orient_outward(vertices: Array, faces: Array) -> Array:
    """Faces re-wound consistently and outwards per connected closed body.

    Connectivity comes from welding coincident vertices (UV seams duplicate them); trimesh's
    `fix_normals` makes winding consistent and flips bodies of negative volume.
    """
    welded = trimesh.Trimesh(vertices, faces, process=False)
    welded.merge_vertices(merge_tex=True, merge_norm=True)
    assert len(welded.faces) == len(faces)  # welding renumbers vertices, never drops faces
    before = welded.face_normals.copy()
    trimesh.repair.fix_normals(welded, multibody=True)
    flipped = np.einsum("ij,ij->i", before, welded.face_normals) < 0
    faces = faces.copy()
    faces[flipped] = faces[flipped][:, ::-1]
    return faces
