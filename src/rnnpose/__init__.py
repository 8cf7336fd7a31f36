"""RNNPose: recurrent 6-DoF object pose refinement (Xu et al., CVPR 2022).

    import rnnpose
    refiner = rnnpose.Refiner.from_checkpoint("best.ckpt")      # or Refiner.classical()
    refiner.add_object("duck", "obj_000009.ply", units="mm")
    result = refiner.refine(rgb, K, T_init, "duck")

The names below are imported on first use, so `import rnnpose` stays light.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"
__all__ = ["Refiner", "RefineResult", "PatchRefinement"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from rnnpose import refiner

        return getattr(refiner, name)
    raise AttributeError(f"module 'rnnpose' has no attribute {name!r}")
