"""Renderer protocol, its output, and the lighting model shared by all backends.

Camera conventions (those of the README and docs/architecture.md): OpenCV camera frame (x right, y down, z forward), metres,
pixel centre of the top-left pixel at (0, 0), `T_m2c` maps model points into the camera frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, Sequence, runtime_checkable

import torch
from torch import Tensor

if TYPE_CHECKING:
    from rnnpose.objects.model import ObjectModel

# pyrender's shader supports this many lights of each kind.
MAX_LIGHTS_PER_KIND = 4


@dataclass
class RenderOutput:
    """A batch of renders at the caller's crop size and intrinsics.

    rgb: B x 3 x H x W float in [0, 1]; depth: B x H x W metres, 0 on the background;
    mask: B x H x W bool, `depth > 0`.

    A sample whose object lies behind the camera or outside the image has an all-False mask and
    zero depth; it is not an error. Callers detect it with `visible` (B bool) and must not use
    such a sample's depth for unprojection or losses.
    """

    rgb: Tensor
    depth: Tensor
    mask: Tensor

    def __post_init__(self) -> None:
        B, H, W = self.depth.shape
        assert self.rgb.shape == (B, 3, H, W), f"rgb {tuple(self.rgb.shape)} vs depth {(B, H, W)}"
        assert self.mask.shape == (B, H, W) and self.mask.dtype == torch.bool

    @property
    def visible(self) -> Tensor:
        """B bool: whether any pixel of the object was rendered."""
        return self.mask.flatten(1).any(dim=1)

    def to(self, *args, **kwargs) -> RenderOutput:
        return RenderOutput(self.rgb.to(*args, **kwargs), self.depth.to(*args, **kwargs),
                            self.mask.to(*args, **kwargs))


@runtime_checkable
class Renderer(Protocol):
    """Renders one object per sample, directly at the crop's size and intrinsics."""

    def render(self, objects: Sequence[ObjectModel], T_m2c: Tensor, K: Tensor,
               size: tuple[int, int], generator: torch.Generator | None = None) -> RenderOutput:
        """objects: B models (only `.name` and `.mesh` are used); T_m2c: B x 4 x 4;
        K: B x 3 x 3 (OpenCV, no skew); size: (H, W); generator: source of any randomness
        (random lighting). Returns the output on T_m2c's device. Not differentiable."""
        ...


def _as_range(value: float | Sequence[float], name: str) -> tuple[float, float]:
    lo, hi = (value, value) if isinstance(value, (int, float)) else tuple(value)
    if not (0.0 <= lo <= hi and math.isfinite(hi)):
        raise ValueError(f"Lighting.{name} must be a value or a range 0 <= lo <= hi, got {value!r}")
    return float(lo), float(hi)


@dataclass(frozen=True)
class LightSample:
    """Lights of one render, in the camera frame (OpenCV).

    directions: D x 3 unit vectors along which directional light travels (the camera light
    is (0, 0, 1)); direction_intensity: D; positions: P x 3 point-light positions (metres);
    point_intensity: P (candela, already scaled so the object receives the sampled level);
    direction_colour, point_colour: D x 3 and P x 3 linear RGB of the lights, None for white.
    """

    ambient: float
    directions: Tensor
    direction_intensity: Tensor
    positions: Tensor
    point_intensity: Tensor
    direction_colour: Tensor | None = None
    point_colour: Tensor | None = None


def colour_of_temperature(kelvin: Tensor) -> Tensor:
    """Linear RGB of black-body light at `kelvin` (N, 1000-40000 K), N x 3 with mean 1 (so that
    colour does not change the intensity). Tanner Helland's fit of the Planckian locus in sRGB."""
    t = kelvin.to(torch.float64).clamp(1000, 40000) / 100
    warm = t <= 66
    red = torch.where(warm, 255.0, 329.698727446 * (t - 60).clamp_min(1e-6) ** -0.1332047592)
    green = torch.where(warm, 99.4708025861 * t.log() - 161.1195681661,
                        288.1221695283 * (t - 60).clamp_min(1e-6) ** -0.0755148492)
    blue = torch.where(t >= 66, 255.0, torch.where(t <= 19, 0.0, 138.5177312231 * (t - 10).clamp_min(1).log()
                                                    - 305.0447927307))
    rgb = (torch.stack([red, green, blue], dim=-1).clamp(0, 255) / 255) ** 2.2
    return rgb / rgb.mean(dim=-1, keepdim=True)


