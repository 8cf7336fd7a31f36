"""Pose scorers: how well an object rendered at a pose explains the photograph (no ground truth)."""

from .base import PoseScorer
from .edge_scorer import EdgeScorer, EdgeView

__all__ = ["PoseScorer", "EdgeScorer", "EdgeView"]
