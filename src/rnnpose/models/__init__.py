"""The RNNPose network (plain PyTorch: no Lightning, Hydra or wandb)."""

from .outputs import CycleOutput, IterationOutput, RefinerOutput
from .rnnpose import ContextMode, FlowSource, ObjectFeatures, RNNPose

__all__ = ["ContextMode", "CycleOutput", "FlowSource", "IterationOutput", "ObjectFeatures", "RefinerOutput", "RNNPose"]
