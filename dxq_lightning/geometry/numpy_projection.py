"""The NumPy mirror of :mod:`~dxq_lightning.geometry.projection`, for callers that work in NumPy on the CPU.

The direct method and the alignment baselines score thousands of candidate extrinsics on one frame
with NumPy and OpenCV; a tensor round trip per candidate would cost more than the projection. The
model is the same as the renderer's (:func:`~dxq_lightning.geometry.project_rows`): ``K [R | t]`` as
one ``(3, 4)`` matrix, then the divide, points at ``z <= min_depth`` not in front; the pixel rule is
:func:`~dxq_lightning.geometry.pixel_indices`'s (nearest pixel centre ``floor(uv + 0.5)``).
"""

from __future__ import annotations

import numpy as np

from dxq_lightning.geometry.projection import MIN_DEPTH


def project_numpy(
    points: np.ndarray, T: np.ndarray, K: np.ndarray, min_depth: float = MIN_DEPTH
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pinhole projection of ``points (N, 3)`` through ``T (4, 4)`` and ``K (3, 3)`` (last row ``0, 0, 1``).

    Returns:
        - ``uv`` ``(N, 2)``: pixel coordinates, pixel centres at integers; finite but meaningless
          where not ``front`` (the depth is clamped to ``min_depth`` before the divide).
        - ``z`` ``(N,)``: depth along the optical axis.
        - ``front`` ``(N,)`` bool: ``z > min_depth``.
    """
    P = K @ T[:3]  # (3, 4) projection matrix
    h = points @ P[:, :3].T + P[:, 3]
    z = h[:, 2]
    front = z > min_depth
    return h[:, :2] / np.where(front, z, min_depth)[:, None], z, front


def nearest_pixels_numpy(uv: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest pixel centre of every ``uv (N, 2)``: ``(col_row (N, 2) int64, inside (N,) bool)``.

    ``col_row`` is ``floor(uv + 0.5)``, meaningful where ``inside`` (the pixel lies in ``[0, W) x [0, H)``;
    NaN and infinite ``uv`` are never inside).
    """
    cr = np.floor(uv + 0.5)
    col, row = cr[:, 0], cr[:, 1]
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    return np.where(inside[:, None], cr, 0.0).astype(np.int64), inside
