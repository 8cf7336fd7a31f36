"""Loading object meshes (PLY / OBJ / GLB) through trimesh, keeping their visuals, in metres.

Errors name the file and the problem: a missing path, an empty file, a file that does not
parse as its format, a PLY file holding fewer elements than its header declares (truncated),
a point cloud or a scene without triangles. A mesh whose size is implausible for its `units`
(millimetres read as metres, or the reverse) is loaded with a warning.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np
import trimesh

from rnnpose.objects.model import DEFAULT_NUM_POINTS, ObjectModel, compute_diameter
from rnnpose.objects.registry import ObjectRegistry

MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf")
PLAUSIBLE_DIAMETER_M = (0.005, 10.0)  # objects a pose refiner sees: 5 mm to 10 m across
PLAUSIBLE_DISTANCE_M = (0.01, 10.0)  # and their distance from the camera: 1 cm to 10 m


class Units(str, Enum):
    """The length unit of a mesh file's coordinates; meshes are converted to metres on loading."""

    M = "m"
    CM = "cm"
    MM = "mm"

    @property
    def metres(self) -> float:
        """Metres per unit: the factor applied to the vertices."""
        return {"m": 1.0, "cm": 1e-2, "mm": 1e-3}[self.value]

    @classmethod
    def _missing_(cls, value: object) -> "Units":
        raise ValueError(f"units must be one of {[u.value for u in cls]}, got {value!r}")


def load_mesh(path: str | Path, units: Units | str = Units.M) -> trimesh.Trimesh:
    """Read one mesh file as a single `trimesh.Trimesh` in metres with its vertex colours or texture.

    A scene with several geometries (GLB, OBJ with several materials) is flattened with its
    node transforms and concatenated into one mesh; textures are packed into one atlas by
    trimesh, and a mix of textured and vertex-coloured parts becomes vertex colours.
    `units` ("m", "cm", "mm") is the unit of the file's coordinates. Vertex order is kept.
    Warns when the diameter in metres lies outside `PLAUSIBLE_DIAMETER_M`.
    """
    units = Units(units)
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"mesh file not found: {path}")
    if not path.is_file():
        raise ValueError(f"mesh path is not a file: {path}")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"{path}: unsupported mesh format {path.suffix!r} (expected one of {MESH_SUFFIXES})")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: mesh file is empty")
    is_ply = path.suffix.lower() == ".ply"
    try:
        loaded = trimesh.load(path, process=False)
    except Exception as err:  # trimesh raises many types for malformed files
        if is_ply:
            _check_ply_counts(path)  # a truncated binary PLY: name the counts, not trimesh's error
        raise ValueError(f"{path}: could not be read as a {path.suffix[1:].upper()} mesh ({err})") from err
    if is_ply:
        _check_ply_counts(path, loaded if isinstance(loaded, trimesh.Trimesh) else None)
    mesh = _as_single_mesh(loaded, path)
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise ValueError(f"{path}: mesh has no faces (a point cloud is not an object model)")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError(f"{path}: mesh has non-finite vertex coordinates")
    if units is not Units.M:
        mesh.apply_scale(units.metres)
    _warn_if_implausible_size(path, mesh, units)
    return mesh


def _warn_if_implausible_size(path: Path, mesh: trimesh.Trimesh, units: Units) -> None:
    low, high = PLAUSIBLE_DIAMETER_M
    diameter = compute_diameter(mesh.vertices)
    if low <= diameter <= high:
        return
    file_diameter = diameter / units.metres
    others = [u for u in Units if u is not units and low <= file_diameter * u.metres <= high]
    suggestion = (
        "; ".join(f"units={u.value!r} would give {file_diameter * u.metres:.3g} m" for u in others)
        if others
        else "no other units gives a plausible size"
    )
    warnings.warn(
        f"{path}: diameter {diameter:.3g} m with units={units.value!r} is implausible for an object "
        f"(expected {low * 1e3:g} mm to {high:g} m); {suggestion}",
        stacklevel=3,
    )


@dataclass
class _PlyElement:
    name: str
    count: int
    properties: list[tuple[str, ...]] = field(default_factory=list)  # ("float", "x"), ("list", "uchar", "int", "v")


_PLY_BYTES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def _check_ply_counts(path: Path, mesh: trimesh.Trimesh | None = None) -> None:
    """Raise when a PLY file holds fewer elements than its header declares (`element vertex N`...).

    Records are counted in the file: ASCII, one non-empty line each; binary, by bytes, every record
    of an element as long as its first (as trimesh reads them). A loaded `mesh` must also have at
    least one triangle per declared face (trimesh splits a quad or polygon into several).
    """
    header = _ply_header(path)
    if header is None:
        return  # trimesh's own error, if any, says what is wrong with the header
    fmt, elements, offset = header
    try:
        if fmt == "ascii":
            held = _ascii_records_held(path, elements, offset)
        else:
            held = _binary_records_held(path, fmt, elements, offset)
    except (KeyError, IndexError):  # a property type this check does not know
        return
    if any(n < el.count for el, n in zip(elements, held)):
        declared = " and ".join(f"{el.count} {el.name}" for el in elements)
        found = " and ".join(f"{n} {el.name}" for el, n in zip(elements, held))
        raise ValueError(f"{path}: PLY file is truncated: its header declares {declared} elements, "
                         f"the file holds {found}")
    faces = next((el.count for el in elements if el.name == "face"), 0)
    if mesh is not None and len(mesh.faces) < faces:
        raise ValueError(f"{path}: PLY header declares {faces} faces but only {len(mesh.faces)} triangles were read "
                         "(a truncated or malformed face list)")


