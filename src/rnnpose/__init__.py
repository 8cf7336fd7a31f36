"""RNNPose: recurrent 6-DoF object pose refinement (Xu et al., CVPR 2022)."""

__version__ = "0.1.0"
