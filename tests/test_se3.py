"""Properties of the SO(3) / SE(3) maps in float64 over batch shapes and edge angles."""

import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from rnnpose.geometry.se3 import (
    euler_to_matrix,
    rotation_angle,
    se3_exp,
    se3_log,
    skew,
    so3_exp,
    so3_left_jacobian,
    so3_left_jacobian_inv,
    so3_log,
    transform_jacobian,
)

F64 = torch.float64
SHAPES = [(), (1,), (5,), (2, 3)]
ANGLES = [0.0, 1e-8, 1e-4, 0.2, 1.0, math.pi - 1e-6, math.pi]
jacobian = torch.autograd.functional.jacobian


def _rotvec(shape, angle, seed=0, dtype=F64):
    g = torch.Generator().manual_seed(seed)
    axis = torch.nn.functional.normalize(torch.randn(shape + (3,), generator=g, dtype=F64), dim=-1)
    return (axis * angle).to(dtype)


def _xi(shape, angle, seed=0):
    g = torch.Generator().manual_seed(seed + 1)
    return torch.cat([torch.randn(shape + (3,), generator=g, dtype=F64), _rotvec(shape, angle, seed)], -1)


def test_skew_is_cross_product():
    v, u = torch.randn(2, 7, 3, dtype=F64).unbind(0)
    torch.testing.assert_close((skew(v) @ u[..., None])[..., 0], torch.linalg.cross(v, u))
    torch.testing.assert_close(skew(v).transpose(-1, -2), -skew(v))


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("angle", ANGLES)
def test_so3_exp_matches_scipy_and_is_rotation(shape, angle):
    phi = _rotvec(shape, angle)
    R = so3_exp(phi)
    assert R.shape == shape + (3, 3)
    ref = torch.from_numpy(Rotation.from_rotvec(phi.reshape(-1, 3).numpy()).as_matrix()).reshape(R.shape)
    torch.testing.assert_close(R, ref, atol=1e-14, rtol=0)
    torch.testing.assert_close(R.transpose(-1, -2) @ R, torch.eye(3, dtype=F64).expand_as(R), atol=1e-14, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(shape, dtype=F64), atol=1e-14, rtol=0)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("angle", ANGLES)
def test_so3_log_inverts_exp(shape, angle):
    phi = _rotvec(shape, angle)
    R = so3_exp(phi)
    log = so3_log(R)
    assert log.shape == shape + (3,)
    torch.testing.assert_close(so3_exp(log), R, atol=1e-14, rtol=0)
    torch.testing.assert_close(rotation_angle(R), torch.full(shape, angle, dtype=F64), atol=1e-14, rtol=0)
    if angle < math.pi:  # at pi, phi and -phi are both logarithms
        torch.testing.assert_close(log, phi, atol=1e-14, rtol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("angle", ANGLES)
def test_se3_log_inverts_exp(shape, angle):
    xi = _xi(shape, angle)
    T = se3_exp(xi)
    assert T.shape == shape + (4, 4)
    bottom = torch.tensor([0, 0, 0, 1], dtype=F64).expand(shape + (4,))
    torch.testing.assert_close(T[..., 3, :], bottom, atol=0, rtol=0)
    torch.testing.assert_close(se3_exp(se3_log(T)), T, atol=1e-13, rtol=0)
    if angle < math.pi:
        torch.testing.assert_close(se3_log(T), xi, atol=1e-12, rtol=1e-10)


@pytest.mark.parametrize("angle", [0.0, 1e-4, 1.0, 3.0])
def test_float32_round_trip(angle):
    xi = _xi((4,), angle).float()
    torch.testing.assert_close(se3_log(se3_exp(xi)), xi, atol=2e-5, rtol=1e-5)


@pytest.mark.parametrize("angle", [0.0, 1e-8, 1e-4, 0.2, 1.0, math.pi - 1e-2])
def test_log_exp_jacobian_is_identity(angle):
    """Gradients are finite and exact at the Taylor switch, at 0 and close to pi."""
    phi = _rotvec((), angle)
    J = jacobian(lambda p: so3_log(so3_exp(p)), phi)
    torch.testing.assert_close(J, torch.eye(3, dtype=F64), atol=1e-9, rtol=0)
    xi = _xi((), angle)
    J = jacobian(lambda x: se3_log(se3_exp(x)), xi)
    torch.testing.assert_close(J, torch.eye(6, dtype=F64), atol=1e-9, rtol=0)


@pytest.mark.parametrize("angle", [0.0, 1e-8, 1e-4, 0.2, 1.0, math.pi - 1e-6])
def test_left_jacobian_matches_autograd(angle):
    """exp(phi + e) = exp(V(phi) e) exp(phi) to first order in e."""
    phi = _rotvec((), angle)
    R0 = so3_exp(phi)
    e0 = torch.zeros(3, dtype=F64)
    J = jacobian(lambda e: so3_log(so3_exp(phi + e) @ R0.T), e0)
    torch.testing.assert_close(so3_left_jacobian(phi), J, atol=1e-9, rtol=0)
    eye = torch.eye(3, dtype=F64)
    torch.testing.assert_close(so3_left_jacobian_inv(phi) @ so3_left_jacobian(phi), eye, atol=1e-12, rtol=0)


@pytest.mark.parametrize("shape", SHAPES)
def test_transform_jacobian_matches_autograd(shape):
    """d(exp(xi) p)/d xi at 0 = [I, -skew(p)] (left increment, [rho, phi] order)."""
    p = torch.randn(shape + (3,), dtype=F64)
    xi0 = torch.zeros(6, dtype=F64)
    for idx in torch.cartesian_prod(*[torch.arange(s) for s in shape]).reshape(-1, len(shape)) if shape else [()]:
        idx = tuple(int(i) for i in idx)
        pi = p[idx]

        def f(xi, pi=pi):
            T = se3_exp(xi)
            return T[:3, :3] @ pi + T[:3, 3]

        torch.testing.assert_close(transform_jacobian(p)[idx], jacobian(f, xi0), atol=1e-12, rtol=0)


@pytest.mark.parametrize("order", ["xyz", "zyx", "yxz", "xzy"])
def test_euler_matches_scipy(order):
    angles = torch.randn(2, 3, 3, dtype=F64)
    ref = Rotation.from_euler(order, angles.reshape(-1, 3).numpy()).as_matrix()
    torch.testing.assert_close(euler_to_matrix(angles, order), torch.from_numpy(ref).reshape(2, 3, 3, 3))


def test_euler_bad_order():
    with pytest.raises(ValueError, match="Euler order"):
        euler_to_matrix(torch.zeros(3), "xxw")
