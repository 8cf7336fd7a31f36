"""The scorer's view as a picture: the window's image edges and the rendered contour at each pose."""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

from .edge_scorer import EdgeView

EDGE_COLOUR = (60, 200, 60)  # the image's Canny edges
POSE_COLOURS = ((255, 255, 255), (230, 40, 40), (40, 110, 255))  # initial white, refined red, truth blue


def draw_view(view: EdgeView, labels: Sequence[str], title: str = "", scale: int = 2) -> np.ndarray:
    """`H x W x 3` uint8: the window (grey, dimmed) with its image edges and each pose's contour in
    `POSE_COLOURS` order, beside the window in colour; one caption line per pose with its score."""
    if view.window is None:
        raise ValueError("the view holds no window: no pose showed the object")
    colour = (np.clip(view.window.image, 0, 1) * 255).astype(np.uint8)
    grey = (cv2.cvtColor(colour, cv2.COLOR_RGB2GRAY) * 0.45).astype(np.uint8)
    edges = np.repeat(grey[..., None], 3, axis=2)
    edges[view.edges.edges] = EDGE_COLOUR
    for contour, pose_colour in zip(view.contours, POSE_COLOURS):
        edges[contour.xy[:, 1], contour.xy[:, 0]] = pose_colour
    panel = np.concatenate([colour, edges], 1)
    panel = cv2.resize(panel, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    lines = [title] if title else []
    lines += [f"{label}: score {score:.3f}" for label, score in zip(labels, view.scores)]
    caption = np.zeros((18 * len(lines) + 6, panel.shape[1], 3), np.uint8)
    for i, (line, text_colour) in enumerate(zip(lines, ((255, 255, 0),) * bool(title) + POSE_COLOURS)):
        cv2.putText(caption, line, (6, 16 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, text_colour, 1, cv2.LINE_AA)
    return np.concatenate([panel, caption], 0)
