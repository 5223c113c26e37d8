"""The edge view: image edges against the scan's depth discontinuities, before and after.

Both sides are the direct method's own (:mod:`~dxq_lightning.calibration.direct.edges`): the
image edges are its Canny edges of the grey image, the depth edges the foreground points of
range jumps in the scanner's own grid (:func:`~dxq_lightning.calibration.direct.edges.depth_edge_points`).
A well calibrated scan puts its depth edges (magenta) on image edges (cyan): the silhouettes of
poles, cars and walls. No ground truth is needed to see it, and :func:`edge_agreement` counts it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dxq_lightning.calibration.direct.edges import depth_edge_points, edge_score_map
from dxq_lightning.calibration.direct.views import grey_pyramid, visible_from_camera
from dxq_lightning.calibration.frame_drawing import FrameDrawing, project_scan
from dxq_lightning.calibration.visualize import draw_points, label, stack_panels

IMAGE_EDGE_RGB = (0, 230, 255)
"""Image edges: cyan."""
DEPTH_EDGE_RGB = (255, 0, 200)
"""LiDAR depth edges: magenta."""
NEAR_EDGE_PX = 2.0
"""A depth-edge point within this many pixels of an image edge counts as on it."""
DEPTH_EDGE_PX = 3
"""Side of a depth-edge point's square: there are few of them, they must stand out from the lines."""
BACKGROUND = 0.45
"""The grey image behind the edges, dimmed so that both colours stand out."""


@dataclass
class ImageEdges:
    """Edges of one image.

    Attributes:
        grey: ``(H, W)`` float32 grey image in ``[0, 1]``.
        mask: ``(H, W)`` bool, the edge pixels.
        distance: ``(H, W)`` float32, pixels to the nearest edge pixel.
    """

    grey: np.ndarray
    mask: np.ndarray
    distance: np.ndarray


def image_edges(image: np.ndarray) -> ImageEdges:
    """The direct method's image edges of ``image (H, W, 3)`` uint8 RGB, at full resolution."""
    grey = grey_pyramid(image, 1)[0]
    # edge_score_map is exp(-distance) with tau = 1: the distance comes back exactly enough
    # (float32 holds exp(-80)), and the edges are where it is 0.
    distance = -np.log(np.maximum(edge_score_map(grey, tau=1.0), np.float32(1e-35)))
    return ImageEdges(grey, distance < 0.5, distance.astype(np.float32))


def scan_depth_edges(drawing: FrameDrawing) -> np.ndarray:
    """``(M, 3)`` the LiDAR points on depth discontinuities that the camera sees, before or after.

    The candidates are the points in view under the start or the result and not hidden from the
    camera behind a nearer one; their depth edges do not depend on the extrinsic, so the same
    points are drawn before and after.
    """
    before, after = drawing.project(drawing.T_before), drawing.project(drawing.T_after)
    candidates = np.flatnonzero((before.inside | after.inside) & (after.depth > 0))
    if candidates.size < 3:
        return np.zeros((0, 3))
    seen = visible_from_camera(after.uv[candidates], after.depth[candidates])
    candidates = candidates[seen]
    if candidates.size < 3:
        return np.zeros((0, 3))
    points = drawing.points[candidates]
    return points[depth_edge_points(points)]


def edge_agreement(edges: ImageEdges, uv: np.ndarray) -> float:
    """Share of the points ``uv (M, 2)`` inside the image within :data:`NEAR_EDGE_PX` of an image edge.

    NaN when no point is inside. The share a random scatter would get is the share of pixels that
    near an edge (a busy image has many), so compare before with after, not with 100 %.
    """
    H, W = edges.distance.shape
    cols = np.floor(uv[:, 0] + 0.5).astype(np.int64)
    rows = np.floor(uv[:, 1] + 0.5).astype(np.int64)
    inside = (cols >= 0) & (cols < W) & (rows >= 0) & (rows < H)
    if not inside.any():
        return float("nan")
    return float(np.mean(edges.distance[rows[inside], cols[inside]] <= NEAR_EDGE_PX))


def chance_agreement(edges: ImageEdges, uv: np.ndarray) -> float:
    """The share :func:`edge_agreement` gives a uniform scatter over the bounding box of ``uv (M, 2)``.

    The baseline to read the share against: a busy image (foliage, gravel) has edges everywhere.
    NaN when no point is inside the image.
    """
    H, W = edges.distance.shape
    cols = np.clip(np.floor(uv[:, 0] + 0.5), 0, W - 1).astype(np.int64)
    rows = np.clip(np.floor(uv[:, 1] + 0.5), 0, H - 1).astype(np.int64)
    if not len(uv):
        return float("nan")
    box = edges.distance[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
    return float(np.mean(box <= NEAR_EDGE_PX))


def edge_panel(edges: ImageEdges, uv: np.ndarray) -> np.ndarray:
    """Image edges (cyan) and depth-edge points ``uv (M, 2)`` (magenta squares) over the dimmed grey image.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    grey = np.round(edges.grey * 255 * BACKGROUND).astype(np.uint8)
    out = np.repeat(grey[..., None], 3, axis=2)
    out[edges.mask] = IMAGE_EDGE_RGB
    colours = np.broadcast_to(np.array(DEPTH_EDGE_RGB, dtype=np.uint8), (len(uv), 3))
    return draw_points(out, uv, colours, size=DEPTH_EDGE_PX)


def edge_figure(drawing: FrameDrawing) -> tuple[np.ndarray, dict[str, float]]:
    """The edge view of every pose of ``drawing``, stacked.

    Returns:
        ``(figure (R * H, W, 3) uint8 RGB, {panel title: edge agreement})``.
    """
    edges = image_edges(drawing.image)
    points = scan_depth_edges(drawing)
    panels, agreement = [], {}
    for title, T in drawing.poses():
        projection = project_scan(points, T, drawing.K, drawing.image_size)
        uv = projection.uv[projection.inside]
        agreement[title] = edge_agreement(edges, uv)
        share = "no depth edges in view" if np.isnan(agreement[title]) else (
            f"{100 * agreement[title]:.0f} % of depth edges on image edges "
            f"(a random scatter: {100 * chance_agreement(edges, uv):.0f} %)"
        )  # fmt: skip
        panels.append(label(edge_panel(edges, uv), f"{title}: {share}"))
    return stack_panels(panels), agreement


__all__ = [
    "ImageEdges",
    "chance_agreement",
    "edge_agreement",
    "edge_figure",
    "edge_panel",
    "image_edges",
    "scan_depth_edges",
]
