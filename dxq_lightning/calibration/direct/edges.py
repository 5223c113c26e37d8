"""The depth-edge term: LiDAR depth discontinuities should land on image edges.

Intensity-to-grey information alone can have a narrow basin (on the KITTI raw frames it
is flat from +1 to +4 degrees of pitch), so the objective also scores how close the
*foreground* points of LiDAR depth jumps (the near side of a pole, a car's silhouette)
land to image edges, in the spirit of Levinson and Thrun's edge alignment. Neither term
is enough alone (on vegetation the edges mislead, where the information term is clean);
their sum is one of the two branches of the search (:mod:`~dxq_lightning.calibration.direct.refine`).

- scan side, independent of the point order: every point's neighbours in the scanner's
  own (azimuth, elevation) grid, a point is an edge point when a neighbour lies at least
  :data:`MIN_JUMP_M` behind it;
- image side: Canny edges of a pyramid level, turned into ``exp(-distance / tau)`` by
  OpenCV's distance transform, so a point near an edge scores close to 1 and the score
  falls off smoothly over ``tau`` pixels (wide at coarse levels: a wide basin).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

MIN_JUMP_M = 0.5
ELEVATION_WEIGHT = 8.0
"""Elevation is stretched before the neighbour search so that neighbours come from the same ring."""


def scanner_neighbours(
    points: np.ndarray, neighbours: int, elevation_weight: float = ELEVATION_WEIGHT
) -> np.ndarray:
    """``(N, neighbours)`` indices of every point's nearest neighbours in the scanner's own grid.

    The grid is (azimuth, ``elevation_weight`` x elevation) as seen from the LiDAR, so the result
    does not depend on the order of the points; nearest first. The default stretch keeps the
    neighbours on the point's own ring; 1 takes them from the rings above and below too.

    Args:
        points: ``(N, 3)`` LiDAR-frame points.
    """
    az = np.arctan2(points[:, 1], points[:, 0])
    el = np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1]))
    grid = np.column_stack([az, elevation_weight * el])
    _, idx = cKDTree(grid).query(grid, k=neighbours + 1)
    return idx[:, 1:]


def depth_edge_points(points: np.ndarray, neighbours: int = 2) -> np.ndarray:
    """Foreground depth-discontinuity mask of LiDAR points.

    Args:
        points: ``(N, 3)`` LiDAR-frame points.
        neighbours: neighbours per point in the (azimuth, elevation) grid.

    Returns:
        ``(N,)`` bool: a neighbour is at least :data:`MIN_JUMP_M` further away.
    """
    r = np.linalg.norm(points, axis=1)
    idx = scanner_neighbours(points, neighbours)
    jump = (r[idx] - r[:, None]).max(axis=1)
    return jump >= MIN_JUMP_M


def edge_score_map(grey: np.ndarray, tau: float) -> np.ndarray:
    """``(H, W)`` float32 ``exp(-d / tau)``, ``d`` the pixel distance to the nearest Canny edge.

    Args:
        grey: ``(H, W)`` float32 grey image in ``[0, 1]``.
        tau: fall-off in pixels.
    """
    edges = cv2.Canny((grey * 255).astype(np.uint8), 40, 120)
    distance = cv2.distanceTransform(255 - edges, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.exp(-distance / tau).astype(np.float32)
