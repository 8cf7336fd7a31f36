import numpy as np
import pytest
import torch

from rnnpose.visualize import box_corners, contact_sheet, draw_poses


def test_boxes_are_drawn_where_the_corners_project():
    points = torch.tensor([[-0.05, -0.05, -0.05], [0.05, 0.05, 0.05]])
    K = torch.tensor([[500.0, 0, 64], [0, 500.0, 64], [0, 0, 1]])
    T = torch.eye(4)
    T[2, 3] = 1.0
    canvas = draw_poses(torch.zeros(3, 128, 128), K, points, {"gt": T})
    corners = box_corners(points) + np.array([0, 0, 1.0])
    uv = corners @ K.numpy().T
    uv = np.round(uv[:, :2] / uv[:, 2:]).astype(int)
    assert all(canvas[v, u].sum() > 0 for u, v in uv)  # each projected corner is inked
    assert canvas[64, 64].sum() == 0  # the box is drawn as edges, not filled


def test_pose_behind_the_camera_draws_nothing():
    T = torch.eye(4)
    T[2, 3] = -1.0
    canvas = draw_poses(torch.zeros(3, 32, 32), torch.eye(3) * 10, torch.rand(10, 3), {"init": T})
    assert canvas.sum() == 0


def test_contact_sheet_layout():
    tiles = [np.full((10, 20, 3), i, np.uint8) for i in range(5)]
    sheet = contact_sheet(tiles, columns=2, gap=2)
    assert sheet.shape == (3 * 12 - 2, 2 * 22 - 2, 3)
    assert (sheet[:10, 22:42] == 1).all() and (sheet[24:34, :20] == 4).all()
    with pytest.raises(ValueError):
        contact_sheet([], columns=2)
