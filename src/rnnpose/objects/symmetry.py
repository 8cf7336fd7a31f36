"""Symmetry transformations of object models (model frame, metres).

A symmetry `T_s` (4 x 4) maps the object onto itself, shape and texture, so `T_m2c` and
`T_m2c @ T_s` look the same. Sets always start with the identity. Continuous symmetries are
discretised as in the BOP toolkit (`misc.get_symmetry_transformations`): `ceil(pi / step)`
rotations, so no point moves more than `step * diameter` between two neighbours.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def rotation_about_axis(angle: float, axis: Sequence[float], offset: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """4 x 4 rotation by `angle` (rad) about the line through `offset` along `axis`."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K  # Rodrigues
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(offset, dtype=np.float64) - R @ np.asarray(offset, dtype=np.float64)
    return T


def continuous_steps(max_sym_disc_step: float = 0.01) -> int:
    """Number of rotations a continuous symmetry is discretised into (BOP toolkit rule)."""
    return int(np.ceil(np.pi / max_sym_disc_step))


def symmetry_set(
    discrete: Sequence[np.ndarray] = (),
    continuous: Sequence[tuple[Sequence[float], Sequence[float]]] = (),
    max_sym_disc_step: float = 0.01,
) -> np.ndarray:
    """All symmetries `S x 4 x 4` float64: identity, `discrete` (non-identity 4 x 4, metres),
    and the products with each discretised continuous symmetry `(axis, offset in metres)`."""
    disc = [np.eye(4)] + [np.asarray(T, dtype=np.float64).reshape(4, 4) for T in discrete]
    cont = [np.eye(4)]
    steps = continuous_steps(max_sym_disc_step)
    for axis, offset in continuous:
        cont += [rotation_about_axis(2 * np.pi * i / steps, axis, offset) for i in range(1, steps)]
    return np.stack([C @ D for D in disc for C in cont])
