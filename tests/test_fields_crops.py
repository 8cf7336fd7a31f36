"""Pose-induced fields (Eq. 1), zoom-in windows and kornia crops that agree with the cropped camera."""

import math

import pytest
import torch
import torch.nn.functional as F

from rnnpose.geometry import Camera, Pose
from rnnpose.geometry.crops import crop_affine, crop_camera, crop_image, zoom_in_window
from rnnpose.geometry.fields import field_to_flow, flow_to_field, pixel_grid, pose_induced_field

F64 = torch.float64


def _camera(B, W=640, H=480, dtype=F64):
    K = torch.tensor([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]], dtype=dtype)
    return Camera.from_K(K.expand(B, 3, 3), (W, H))


def _sample(img, p2d):
    """Bilinear value of ``img B x C x H x W`` at pixel coordinates ``p2d B x N x 2`` -> ``B x N x C``."""
    H, W = img.shape[-2:]
    size = torch.tensor([W - 1, H - 1], dtype=p2d.dtype)
    grid = (2 * p2d / size - 1)[:, None]  # align_corners=True: -1 / +1 are the corner pixel centres
    return F.grid_sample(img, grid, mode="bilinear", align_corners=True)[:, :, 0].mT


def test_pixel_grid_and_flow():
    g = pixel_grid(3, 4)
    assert g.shape == (3, 4, 2) and g[2, 1].tolist() == [1.0, 2.0]
    flow = torch.randn(2, 3, 4, 2)
    torch.testing.assert_close(field_to_flow(flow_to_field(flow)), flow)


@pytest.mark.parametrize("B", [1, 3])
def test_pose_induced_field_eq1(B):
    H, W = 6, 8
    cam = _camera(B).crop((320.0, 240.0), (W, H))
    depth = torch.rand(B, H, W, dtype=F64) * 0.2 + 0.9
    depth[:, 0, :2] = 0  # background
    corr, valid = pose_induced_field(depth, cam, Pose.identity((B,), F64))
    assert corr.shape == (B, H, W, 2) and valid.shape == (B, H, W)
    assert not valid[:, 0, :2].any() and valid[:, 1:].all()
    torch.testing.assert_close(field_to_flow(corr)[valid], torch.zeros_like(corr[valid]), atol=1e-12, rtol=0)
    T = Pose.exp(torch.randn(B, 6, dtype=F64) * 0.05)
    corr, valid = pose_induced_field(depth, cam, T)
    K, Ki = cam.K, torch.linalg.inv(cam.K)
    for b in range(B):
        for y, x in [(1, 0), (3, 5), (5, 7)]:
            X = depth[b, y, x] * (Ki[b] @ torch.tensor([x, y, 1.0], dtype=F64))  # pi^-1(x, z)
            p = K[b] @ (T.R[b] @ X + T.t[b])  # pi(T_delta X)
            torch.testing.assert_close(corr[b, y, x], p[:2] / p[2])


def test_field_validity_behind_camera_and_outside():
    cam = _camera(1).crop((300.0, 220.0), (4, 4))
    depth = torch.ones(1, 4, 4, dtype=F64)
    behind = Pose.from_Rt(torch.eye(3, dtype=F64)[None], torch.tensor([[0, 0, -2.0]], dtype=F64))
    assert not pose_induced_field(depth, cam, behind)[1].any()
    shift = Pose.from_Rt(torch.eye(3, dtype=F64)[None], torch.tensor([[0.1, 0, 0]], dtype=F64))
    assert pose_induced_field(depth, cam, shift)[1].all()  # outside the crop is still a correspondence
    assert not pose_induced_field(depth, cam, shift, require_inside=True)[1].any()


# --- crops ----------------------------------------------------------------------------------


BOXES = [
    [10.3, 5.7, 50.1, 45.5],  # non-integer, upsampled
    [3.0, 4.0, 13.0, 14.0],  # integer
    [0.25, 2.5, 60.25, 62.5],  # downsampled
]


