"""Rendering: renderer protocol, pyrender backend, feature rendering.

`PyrenderRenderer` is imported on first access, so that `rnnpose.render.features` and the
protocol are usable without OpenGL (e.g. by the network at inference with a different backend).
"""

from rnnpose.render.base import Lighting, LightSample, Renderer, RenderOutput
from rnnpose.render.features import render_features

__all__ = ["Lighting", "LightSample", "PyrenderRenderer", "Renderer", "RenderOutput",
           "render_features"]


def __getattr__(name: str):
    if name == "PyrenderRenderer":
        from rnnpose.render.pyrender_backend import PyrenderRenderer
        return PyrenderRenderer
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
