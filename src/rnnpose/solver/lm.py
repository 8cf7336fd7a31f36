"""Differentiable weighted Levenberg-Marquardt on se(3) (paper Eq. 4-6).

Solves Eq. 5, the argmin of the weighted energy of Eq. 4,
``E(xi) = sum_i w_i |C_hat(x_i) - pi(exp(xi) T X_i)|^2``, over left-multiplied increments
``T <- exp(delta) @ T``; ``X_i`` are reference-camera-frame points (unprojected rendered depth)
and ``C_hat`` the estimated correspondence field. Each step (Eq. 6):

    r = C_hat - pi(T X),   J = d pi(exp(xi) T X) / d xi |_0 = d pi/d p @ [I, -skew(p)],  p = T X
    delta = (J^T W J + D)^-1 J^T W r,     T <- exp(delta) @ T

(the paper's ``J = -dr/dxi``). The normal equations are formed and solved in float64; a sample
whose system cannot be solved keeps its pose for that step and is reported in ``failed`` instead
of producing NaNs. Gradients flow to the field and the weights through the unrolled steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..geometry.camera import Camera
from ..geometry.pose import Pose
from ..geometry.se3 import transform_jacobian
from .damping import Damping

__all__ = ["SolverInfo", "residuals_and_jacobians", "build_system", "damped_step", "solve"]


@dataclass
class SolverInfo:
    """What one `solve` did, per sample (batch B), all without gradient.

    cost: `B x num_steps` weighted cost of Eq. 4 at the pose each step linearised at (the cost
    before the step); accepted: `B x num_steps` bool, the step was applied; failed: `B` bool,
    too few usable points, a non-finite input on a used point, or a step whose system could not
    be solved (that step left the pose unchanged).
    """

    cost: Tensor
    accepted: Tensor
    failed: Tensor


def residuals_and_jacobians(
    target: Tensor, points: Tensor, camera: Camera, T_delta: Pose, return_valid: bool = False
) -> tuple[Tensor, ...]:
    """Residuals and their Jacobians w.r.t. a left increment ``[rho, phi]``.

    Args:
        target: ``B x N x 2`` target pixel coordinates ``C_hat(x_i)``.
        points: ``B x N x 3`` reference-camera-frame points ``X_i``.
        camera: target camera, batch shape ``B``.
        T_delta: current reference-to-target pose, batch shape ``B``.
    Returns:
        ``r B x N x 2`` = ``target - pi(T_delta X)``, ``J B x N x 2 x 6`` = ``d pi / d xi``
        (so ``r(exp(xi) T) ~ r - J xi``), and with ``return_valid`` ``front B x N`` (z > eps).
    """
    p = T_delta.transform(points)  # B x N x 3
    proj, _ = camera.project(p)
    r = target - proj
    J = camera.J_project(p) @ transform_jacobian(p)  # B x N x 2 x 3 @ B x N x 3 x 6
    if return_valid:
        return r, J, p[..., 2] > camera.eps
    return r, J


def build_system(J: Tensor, r: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
    """Eq. 6 normal equations in float64: ``H = J^T W J`` (``B x 6 x 6``), ``g = J^T W r`` (``B x 6``).

    ``J B x N x 2 x 6``, ``r B x N x 2``, ``w B x N`` (>= 0). Points with ``w == 0`` contribute
    nothing, whatever their residual (masked points may carry non-finite targets).
    """
    used = (w != 0)[..., None]
    J = torch.where(used[..., None], J, 0).to(torch.float64)
    r = torch.where(used, r, 0).to(torch.float64)
    Jw = J * w.to(torch.float64)[..., None, None]
    H = torch.einsum("...nki,...nkj->...ij", Jw, J)
    g = torch.einsum("...nki,...nk->...i", Jw, r)
    return H, g


def damped_step(H: Tensor, g: Tensor, damping: Tensor | float) -> tuple[Tensor, Tensor]:
    """Solve ``(H + diag(damping)) delta = g`` by Cholesky, per sample, in float64.

    Args:
        H: ``B x 6 x 6``; g: ``B x 6``; damping: ``B x 6`` diagonal (or broadcastable / a float).
    Returns:
        ``delta B x 6`` (float64) and ``failed B``. Samples that are not positive definite are
        retried with ``1e-6 * mean|diag|`` more damping; where that fails too, or ``H`` / ``g``
        are not finite, ``failed`` is set and ``delta = 0``. The differentiable solve only ever
        sees a positive definite matrix, so no NaN reaches the forward or the backward pass.
    """
    H, g = H.to(torch.float64), g.to(torch.float64)
    d = torch.as_tensor(damping, dtype=torch.float64, device=H.device).expand_as(g)
    A = H + torch.diag_embed(d)
    eye = torch.eye(A.shape[-1], dtype=A.dtype, device=A.device).expand_as(A)
    finite = torch.isfinite(A).flatten(-2).all(-1) & torch.isfinite(g).all(-1)
    A = torch.where(finite[..., None, None], A, eye)
    with torch.no_grad():  # which samples factorise, as is and with the fallback damping (one batched call)
        bump = 1e-6 * A.diagonal(dim1=-2, dim2=-1).abs().mean(-1)[..., None, None] * eye
        ok, ok_bumped = (torch.linalg.cholesky_ex(torch.stack([A, A + bump])).info == 0).unbind(0)
    failed = ~finite | ~(ok | ok_bumped)
    A = torch.where(ok[..., None, None], A, torch.where(failed[..., None, None], eye, A + bump))
    g = torch.where(failed[..., None], 0, g)
    L = torch.linalg.cholesky_ex(A).L
    delta = torch.cholesky_solve(g[..., None], L)[..., 0]
    return delta, failed


def _weighted_cost(r: Tensor, w: Tensor) -> Tensor:
    """``sum_i w_i |r_i|^2`` per sample, zero-weight points ignored. ``B x N x 2``, ``B x N`` -> ``B``."""
    return torch.where(w != 0, w * r.square().sum(-1), 0).sum(-1)


def solve(
    target: Tensor,
    points: Tensor,
    weights: Tensor,
    camera: Camera,
    T_init: Pose | None = None,
    num_steps: int = 10,
    damping: Damping | str | float | None = None,
    mask: Tensor | None = None,
    min_points: int = 3,
    compute_dtype: torch.dtype = torch.float64,
) -> tuple[Pose, SolverInfo]:
    """Unrolled weighted LM for the reference-to-target pose (Eq. 5-6).

    Args:
        target: ``B x N x 2`` estimated correspondences ``C_hat(x_i)`` (absolute target pixels).
        points: ``B x N x 3`` reference-camera-frame points ``X_i``.
        weights: ``B x N`` non-negative per-point weights ``w_i`` (the similarity scores of Eq. 3).
        camera: target (crop) camera, batch shape ``B`` or unbatched.
        T_init: starting ``T_delta`` (batch ``B``); identity if None.
        num_steps: LM iterations.
        damping: a :class:`Damping`, a mode name or a number (constant ``lambda``); default adaptive.
        mask: ``B x N`` bool validity (e.g. foreground); invalid points get weight 0.
        min_points: samples with fewer points of positive weight are not solved.
        compute_dtype: precision of the whole iteration (residuals, poses, normal equations).
    Returns:
        ``T_delta`` (input dtype, batch ``B``) and a :class:`SolverInfo` (cost per step, accepted
        steps, ``failed``).
    """
    if target.shape[-1] != 2 or points.shape[-1] != 3 or target.shape[:-1] != points.shape[:-1]:
        raise ValueError(
            f"target must be B x N x 2 and points B x N x 3, got {tuple(target.shape)}, {tuple(points.shape)}"
        )
    if weights.shape != target.shape[:-1]:
        raise ValueError(f"weights must be B x N = {tuple(target.shape[:-1])}, got {tuple(weights.shape)}")
    if num_steps < 0:
        raise ValueError(f"num_steps must be >= 0, got {num_steps}")
    damping = Damping.parse(damping)
    out_dtype = target.dtype
    batch = target.shape[:-2]
    target, points, w = target.to(compute_dtype), points.to(compute_dtype), weights.to(compute_dtype)
    if mask is not None:
        w = torch.where(mask.bool(), w, 0)
    # A used point with a non-finite input fails its whole sample up front: its weights are zeroed
    # so that the NaN can reach neither the pose nor (through 0 * NaN) the backward pass.
    finite = torch.isfinite(target).all(-1) & torch.isfinite(points).all(-1) & torch.isfinite(w)
    bad_input = ((w != 0) & ~finite).any(-1)
    w = torch.where(bad_input[..., None], 0, w)
    cam = camera.to(compute_dtype)
    T = Pose.identity(batch, compute_dtype, target.device) if T_init is None else T_init.to(compute_dtype)
    enough = (w > 0).sum(-1) >= min_points
    failed = ~enough | bad_input
    mu = damping.initial_mu(batch, compute_dtype, target.device)
    costs, accepted = [], []
    for _ in range(num_steps):
        # 1. linearise at the current pose; points behind the camera drop out of this step
        r, J, front = residuals_and_jacobians(target, points, cam, T, return_valid=True)
        w_step = torch.where(front, w, 0)
        costs.append(_weighted_cost(r.detach(), w_step.detach()))
        H, g = build_system(J, r, w_step)
        # 2. damped Gauss-Newton increment (Eq. 6), delta = 0 where the sample is not solvable
        D = damping.diagonal(H, mu.to(H.dtype), count=(w_step > 0).sum(-1), width=cam.size[..., 0])
        delta, step_failed = damped_step(H, g, D)
        step_failed = step_failed | ~enough
        delta = torch.where(step_failed[..., None], 0, delta).to(compute_dtype)
        T_new = Pose.exp(delta) @ T  # left-multiplied update
        # 3. adaptive schedule: keep the step only if the cost does not grow (and no point falls
        #    behind the camera, which would shrink the cost spuriously)
        if damping.adaptive_schedule:
            p_new = T_new.transform(points)
            front_new = p_new[..., 2] > cam.eps
            cost_new = _weighted_cost(target - cam.project(p_new)[0], torch.where(front_new, w, 0))
            lost = ((w_step > 0) & ~front_new).any(-1)
            accept = (cost_new <= costs[-1]) & ~lost & ~step_failed
            T = Pose(torch.where(accept[..., None], T_new.data, T.data))
            mu = damping.update_mu(mu, accept)
        else:
            accept = ~step_failed
            T = T_new
        accepted.append(accept.detach())
        failed = failed | step_failed
    empty = target.new_zeros((*batch, 0))
    info = SolverInfo(cost=torch.stack(costs, -1) if costs else empty,
                      accepted=torch.stack(accepted, -1) if accepted else empty.bool(), failed=failed)
    return T.to(out_dtype), info
