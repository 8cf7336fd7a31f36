"""Differentiable weighted Levenberg-Marquardt on se(3)."""

from .damping import Damping, DampingMode
from .lm import SolverInfo, build_system, damped_step, residuals_and_jacobians, solve

__all__ = ["Damping", "DampingMode", "SolverInfo", "build_system", "damped_step", "residuals_and_jacobians", "solve"]
