"""SO(3) / SE(3) exponential and logarithm maps on plain tensors.

Tangent vectors of se(3) are ordered ``xi = [rho (translation), phi (rotation)]`` (kornia,
lietorch, theseus, pixloc). ``se3_exp(xi)`` is the 4 x 4 matrix ``[[exp(phi^), V(phi) rho], [0, 1]]``
with ``V`` the left Jacobian of SO(3). Every map works on arbitrary batch shapes ``...``.

Stability: the coefficient functions of Rodrigues' formula switch to Taylor series below
``_SMALL_SQ`` (computed from ``theta^2`` directly, so gradients at ``theta = 0`` are finite), and
``so3_log`` goes through a unit quaternion (Shepperd's method + ``atan2``), which is accurate both
near the identity and near ``theta = pi`` where the ``acos(trace)`` formula loses all precision.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "skew",
    "so3_exp",
    "so3_log",
    "se3_exp",
    "se3_log",
    "so3_left_jacobian",
    "so3_left_jacobian_inv",
    "euler_to_matrix",
    "rotation_angle",
    "transform_jacobian",
]

# theta^2 below which the Taylor series are used (theta < 0.2); the truncation error of the
# series kept below is < 1e-15 there, and the closed forms are accurate to ~1e-13 above it.
_SMALL_SQ = 0.04


def skew(v: Tensor) -> Tensor:
    """Cross-product matrix: ``skew(v) @ u == cross(v, u)``. ``... x 3 -> ... x 3 x 3``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).unflatten(-1, (3, 3))