@pytest.mark.parametrize("out_size", [16, 37, (20, 30)])
def test_crop_matches_cropped_camera(out_size):
    """Crop a coordinate image (channels = full-image x, y): at the cropped-camera projection of
    a 3D point, the crop holds the point's full-image projection (< 0.01 px)."""
    H, W = 72, 96
    B = len(BOXES)
    cam = _camera(B, W, H).crop((280.0, 200.0), (W, H))
    coords = pixel_grid(H, W, F64).permute(2, 0, 1)[None].expand(B, 2, H, W).contiguous()
    box = torch.tensor(BOXES, dtype=F64)
    patch, cam_crop = crop_image(coords, cam, box, out_size)
    h, w = (out_size, out_size) if isinstance(out_size, int) else out_size
    assert patch.shape == (B, 2, h, w)
    torch.testing.assert_close(cam_crop.size, torch.tensor([[w, h]] * B, dtype=F64))
    # 3D points whose projections fall inside every box
    centre = (box[:, :2] + box[:, 2:]) / 2 - 0.5
    half = (box[:, 2:] - box[:, :2]) / 2
    g = torch.Generator().manual_seed(0)
    uv = centre[:, None] + (torch.rand(B, 20, 2, generator=g, dtype=F64) - 0.5) * 1.6 * half[:, None]
    p3d = cam.unproject(uv, torch.rand(B, 20, generator=g, dtype=F64) + 0.5)
    p_full, _ = cam.project(p3d)
    p_crop, valid = cam_crop.project(p3d)
    assert valid.all()
    err = (_sample(patch, p_crop) - p_full).abs().max().item()
    assert err < 0.01, err
    # and the whole patch is the analytic inverse map of the convention
    s = torch.tensor([w, h], dtype=F64) / (box[:, 2:] - box[:, :2])
    src = (pixel_grid(h, w, F64)[None] + 0.5) / s[:, None, None] - 0.5 + box[:, None, None, :2]
    torch.testing.assert_close(patch.permute(0, 2, 3, 1), src, atol=1e-9, rtol=0)


def test_blob_lands_where_the_cropped_camera_says():
    """A sharp analytic blob at a projected point: its centroid in the kornia crop is the
    cropped-camera projection (float64 image, 3x upsampling, non-integer box)."""
    H, W = 80, 80
    cam = _camera(1, W, H).crop((285.0, 202.0), (W, H))
    X = torch.tensor([[[0.004, -0.003, 1.0]]], dtype=F64)
    u = cam.project(X)[0][0, 0]
    grid = pixel_grid(H, W, F64)
    blob = torch.exp(-((grid - u) ** 2).sum(-1) / (2 * 2.0**2))[None, None]
    box = torch.tensor([[u[0] - 9.7, u[1] - 10.2, u[0] + 10.3, u[1] + 9.8]], dtype=F64)
    patch, cam_crop = crop_image(blob, cam, box, 60)
    g = pixel_grid(60, 60, F64)
    centroid = (patch[0, 0, ..., None] * g).sum((0, 1)) / patch[0, 0].sum()
    err = (centroid - cam_crop.project(X)[0][0, 0]).abs().max().item()
    assert err < 0.01, err


def test_integer_box_at_native_size_is_slicing():
    img = torch.rand(2, 3, 20, 30, dtype=F64)
    cam = _camera(2, 30, 20)
    box = torch.tensor([[4.0, 3.0, 14.0, 13.0], [0.0, 0.0, 10.0, 10.0]], dtype=F64)
    for mode in ["bilinear", "nearest"]:
        patch, cam_crop = crop_image(img, cam, box, 10, mode=mode)
        torch.testing.assert_close(patch[0], img[0, :, 3:13, 4:14])
        torch.testing.assert_close(patch[1], img[1, :, 0:10, 0:10])
    torch.testing.assert_close(cam_crop.c, cam.c - box[:, :2])
    torch.testing.assert_close(cam_crop.f, cam.f)