@dataclass(frozen=True)
class Lighting:
    """Ambient light, a headlight at the camera, and optional random lights.

    A value or a `(lo, hi)` range (uniform per render) for `ambient` and the intensities.
    Random directional lights come from the camera's side of the object (a uniform direction on
    that hemisphere); point lights sit at `point_distance` from the object's origin on that
    hemisphere, with intensity scaled by distance^2 so `point_intensity` is the level reaching
    the object (comparable with a directional light). The default is deterministic (what the
    refiner uses): ambient plus the camera light, which makes frontal surfaces about their albedo.

    `seed` fixes the backend's generator; with `seed=None` the global torch RNG is used, which
    DataLoader seeds differently per worker (a fixed seed repeats the same sequence in every
    process it is pickled to).

    `colour_temperature`: None for white lights, or a range in kelvin from which each light
    draws its own colour (warm lamps beside cool daylight, as in mixed indoor lighting).
    """

    ambient: float | tuple[float, float] = 0.5
    camera_light: float | tuple[float, float] = 1.6
    num_directional: int = 0
    directional_intensity: float | tuple[float, float] = (0.5, 2.0)
    num_point: int = 0
    point_intensity: float | tuple[float, float] = (0.5, 2.0)
    point_distance: float | tuple[float, float] = (0.3, 1.0)
    colour_temperature: tuple[float, float] | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        if self.colour_temperature is not None:
            lo, hi = (float(v) for v in self.colour_temperature)
            if not 1000 <= lo <= hi <= 40000:
                raise ValueError(f"Lighting.colour_temperature must be a range in 1000-40000 K, "
                                 f"got {self.colour_temperature!r}")
            object.__setattr__(self, "colour_temperature", (lo, hi))
        for name in ("ambient", "camera_light", "directional_intensity", "point_intensity",
                     "point_distance"):
            object.__setattr__(self, name, _as_range(getattr(self, name), name))
        if self.point_distance[0] <= 0:
            raise ValueError(f"Lighting.point_distance must be > 0, got {self.point_distance}")
        num_dir = self.num_directional + (self.camera_light[1] > 0)
        if not (0 <= self.num_directional and num_dir <= MAX_LIGHTS_PER_KIND):
            raise ValueError(f"Lighting: at most {MAX_LIGHTS_PER_KIND} directional lights including "
                             f"the camera light, got num_directional={self.num_directional}")
        if not 0 <= self.num_point <= MAX_LIGHTS_PER_KIND:
            raise ValueError(f"Lighting: num_point must be in [0, {MAX_LIGHTS_PER_KIND}], "
                             f"got {self.num_point}")

    def sample(self, center: Tensor, generator: torch.Generator | None = None) -> LightSample:
        """Lights for one render of an object whose origin is at `center` (3, camera frame)."""
        center = center.detach().to(torch.float64).cpu()

        # Draw only what is random, so deterministic lighting leaves the global RNG untouched.
        def uniform(bounds: tuple[float, float], n: int) -> Tensor:
            if n == 0 or bounds[0] == bounds[1]:
                return torch.full((n,), bounds[0], dtype=torch.float64)
            u = torch.rand(n, dtype=torch.float64, generator=generator)
            return bounds[0] + (bounds[1] - bounds[0]) * u

        def camera_side(n: int) -> Tensor:
            if n == 0:
                return torch.zeros(0, 3, dtype=torch.float64)
            u = torch.randn(n, 3, dtype=torch.float64, generator=generator)
            u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            to_camera = -center / center.norm().clamp_min(1e-12)
            return torch.where((u @ to_camera)[:, None] < 0, -u, u)  # n x 3

        ambient = float(uniform(self.ambient, 1))
        directions, intensity = [], []
        if self.camera_light[1] > 0:
            directions.append(torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64))
            intensity.append(uniform(self.camera_light, 1))
        if self.num_directional:
            directions.append(-camera_side(self.num_directional))
            intensity.append(uniform(self.directional_intensity, self.num_directional))
        dist = uniform(self.point_distance, self.num_point)
        positions = center + dist[:, None] * camera_side(self.num_point)  # P x 3
        directions = torch.cat(directions) if directions else torch.zeros(0, 3, dtype=torch.float64)
        point_intensity = uniform(self.point_intensity, self.num_point) * dist**2
        colours = None
        if self.colour_temperature is not None:
            colours = colour_of_temperature(uniform(self.colour_temperature, len(directions) + self.num_point))
        return LightSample(
            ambient=ambient,
            directions=directions,
            direction_intensity=torch.cat(intensity) if intensity else torch.zeros(0, dtype=torch.float64),
            positions=positions,
            point_intensity=point_intensity,
            direction_colour=None if colours is None else colours[: len(directions)],
            point_colour=None if colours is None else colours[len(directions):],
        )
