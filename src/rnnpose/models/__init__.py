"""The RNNPose network (plain PyTorch: no Lightning, Hydra or wandb): the refinement loop and
its field estimators."""

from .classical_flow import DISField
from .field import CycleField, Field, FieldEstimator, FixedField, ReferenceView
from .loop import GradientMode, RefinementLoop
from .oracle_field import OracleField
from .outputs import CycleOutput, IterationOutput, RefinerOutput
from .record import build_network, network_record, recorded
from .recurrent_field import CoarseReset, ContextMode, ObjectFeatures, RecurrentField

__all__ = ["CoarseReset", "ContextMode", "CycleField", "CycleOutput", "DISField", "Field", "FieldEstimator", "FixedField",
           "GradientMode", "IterationOutput", "ObjectFeatures", "OracleField", "RecurrentField", "RefinementLoop",
           "RefinerOutput", "ReferenceView", "build_network", "network_record", "recorded"]
