"""BOP models folders: `obj_XXXXXX.ply` in millimetres plus `models_info.json`.

Millimetres are the BOP format's unit (`BOP_UNITS`), not a setting. Converts to metres once,
here: vertices, diameters and the translations of symmetry transformations (discretised as in
the BOP toolkit, see `rnnpose.objects.symmetry`).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from rnnpose.objects.files import read_json
from rnnpose.objects.io import Units, load_mesh
from rnnpose.objects.model import DEFAULT_NUM_POINTS, ObjectModel
from rnnpose.objects.registry import ObjectRegistry
from rnnpose.objects.symmetry import symmetry_set

log = logging.getLogger(__name__)
BOP_UNITS = Units.MM  # models, models_info.json, scene_gt.json and results files
MM_TO_M = BOP_UNITS.metres


def bop_object_name(obj_id: int) -> str:
    """Registry name of a BOP object id: 1 -> "obj_000001" (also its file stem)."""
    return f"obj_{int(obj_id):06d}"


def bop_object_id(name: str) -> int:
    """Inverse of `bop_object_name`."""
    if not name.startswith("obj_") or not name[4:].isdigit():
        raise ValueError(f"{name!r} is not a BOP object name like 'obj_000001'")
    return int(name[4:])


def read_models_info(models_dir: str | Path) -> dict[int, dict]:
    """`models_info.json` of a BOP models folder keyed by integer object id (values in mm)."""
    path = Path(models_dir) / "models_info.json"
    if not Path(models_dir).is_dir():
        raise FileNotFoundError(f"BOP models folder not found: {models_dir}")
    if not path.is_file():
        raise FileNotFoundError(f"BOP models folder {models_dir} has no models_info.json")
    info = read_json(path, "BOP models_info.json")
    if not isinstance(info, dict):
        raise ValueError(f"{path}: expected an object of object ids, got a JSON {type(info).__name__}")
    return {int(k): v for k, v in info.items()}


def symmetry_transformations(info: dict, max_sym_disc_step: float = 0.01) -> np.ndarray:
    """Symmetries of one object from its models_info entry: `S x 4 x 4` float64, metres.

    The identity comes first. Discrete entries are row-major 4 x 4 with translation in mm;
    continuous entries give an `axis` and an `offset` (mm, a point on the axis).
    """
    discrete = []
    for flat in info.get("symmetries_discrete", []):
        T = np.asarray(flat, dtype=np.float64).reshape(4, 4).copy()
        T[:3, 3] *= MM_TO_M
        discrete.append(T)
    continuous = [
        (sym["axis"], np.asarray(sym.get("offset", [0.0, 0.0, 0.0]), dtype=np.float64) * MM_TO_M)
        for sym in info.get("symmetries_continuous", [])
    ]
    return symmetry_set(discrete, continuous, max_sym_disc_step)


def is_symmetric(info: dict) -> bool:
    """BOP convention: an object with any discrete or continuous symmetry uses ADD-S."""
    return bool(info.get("symmetries_discrete") or info.get("symmetries_continuous"))


def load_bop_models(
    models_dir: str | Path,
    obj_ids: Iterable[int] | None = None,
    eval_models_dir: str | Path | None = None,
    num_points: int = DEFAULT_NUM_POINTS,
    max_sym_disc_step: float = 0.01,
) -> ObjectRegistry:
    """The objects of a BOP models folder as a registry (metres), sorted by id unless
    `obj_ids` gives the order.

    Diameters and symmetries come from `models_info.json`. With `eval_models_dir`
    (e.g. `models_eval/`), the evaluation points are the vertices of those meshes, as the BOP
    toolkit uses them; otherwise they are the sampled surface points.
    """
    models_dir = Path(models_dir)
    info = read_models_info(models_dir)
    ids = sorted(info) if obj_ids is None else [int(i) for i in obj_ids]
    if obj_ids is None:
        for path in sorted(models_dir.glob("obj_*.ply")):
            if path.stem[4:].isdigit() and int(path.stem[4:]) not in info:
                log.warning("%s has no entry in %s: object %d is left out (add its entry, with its diameter in mm, "
                            "to use it)", path, models_dir / "models_info.json", int(path.stem[4:]))
    missing_info = [i for i in ids if i not in info]
    if missing_info:
        raise KeyError(f"{models_dir / 'models_info.json'} has no entry for object ids {missing_info}")
    objects = []
    for obj_id in ids:
        name = bop_object_name(obj_id)
        mesh = load_mesh(_model_file(models_dir, name), units=BOP_UNITS)
        eval_points = None
        if eval_models_dir is not None:
            eval_mesh = load_mesh(_model_file(Path(eval_models_dir), name), units=BOP_UNITS)
            eval_points = np.asarray(eval_mesh.vertices, dtype=np.float32)
        entry = info[obj_id]
        if "diameter" not in entry:
            raise KeyError(f"{models_dir / 'models_info.json'}: object {obj_id} has no diameter")
        objects.append(
            ObjectModel.from_mesh(
                name,
                mesh,
                num_points=num_points,
                diameter=float(entry["diameter"]) * MM_TO_M,
                symmetries=symmetry_transformations(entry, max_sym_disc_step),
                symmetric=is_symmetric(entry),
                eval_points=eval_points,
            )
        )
    return ObjectRegistry(objects)


def _model_file(folder: Path, name: str) -> Path:
    path = folder / f"{name}.ply"
    if not path.is_file():
        raise FileNotFoundError(f"BOP models folder {folder} has no model file {path.name}")
    return path
