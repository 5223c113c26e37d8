"""The fixed point set of one comparison: the points that stay in view under every pose it compares.

The information measure is computed over the points that land inside the image. If that set
changes with the pose, the measure changes with it: a rotation that pushes the poorly matching
points of one image border (a hedge close by) out of the image, and lets others in at the
opposite border, scores better without matching anything better. On the KITTI-360 frames this
alone made a pose 3 degrees off in yaw score better than the truth. Every stage of the search therefore
scores one fixed set: the points in view under every corner of the box of poses it can reach.
"""

from __future__ import annotations

import itertools

import numpy as np

from dxq_lightning.calibration.direct.objective import correction_matrix
from dxq_lightning.calibration.direct.views import NEAR_CUT_M, FrameView
from dxq_lightning.geometry.numpy_projection import project_numpy


def box_corners(centre: np.ndarray, half_widths: np.ndarray) -> np.ndarray:
    """``(1 + 2^k, 6)``: ``centre (6,)`` and the corners of the box ``centre +- half_widths (6,)``.

    Only the ``k`` axes whose half-width is positive span the box.
    """
    centre, half_widths = np.asarray(centre, np.float64), np.asarray(half_widths, np.float64)
    axes = np.flatnonzero(half_widths > 0)
    corners = [centre]
    for signs in itertools.product((-1.0, 1.0), repeat=len(axes)):
        corner = centre.copy()
        corner[axes] += np.array(signs) * half_widths[axes]
        corners.append(corner)
    return np.stack(corners)


def in_view_throughout(view: FrameView, corrections: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: the view's points that land inside its full-resolution image under every correction.

    Args:
        view: a prepared frame (its points and ``T_start``).
        corrections: ``(M, 6)`` corrections ``p`` (m, rad), each applied as ``T_start @ D(p)``.
    """
    H, W = view.pyramid[0].shape
    keep = np.ones(len(view.points), dtype=bool)
    for p in np.atleast_2d(corrections):
        uv, z, _ = project_numpy(view.points, view.T_start @ correction_matrix(p), view.K)
        u, v = uv[:, 0], uv[:, 1]
        keep &= (z > NEAR_CUT_M) & (u >= 0) & (u < W - 1) & (v >= 0) & (v < H - 1)  # as sample_bilinear
    return keep
