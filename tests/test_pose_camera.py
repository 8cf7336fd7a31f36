"""Properties of the Pose and Camera value types (float64, batch shapes, validation)."""

import math

import pytest
import torch

from rnnpose.geometry import Camera, Pose

F64 = torch.float64
SHAPES = [(), (1,), (5,), (2, 3)]
jacobian = torch.autograd.functional.jacobian


def _pose(shape, seed=0, angle=None):
    g = torch.Generator().manual_seed(seed)
    xi = torch.randn(shape + (6,), generator=g, dtype=F64)
    if angle is not None:
        xi[..., 3:] = torch.nn.functional.normalize(xi[..., 3:], dim=-1) * angle
    return Pose.exp(xi)


def _camera(shape=()):
    K = torch.tensor([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]], dtype=F64)
    return Camera.from_K(K.expand(shape + (3, 3)), (640, 480))


def _eye4(shape):
    return torch.eye(4, dtype=F64).expand(shape + (4, 4))


@pytest.mark.parametrize("shape", SHAPES)
def test_constructors_round_trip(shape):
    T = _pose(shape)
    assert T.shape == shape and T.data.shape == shape + (12,) and T.dtype == F64
    torch.testing.assert_close(Pose.from_4x4(T.matrix()).data, T.data)
    torch.testing.assert_close(Pose.from_Rt(T.R, T.t).data, T.data)
    torch.testing.assert_close(Pose.exp(T.log()).data, T.data, atol=1e-13, rtol=0)
    torch.testing.assert_close(Pose.identity(shape, dtype=F64).matrix(), _eye4(shape))


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("angle", [0.0, 1e-8, 1e-4, math.pi - 1e-6, math.pi])
def test_group_identities(shape, angle):
    T1, T2, T3 = _pose(shape, 0, angle), _pose(shape, 1), _pose(shape, 2)
    torch.testing.assert_close((T1 @ T1.inv()).matrix(), _eye4(shape), atol=1e-14, rtol=0)
    torch.testing.assert_close((T1.inv() @ T1).matrix(), _eye4(shape), atol=1e-14, rtol=0)
    torch.testing.assert_close((T1 @ T2).matrix(), T1.matrix() @ T2.matrix())
    torch.testing.assert_close(((T1 @ T2) @ T3).data, (T1 @ (T2 @ T3)).data)
    torch.testing.assert_close(Pose.exp(T1.log()).matrix(), T1.matrix(), atol=1e-13, rtol=0)
    rot, dist = T1.magnitude()
    torch.testing.assert_close(rot, torch.full(shape, angle, dtype=F64), atol=1e-13, rtol=0)
    torch.testing.assert_close(dist, torch.linalg.vector_norm(T1.t, dim=-1))


@pytest.mark.parametrize("shape", SHAPES)
def test_transform_matches_matrix(shape):
    T = _pose(shape)
    p = torch.randn(shape + (7, 3), dtype=F64)
    ph = torch.cat([p, torch.ones_like(p[..., :1])], -1)
    ref = (T.matrix()[..., None, :, :] @ ph[..., None])[..., :3, 0]
    torch.testing.assert_close(T.transform(p), ref)
    torch.testing.assert_close(T.inv().transform(T.transform(p)), p)


def test_broadcast_index_stack_cast():
    T = _pose((4,))
    single = _pose(())
    assert (single @ T).shape == (4,)
    assert (T.reshape(2, 2) @ T[:2].unsqueeze(0)).shape == (2, 2)
    assert T[1].shape == () and T[1:3].shape == (2,) and len(T) == 4
    torch.testing.assert_close(Pose.stack([T[0], T[1]]).data, T.data[:2])
    torch.testing.assert_close(Pose.cat([T[:1], T[1:]]).data, T.data)
    assert T.float().dtype == torch.float32 and T.float().double().dtype == F64
    assert T.to(torch.float32).dtype == torch.float32
    x = T.data.clone().requires_grad_()
    assert not Pose(x).detach().data.requires_grad
    with pytest.raises(ValueError, match="x 12"):
        Pose(torch.zeros(4, 11))