def _ply_header(path: Path) -> tuple[str, list[_PlyElement], int] | None:
    """(format, elements, byte offset of the data) of a PLY file; None where the header does not parse."""
    with path.open("rb") as f:
        head = f.read(1 << 16)
    end = head.find(b"end_header")
    newline = head.find(b"\n", end)
    if not head.startswith(b"ply") or end < 0 or newline < 0:
        return None
    fmt, elements = None, []
    try:
        for words in (line.split() for line in head[:end].decode("ascii").splitlines()[1:]):
            if words and words[0] == "format":
                fmt = words[1]
            elif words and words[0] == "element":
                elements.append(_PlyElement(words[1], int(words[2])))
            elif words and words[0] == "property":
                elements[-1].properties.append(tuple(words[1:]))
    except (UnicodeDecodeError, ValueError, IndexError):
        return None
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        return None
    return fmt, elements, newline + 1


def _ascii_records_held(path: Path, elements: list[_PlyElement], offset: int) -> list[int]:
    with path.open("rb") as f:
        f.seek(offset)
        remaining = sum(1 for line in f if line.strip())
    held = []
    for el in elements:
        held.append(min(el.count, remaining))
        remaining -= held[-1]
    return held


def _binary_records_held(path: Path, fmt: str, elements: list[_PlyElement], offset: int) -> list[int]:
    byteorder = "little" if fmt == "binary_little_endian" else "big"
    size, pos, held = path.stat().st_size, offset, []
    with path.open("rb") as f:
        for el in elements:
            record = _binary_record_bytes(f, el, pos, size, byteorder) if el.count else 0
            if record is None:  # the file ends before this element's first list length
                held.append(0)
                continue
            held.append(min(el.count, (size - pos) // record) if record else el.count)
            pos += held[-1] * record
    return held


def _binary_record_bytes(f, el: _PlyElement, pos: int, size: int, byteorder: str) -> int | None:
    """Bytes of the element's record at `pos`, each list as long as there; None where the file
    ends before a list length."""
    record = 0
    for prop in el.properties:
        if prop[0] != "list":
            record += _PLY_BYTES[prop[0]]
            continue
        length_bytes = _PLY_BYTES[prop[1]]
        if pos + record + length_bytes > size:
            return None
        f.seek(pos + record)
        record += length_bytes + int.from_bytes(f.read(length_bytes), byteorder) * _PLY_BYTES[prop[2]]
    return record


def _as_single_mesh(loaded: object, path: Path) -> trimesh.Trimesh:
    if isinstance(loaded, trimesh.Trimesh):
        return loaded
    if isinstance(loaded, trimesh.Scene):
        parts = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
        if not parts:
            raise ValueError(f"{path}: scene holds no triangle meshes (only {_kinds(loaded)})")
        return concatenate_keeping_visuals(parts)
    if isinstance(loaded, trimesh.PointCloud):
        raise ValueError(f"{path}: mesh has no faces (a point cloud is not an object model)")
    raise ValueError(f"{path}: not a triangle mesh (trimesh returned {type(loaded).__name__})")


def concatenate_keeping_visuals(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """One mesh from several: textures stay textures when every part is textured, otherwise
    every part is converted to vertex colours first, since trimesh drops mixed visuals."""
    if len(parts) == 1:
        return parts[0]
    kinds = {p.visual.kind for p in parts}
    if kinds == {"texture"} or kinds <= {"vertex", "face"} or kinds == {None}:
        return trimesh.util.concatenate(parts)
    coloured = []
    for part in parts:
        part = part.copy()
        if part.visual.kind == "texture" or isinstance(part.visual, trimesh.visual.TextureVisuals):
            part.visual = part.visual.to_color()
        coloured.append(part)
    return trimesh.util.concatenate(coloured)


def _kinds(scene: trimesh.Scene) -> str:
    return ", ".join(sorted({type(g).__name__ for g in scene.geometry.values()})) or "nothing"


def load_mesh_folder(
    folder: str | Path,
    units: Units | str = Units.M,
    num_points: int = DEFAULT_NUM_POINTS,
    symmetric: Iterable[str] = (),
    symmetries: Mapping[str, np.ndarray] | None = None,
    suffixes: Iterable[str] = MESH_SUFFIXES,
) -> ObjectRegistry:
    """Every mesh file of `folder` (sorted by name) as an object named after its file stem.

    `units` ("m", "cm", "mm") is the unit of every file's coordinates; the registry is in
    metres. Diameters are computed from the vertices. `symmetric` names the objects evaluated with
    ADD-S; `symmetries` optionally maps names to `S x 4 x 4` transformations (metres).
    """
    folder, units = Path(folder), Units(units)
    if not folder.is_dir():
        raise FileNotFoundError(f"mesh folder not found: {folder}")
    suffixes = tuple(s.lower() for s in suffixes)
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes)
    if not files:
        raise ValueError(f"{folder}: no mesh files with suffix {suffixes}")
    symmetric = set(symmetric)
    symmetries = dict(symmetries or {})
    unknown = (symmetric | set(symmetries)) - {p.stem for p in files}
    if unknown:
        raise ValueError(f"{folder}: symmetry given for objects without a mesh file: {sorted(unknown)}")
    objects = []
    for path in files:
        sym = symmetries.get(path.stem)
        objects.append(
            ObjectModel.from_mesh(
                path.stem,
                load_mesh(path, units=units),
                num_points=num_points,
                symmetries=sym,
                symmetric=True if path.stem in symmetric else (None if sym is not None else False),
            )
        )
    return ObjectRegistry(objects)
