"""Rigid transforms as a value type.

Poses are named by their frames: ``T_m2c`` maps model to camera coordinates. Composition reads
right to left, ``T_b2c @ T_a2b -> T_a2c``; updates are left-multiplied, ``T_new = exp(xi) @ T``
with ``xi = [rho, phi]`` (see :mod:`rnnpose.geometry.se3`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from .se3 import rotation_angle, se3_exp, se3_log, transform_jacobian
from .wrapper import TensorWrapper

__all__ = ["Pose"]


def _where(bad: Tensor) -> str:
    """Batch index of the first offending element, for error messages."""
    if bad.ndim == 0:
        return ""
    idx = tuple(int(i) for i in torch.nonzero(bad)[0])
    return f" at batch index {idx}"


class Pose(TensorWrapper):
    """SE(3) element with ``data ... x 12`` = (R row-major 9, t 3); batch shape ``data.shape[:-1]``."""

    _dim = 12

    # --- construction -------------------------------------------------------------------
    @classmethod
    def from_Rt(cls, R: Tensor, t: Tensor, validate: bool = False, atol: float = 1e-4) -> "Pose":
        """``R ... x 3 x 3``, ``t ... x 3`` (broadcast). ``validate`` raises ValueError if R is no rotation."""
        if R.shape[-2:] != (3, 3) or t.shape[-1:] != (3,):
            raise ValueError(f"from_Rt expects R ... x 3 x 3 and t ... x 3, got {tuple(R.shape)} and {tuple(t.shape)}")
        if validate:
            cls.check_rotation(R, atol)
            if not torch.isfinite(t).all():
                raise ValueError(f"translation has non-finite entries{_where(~torch.isfinite(t).all(-1))}")
        shape = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])
        R, t = R.expand(shape + (3, 3)), t.expand(shape + (3,))
        return cls(torch.cat([R.flatten(-2), t], -1))

    @classmethod
    def from_4x4(cls, T: Tensor, validate: bool = False, atol: float = 1e-4) -> "Pose":
        """``T ... x 4 x 4`` (or ``... x 3 x 4``). ``validate`` also checks the bottom row is [0, 0, 0, 1]."""
        if T.shape[-2:] not in ((4, 4), (3, 4)):
            raise ValueError(f"from_4x4 expects ... x 4 x 4 (or ... x 3 x 4), got {tuple(T.shape)}")
        if validate and T.shape[-2] == 4:
            bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=T.dtype, device=T.device)
            bad = ((T[..., 3, :] - bottom).abs() > atol).any(-1)
            if bad.any():
                row = T[..., 3, :][bad][0].tolist()
                raise ValueError(f"bottom row of the 4x4 matrix is {row}, expected [0, 0, 0, 1]{_where(bad)}")
        return cls.from_Rt(T[..., :3, :3], T[..., :3, 3], validate=validate, atol=atol)

    @classmethod
    def exp(cls, xi: Tensor) -> "Pose":
        """``xi ... x 6`` as ``[rho, phi]`` -> Pose."""
        return cls.from_4x4(se3_exp(xi))

    @classmethod
    def identity(cls, batch_shape: Sequence[int] = (), dtype: torch.dtype = torch.float32, device=None) -> "Pose":
        data = torch.zeros(tuple(batch_shape) + (12,), dtype=dtype, device=device)
        data[..., [0, 4, 8]] = 1
        return cls(data)

    # --- validation ---------------------------------------------------------------------
    @staticmethod
    def is_rotation(R: Tensor, atol: float = 1e-4) -> Tensor:
        """``R ... x 3 x 3 -> ...`` bool: finite, orthonormal (``|R^T R - I| <= atol``) and det = +1."""
        eye = torch.eye(3, dtype=R.dtype, device=R.device)
        ortho = ((R.transpose(-1, -2) @ R - eye).abs() <= atol).flatten(-2).all(-1)
        det = (torch.linalg.det(R) - 1).abs() <= atol
        return torch.isfinite(R).flatten(-2).all(-1) & ortho & det

    @staticmethod
    def check_rotation(R: Tensor, atol: float = 1e-4) -> None:
        """Raise ValueError naming the problem (non-finite, not orthonormal, det != 1) for ``R ... x 3 x 3``."""
        finite = torch.isfinite(R).flatten(-2).all(-1)
        if not finite.all():
            raise ValueError(f"rotation matrix has non-finite entries{_where(~finite)}")
        eye = torch.eye(3, dtype=R.dtype, device=R.device)
        err = (R.transpose(-1, -2) @ R - eye).abs().flatten(-2).amax(-1)
        if (err > atol).any():
            bad = err > atol
            raise ValueError(
                f"matrix is not a rotation: not orthonormal, max |R^T R - I| = {err[bad].max().item():.3g} "
                f"> {atol:g}{_where(bad)}"
            )
        det = torch.linalg.det(R)
        bad = (det - 1).abs() > atol
        if bad.any():
            raise ValueError(
                f"matrix is not a rotation: det(R) = {det[bad].flatten()[0].item():.6g}, expected +1"
                f"{' (a reflection)' if (det[bad] < 0).any() else ''}{_where(bad)}"
            )

    # --- accessors ----------------------------------------------------------------------
    @property
    def R(self) -> Tensor:
        """``... x 3 x 3``."""
        return self._data[..., :9].unflatten(-1, (3, 3))

    @property
    def t(self) -> Tensor:
        """``... x 3``."""
        return self._data[..., 9:]

    def matrix(self) -> Tensor:
        """``... x 4 x 4``."""
        top = torch.cat([self.R, self.t[..., None]], -1)
        bottom = torch.zeros_like(top[..., :1, :])
        bottom[..., 0, 3] = 1
        return torch.cat([top, bottom], -2)

    def log(self) -> Tensor:
        """``... x 6`` as ``[rho, phi]``."""
        return se3_log(self.matrix())

    # --- group operations ---------------------------------------------------------------
    def inv(self) -> "Pose":
        Rt = self.R.transpose(-1, -2)
        return Pose.from_Rt(Rt, -(Rt @ self.t[..., None])[..., 0])

    def __matmul__(self, other: "Pose") -> "Pose":
        """``T_b2c @ T_a2b -> T_a2c``; batch shapes broadcast."""
        if not isinstance(other, Pose):
            return NotImplemented
        R = self.R @ other.R
        t = (self.R @ other.t[..., None])[..., 0] + self.t
        return Pose.from_Rt(R, t)

    def transform(self, points: Tensor) -> Tensor:
        """``p' = R p + t`` for ``points ... x N x 3`` (pose batch shape broadcasts with ``...``)."""
        return points @ self.R.transpose(-1, -2) + self.t[..., None, :]

    @staticmethod
    def J_transform(points_transformed: Tensor) -> Tensor:
        """``d (exp(xi) @ T) p / d xi`` at ``xi = 0`` = ``[I, -skew(T p)]``. ``... x N x 3 -> ... x N x 3 x 6``."""
        return transform_jacobian(points_transformed)

    def magnitude(self) -> tuple[Tensor, Tensor]:
        """(rotation angle in radians ``...``, translation norm in metres ``...``)."""
        return rotation_angle(self.R), torch.linalg.vector_norm(self.t, dim=-1)