def test_validation_names_the_problem():
    R = _pose((3,)).R
    t = torch.zeros(3, 3, dtype=F64)
    Pose.from_Rt(R, t, validate=True)
    Pose.from_Rt(R + 1e-6, t, validate=True)  # within the 1e-4 tolerance
    bad = R.clone()
    bad[1] = bad[1] @ torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=F64))
    with pytest.raises(ValueError, match=r"det\(R\) = -1.*reflection.*batch index \(1,\)"):
        Pose.from_Rt(bad, t, validate=True)
    with pytest.raises(ValueError, match="not orthonormal"):
        Pose.from_Rt(R * 1.01, t, validate=True)
    skewed = R.clone()
    skewed[2, 0, 1] += 1e-3
    with pytest.raises(ValueError, match=r"not orthonormal.*batch index \(2,\)"):
        Pose.from_Rt(skewed, t, validate=True)
    nan = R.clone()
    nan[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        Pose.from_Rt(nan, t, validate=True)
    T = _pose((2,)).matrix()
    T[0, 3, 2] = 0.5
    with pytest.raises(ValueError, match="bottom row"):
        Pose.from_4x4(T, validate=True)
    Pose.from_4x4(T, validate=False)
    assert Pose.is_rotation(R).all() and not Pose.is_rotation(bad)[1]


# --- Camera ---------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
def test_camera_project_unproject(shape):
    cam = _camera(shape)
    assert cam.shape == shape and cam.K.shape == shape + (3, 3)
    torch.testing.assert_close(Camera.from_K(cam.K, cam.size).data, cam.data)
    p3d = torch.randn(shape + (9, 3), dtype=F64) * 0.1 + torch.tensor([0, 0, 1.0], dtype=F64)
    p2d, valid = cam.project(p3d)
    assert valid.all()
    ref = (cam.K[..., None, :, :] @ p3d[..., None])[..., 0]
    torch.testing.assert_close(p2d, ref[..., :2] / ref[..., 2:])
    torch.testing.assert_close(cam.unproject(p2d, p3d[..., 2]), p3d)


def test_camera_validity_mask():
    cam = _camera()
    p3d = torch.tensor([[0, 0, 1.0], [0, 0, -1.0], [0, 0, 0], [2.0, 0, 1.0], [0, -1, 1.0]], dtype=F64)
    _, valid = cam.project(p3d)
    assert valid.tolist() == [True, False, False, False, False]
    edges = torch.tensor([[-0.5, -0.5], [639.5, 479.5], [-0.51, 0], [0, 479.51]], dtype=F64)
    assert cam.in_image(edges).tolist() == [True, True, False, False]


@pytest.mark.parametrize("shape", [(), (3,)])
def test_J_project_matches_autograd(shape):
    cam = _camera(shape)
    p3d = torch.randn(shape + (4, 3), dtype=F64) * 0.2 + torch.tensor([0, 0, 1.0], dtype=F64)
    J = cam.J_project(p3d)
    assert J.shape == shape + (4, 2, 3)
    flat_cam, flat_p, flat_J = cam.reshape(-1), p3d.reshape(-1, 4, 3), J.reshape(-1, 4, 2, 3)
    for b in range(flat_p.shape[0]):
        for n in range(4):
            ref = jacobian(lambda q, b=b: flat_cam[b].project(q[None])[0][0], flat_p[b, n])
            torch.testing.assert_close(flat_J[b, n], ref, atol=1e-10, rtol=0)


@pytest.mark.parametrize("shape", [(), (2,)])
def test_unproject_depth(shape):
    cam = _camera(shape).crop((300, 200), (6, 5))
    depth = torch.rand(shape + (5, 6), dtype=F64) + 0.5
    depth[..., 0, 0] = 0
    pts, valid = cam.unproject_depth(depth)
    assert pts.shape == shape + (5, 6, 3) and not valid[..., 0, 0].any() and valid[..., 1:, :].all()
    p2d, _ = cam.project(pts[..., 1:, :, :].flatten(-3, -2))
    ys, xs = torch.meshgrid(torch.arange(1, 5, dtype=F64), torch.arange(6, dtype=F64), indexing="ij")
    torch.testing.assert_close(p2d, torch.stack([xs, ys], -1).reshape(-1, 2).expand_as(p2d))


def test_crop_is_translation_and_scale_keeps_extent():
    cam = _camera((2,))
    p3d = torch.randn(2, 5, 3, dtype=F64) * 0.1 + torch.tensor([0, 0, 1.0], dtype=F64)
    p2d, _ = cam.project(p3d)
    tl = torch.tensor([[100.0, 50.0], [7.0, 3.0]], dtype=F64)
    crop = cam.crop(tl, (64, 48))
    torch.testing.assert_close(crop.size, torch.tensor([[64.0, 48.0]] * 2, dtype=F64))
    torch.testing.assert_close(crop.project(p3d)[0], p2d - tl[:, None])
    s = torch.tensor([[0.5], [2.0]], dtype=F64)  # per-sample scalar
    scaled = cam.scale(s)
    torch.testing.assert_close(scaled.project(p3d)[0], (p2d + 0.5) * s[:, None] - 0.5)
    torch.testing.assert_close(scaled.size, cam.size * s)
    sxy = torch.tensor([0.5, 2.0], dtype=F64)  # (sx, sy)
    torch.testing.assert_close(cam.scale(sxy).project(p3d)[0], (p2d + 0.5) * sxy - 0.5)
    # The continuous extent [-0.5, w - 0.5] maps onto [-0.5, s w - 0.5].
    corners = torch.tensor([[-0.5, -0.5], [639.5, 479.5]], dtype=F64)
    quarter = cam[0].scale(0.25)
    torch.testing.assert_close(quarter.size, torch.tensor([160.0, 120.0], dtype=F64))
    rays = cam[0].unproject(corners, torch.ones(2, dtype=F64))
    torch.testing.assert_close(quarter.project(rays)[0], torch.tensor([[-0.5, -0.5], [159.5, 119.5]], dtype=F64))


def test_left_increment_jacobian_of_projection():
    """d pi(exp(xi) T X) / d xi at 0 = J_project(p) @ [I, -skew(p)], p = T X."""
    cam = _camera()
    T = _pose((), 3, angle=0.3)
    T = Pose.from_Rt(T.R, torch.tensor([0.01, -0.02, 1.0], dtype=F64))
    X = torch.randn(6, 3, dtype=F64) * 0.05
    p = T.transform(X)
    J = cam.J_project(p) @ Pose.J_transform(p)

    def f(xi):
        return cam.project((Pose.exp(xi) @ T).transform(X))[0]

    ref = jacobian(f, torch.zeros(6, dtype=F64))  # 6 x 2 x 6
    torch.testing.assert_close(J, ref, atol=1e-9, rtol=0)
