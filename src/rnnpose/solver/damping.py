"""Damping schedules of the Levenberg-Marquardt step (paper Eq. 6 and the public code).

Every schedule adds a diagonal ``D = lam * 1 + mu * diag(H)`` to the Gauss-Newton matrix:

- ``CONSTANT``: the paper's ``lambda * I`` (``mu = 0``), fixed over the iterations.
- ``PUBLIC``: the public RNNPose code, fixed ``100 * I + 1e-4 * diag(H)``.
- ``SCALED``: the public code's damping made to mean the same at every crop size and solver
  stride: ``100 * (n / 23000) * (w / 240)^2 * I + 1e-4 * diag(H)``, ``n`` the number of points
  the step uses (positive weight, in front of the camera), ``w`` the crop's width in pixels. The
  data term ``H = J^T W J`` grows with the number of points and with the square of the crop's
  pixels per metre (``J`` is in pixels; a zoom-in crop draws the object at a size proportional
  to ``w``). The public code's ``100 * I`` was set at its crops (240 px, every pixel: about 23,000
  points on the object), where ``SCALED`` is ``PUBLIC``. At the LM-O recipe's crops (96 px, every
  second pixel: about 1,100 points) a fixed ``100 * I`` weighs about 110 times more against the
  data than there (the smallest eigenvalue of ``J^T J``: 5.3e4 against 6.0e6); scaled, its
  ``lam`` is about 0.8 there and weighs what it did.
- ``ADAPTIVE``: Marquardt's ``mu * diag(H)`` (plus a small fixed ``lam * I`` floor) where ``mu``
  is divided by ``down`` after an accepted step and multiplied by ``up`` after a rejected one;
  a step is accepted when it does not increase the weighted cost (decided with ``torch.where``,
  so the unrolled solver stays differentiable).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["DampingMode", "Damping"]


class DampingMode(str, enum.Enum):
    CONSTANT = "constant"
    PUBLIC = "public"
    ADAPTIVE = "adaptive"
    SCALED = "scaled"


#: solver points and crop width of the public code's crops, where its ``100 * I`` was set (``SCALED``)
PUBLIC_POINTS = 23_000.0
PUBLIC_WIDTH = 240.0

_DEFAULTS = {  # mode -> (lam, mu)
    DampingMode.CONSTANT: (1.0, 0.0),
    DampingMode.PUBLIC: (100.0, 1e-4),
    DampingMode.ADAPTIVE: (1e-6, 1e-3),
    DampingMode.SCALED: (100.0, 1e-4),
}


@dataclass(frozen=True)
class Damping:
    """Damping settings; ``None`` fields take the mode's defaults (see module doc).

    Attributes:
        mode: a :class:`DampingMode` or its string value.
        lam: weight of ``I`` (pixel^2 units of ``H``); for ``SCALED`` its weight at ``points`` points
            in a crop ``width`` pixels wide.
        mu: weight of ``diag(H)``; for ``ADAPTIVE`` the initial value of the schedule.
        up, down: ``mu`` factors after a rejected / accepted step (``ADAPTIVE`` only).
        mu_min, mu_max: clamp of the adaptive ``mu``.
        points, width: ``SCALED`` only: the point count and crop width at which ``lam * I`` is as it is.
    """

    mode: DampingMode = DampingMode.ADAPTIVE
    lam: float | None = None
    mu: float | None = None
    up: float = 10.0
    down: float = 10.0
    mu_min: float = 1e-12
    mu_max: float = 1e8
    points: float = PUBLIC_POINTS
    width: float = PUBLIC_WIDTH

    def __post_init__(self):
        mode = DampingMode(self.mode)
        lam, mu = _DEFAULTS[mode]
        object.__setattr__(self, "mode", mode)
        object.__setattr__(self, "lam", float(lam if self.lam is None else self.lam))
        object.__setattr__(self, "mu", float(mu if self.mu is None else self.mu))
        if (self.lam < 0 or self.mu < 0 or self.up < 1 or self.down < 1 or not 0 < self.mu_min <= self.mu_max
                or self.points <= 0 or self.width <= 0):
            raise ValueError(f"invalid damping settings {self}")

    @classmethod
    def constant(cls, lam: float = 1.0) -> "Damping":
        """The paper's ``lambda * I`` (Eq. 6)."""
        return cls(DampingMode.CONSTANT, lam=lam, mu=0.0)

    @classmethod
    def public(cls) -> "Damping":
        """The public code's fixed ``100 * I + 1e-4 * diag(H)``."""
        return cls(DampingMode.PUBLIC)

    @classmethod
    def scaled(cls, lam: float = 100.0, mu: float = 1e-4) -> "Damping":
        """The public code's damping with ``lam * I`` scaled to the solver's points and crop width."""
        return cls(DampingMode.SCALED, lam=lam, mu=mu)

    @classmethod
    def adaptive(cls, mu: float = 1e-3, lam: float = 1e-6, up: float = 10.0, down: float = 10.0) -> "Damping":
        """Marquardt ``mu * diag(H)`` with step acceptance."""
        return cls(DampingMode.ADAPTIVE, lam=lam, mu=mu, up=up, down=down)

    @classmethod
    def parse(cls, value: "Damping | str | float | None") -> "Damping":
        """``None`` -> adaptive defaults, a mode name -> its defaults, a number -> ``constant(value)``."""
        if value is None:
            return cls()
        if isinstance(value, Damping):
            return value
        if isinstance(value, (int, float)):
            return cls.constant(float(value))
        return cls(DampingMode(value))

    @property
    def adaptive_schedule(self) -> bool:
        return self.mode is DampingMode.ADAPTIVE

    def initial_mu(self, batch_shape: torch.Size, dtype: torch.dtype, device) -> Tensor:
        """Per-sample ``mu`` at the first step, ``batch_shape``."""
        return torch.full(tuple(batch_shape), self.mu, dtype=dtype, device=device)

    def diagonal(self, H: Tensor, mu: Tensor, count: Tensor | None = None, width: Tensor | None = None) -> Tensor:
        """``D ... x 6`` = ``lam + mu * diag(H)`` for ``H ... x 6 x 6`` and per-sample ``mu ...``;
        ``SCALED``: ``lam * (count / points) * (width / self.width)^2 + mu * diag(H)``, ``count ...``
        the points of each sample, ``width`` (broadcastable to ``count``) the crop width in pixels."""
        lam = self.lam
        if self.mode is DampingMode.SCALED:
            if count is None or width is None:
                raise ValueError("scaled damping needs the number of solver points and the crop width")
            scale = count.to(H.dtype) / self.points * (torch.as_tensor(width).to(H) / self.width).square()
            lam = self.lam * scale[..., None]
        return lam + mu[..., None] * H.diagonal(dim1=-2, dim2=-1)

    def update_mu(self, mu: Tensor, accepted: Tensor) -> Tensor:
        """Adaptive schedule: shrink ``mu`` after an accepted step, grow it after a rejected one."""
        new = torch.where(accepted, mu / self.down, mu * self.up)
        return new.clamp(self.mu_min, self.mu_max)