def _series(x: Tensor, coeffs: tuple[float, ...]) -> Tensor:
    """Horner evaluation of ``sum_k coeffs[k] * x^k``."""
    out = torch.full_like(x, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        out = out * x + c
    return out


def _rodrigues_coeffs(theta_sq: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``A = sin t / t``, ``B = (1 - cos t) / t^2``, ``C = (t - sin t) / t^3`` from ``t^2``."""
    small = theta_sq < _SMALL_SQ
    t = torch.sqrt(torch.where(small, torch.ones_like(theta_sq), theta_sq))
    s, c = torch.sin(t), torch.cos(t)
    t2 = t * t
    a = torch.where(small, _series(theta_sq, (1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880)), s / t)
    b = torch.where(small, _series(theta_sq, (0.5, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800)), (1 - c) / t2)
    cc = torch.where(
        small, _series(theta_sq, (1 / 6, -1 / 120, 1 / 5040, -1 / 362880, 1 / 39916800)), (t - s) / (t2 * t)
    )
    return a, b, cc


def so3_exp(phi: Tensor) -> Tensor:
    """Rodrigues' formula. ``phi ... x 3`` (axis * angle) -> ``R ... x 3 x 3``."""
    a, b, _ = _rodrigues_coeffs((phi * phi).sum(-1))
    K = skew(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def _matrix_to_quaternion(R: Tensor) -> Tensor:
    """Shepperd's method: ``R ... x 3 x 3 -> q ... x 4`` as ``(w, x, y, z)`` with ``w >= 0``.

    All four branches are evaluated and the one with the largest ``4 q_k^2`` (always >= 1 for a
    rotation) is selected; unselected denominators are replaced by 1 so that no inf / NaN enters
    the graph, even in the backward pass.
    """
    r = R.flatten(-2)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r.unbind(-1)
    tr = r00 + r11 + r22
    vals = torch.stack([1 + tr, 1 + 2 * r00 - tr, 1 + 2 * r11 - tr, 1 + 2 * r22 - tr], -1)  # 4 q_k^2
    best = vals.argmax(-1)
    one = torch.ones_like(tr)
    cands = []
    for k, (d0, d1, d2, d3) in enumerate(
        [
            (None, r21 - r12, r02 - r20, r10 - r01),
            (r21 - r12, None, r01 + r10, r02 + r20),
            (r02 - r20, r01 + r10, None, r12 + r21),
            (r10 - r01, r02 + r20, r12 + r21, None),
        ]
    ):
        sel = best == k
        s = torch.sqrt(torch.where(sel, vals[..., k], one))  # 2 q_k
        num = [d0, d1, d2, d3]
        num[k] = s * s
        cands.append(torch.stack([n / (2 * s) for n in num], -1))
    q = torch.zeros_like(cands[0])
    for k, cand in enumerate(cands):
        q = torch.where((best == k)[..., None], cand, q)
    return q * torch.where(q[..., :1] < 0, -1.0, 1.0)


def so3_log(R: Tensor) -> Tensor:
    """Logarithm of a rotation. ``R ... x 3 x 3 -> phi ... x 3`` with ``|phi| <= pi``.

    At exactly ``pi`` the sign of the axis is arbitrary (both ``phi`` and ``-phi`` map to ``R``).
    """
    q = _matrix_to_quaternion(R)
    w, v = q[..., 0], q[..., 1:]
    n_sq = (v * v).sum(-1)
    # 2 atan2(n, w) / n has no cancellation; only n = 0 needs the series (in (n / w)^2, w ~ 1).
    small = n_sq < 1e-4 * w * w
    n = torch.sqrt(torch.where(small, torch.ones_like(n_sq), n_sq))
    w_safe = torch.where(small, w, torch.ones_like(w))
    y_sq = n_sq / (w_safe * w_safe)
    f_small = 2 / w_safe * _series(y_sq, (1.0, -1 / 3, 1 / 5, -1 / 7, 1 / 9))
    f = torch.where(small, f_small, 2 * torch.atan2(n, w) / n)
    return f[..., None] * v


def so3_left_jacobian(phi: Tensor) -> Tensor:
    """Left Jacobian ``V(phi) = I + B K + C K^2`` of SO(3). ``... x 3 -> ... x 3 x 3``."""
    _, b, c = _rodrigues_coeffs((phi * phi).sum(-1))
    K = skew(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device)
    return eye + b[..., None, None] * K + c[..., None, None] * (K @ K)


def so3_left_jacobian_inv(phi: Tensor) -> Tensor:
    """``V(phi)^-1 = I - K / 2 + D K^2`` with ``D = (1 - (t/2) cot(t/2)) / t^2``, finite up to pi."""
    theta_sq = (phi * phi).sum(-1)
    small = theta_sq < _SMALL_SQ
    t = torch.sqrt(torch.where(small, torch.ones_like(theta_sq), theta_sq))
    h = t / 2
    d_big = (1 - h * torch.cos(h) / torch.sin(h)) / (t * t)
    d = torch.where(small, _series(theta_sq, (1 / 12, 1 / 720, 1 / 30240, 1 / 1209600, 1 / 47900160)), d_big)
    K = skew(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device)
    return eye - 0.5 * K + d[..., None, None] * (K @ K)


def se3_exp(xi: Tensor) -> Tensor:
    """``xi ... x 6`` as ``[rho, phi]`` -> ``T ... x 4 x 4``."""
    rho, phi = xi[..., :3], xi[..., 3:]
    R = so3_exp(phi)
    t = (so3_left_jacobian(phi) @ rho[..., None])[..., 0]
    return _assemble(R, t)


def se3_log(T: Tensor) -> Tensor:
    """``T ... x 4 x 4 -> xi ... x 6`` as ``[rho, phi]``; inverse of :func:`se3_exp` for ``|phi| < pi``."""
    phi = so3_log(T[..., :3, :3])
    rho = (so3_left_jacobian_inv(phi) @ T[..., :3, 3:])[..., 0]
    return torch.cat([rho, phi], -1)


def _assemble(R: Tensor, t: Tensor) -> Tensor:
    """``R ... x 3 x 3``, ``t ... x 3`` -> ``... x 4 x 4``."""
    top = torch.cat([R, t[..., None]], -1)  # ... x 3 x 4
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], -2)


def rotation_angle(R: Tensor) -> Tensor:
    """Geodesic angle of ``R ... x 3 x 3`` in ``[0, pi]`` (radians), precise near 0 and pi."""
    return torch.linalg.vector_norm(so3_log(R), dim=-1)


_AXES = {"x": 0, "y": 1, "z": 2}


def euler_to_matrix(angles: Tensor, order: str = "xyz") -> Tensor:
    """Rotation from Euler angles about fixed (extrinsic) axes, radians. ``... x 3 -> ... x 3 x 3``.

    ``angles[..., k]`` rotates about axis ``order[k]``, applied first to last:
    ``R = R_{order[2]}(a2) @ R_{order[1]}(a1) @ R_{order[0]}(a0)``, identical to
    ``scipy.spatial.transform.Rotation.from_euler(order, angles)`` with a lowercase order.
    """
    if len(order) != 3 or any(a not in _AXES for a in order):
        raise ValueError(f"Euler order must be three of 'x', 'y', 'z', got {order!r}")
    R = None
    for k, axis in enumerate(order):
        phi = torch.zeros(angles.shape[:-1] + (3,), dtype=angles.dtype, device=angles.device)
        phi[..., _AXES[axis]] = 1
        Rk = so3_exp(phi * angles[..., k : k + 1])
        R = Rk if R is None else Rk @ R
    return R


def transform_jacobian(p: Tensor) -> Tensor:
    """``d (exp(xi) p) / d xi`` at ``xi = 0`` for a left increment: ``[I, -skew(p)]``. ``... x 3 -> ... x 3 x 6``."""
    eye = torch.eye(3, dtype=p.dtype, device=p.device).expand(p.shape[:-1] + (3, 3))
    return torch.cat([eye, -skew(p)], -1)
