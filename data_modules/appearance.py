"""Random changes of an object's rendered colours (the scanned colours are not the object's).

A scanned model's vertex colours differ from the object in a photograph by the scanner's
exposure, white balance and the material's response; `SurfaceJitter` stands in for that with a
brightness gain, a gamma and a saturation change drawn per object and render. (The per-channel
gain `colour_jitter` of `SyntheticPoseDataset` comes on top.)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


def _range(value, name: str) -> tuple[float, float]:
    lo, hi = (float(v) for v in value)
    if not 0 < lo <= hi:
        raise ValueError(f"SurfaceJitter.{name} must be a range 0 < lo <= hi, got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class SurfaceJitter:
    """rgb -> brightness * grey + saturation * (rgb - grey), raised to gamma (each drawn uniformly).

    brightness: range of a gain on the colours; gamma: range of the exponent (below 1 brightens
    the dark parts, as a matte, scattering surface does); saturation: range of the saturation
    factor around the grey level (1: unchanged).
    """

    brightness: tuple[float, float] = (0.75, 1.25)
    gamma: tuple[float, float] = (0.8, 1.25)
    saturation: tuple[float, float] = (0.6, 1.1)

    def __post_init__(self) -> None:
        for name in ("brightness", "gamma", "saturation"):
            object.__setattr__(self, name, _range(getattr(self, name), name))

    def __call__(self, rgb: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """`3 x H x W` in [0, 1] -> the same, in [0, 1]."""
        u = torch.rand(3, generator=generator, dtype=torch.float64).tolist()
        (b0, b1), (g0, g1), (s0, s1) = self.brightness, self.gamma, self.saturation
        brightness, gamma, saturation = b0 + (b1 - b0) * u[0], g0 + (g1 - g0) * u[1], s0 + (s1 - s0) * u[2]
        grey = rgb.mean(0, keepdim=True)
        out = (grey + saturation * (rgb - grey)) * brightness
        return out.clamp(0, 1) ** gamma