def test_crop_camera_is_crop_then_scale():
    cam = _camera(2)
    box = torch.tensor([[100.5, 80.25, 340.5, 320.25], [0.0, 10.0, 64.0, 74.0]], dtype=F64)
    ref = cam.crop(box[:, :2], box[:, 2:] - box[:, :2]).scale(torch.tensor([[240 / 240.0], [240 / 64.0]], dtype=F64))
    torch.testing.assert_close(crop_camera(cam, box, 240).data, ref.data)
    M = crop_affine(box, 240)
    p = torch.tensor([[[150.0, 90.0]], [[3.0, 20.0]]], dtype=F64)
    ph = torch.cat([p, torch.ones_like(p[..., :1])], -1)
    s = torch.tensor([[[1.0]], [[3.75]]], dtype=F64)
    torch.testing.assert_close((M @ ph.mT).mT, (p - box[:, None, :2] + 0.5) * s - 0.5)


def test_degenerate_crops_raise():
    img = torch.rand(1, 3, 20, 30)
    cam = _camera(1, 30, 20)
    with pytest.raises(ValueError, match="degenerate crop box"):
        crop_image(img, cam, torch.tensor([[5.0, 5.0, 5.0, 9.0]]), 8)
    with pytest.raises(ValueError, match="degenerate crop box"):
        crop_image(img, cam, torch.tensor([[5.0, 5.0, 4.0, 9.0]]), 8)
    with pytest.raises(ValueError, match="output size"):
        crop_image(img, cam, torch.tensor([[0.0, 0.0, 4.0, 4.0]]), 0)
    points = torch.rand(1, 10, 3, dtype=F64) * 0.1
    behind = Pose.from_Rt(torch.eye(3, dtype=F64)[None], torch.tensor([[0, 0, -1.0]], dtype=F64))
    with pytest.raises(ValueError, match="behind the camera.*\\[0\\]"):
        zoom_in_window(behind, _camera(1), points)
    one_point = torch.zeros(1, 3, 3, dtype=F64)
    front = Pose.from_Rt(torch.eye(3, dtype=F64)[None], torch.tensor([[0, 0, 1.0]], dtype=F64))
    with pytest.raises(ValueError, match="degenerate zoom-in window"):
        zoom_in_window(front, _camera(1), one_point)


@pytest.mark.parametrize("padding", [0.0, 0.1, 0.5])
def test_zoom_in_window_is_square_and_covers_the_object(padding):
    B = 3
    g = torch.Generator().manual_seed(1)
    points = (torch.rand(B, 50, 3, generator=g, dtype=F64) - 0.5) * 0.15
    t = torch.tensor([[0.05, 0.0, 0.9], [-0.1, 0.05, 1.2], [0.0, 0.0, 0.6]], dtype=F64)
    T = Pose.from_Rt(Pose.exp(torch.randn(B, 6, generator=g, dtype=F64)).R, t)
    cam = _camera(B)
    box = zoom_in_window(T, cam, points, padding=padding)
    wh = box[:, 2:] - box[:, :2]
    torch.testing.assert_close(wh[:, 0], wh[:, 1])
    p2d, _ = cam.project(T.transform(points))
    extent = (p2d.amax(1) - p2d.amin(1)).amax(-1)
    torch.testing.assert_close(wh[:, 0], extent * (1 + 2 * padding))
    patch_cam = crop_camera(cam, box, 240)
    q, _ = patch_cam.project(T.transform(points))
    lo, hi = q.amin(1).amin(-1), q.amax(1).amax(-1)
    assert (lo >= -0.5 - 1e-9).all() and (hi <= 239.5 + 1e-9).all()
    margin = 240 * padding / (1 + 2 * padding)
    assert math.isclose(min(lo.min().item(), (239.5 - hi).min().item()) + 0.5, margin, abs_tol=1e-6)
